"""Bit-identity check for refactors of the training code: record the training env's rollouts (both
tasks: observations, rewards, dones, episode logs over 300 steps of fixed random actions) and the
weights after a 3-iteration training run from seed 0, then compare two recordings exactly.

    python benchmarks/rollout_fingerprint.py record /tmp/fp/before     # on the old commit
    python benchmarks/rollout_fingerprint.py record /tmp/fp/after      # on the new one
    python benchmarks/rollout_fingerprint.py compare /tmp/fp/before /tmp/fp/after
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import torch


def record(out: Path) -> None:
    from smoothturn.rl.env import EnvConfig, NavEnv
    from smoothturn.rl.train import train
    from smoothturn.sim import SimConfig

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    arrays, logs = {}, {}
    for task in ("smoothturn", "baseline"):
        env = NavEnv(EnvConfig.for_task(task, num_envs=16, seed=0, sim=SimConfig(nthread=1)))
        rng = np.random.default_rng(1)
        rows = {"obs": [], "rew": [], "done": [], "time_out": []}
        logs[task] = []
        for i in range(300):
            o, r, d, ex = env.step(torch.from_numpy(rng.normal(0, 0.7, (16, 12)).astype(np.float32)))
            for k, v in (("obs", o["policy"]), ("rew", r), ("done", d), ("time_out", ex["time_outs"])):
                rows[k].append(v.numpy())
            logs[task] += [[i, k, v] for k, v in sorted(ex["log"].items())]
        arrays.update({f"{task}_{k}": np.array(v) for k, v in rows.items()})
    np.savez(out / "env.npz", **arrays)
    (out / "logs.json").write_text(json.dumps(logs))
    run = out / "train"
    shutil.rmtree(run, ignore_errors=True)
    torch.manual_seed(0)  # train() seeds torch from its seed too; this keeps a recording independent of it
    train("smoothturn", run, num_envs=64, iterations=3, seed=0, torch_threads=1, nthread=1, print_fn=lambda *a: None)
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    np.savez(out / "weights.npz", **{f"{k}.{n}": t.numpy() for k in ("actor_state_dict", "critic_state_dict")
                                      for n, t in ckpt[k].items()})
    print(f"recorded {out}")


def compare(a: Path, b: Path) -> int:
    bad = []
    for name in ("env.npz", "weights.npz"):
        x, y = np.load(a / name), np.load(b / name)
        if sorted(x) != sorted(y):
            bad.append(f"{name}: different arrays {sorted(set(x) ^ set(y))}")
        bad += [f"{name}:{k}" for k in x if k in y and not np.array_equal(x[k], y[k])]
    if (a / "logs.json").read_text() != (b / "logs.json").read_text():
        bad.append("logs.json")
    print("bit-identical" if not bad else "DIFFERENT: " + ", ".join(bad[:10]))
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("record").add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args()
    if args.cmd == "record":
        record(args.out)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
