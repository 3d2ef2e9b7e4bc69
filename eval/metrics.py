"""Episode outcomes → the numbers of the paper's Table 1, and the point-mass lower bound.

An episode record is a plain dict (one line of ``episodes.jsonl``); the fields the metrics read are
``outcome`` (one of :data:`OUTCOMES`), ``time`` [s] (episode end: success, fall, error or the time
limit), ``path_length`` [m] and ``goals_reached``.
"""
from __future__ import annotations

import math

import numpy as np

from smoothturn import go2
from smoothturn.task import Thresholds

from .effort import EFFORT_KEYS

#: Possible outcomes of an episode. Precedence within one control step: error > fall > success > timeout.
OUTCOMES = ("success", "fall", "timeout", "error")
#: Gravity [m/s²] for the friction-limited acceleration of the lower bound.
GRAVITY = 9.81


def summarize(records: list[dict]) -> dict:
    """Rates (fractions in [0, 1]) and time statistics of one cell's episode records.

    ``time_mean``/``time_std`` (population std) [s], ``mean_speed`` [m/s] (path length / time, averaged)
    and ``path_length_mean`` [m] are over successful episodes only and ``None`` when there are none;
    ``goals_reached_mean`` and the effort metrics (:data:`~smoothturn.eval.effort.EFFORT_KEYS`: means
    of the episodes' values, eval/effort.py) are over all episodes.
    """
    n = len(records)
    if n == 0:
        raise ValueError("no episode records to summarize")
    outcomes = [r["outcome"] for r in records]
    unknown = set(outcomes) - set(OUTCOMES)
    if unknown:
        raise ValueError(f"unknown outcome(s) {sorted(unknown)}; expected one of {OUTCOMES}")
    out: dict[str, float | int | None] = {"episodes": n}
    for o in OUTCOMES:
        out[f"{o}_rate"] = sum(x == o for x in outcomes) / n
    ok = [r for r in records if r["outcome"] == "success"]
    out["successes"] = len(ok)
    if ok:
        t = np.array([r["time"] for r in ok], dtype=float)
        length = np.array([r["path_length"] for r in ok], dtype=float)
        out["time_mean"] = float(t.mean())
        out["time_std"] = float(t.std())
        out["mean_speed"] = float(np.mean(length / np.maximum(t, 1e-9)))
        out["path_length_mean"] = float(length.mean())
    else:
        out.update(time_mean=None, time_std=None, mean_speed=None, path_length_mean=None)
    out["goals_reached_mean"] = float(np.mean([r.get("goals_reached", 0) for r in records]))
    for k in EFFORT_KEYS:  # over all episodes (each up to its end), None where no episode has one
        vals = [r[k] for r in records if r.get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out


# --------------------------------------------------------------------------- lower bound


def point_mass_time(length: float, v_max: float, a_max: float, v0: float = 0.0) -> float:
    """Least time [s] for a point mass to cover ``length`` [m] with speed ≤ ``v_max`` and |a| ≤ ``a_max``.

    Bang-bang from initial speed ``v0`` (≤ v_max): accelerate at ``a_max`` until ``v_max`` and cruise;
    no braking is needed because the goals only have to be passed, not stopped at.
    """
    if length <= 0:
        return 0.0
    v0 = min(max(v0, 0.0), v_max)
    d_acc = (v_max ** 2 - v0 ** 2) / (2 * a_max)
    if length >= d_acc:
        return (v_max - v0) / a_max + (length - d_acc) / v_max
    return (-v0 + math.sqrt(v0 ** 2 + 2 * a_max * length)) / a_max


def lower_bound_length(track, thresholds: Thresholds | None = None, init_xy: float = 0.0) -> float:
    """Shortest distance [m] any path must cover to reach every goal of ``track`` in order.

    The polyline start → g_1 → … → g_N, shortened by what the reach conditions and the start noise
    forgive: a goal counts when the robot is within ``eps = max(xy, xy_stop)`` of it, so each of the
    2N − 1 legs' ends may be cut by ``eps`` (the first leg's start only by the start noise
    ``init_xy·√2``). Each leg is ≥ its straight segment minus those cuts (triangle inequality).
    """
    pts = np.vstack([track.start_w[None, :2], track.goals_w[:, :2]])
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    eps = 0.0 if thresholds is None else min(max(float(thresholds.xy), float(thresholds.xy_stop)), 1e9)
    start_slack = init_xy * math.sqrt(2)
    cuts = np.full(len(legs), 2 * eps)
    cuts[0] = eps + start_slack
    return float(np.clip(legs - cuts, 0.0, None).sum())


def lower_bound_time(track, thresholds: Thresholds | None = None, *, v_max: float = go2.TOP_SPEED,
                     friction: float = 1.0, init_xy: float = 0.0, init_speed: float = 0.0) -> float:
    """Point-mass lower bound [s] on a track's completion time (turns ignored, see docs/eval.md).

    ``v_max`` defaults to the Go2's top speed (:data:`smoothturn.go2.TOP_SPEED`), the acceleration
    bound is friction-limited, ``|a| ≤ friction·g`` (use the largest friction an episode can draw),
    and the start is at ``init_speed`` (0 = at rest; the evaluation passes its initial-velocity noise).
    """
    length = lower_bound_length(track, thresholds, init_xy)
    return point_mass_time(length, v_max, friction * GRAVITY, init_speed)
