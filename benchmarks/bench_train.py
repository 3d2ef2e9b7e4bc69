"""Training throughput on the CPU: samples/s of PPO iterations with the time split into physics,
observation/reward (env), policy inference and PPO update, beside the raw ``mujoco.rollout``
physics rate of the same envs in the same run.

    python benchmarks/bench_train.py [--envs 1024] [--iterations 3] [--epochs 3] [--steps 24]
        [--hidden 256,128,64] [--symmetry] [--reference-hidden 512,256,128]

With ``--reference-hidden`` the same measurement runs again with those actor/critic widths, in the
same process, and the samples/s ratio is printed (the shipped SmoothTurn config against ABS's MLP).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.rl.train import PPOConfig, make_runner
from smoothturn.sim import SimConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--mini-batches", type=int, default=4)
    ap.add_argument("--steps", type=int, default=24)
    ap.add_argument("--task", default="smoothturn")
    ap.add_argument("--hidden", default="512,256,128", help="actor and critic hidden widths")
    ap.add_argument("--symmetry", action="store_true", help="mirror augmentation (doubles the update batch)")
    ap.add_argument("--reference-hidden", default=None, help="also measure these widths and print the ratio")
    args = ap.parse_args()
    rate = measure(args, _dims(args.hidden))
    if args.reference_hidden:
        ref = measure(args, _dims(args.reference_hidden))
        print(f"hidden {args.hidden} against {args.reference_hidden}: {rate:.0f} / {ref:.0f} samples/s = "
              f"{rate / ref:.2f}x")


def _dims(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(","))


def time_iterations(env: NavEnv, runner, iterations: int) -> tuple[int, float, dict]:
    """Run ``iterations`` PPO iterations (collection + update, as rsl-rl's ``learn`` does them, without
    its logging); returns ``(samples, wall seconds, {physics, env, inference, update} seconds)``."""
    alg = runner.alg
    alg.train_mode()
    steps = runner.cfg["num_steps_per_env"]
    obs = env.get_observations()
    tot = {"physics": 0.0, "env": 0.0, "inference": 0.0, "update": 0.0}
    samples = 0
    t_all = time.perf_counter()
    for _ in range(iterations):
        with torch.inference_mode():
            for _ in range(steps):
                t0 = time.perf_counter()
                actions = alg.act(obs)
                t1 = time.perf_counter()
                obs, rew, dones, extras = env.step(actions)
                t2 = time.perf_counter()
                alg.process_env_step(obs, rew, dones, extras)
                t3 = time.perf_counter()
                tot["inference"] += (t1 - t0) + (t3 - t2)
                tot["physics"] += env.last_physics_time
                tot["env"] += (t2 - t1) - env.last_physics_time
            t0 = time.perf_counter()
            alg.compute_returns(obs)
        alg.update()
        tot["update"] += time.perf_counter() - t0
        samples += steps * env.num_envs
    return samples, time.perf_counter() - t_all, tot


def measure(args, hidden: tuple[int, ...]) -> float:
    """Run ``args.iterations`` PPO iterations with ``hidden`` widths; print the split; return samples/s."""
    env = NavEnv(EnvConfig.for_task(args.task, num_envs=args.envs, sim=SimConfig(nthread=0)))
    ppo = PPOConfig(num_steps_per_env=args.steps, num_learning_epochs=args.epochs, num_mini_batches=args.mini_batches,
                    hidden_dims=hidden, symmetry=args.symmetry)
    runner = make_runner(env, ppo, Path(tempfile.mkdtemp(prefix="bench_train_")))
    samples, wall, tot = time_iterations(env, runner, args.iterations)
    # Raw physics of the same envs (same models, state, decimation), same run.
    sim = env.sim
    ctrl = np.repeat(sim._ctrl[:, :1], sim.config.decimation, axis=1)
    state = sim.state.copy()
    runner_raw = mujoco.rollout.Rollout(nthread=sim.nthread)
    out_s = np.zeros_like(sim._out_state)
    out_d = np.zeros_like(sim._out_sens)
    n_raw = args.steps * 2
    t0 = time.perf_counter()
    for _ in range(n_raw):
        runner_raw.rollout(sim.models, sim._datas, state, ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL,
                           skip_checks=True, nstep=sim.config.decimation, state=out_s, sensordata=out_d)
        state = out_s[:, -1].copy()
    raw = n_raw * args.envs / (time.perf_counter() - t0)
    print(f"task {args.task}, envs {args.envs}, steps/iter {args.steps}, epochs {args.epochs}, "
          f"mini-batches {args.mini_batches}, hidden {list(hidden)}, symmetry {args.symmetry}, "
          f"torch threads {torch.get_num_threads()}, physics threads {sim.nthread}")
    print(f"training       : {samples / wall:8.0f} samples/s over {args.iterations} iterations ({wall:.1f} s)")
    for k, v in tot.items():
        print(f"  {k:<13}: {v / wall * 100:5.1f} %  ({v:.1f} s)")
    print(f"raw rollout    : {raw:8.0f} policy steps/s (same envs, physics only)")
    print(f"training / raw : {samples / wall / raw:.3f}")
    return samples / wall


if __name__ == "__main__":
    main()
