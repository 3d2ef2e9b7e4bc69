"""What each training perturbation costs in speed and buys in robustness, one at a time.

    python benchmarks/bench_robust_factors.py [--iterations 50] [--factor NAME ...] [--out DIR] [--jobs 2]

Each factor is a short fine-tune of the shipped SmoothTurn policy (``smoothturn train --init
assets/policies/smoothturn/checkpoint.pt --iterations N``) on ``configs/smoothturn.toml`` with one
training perturbation switched on (``[env.perturb]`` or ``[env.randomization]``, docs/training.md);
the factor ``none`` is the same fine-tune with nothing switched on, the reference every other factor
is compared to, measured in the same run. Each fine-tuned policy, and the shipped one, then runs the
robustness preset (``smoothturn stress --axis all``: unperturbed and at each stress level) on 90ccw and
150zigzag at (0.2 m, π/6)(0.5 m, π/3), 64 episodes per cell, seed 7.

Printed per factor: the unperturbed mean time per track and its ratio to ``none``'s, and the fall
rate under each stress level. A run directory under ``--out`` that already holds a finished policy is
not trained again (rerunning resumes); the robustness cells resume too.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

from smoothturn.eval.stress import ROBUSTNESS_PRESET, robustness

ROOT = Path(__file__).resolve().parent.parent
BASE_CONFIG = ROOT / "configs" / "smoothturn.toml"
SHIPPED = ROOT / "assets" / "policies" / "smoothturn"
TRACKS = ("90ccw", "150zigzag")
SETTING = "0.2,30,0.5,60"

#: factor -> the config tables it lays over configs/smoothturn.toml (the ranges of
#: configs/smoothturn_robust.toml and past it, so that each stress level lies inside the draw)
FACTORS: dict[str, dict] = {
    "none": {},
    "latency 0-25 ms": {"env": {"perturb": {"latency_ms": [0.0, 25.0]}}},
    "motors 0.75-1.2 x": {"env": {"perturb": {"motor_strength": [0.75, 1.2]}}},
    "mass -1..6 kg": {"env": {"randomization": {"added_mass": [-1.0, 6.0]}}},
    "pushes <= 1.75 m/s": {"env": {"perturb": {"push_max": 1.75}}},
    "friction 0.24-1.25": {"env": {"randomization": {"friction": [0.24, 1.25]}}},
}


def run_dir(out: Path, name: str) -> Path:
    """The factor's own run folder (by name, so that a rerun with other ``--factor`` reuses only its own)."""
    return out / re.sub(r"[^A-Za-z0-9.]+", "_", name).strip("_")


def fine_tune(name: str, change: dict, run: Path, iterations: int, threads: int) -> Path:
    """``run`` (a policy folder) after ``iterations`` PPO iterations from the shipped checkpoint."""
    if (run / "policy.pt").exists():
        return run
    run.parent.mkdir(parents=True, exist_ok=True)
    cfg = run.parent / f"{run.name}.json"
    cfg.write_text(json.dumps({"base": str(BASE_CONFIG), **change}))
    cmd = [sys.executable, "-m", "smoothturn.cli", "train", "--config", str(cfg), "--init",
           str(SHIPPED / "checkpoint.pt"), "--iterations", str(iterations), "--probe-minutes", "1000000",
           "--threads", str(threads), "--torch-threads", str(threads), "--out", str(run)]
    print(f"[{name}] {' '.join(cmd[2:])}", flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return run


def summary(doc: dict, label: str) -> dict:
    """``{(axis, track): (fall rate, mean time)}`` of one controller's robustness rows."""
    return {(r["axis"], r["track"]): (r["fall_rate"], r.get("time_mean"))
            for r in doc["runs"] if r["controller"] == label}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=50, help="PPO iterations per fine-tune (default 50)")
    ap.add_argument("--factor", action="append", choices=sorted(FACTORS), help="factors (default: all)")
    ap.add_argument("--out", default="runs/bench_robust_factors", help="run folders and robustness cells")
    ap.add_argument("--jobs", type=int, default=2, help="cores for the evaluation (default 2)")
    ap.add_argument("--threads", type=int, default=2, help="physics and torch threads of training (default 2)")
    args = ap.parse_args(argv)
    names = ["none"] + [f for f in (args.factor or FACTORS) if f != "none"]
    out = Path(args.out)
    labels = {"shipped": "smoothturn"}
    for name in names:
        run = fine_tune(name, FACTORS[name], run_dir(out, name), args.iterations, args.threads)
        labels[name] = f"smoothturn:{run}"
    doc, _ = robustness(out / "robustness", controllers=list(labels.values()), tracks=list(TRACKS),
                        thresholds=[SETTING], episodes=64, seed=7, jobs=args.jobs, plots=False, progress=False)
    ref = summary(doc, labels["none"])
    axes = [a for a, _ in ROBUSTNESS_PRESET]
    print(f"\nunperturbed time (s) and ÷ 'none' per track; FR % under each stress level "
          f"({', '.join(f'{a} {lv:g}' for a, lv in ROBUSTNESS_PRESET)}), {' / '.join(TRACKS)}\n")
    print("| factor | " + " | ".join(f"time {t}" for t in TRACKS) + " | " + " | ".join(axes) + " |")
    print("|---" * (1 + len(TRACKS) + len(axes)) + "|")
    for name, label in labels.items():
        s = summary(doc, label)
        times = []
        for t in TRACKS:
            tm, r = s[("none", t)][1], ref[("none", t)][1]
            times.append("—" if tm is None or r is None else f"{tm:.2f} ({tm / r:.3f})")
        frs = [" / ".join(f"{100 * s[(a, t)][0]:.0f}" for t in TRACKS) for a in axes]
        print(f"| {name} | " + " | ".join(times) + " | " + " | ".join(frs) + " |")


if __name__ == "__main__":
    main()
