"""Ruckig segments: one jerk-limited state-to-state move per goal, and the chain that samples them.

Each segment is planned in its own frame (u along the segment, w across it) with the split box
limits described in :mod:`.ruckig_planner`; yaw is the third DoF (time-synchronized) or its own
1-DoF move (``yaw_timing="independent"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from .config import PlannerConfig, PlannerError, PlannerLimits, Reference


@dataclass(frozen=True)
class Segment:
    traj: Trajectory  # 3 DoF (u, w, yaw), or 2 DoF (u, w) when yaw_traj is given
    rot: np.ndarray  # (2, 2) columns: along-track u, cross-track w (world frame)
    t0: float  # start time relative to the chain start, s
    duration: float
    yaw_traj: Trajectory | None = None  # 1-DoF yaw move, its own (shorter or equal) duration


class ChainTrajectory:
    """A chain of ruckig segments, one per goal, sampled across segment boundaries.

    Times are absolute (same clock as ``t_start``). Before ``t_start`` the start state is held,
    after the end the final state (at rest at the last goal).
    """

    def __init__(self, segments: list[Segment], t_start: float, pass_velocities_w: np.ndarray):
        self._segments = segments
        self.t_start = float(t_start)
        #: (N, 2) planar velocity (m/s, world) at which each goal of the chain is passed.
        self.pass_velocities_w = pass_velocities_w
        self._rots = np.stack([s.rot for s in segments])  # (N, 2, 2)
        #: (N,) absolute time at which each goal is passed, s.
        self.segment_end_times = np.array(
            [self.t_start + s.t0 + s.duration for s in segments], dtype=float
        )

    @property
    def duration(self) -> float:
        """Total duration, s."""
        return float(self.segment_end_times[-1] - self.t_start)

    @property
    def t_end(self) -> float:
        return float(self.segment_end_times[-1])

    @property
    def num_segments(self) -> int:
        return len(self._segments)

    def at_time(self, t: float) -> Reference:
        """Reference at absolute time ``t`` (s): arrays of shape (3,)."""
        ref = self.sample([t])
        return Reference(ref.pos[0], ref.vel[0], ref.acc[0])

    def sample(self, times) -> Reference:
        """Reference at absolute times ``times`` (T,) s: arrays of shape (T, 3).

        One ruckig call per time; the frame rotations are done for all times at once (the MPC
        samples 21 times per solve and env).
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        tau = times - self.t_start
        idx = np.minimum(np.searchsorted(self.segment_end_times - self.t_start, tau, side="left"),
                         len(self._segments) - 1)
        raw = np.empty((times.size, 3, 3))  # (time, pos/vel/acc, dof) in segment frames
        after = np.zeros(times.size, dtype=bool)
        segs = self._segments
        for n, (i, tt) in enumerate(zip(idx.tolist(), tau.tolist(), strict=True)):
            seg = segs[i]
            ts = min(max(tt - seg.t0, 0.0), seg.duration)
            if seg.yaw_traj is None:
                raw[n] = seg.traj.at_time(ts)
            else:
                raw[n, :, :2] = seg.traj.at_time(ts)
                ty = seg.yaw_traj.duration
                raw[n, :, 2] = [v[0] for v in seg.yaw_traj.at_time(min(ts, ty))]
                if ts >= ty:  # the heading has arrived: it holds (rate and acceleration 0)
                    raw[n, 1:, 2] = 0.0
            # after the chain's end: hold the final pose at rest (only the last segment: at a pass time
            # tt can exceed its segment's end by rounding, and the robot is passing the goal moving)
            after[n] = i == len(segs) - 1 and tt > seg.t0 + seg.duration
        rot = self._rots[idx]  # (T, 2, 2)
        out = raw.copy()
        out[:, :, :2] = (rot[:, None] @ raw[:, :, :2, None])[..., 0]
        out[after, 1:] = 0.0
        return Reference(out[:, 0], out[:, 1], out[:, 2])


