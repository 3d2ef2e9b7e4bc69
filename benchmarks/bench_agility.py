"""The MPC's time against SmoothTurn's, per track, with the point-mass lower bound beside both.

    python benchmarks/bench_agility.py --jobs 2 --out agility                  # the shipped mpc
    python benchmarks/bench_agility.py --variant '{"planner": {"reach_slack": true}}' --jobs 2 --out agility_v
    python benchmarks/bench_agility.py --controller mpc-agile --jobs 2 --out agility_a   # the agile MPC

Tracks: the paper's four and ``--random`` random 8-goal tracks (``random:8:0`` …, each at its default
time limit), at one threshold setting (default the headline (0.2 m, 30°)(0.5 m, 60°)), seed 0,
``--episodes`` per cell (default 16). Controllers: ``smoothturn`` (the shipped policy) and an MPC: the
registered ``--controller`` (default ``mpc``; e.g. ``mpc-agile``), or ``mpc`` with ``--variant``
(``MPCControllerConfig`` overrides as ``bench_mpc.py --variant`` reads them). Printed per track: each
one's SR, FR and mean time of its successful episodes, the MPC's time ÷ SmoothTurn's, and the
evaluation's point-mass lower bound (``lower_bound_time``, docs/eval.md); then the median and maximum of
the ratio over the random tracks and the worst ratio on the paper tracks, beside issue #38's bars
(median ≤ 1.10, max ≤ 1.20, paper tracks ≤ 1.10 each). Each track's cells are written to
``OUT/<track>/`` as ``smoothturn eval --out`` writes them, so an interrupted run keeps its finished
cells and the rerun resumes.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from smoothturn.tracks import PAPER_TRACKS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_mpc import variant_config  # noqa: E402  (a sibling benchmark script)


def run_track(track: str, variant: dict | None, threshold: str, episodes: int, seed: int,
              out: str | None, controller: str = "mpc") -> list[dict]:
    """Both controllers on one track, one process: their result rows."""
    from smoothturn.controllers.mpc import MPCController
    from smoothturn.eval.runner import evaluate

    mpc = MPCController(variant_config(variant)) if variant else controller
    res = evaluate(["smoothturn", mpc], tracks=[track], thresholds=[threshold], episodes=episodes, seed=seed,
                   out_dir=None if out is None else Path(out) / track.replace(":", "_"), jobs=1, progress=False,
                   plots=False)
    return res.runs


def summary(rows: list[dict], tracks: list[str]) -> tuple[list[str], dict]:
    """Table lines and the ratio statistics of ``rows`` (both controllers' rows on ``tracks``)."""
    by = {(r["track"], "mpc" if r["controller"].startswith("mpc") else "smoothturn"): r for r in rows}

    def cell(r: dict) -> str:
        t = r["time_mean"]
        return f"{100 * r['success_rate']:.0f} / {100 * r['fall_rate']:.0f} / " + ("—" if t is None else f"{t:.2f}")

    lines = ["| track | smoothturn SR / FR % / time s | mpc SR / FR % / time s | mpc ÷ smoothturn | lower bound s |",
             "|---|---|---|--:|--:|"]
    ratios: dict[str, list[float]] = {"paper": [], "random": []}
    for tr in tracks:
        s, m = by[(tr, "smoothturn")], by[(tr, "mpc")]
        ratio = None
        if s["time_mean"] and m["time_mean"]:
            ratio = m["time_mean"] / s["time_mean"]
            ratios["paper" if tr in PAPER_TRACKS else "random"].append(ratio)
        lines.append(f"| {tr} | {cell(s)} | {cell(m)} | {'—' if ratio is None else f'{ratio:.2f}'} | "
                     f"{s['lower_bound_time']:.2f} |")
    return lines, ratios


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="mpc", help="the registered MPC to compare (default mpc; e.g. mpc-agile)")
    ap.add_argument("--variant", default=None, metavar="JSON", help="MPCControllerConfig overrides of mpc (instead "
                    "of --controller)")
    ap.add_argument("--random", type=int, default=20, help="random 8-goal tracks, seeds 0..N-1 (default 20)")
    ap.add_argument("--no-paper", action="store_true", help="the random tracks only")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threshold", default="0.2,30,0.5,60")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (one track each at a time)")
    ap.add_argument("--out", default=None, help="cell cache directory (resumable)")
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    variant = json.loads(args.variant) if args.variant else None
    tracks = ([] if args.no_paper else list(PAPER_TRACKS)) + [f"random:8:{i}" for i in range(args.random)]
    t0 = time.time()
    rows: list[dict] = []
    with ProcessPoolExecutor(max(1, args.jobs)) as pool:
        futures = [pool.submit(run_track, tr, variant, args.threshold, args.episodes, args.seed, args.out,
                               args.controller)
                   for tr in tracks]
        for i, (tr, fut) in enumerate(zip(tracks, futures, strict=True)):
            part = fut.result()
            rows += part
            times = ", ".join(f"{r['controller']} "
                              f"{r['time_mean'] if r['time_mean'] is None else round(r['time_mean'], 2)}"
                              for r in part)
            print(f"[{i + 1}/{len(tracks)}] {tr}: {times} ({time.time() - t0:.0f} s)", flush=True)
    lines, ratios = summary(rows, list(dict.fromkeys(r["track"] for r in rows)))
    print(f"\n{args.episodes} episodes per cell, seed {args.seed}, {args.threshold}; mpc "
          f"{'variant ' + args.variant if variant else args.controller} ({time.time() - t0:.0f} s wall)\n")
    print("\n".join(lines))
    if ratios["paper"]:
        print(f"\npaper tracks: worst mpc ÷ smoothturn {max(ratios['paper']):.2f} (bar: ≤ 1.10 on each)")
    if ratios["random"]:
        print(f"random tracks: mpc ÷ smoothturn median {statistics.median(ratios['random']):.2f} (bar ≤ 1.10), "
              f"max {max(ratios['random']):.2f} (bar ≤ 1.20), over {len(ratios['random'])} tracks")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
