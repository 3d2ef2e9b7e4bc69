"""The MPC's reference over its horizon from one env's planner: yaw preview and cross-track feedback.

:func:`horizon_reference` samples a planner (any object with ``sample_horizon(t0, dt, steps)``,
optionally ``update`` and ``trajectory``) at t, t + dt, …, t + N dt and shapes what the MPC tracks:

* the yaw reference is the planner's yaw ``yaw_preview`` seconds ahead: the planner
  time-synchronizes yaw with the position, so after a sharp corner the heading lags the path and
  the robot would trot sideways; leading the yaw turns it into the new segment. With
  ``preview_stops_at_goal`` the previewed yaw stops at the current goal's heading until that goal's
  pass time (the direct switch wants that heading at the goal);
* the velocity reference gains ``cross_track_gain`` × the robot's offset from the reference across
  the reference velocity (:func:`add_cross_track_feedback`): the MPC and the Raibert footholds follow
  the velocity reference, and without it they leave a steady sideways offset at speed.
"""
from __future__ import annotations

import numpy as np

from smoothturn.planners import LookaheadPlanner, Reference

from .config import MPCControllerConfig

#: reference speeds below this get no cross-track feedback (no direction to be across) [m/s]
CROSS_TRACK_MIN_SPEED = 0.3


def add_cross_track_feedback(vel: np.ndarray, offset_xy: np.ndarray, gain: float) -> None:
    """Add ``gain`` × the part of ``offset_xy`` (reference − robot, planar) across the reference velocity
    ``vel[0, :2]`` to every planar velocity of ``vel (N+1, 3)``, in place; nothing along the path (the
    position reference is clipped to ``max_pos_error`` there) and nothing below ``CROSS_TRACK_MIN_SPEED``."""
    if gain <= 0:
        return
    v0 = vel[0, :2]
    speed = float(np.hypot(v0[0], v0[1]))
    if speed < CROSS_TRACK_MIN_SPEED:
        return
    u = v0 / speed
    d = np.asarray(offset_xy, dtype=float)
    vel[:, :2] += gain * (d - (d @ u) * u)


def preview_times(traj, tau: np.ndarray, cfg: MPCControllerConfig) -> np.ndarray:
    """Times at which the heading reference samples ``traj`` for times ``tau``: ``yaw_preview`` ahead, but
    (``preview_stops_at_goal``) not past the current goal's pass time before it."""
    ty = tau + cfg.yaw_preview
    if cfg.preview_stops_at_goal:
        t_goal = float(traj.segment_end_times[0])
        ty = np.where(tau <= t_goal, np.minimum(ty, t_goal), ty)
    return ty


def yaw_lead(planner, t: float, ref, cfg: MPCControllerConfig) -> tuple[float, float] | None:
    """(heading, yaw rate) by which the previewed yaw reference leads the planner's at ``t`` (None: no preview)."""
    traj = getattr(planner, "trajectory", None)
    if cfg.yaw_preview <= 0 or traj is None:
        return None
    ahead = traj.sample(preview_times(traj, np.array([t]), cfg))
    return float(ahead.pos[0, 2] - ref.pos[0, 2]), float(ahead.vel[0, 2] - ref.vel[0, 2])


def _update(planner, t: float, planar: np.ndarray, k: int, ref, cfg: MPCControllerConfig) -> bool:
    """Let ``planner`` replan for goal index ``k``; whether it did."""
    if not isinstance(planner, LookaheadPlanner):
        return planner.update(t, planar, k) is not False
    # the MPC tracks the previewed heading, so the robot's heading leads the planner's by the
    # preview's lead; judge (and replan) the heading net of it (at 3 rad/s a 0.15-s lead is
    # 0.45 rad, near replan_yaw_error). The planner reuses the sample at t.
    seen = planar.copy()
    lead = yaw_lead(planner, t, ref, cfg)
    if lead is not None:
        seen[2] -= lead[0]
        seen[5] -= lead[1]
    return planner.update(t, seen, k, ref_now=Reference(ref.pos[0], ref.vel[0], ref.acc[0]))


def horizon_reference(planner, t: float, planar: np.ndarray, k: int | None,
                      cfg: MPCControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Reference ``pos, vel (N+1, 3)`` (x, y, yaw [m, rad] and rates, world) at t, t + dt, …, t + N dt.

    ``planar (6,)``: the robot's x, y, yaw, vx, vy, yaw rate; ``k``: the goal the task reports the
    robot heading to (None: no update of the planner). Raises on a planner error or a non-finite
    reference.
    """
    N, dt = cfg.mpc.horizon, cfg.mpc.dt
    m = cfg.yaw_preview / dt
    m_int = int(round(m)) if abs(m - round(m)) < 1e-9 else None  # preview on the horizon's grid
    steps = N + 1 + (m_int if cfg.yaw_preview > 0 and m_int is not None else 0)
    ref = planner.sample_horizon(t, dt, steps)
    if k is not None and hasattr(planner, "update") and _update(planner, t, planar, k, ref, cfg):
        ref = planner.sample_horizon(t, dt, steps)
    pos, vel = np.array(ref.pos[:N + 1], dtype=float), np.array(ref.vel[:N + 1], dtype=float)
    traj = getattr(planner, "trajectory", None)
    if cfg.yaw_preview > 0 and cfg.preview_stops_at_goal and traj is not None:
        ahead = traj.sample(preview_times(traj, t + dt * np.arange(N + 1), cfg))
        pos[:, 2] = ahead.pos[:, 2]
        vel[:, 2] = ahead.vel[:, 2]
    elif cfg.yaw_preview > 0:
        if m_int is not None:
            ahead_pos, ahead_vel = ref.pos[m_int:m_int + N + 1], ref.vel[m_int:m_int + N + 1]
        else:
            ahead = planner.sample_horizon(t + cfg.yaw_preview, dt, N + 1)
            ahead_pos, ahead_vel = ahead.pos, ahead.vel
        pos[:, 2] = np.asarray(ahead_pos, dtype=float)[:, 2]
        vel[:, 2] = np.asarray(ahead_vel, dtype=float)[:, 2]
    add_cross_track_feedback(vel, pos[0, :2] - planar[:2], cfg.cross_track_gain)
    if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
        raise FloatingPointError("non-finite reference")
    return pos, vel
