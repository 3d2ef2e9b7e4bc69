"""Where a training episode's steps go: the fraction of control steps simulated after the episode's
last goal was reached, for a trained policy in the training env at full curriculum (c = 1), beside
the same policy with ``EnvConfig.end_on_success`` (the reference: the same env, which ends the
episode there), measured in the same run.

    python benchmarks/bench_episode_use.py [--policy assets/policies/smoothturn] [--envs 256] [--steps 800]

The env's settings are the policy run's (``config.json`` in the policy directory); the first half
of the steps lets every env start an episode at c = 1, the second half is counted.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.task import Curriculum


def measure(policy_dir: Path, envs: int, steps: int, end_on_success: bool) -> dict:
    cfg = json.loads((policy_dir / "config.json").read_text())
    # the curriculum held at c = 1 (a step of 0 never moves it)
    env_cfg = EnvConfig.from_dict({**cfg["env"], "num_envs": envs, "end_on_success": end_on_success,
                                   "curriculum": {"step": 0.0}}, base=EnvConfig.for_task(cfg["task"]))
    env = NavEnv(env_cfg)
    env.curriculum = Curriculum(env_cfg.curriculum, c0=1.0)
    policy = torch.jit.load(str(policy_dir / "policy.pt"))
    obs = env.get_observations()
    after = counted = ends = 0
    for t in range(steps):
        with torch.no_grad():
            obs, _, done, _ = env.step(policy(obs["policy"]))
        if t >= steps // 2:
            after += int(env.tracker.done.sum())
            counted += envs
            ends += int(done.sum())
    return {"after_last_goal": after / counted, "episodes_per_1k_steps": 1000 * ends / counted}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, default=Path("assets/policies/smoothturn"))
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--steps", type=int, default=800)
    args = ap.parse_args()
    for end in (False, True):
        m = measure(args.policy, args.envs, args.steps, end)
        print(f"end_on_success={end!s:5}: {100 * m['after_last_goal']:5.1f} % of steps after the last goal, "
              f"{m['episodes_per_1k_steps']:5.1f} episodes ended per 1000 env steps")


if __name__ == "__main__":
    main()
