"""Pass targets inside the task's reach regions: where and with what heading a plan passes each goal.

The direct switch (the paper's Eq. 2) fires anywhere within ``eps_xy`` of a goal's position with the
heading within ``eps_theta`` of its yaw. A reference that aims at goal centres with the goal's yaw
wastes that slack: it runs the full corner and turns the full heading change at every goal.

:func:`pass_targets` picks, for each remaining goal, a *pass point* inside a disc of radius
``eps_xy − xy_margin`` about the goal and a *pass yaw* within ``min(eps_theta − yaw_margin,
yaw_max)`` of the goal's yaw:

* pass points: the shortest path from the start through the discs in order (:func:`disc_path`):
  corners are cut on their inside, and a straight run that crosses a disc goes through it at the
  point nearest the centre. Shorter corners also turn less, so the lookahead rule passes them
  faster.
* pass yaws: the least total heading travel through the yaw intervals (:func:`interval_path`):
  each heading change starts from the edge of one goal's window and stops at the near edge of
  the next. ``yaw_max`` caps the slack so that a goal with ``eps_theta = inf`` is still passed
  near its heading (a legged robot is slower sideways).

The margins leave room for the controller's tracking error: a robot that passes outside the real
region is not switched, and the planner's missed-goal rule brings it back to the centre at rest.
"""
from __future__ import annotations

import math

import clarabel
import numpy as np
from scipy import sparse

__all__ = ["disc_path", "interval_path", "pass_targets"]

