"""Sharp reversals: fall and success rates of controllers on a family of U-turn tracks.

Issue #13 names the class ("it sometimes falls on sharp reversals: a U-turn track, 180° with a lateral
step"); the paper's tracks turn by at most 150°. Each track has three goals: a 3-m straight leg to goal 1
(heading 0), a reversal at goal 2 (its heading turned by A), and a 3-m leg after it at the turn O from
goal 2's heading (O = 0: straight on, ±90°: a lateral step). Two geometries for goal 2:

- ``sampler`` (default): the paper's goal sampler's (``smoothturn.task.GoalSampler``): goal 2 lies
  the sampler's pre-step (0.5 m) ahead of goal 1 along its heading and then L along goal 2's own heading, so
  with A near 180° it is 0.5 − L ahead: L < 0.5 m a turn on the spot just ahead, L > 0.5 m a U-turn
  back past goal 1. Goal 3 follows the same rule with L = 3 m. This is the class the policies train on.
- ``ahead``: goal 2 lies L straight on from goal 1 and faces back the way the robot came (walk on,
  then turn round). For L > 0.5 m the sampler never draws such a goal.

The grid is L × A × O. Every controller meets the same episodes (seeded as in ``smoothturn eval``).
The script prints, per controller, SR / FR over all tracks and FR by leg length and by turn, side by
side, so a policy is compared with the others in the same run:

    python benchmarks/bench_reversals.py --controller smoothturn --controller baseline --jobs 2
    python benchmarks/bench_reversals.py --geometry ahead --controller smoothturn --controller mpc --episodes 4

Results land in ``--out`` cell by cell (``smoothturn eval``'s format), so an interrupted run resumes.
"""
from __future__ import annotations

import argparse
import math
from collections import defaultdict

import numpy as np

from smoothturn.eval import evaluate
from smoothturn.task import GoalSampler, SamplerConfig
from smoothturn.tracks import Track

LEGS = {"sampler": (0.0, 0.25, 0.5, 1.0, 2.0, 3.0), "ahead": (0.3, 0.5, 0.8, 1.2, 2.0)}  # L [m]
TURNS = (170.0, 175.0, 180.0, -175.0, -170.0)  # heading change A at goal 2 [deg]
OFFSETS = (0.0, 90.0, -90.0)  # direction of the leg after goal 2, from its heading [deg]
APPROACH = 3.0  # the first leg [m]
AWAY = 3.0  # the last leg [m]


def _sampled(ref: np.ndarray, turn: float, leg: float) -> np.ndarray:
    """The goal the paper's sampler (GoalSampler at c = 1) places after ``ref`` for this turn [rad] and leg [m]."""
    cfg = SamplerConfig(hard_turn=(turn, turn), hard_length=(leg, leg))
    return GoalSampler(cfg).sample(np.random.default_rng(0), ref[None], 1, c=1.0)[0, 0]


def reversal_track(leg: float, turn_deg: float, offset_deg: float, geometry: str = "sampler") -> Track:
    """Goal 1 (3, 0, 0); goal 2 with heading A (see the module doc for its position); goal 3 3 m on, heading A + O."""
    a2, o3 = math.radians(turn_deg), math.radians(offset_deg)
    g1 = np.array([APPROACH, 0.0, 0.0])
    if geometry == "sampler":
        g2 = _sampled(g1, a2, leg)
        g3 = _sampled(g2, o3, AWAY)
    elif geometry == "ahead":
        g2 = np.array([APPROACH + leg, 0.0, a2])
        g3 = np.array([g2[0] + AWAY * math.cos(a2 + o3), g2[1] + AWAY * math.sin(a2 + o3), a2 + o3])
    else:
        raise ValueError(f"unknown geometry {geometry!r}; use 'sampler' or 'ahead'")
    name = f"rev{'' if geometry == 'sampler' else '-ahead'}_L{leg:g}_A{turn_deg:g}_O{offset_deg:g}"
    return Track(name, np.array([g1, g2, g3]))


