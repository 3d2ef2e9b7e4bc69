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


@pytest.mark.slow
def test_probe_writes_track_times_and_does_not_change_training(tmp_path):
    """A run with the track probe writes each paper track's time/FR/SR columns on the probed rows
    (and none on the others), plots them, and trains bit-identically to a run without it."""
    import csv

    from smoothturn.rl.probe import PROBE_FIELDS, ProbeConfig
    from smoothturn.tracks import PAPER_TRACKS

    threads = torch.get_num_threads()
    try:
        train("smoothturn", tmp_path / "probed", num_envs=8, iterations=2, ppo=TINY_PPO, nthread=1, torch_threads=1,
              print_fn=lambda s: None, probe=ProbeConfig(every_minutes=1e-6, episodes=1, seed=3))
        train("smoothturn", tmp_path / "plain", num_envs=8, iterations=2, ppo=TINY_PPO, nthread=1, torch_threads=1,
              print_fn=lambda s: None)
    finally:
        torch.set_num_threads(threads)
    rows = list(csv.DictReader((tmp_path / "probed" / "progress.csv").open()))
    assert len(rows) == 2 and set(PROBE_FIELDS) <= set(rows[0])
    for r in rows:  # an untrained policy: it falls or times out, so no time, but rates in [0, 1] summing <= 1
        for t in PAPER_TRACKS:
            fr, sr = float(r[f"fr_{t}"]), float(r[f"sr_{t}"])
            assert 0.0 <= fr <= 1.0 and 0.0 <= sr <= 1.0 and fr + sr <= 1.0
            assert (r[f"time_{t}"] == "") == (sr == 0.0)
        assert float(r["probe_s"]) > 0
    plain = list(csv.DictReader((tmp_path / "plain" / "progress.csv").open()))
    assert all(r[f"fr_{t}"] == "" for r in plain for t in PAPER_TRACKS)
    assert (tmp_path / "probed" / "training_curve.png").stat().st_size > 0
    a, b = _weights(tmp_path / "probed"), _weights(tmp_path / "plain")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