def disc_path(start_xy, centers, radii) -> np.ndarray:
    """Pass points (m, 2) of the shortest path from ``start_xy`` (2,) through the discs
    (``centers`` (m, 2), ``radii`` (m,) ≥ 0) in order.

    A second-order cone program, solved by Clarabel: minimise Σ t_i subject to
    ‖p_i − p_{i−1}‖ ≤ t_i (p_0 the start) and ‖p_i − c_i‖ ≤ r_i. Where the shortest length has
    many paths (a straight run across a disc), the point is moved to the spot of the straight run
    nearest its disc's centre.
    """
    start = np.asarray(start_xy, dtype=float).reshape(2)
    c = np.asarray(centers, dtype=float).reshape(-1, 2)
    m = c.shape[0]
    r = np.broadcast_to(np.asarray(radii, dtype=float), (m,))
    if np.any(r < 0) or not (np.isfinite(c).all() and np.isfinite(r).all() and np.isfinite(start).all()):
        raise ValueError("disc_path needs finite centres, finite radii >= 0 and a finite start")
    if m == 0:
        return c.copy()
    # x = [p_1 … p_m (2m), t_1 … t_m (m)]; each cone block s = b − A x with s_0 ≥ ‖s_1:3‖
    n = 3 * m
    entries: list[tuple[int, int, float]] = []  # (row, column, value) of A
    b = np.zeros(6 * m)
    for i in range(m):
        k = 6 * i  # segment cone: (t_i, p_i − p_{i−1})
        entries.append((k, 2 * m + i, -1.0))
        for j in range(2):
            entries.append((k + 1 + j, 2 * i + j, -1.0))
            if i > 0:
                entries.append((k + 1 + j, 2 * (i - 1) + j, 1.0))
            else:
                b[k + 1 + j] = -start[j]
        b[k + 3] = float(r[i])  # disc cone: (r_i, p_i − c_i)
        for j in range(2):
            entries.append((k + 4 + j, 2 * i + j, -1.0))
            b[k + 4 + j] = -c[i, j]
    rows, cols, vals = zip(*entries, strict=True)
    A = sparse.csc_matrix((vals, (rows, cols)), shape=(6 * m, n))
    q = np.concatenate([np.zeros(2 * m), np.ones(m)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(sparse.csc_matrix((n, n)), q, A, b, [clarabel.SecondOrderConeT(3)] * (2 * m),
                                    settings)
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        raise RuntimeError(f"disc_path: the cone program ended with {sol.status}")
    p = np.asarray(sol.x[: 2 * m], dtype=float).reshape(m, 2)
    # the solver's tolerance can leave a point a hair outside its disc: pull it onto the disc
    d = p - c
    norm = np.linalg.norm(d, axis=1)
    over = norm > r
    p[over] = c[over] + d[over] * (r[over] / norm[over])[:, None]
    # a point whose disc the straight line between its neighbours crosses moves onto that line, to the
    # spot nearest its centre: the same length (or shorter), the widest margin
    for i in range(m - 1):
        a, nxt = (start if i == 0 else p[i - 1]), p[i + 1]
        ab = nxt - a
        L2 = float(ab @ ab)
        s = 0.0 if L2 < 1e-18 else float(np.clip((c[i] - a) @ ab / L2, 0.0, 1.0))
        q = a + s * ab
        if float(np.linalg.norm(q - c[i])) <= r[i]:
            p[i] = q
    return p


def interval_path(start, centers, half_widths) -> np.ndarray:
    """Values (m,) in ``[centers − half_widths, centers + half_widths]`` with the least total travel
    ``Σ |y_i − y_{i−1}|`` from ``start``; among equally short ones, each as near its centre as the
    others allow. Half widths may be ``inf`` (no constraint)."""
    c = np.asarray(centers, dtype=float).reshape(-1)
    h = np.broadcast_to(np.asarray(half_widths, dtype=float), c.shape)
    if np.any(h < 0) or np.isnan(h).any() or not (np.isfinite(c).all() and math.isfinite(float(start))):
        raise ValueError("interval_path needs finite centres and a start, and half widths >= 0")
    lo_i, hi_i = c - h, c + h
    y = np.empty_like(c)
    # forward pass: each value as close to the previous as its interval allows (least travel), then
    # a backward pass pulls a value toward its centre where that costs no travel: within the span
    # of its two neighbours
    prev = float(start)
    for i in range(c.size):
        y[i] = min(max(prev, lo_i[i]), hi_i[i])
        prev = y[i]
    for i in range(c.size - 1, -1, -1):
        a = float(start) if i == 0 else y[i - 1]
        lo, hi = (a, y[i + 1]) if i + 1 < c.size else (a, a)
        lo, hi = min(lo, hi), max(lo, hi)
        lo, hi = max(lo, lo_i[i]), min(hi, hi_i[i])
        if lo <= hi:
            y[i] = min(max(c[i], lo), hi)
    return y


def pass_targets(start_xy, start_yaw: float, goals_w, goal_yaws, eps_xy: float, eps_theta: float,
                 xy_margin: float, yaw_margin: float, yaw_max: float, run_out_xy=None) -> tuple[np.ndarray, np.ndarray]:
    """Pass points (m, 2) and pass yaws (m,) for ``goals_w`` (m, 3) under the reach region
    (``eps_xy`` m, ``eps_theta`` rad), as in the module docstring.

    ``goal_yaws`` (m,): the goals' continuous target yaws (unwrapped, see
    :func:`~smoothturn.planners.unwrap_goal_yaws`); ``run_out_xy`` (2,): a point the path goes on to
    after the last goal (the planner's run-out), so the last pass point lies on the way there.
    """
    goals = np.asarray(goals_w, dtype=float).reshape(-1, 3)
    # an unbounded position region is reached wherever the robot is: aim at the centres then
    r = max(0.0, float(eps_xy) - float(xy_margin)) if math.isfinite(eps_xy) else 0.0
    h = min(max(0.0, float(eps_theta) - float(yaw_margin)), float(yaw_max))
    centers, radii = goals[:, :2], np.full(goals.shape[0], r)
    if run_out_xy is not None:
        centers = np.vstack([centers, np.asarray(run_out_xy, dtype=float).reshape(1, 2)])
        radii = np.append(radii, 0.0)
    points = disc_path(start_xy, centers, radii)[: goals.shape[0]]
    yaws = interval_path(start_yaw, np.asarray(goal_yaws, dtype=float), h)
    return points, yaws
