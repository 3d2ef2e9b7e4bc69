"""Training reproducibility: the same seed gives the same run."""
import numpy as np
import pytest
import torch

from smoothturn.rl.train import PPOConfig, train

TINY_PPO = PPOConfig(num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1, hidden_dims=(16, 16))


def _weights(run) -> dict:
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    return {f"{k}.{n}": t.numpy() for k in ("actor_state_dict", "critic_state_dict") for n, t in ckpt[k].items()}


@pytest.mark.slow
def test_seeded_training_twice_gives_identical_weights(tmp_path):
    """``train`` with one seed, run twice, gives bit-identical weights (rsl-rl's own determinism
    check); another seed gives other weights."""
    def run(name, seed):
        train("smoothturn", tmp_path / name, num_envs=8, iterations=2, seed=seed, ppo=TINY_PPO, nthread=1,
              torch_threads=1, print_fn=lambda s: None)
        return _weights(tmp_path / name)

    threads = torch.get_num_threads()
    try:
        a, b, c = run("a", 0), run("b", 0), run("c", 1)
    finally:
        torch.set_num_threads(threads)
    assert a.keys() == b.keys() and a
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert any(not np.array_equal(a[k], c[k]) for k in a)
