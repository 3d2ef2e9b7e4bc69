"""The MPC's reference planner: plan time per replan, and each plan's time against the point-mass bound.

For each track (the paper's four and ``--random`` random 8-goal tracks), at one threshold setting,
three planners with the MPC's limits (``mpc_planner_config``):

- ``centre``: the shipped planner, aiming at every goal's centre with its yaw;
- ``reach``: ``reach_slack=True``, passing each goal inside its reach region
  (:mod:`smoothturn.planners.reach`);
- ``reach+arc``: that, with corner speeds from the largest arc that fits each corner at the
  planner's acceleration limit (``corner_speed_rule="lateral"``) instead of ``v_max cos(turn/2)``.

Printed per track: the time at which each one's reference reaches the last goal, replanning at
every goal as the MPC does (the robot on the reference), and the evaluation's point-mass lower
bound at the planner's speed and acceleration limits (:func:`smoothturn.eval.metrics.lower_bound_time`,
docs/eval.md); then the milliseconds per replan
of each (the initial plan and one replan at every goal, the robot following the reference exactly).
The centre planner is the reference the reach planner is compared to, measured in the same run::

    python benchmarks/bench_planner.py
    python benchmarks/bench_planner.py --threshold 0.5,inf,0.5,inf --random 20
    python benchmarks/bench_planner.py --a-max 8      # what a harder-accelerating robot would allow
    python benchmarks/bench_planner.py --a-max 8 --yaw-rate 6 --yaw-acc 20     # and a faster-turning one
"""
from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np

from smoothturn.controllers.mpc import mpc_planner_config
from smoothturn.eval.metrics import GRAVITY, lower_bound_time
from smoothturn.planners import LookaheadPlanner
from smoothturn.task import Thresholds
from smoothturn.tracks import PAPER_TRACKS, paper_track, random_track


def plan_and_replan(planner: LookaheadPlanner, track, thresholds: Thresholds) -> tuple[float, list[float]]:
    """(time at which the reference reaches the last goal s, seconds per plan): the initial plan,
    then one replan at each goal's pass time with the robot on the reference and the task reporting
    the next goal (the time is the last replan's pass time of the last goal)."""
    start = np.array([*track.start_w, 0.0, 0.0, 0.0])
    t0 = time.perf_counter()
    planner.reset(track.goals_w, start, thresholds=thresholds)
    costs = [time.perf_counter() - t0]
    for k in range(1, track.num_goals):
        t = float(planner.trajectory.segment_end_times[0])
        ref = planner.sample(t)
        t0 = time.perf_counter()
        planner.update(t, np.concatenate([ref.pos, ref.vel]), k)
        costs.append(time.perf_counter() - t0)
    return float(planner.trajectory.segment_end_times[0]), costs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threshold", default="0.2,30,0.5,60",
                    help="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG (default: the headline)")
    ap.add_argument("--random", type=int, default=20, help="random 8-goal tracks, seeds 0..N-1 (default 20)")
    ap.add_argument("--a-max", type=float, default=None,
                    help="planar acceleration limit m/s² (jerk limit 6×) instead of the MPC's")
    ap.add_argument("--yaw-rate", type=float, default=None, help="yaw rate limit rad/s instead of the MPC's")
    ap.add_argument("--yaw-acc", type=float, default=None,
                    help="yaw acceleration limit rad/s² (yaw jerk limit 6×) instead of the MPC's")
    args = ap.parse_args(argv)
    th = Thresholds.parse(args.threshold)
    centre_cfg = mpc_planner_config()
    lim0 = centre_cfg.limits
    if args.a_max is not None:
        lim0 = replace(lim0, a_max=args.a_max, j_max=6.0 * args.a_max)
    if args.yaw_rate is not None:
        lim0 = replace(lim0, yaw_rate_max=args.yaw_rate)
    if args.yaw_acc is not None:
        lim0 = replace(lim0, yaw_acc_max=args.yaw_acc, yaw_jerk_max=6.0 * args.yaw_acc)
    centre_cfg = replace(centre_cfg, limits=lim0)
    configs = {"centre": centre_cfg, "reach": replace(centre_cfg, reach_slack=True),
               "reach+arc": replace(centre_cfg, reach_slack=True, corner_speed_rule="lateral")}
    lim = centre_cfg.limits
    tracks = [paper_track(n) for n in PAPER_TRACKS] + [random_track(8, s) for s in range(args.random)]
    print(f"thresholds {th.label()}; limits v_max {lim.v_max} m/s, a_max {lim.a_max} m/s², yaw rate "
          f"{lim.yaw_rate_max} rad/s, yaw acc {lim.yaw_acc_max} rad/s²")
    print(f"{'track':>14} | " + " | ".join(f"{n:>11}" for n in configs) + f" | {'bound s':>7} | ratios to the bound")
    costs: dict[str, list[float]] = {n: [] for n in configs}
    ratios: dict[str, list[float]] = {n: [] for n in configs}
    for tr in tracks:
        times = {}
        for name, cfg in configs.items():
            times[name], c = plan_and_replan(LookaheadPlanner(cfg), tr, th)
            costs[name] += c
        bound = lower_bound_time(tr, th, v_max=lim.v_max, friction=lim.a_max / GRAVITY)
        for name in times:
            ratios[name].append(times[name] / bound)
        print(f"{tr.name:>14} | " + " | ".join(f"{times[n]:11.2f}" for n in configs) + f" | {bound:7.2f} | "
              + " ".join(f"{times[n] / bound:.2f}" for n in configs))
    for name in configs:
        ms = np.array(costs[name]) * 1e3
        print(f"{name:>11} over all {len(tracks)} tracks: time/bound median "
              f"{statistics.median(ratios[name]):.2f}, max {max(ratios[name]):.2f}; "
              f"ms per plan: median {np.median(ms):.1f}, p95 {np.percentile(ms, 95):.1f} ({ms.size} plans)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
