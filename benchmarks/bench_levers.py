"""Training throughput levers, one at a time: samples/s of PPO iterations of a training config with one
setting changed, against the unchanged config measured in the same run.

    python benchmarks/bench_levers.py [--config configs/smoothturn.toml] [--threads 1] [--torch-threads 1]
        [--iterations 3] [--repeats 2] [--lever NAME ...]

Each lever and the reference are measured alternately (reference, lever, reference, lever, ...) so that a
drift in the machine's load hits both; the printed ratio is the lever's mean rate over the reference's
mean rate. This measures throughput only (samples per wall second), not what a lever does to learning
per sample: compare the runs' track-probe curves (``progress.csv``, ``training_curve.png``) for that.
"""
from __future__ import annotations

import argparse
import gc
import sys
import tempfile
from pathlib import Path

import torch

from smoothturn.rl.cli import merge_config, read_config
from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.rl.train import PPOConfig, make_runner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train import time_iterations  # noqa: E402 - the benchmark folder is not a package

#: lever name -> changes to the config dict (``env``, ``ppo``, ``train`` tables as in a TOML config) and
#: to the run's threads / torch settings (``threads``: physics, torch; ``torch``: matmul precision,
#: fused Adam, ``torch.compile`` mode, ``log_mirror_loss``: rsl-rl's logging-only mirror-loss forward
#: pass, which the training runner skips).
LEVERS: dict[str, dict] = {
    "ppo epochs 2": {"ppo": {"num_learning_epochs": 2}},
    "ppo epochs 5": {"ppo": {"num_learning_epochs": 5}},
    "mini-batches 2": {"ppo": {"num_mini_batches": 2}},
    "mini-batches 8": {"ppo": {"num_mini_batches": 8}},
    "steps per env 12": {"ppo": {"num_steps_per_env": 12}},
    "steps per env 48": {"ppo": {"num_steps_per_env": 48}},
    "envs 512": {"train": {"num_envs": 512}},
    "envs 2048": {"train": {"num_envs": 2048}},
    "hidden 512,256,128": {"ppo": {"hidden_dims": [512, 256, 128]}},
    "hidden 128,64,32": {"ppo": {"hidden_dims": [128, 64, 32]}},
    "no symmetry augmentation": {"ppo": {"symmetry": False}},
    "symmetry as mirror loss": {"ppo": {"mirror_loss_coeff": 1.0}},
    "rsl-rl's logged mirror loss": {"torch": {"log_mirror_loss": True}},
    "physics threads +1": {"threads": {"physics": 1}},
    "torch threads +1": {"threads": {"torch": 1}},
    "float32 matmul precision medium": {"torch": {"matmul_precision": "medium"}},
    "fused Adam": {"torch": {"fused_adam": True}},
    "torch.compile": {"torch": {"compile": "default"}},
    "decimation 2 (100 Hz control)": {"env": {"sim": {"decimation": 2}}},
    "solver iterations 4": {"env": {"sim": {"iterations": 4}}},
}


def measure(cfg: dict, change: dict, threads: int, torch_threads: int, iterations: int) -> float:
    """samples/s of ``iterations`` PPO iterations of ``cfg`` with ``change`` applied."""
    c = merge_config({k: cfg.get(k, {}) for k in ("env", "ppo", "train")}, {k: v for k, v in change.items()
                                                                    if k in ("env", "ppo", "train")})
    th = change.get("threads", {})
    tweaks = change.get("torch", {})
    torch.set_num_threads(torch_threads + th.get("torch", 0))
    torch.set_float32_matmul_precision(tweaks.get("matmul_precision", "highest"))
    env_d = merge_config(c["env"], {"sim": {"nthread": threads + th.get("physics", 0)}})
    sim = env_d.get("sim", {})
    if "iterations" in sim:  # a MuJoCo option, not a SimConfig field: set on the models below
        sim = dict(sim)
        solver_iterations = sim.pop("iterations")
        env_d["sim"] = sim
    else:
        solver_iterations = None
    train_d = {"num_envs": 1024, "seed": 0, **c["train"]}
    env_cfg = EnvConfig.from_dict({"num_envs": train_d["num_envs"], "seed": train_d["seed"], **env_d},
                                  base=EnvConfig.for_task(cfg.get("task", "smoothturn")))
    env = NavEnv(env_cfg)
    if solver_iterations is not None:
        for m in env.sim.models:
            m.opt.iterations = solver_iterations
    ppo = PPOConfig.from_dict(c["ppo"])
    runner = make_runner(env, ppo, Path(tempfile.mkdtemp(prefix="bench_levers_")), print_fn=lambda s: None)
    if tweaks.get("fused_adam"):
        old = runner.alg.optimizer
        runner.alg.optimizer = torch.optim.Adam([p for g in old.param_groups for p in g["params"]],
                                                lr=old.param_groups[0]["lr"], fused=True)
    if tweaks.get("log_mirror_loss"):
        del runner.alg.symmetry.compute_loss  # back to rsl-rl's method (TrainingRunner skips it)
    if tweaks.get("compile"):
        runner.alg.compile(tweaks["compile"])
    time_iterations(env, runner, 1)  # warm-up: first-call allocations (and the compilation)
    samples, wall, _ = time_iterations(env, runner, iterations)
    runner.close()
    del runner, env
    gc.collect()
    torch.set_float32_matmul_precision("highest")
    return samples / wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/smoothturn.toml")
    ap.add_argument("--threads", type=int, default=1, help="physics threads of the reference")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch threads of the reference")
    ap.add_argument("--iterations", type=int, default=3, help="timed PPO iterations per measurement")
    ap.add_argument("--repeats", type=int, default=2, help="alternations of reference and lever")
    ap.add_argument("--lever", action="append", choices=sorted(LEVERS), help="only these (default: all)")
    args = ap.parse_args()
    cfg = read_config(args.config)
    levers = args.lever or list(LEVERS)
    print(f"config {args.config}; reference: {args.threads} physics / {args.torch_threads} torch threads, "
          f"{args.iterations} iterations x {args.repeats} repeats per measurement")
    print("| lever | samples/s | reference samples/s (same run) | ratio |")
    print("|---|---|---|---|")
    for name in levers:
        ref, lev = [], []
        for _ in range(args.repeats):
            ref.append(measure(cfg, {}, args.threads, args.torch_threads, args.iterations))
            lev.append(measure(cfg, LEVERS[name], args.threads, args.torch_threads, args.iterations))
        r, v = sum(ref) / len(ref), sum(lev) / len(lev)
        print(f"| {name} | {v:.0f} | {r:.0f} | {v / r:.2f} |", flush=True)


if __name__ == "__main__":
    main()