def unit_or(d: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``d`` normalized, or ``fallback`` where ``d`` is (nearly) zero."""
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-9 else fallback


def solve_ruckig(inp: InputParameter, ndof: int = 3) -> Trajectory:
    traj = Trajectory(ndof)
    inputs = {
        name: list(getattr(inp, name))
        for name in (
            "current_position", "current_velocity", "current_acceleration",
            "target_position", "target_velocity", "target_acceleration",
            "max_velocity", "max_acceleration", "max_jerk",
        )
    }
    try:
        result = Ruckig(ndof).calculate(inp, traj)
    except RuckigError as exc:
        raise PlannerError(f"ruckig rejected the segment: {str(exc).strip()}", inputs) from exc
    except ValueError as exc:  # ruckig's bindings raise this for an error code its Result enum lacks (-101)
        raise PlannerError(f"ruckig failed with an unknown result ({exc})", inputs) from exc
    if result not in (Result.Working, Result.Finished):
        raise PlannerError(f"ruckig failed with {result}", inputs)
    return traj


def yaw_move(yaw0: float, rate0: float, acc0: float, target: float, lim: PlannerLimits) -> Trajectory:
    """Time-optimal jerk-limited 1-DoF yaw move from (yaw0, rate0, acc0) to ``target`` at rest."""
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity = [yaw0], [float(np.clip(rate0, -lim.yaw_rate_max, lim.yaw_rate_max))]
    inp.current_acceleration = [float(np.clip(acc0, -lim.yaw_acc_max, lim.yaw_acc_max))]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [target], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [lim.yaw_rate_max], [lim.yaw_acc_max], [lim.yaw_jerk_max]
    return solve_ruckig(inp, 1)


def yaw_move_min(yaw0, rate0, acc0, target, lim: PlannerLimits, duration: float) -> Trajectory:
    """:func:`yaw_move` stretched to at least ``duration`` s."""
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity = [yaw0], [float(np.clip(rate0, -lim.yaw_rate_max, lim.yaw_rate_max))]
    inp.current_acceleration = [float(np.clip(acc0, -lim.yaw_acc_max, lim.yaw_acc_max))]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [target], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [lim.yaw_rate_max], [lim.yaw_acc_max], [lim.yaw_jerk_max]
    inp.minimum_duration = float(duration)
    return solve_ruckig(inp, 1)


def plan_segment(pos, vel, acc, goal_xy, yaw_target, v1_w, config: PlannerConfig, splits=None,
             min_duration: float | None = None):
    """One segment from (pos (3,), vel (3,), acc (3,)) to ``goal_xy`` passed at ``v1_w`` (2,) with
    heading ``yaw_target``. Returns ``(traj, yaw_traj or None, rot, duration, v1_w used)``."""
    lim = config.limits
    independent = config.yaw_timing == "independent"
    heading = np.array([math.cos(yaw_target), math.sin(yaw_target)])
    u = unit_or(goal_xy - pos[:2], unit_or(vel[:2], heading))
    rot = np.column_stack([u, [-u[1], u[0]]])  # world <- segment frame
    v0_uv = rot.T @ vel[:2]
    v1_uv = rot.T @ np.asarray(v1_w, dtype=float)
    a0_uv = rot.T @ acc[:2]
    cross = max(abs(v0_uv[1]), abs(v1_uv[1])) / lim.v_max
    alpha = max(config.cross_angle_min, math.asin(min(cross, 1.0)))
    share = np.array([math.cos(alpha), math.sin(alpha)])
    v_box = np.array([*(lim.v_max * share), lim.yaw_rate_max])
    # The target fits its box by construction except when the start velocity needs a wider
    # cross-track share than the target; then scale it down, keeping its direction.
    scale = min([1.0, *(v_box[j] / abs(v1_uv[j]) for j in range(2) if abs(v1_uv[j]) > 1e-12)])
    # clipped too: the scaled component can land one rounding step past its bound, which ruckig rejects
    v1_uv = np.clip(v1_uv * scale, -v_box[:2], v_box[:2])
    nd = 2 if independent else 3
    inp = InputParameter(nd)
    inp.current_position = [*(rot.T @ pos[:2]), pos[2]][:nd]
    inp.current_velocity = [*v0_uv, vel[2]][:nd]
    inp.target_position = [*(rot.T @ goal_xy), yaw_target][:nd]
    inp.target_velocity = [*v1_uv, 0.0][:nd]
    inp.target_acceleration = [0.0] * nd
    inp.max_velocity = list(v_box)[:nd]

    def solve(duration_floor: float) -> Trajectory:
        if duration_floor > 0.0:
            inp.minimum_duration = duration_floor
        best = None
        for beta in (config.acc_split_angles if splits is None else splits):  # shortest split wins
            share_a = np.array([math.cos(beta), math.sin(beta)])
            a_box = np.array([*(lim.a_max * share_a), lim.yaw_acc_max])
            inp.current_acceleration = list(np.clip([*a0_uv, acc[2]], -a_box, a_box))[:nd]
            inp.max_acceleration = list(a_box)[:nd]
            inp.max_jerk = [*(lim.j_max * share_a), lim.yaw_jerk_max][:nd]
            candidate = solve_ruckig(inp, nd)
            if best is None or candidate.duration < best.duration:
                best = candidate
        return best

    yaw_traj = yaw_move(pos[2], vel[2], acc[2], yaw_target, lim) if independent else None
    traj = solve(max(yaw_traj.duration if yaw_traj is not None else 0.0, min_duration or 0.0))
    # turning while moving: slow the segment until |planar speed| · |yaw rate| <= turn_speed_product
    c_max = config.turn_speed_product
    for _ in range(4 if math.isfinite(c_max) else 0):
        T = float(traj.duration)
        ts = np.linspace(0.0, T, 33)
        prod = 0.0
        for tt in ts:
            v = traj.at_time(float(tt))[1]
            w = v[2] if yaw_traj is None else yaw_traj.at_time(float(min(tt, yaw_traj.duration)))[1][0]
            prod = max(prod, math.hypot(v[0], v[1]) * abs(w))
        if prod <= c_max * 1.02:
            break
        ratio = prod / c_max
        if yaw_traj is None:  # both rates scale ~1/T when ruckig stretches the segment
            traj = solve(T * math.sqrt(ratio) * 1.02)
        else:  # slow the heading move (rate ~1/T); the position waits for it
            yaw_traj = yaw_move_min(pos[2], vel[2], acc[2], yaw_target, lim, yaw_traj.duration * ratio * 1.02)
            traj = solve(max(yaw_traj.duration, T))
    return traj, yaw_traj, rot, float(traj.duration), rot @ v1_uv