def reversal_tracks(geometry: str = "sampler", legs=None, turns=TURNS, offsets=OFFSETS) -> list[Track]:
    legs = LEGS[geometry] if legs is None else legs
    return [reversal_track(leg, turn, off, geometry) for leg in legs for turn in turns for off in offsets]


def _parse(track_name: str) -> tuple[float, float, float]:
    leg, turn, off = (float(part[1:]) for part in track_name.split("_")[1:])
    return leg, turn, off


def summarize(runs: list[dict]) -> dict:
    """Per controller: SR, FR and mean time of successes over all tracks; FR by leg and by turn."""
    out = {}
    by_ctrl = defaultdict(list)
    for r in runs:
        by_ctrl[r["controller"]].append(r)
    for c, rows in by_ctrl.items():
        n = sum(r["episodes"] for r in rows)
        falls = sum(r["fall_rate"] * r["episodes"] for r in rows)
        succ = sum(r["success_rate"] * r["episodes"] for r in rows)
        times = [r["time_mean"] for r in rows if r["time_mean"] is not None]
        by_leg, by_turn = defaultdict(lambda: [0.0, 0]), defaultdict(lambda: [0.0, 0])
        for r in rows:
            L, A, _ = _parse(r["track"])
            for table, key in ((by_leg, L), (by_turn, A)):
                table[key][0] += r["fall_rate"] * r["episodes"]
                table[key][1] += r["episodes"]
        out[c] = {"episodes": n, "success_rate": succ / n, "fall_rate": falls / n,
                  "mean_time": float(np.mean(times)) if times else None,
                  "fall_rate_by_leg": {k: f / m for k, (f, m) in sorted(by_leg.items())},
                  "fall_rate_by_turn": {k: f / m for k, (f, m) in sorted(by_turn.items())}}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--controller", action="append", required=True, help="as in smoothturn eval (repeat)")
    p.add_argument("--episodes", type=int, default=8, help="episodes per track (default 8)")
    p.add_argument("--threshold", default="0.2,30,0.5,60", help="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG")
    p.add_argument("--geometry", choices=sorted(LEGS), default="sampler", help="where goal 2 lies (module doc)")
    p.add_argument("--legs", default=None, help="leg lengths L [m], comma-separated (default: the geometry's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--out", default=None, help="results folder (resumable); default: in memory")
    args = p.parse_args(argv)
    legs = LEGS[args.geometry] if args.legs is None else tuple(float(x) for x in args.legs.split(","))
    tracks = reversal_tracks(args.geometry, legs)
    res = evaluate(args.controller, tracks, [args.threshold], episodes=args.episodes, seed=args.seed,
                   out_dir=args.out, jobs=args.jobs, plots=False)
    summary = summarize(res.runs)
    print(f"{len(tracks)} reversal tracks ({args.geometry}: L {legs} m × A {TURNS} deg × O {OFFSETS} deg), "
          f"{args.episodes} episodes each, threshold {args.threshold}, seed {args.seed}")
    print("| controller | SR | FR | mean time | " + " | ".join(f"FR L={L:g} m" for L in legs) + " |")
    print("|---|--:|--:|--:|" + "--:|" * len(legs))
    for c, s in summary.items():
        t = "—" if s["mean_time"] is None else f"{s['mean_time']:.2f} s"
        legs_fr = " | ".join(f"{100 * s['fall_rate_by_leg'][L]:.1f} %" for L in legs)
        print(f"| `{c}` | {100 * s['success_rate']:.1f} % | {100 * s['fall_rate']:.1f} % | {t} | {legs_fr} |")
    print("FR by turn A: " + "; ".join(
        f"{c}: " + ", ".join(f"{A:g}° {100 * v:.1f} %" for A, v in s["fall_rate_by_turn"].items())
        for c, s in summary.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
