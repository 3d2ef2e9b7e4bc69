"""Jerk-limited lookahead reference planner for the base (x, y, yaw) on ruckig.

Given an ordered goal sequence ``goals_w`` (N, 3) of world-frame SE(2) poses (x m, y m, yaw rad)
and the current base state, :func:`plan_through_goals` builds a chain of ruckig state-to-state
segments, one per remaining goal, each starting at the end state of the previous one. Ruckig's
intermediate-waypoint API calls a cloud service (fails offline), so the waypoint behaviour is ours:
each goal's *pass-through velocity* is chosen from the goals after it (the lookahead).

Limits (planar speed, acceleration, jerk)
    Ruckig bounds every degree of freedom separately, and a box bound on (vx, vy) does not bound
    the planar speed. Each segment is therefore planned in its own frame (u along the segment
    from its start point to its goal, w across it), with box limits
    ``(v_max cos α, v_max sin α)`` (likewise for acceleration and jerk). That box lies inside the
    circle of radius ``v_max`` (its corner is on it), so the planar speed, acceleration and jerk
    never exceed ``v_max``, ``a_max``, ``j_max``. The split angle α is per segment: the smallest
    angle ≥ ``PlannerConfig.cross_angle_min`` whose box contains the segment's boundary
    velocities, so straight segments keep almost all of the along-track speed and only segments
    entered or left with a cross-track velocity give some of it up. The acceleration/jerk split
    is picked per segment from ``acc_split_angles`` as the one giving the shortest segment. Yaw is a third, independent
    DoF with its own limits; all three are time-synchronized by ruckig.

Lookahead rule (pass-through velocity at goal i, for every goal but the last)
    direction: the bisector of the incoming and outgoing segment directions;
    speed: ``min(v_max cos α_min, v_corner(turn_i), v_brake_i, v_reach_i)`` where ``turn_i`` is the angle
    between the two segments, ``v_corner = v_max · cos(turn/2)^p`` (``corner_exponent`` p; a
    callable may replace it), ``v_brake_i = sqrt(v_{i+1}^2 + 2 η a_max L_{i+1})`` (a backward pass
    from the last goal, reached at rest, so the speed can always be shed before the goals after
    it; η = ``brake_margin`` covers the jerk-limited ramps) and ``v_reach_i`` the same rule forward
    from the start speed. The yaw rate at every goal is 0, so each goal's heading is met exactly at
    its pass time and each segment's turn is one jerk-limited rest-to-rest yaw move.
    (``v_max cos α_min`` is the along-track speed limit of a straight segment, see above; a pass
    velocity that does not fit the next segment's limit box is scaled down.)
    The stop-and-go variant (``lookahead=False``) passes every goal at rest.

Yaw is unwrapped relative to the yaw at the start of each segment, so it turns the short way and
the reference yaw is continuous (not wrapped to (-π, π]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Union

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

__all__ = [
    "PlannerError",
    "PlannerLimits",
    "PlannerConfig",
    "Reference",
    "ChainTrajectory",
    "plan_through_goals",
    "pass_through_velocities",
    "LookaheadPlanner",
    "StopAndGoPlanner",
]


class PlannerError(RuntimeError):
    """Ruckig could not compute a segment; ``inputs`` holds the offending ruckig inputs."""

    def __init__(self, message: str, inputs: dict):
        super().__init__(f"{message}; ruckig inputs: {inputs}")
        self.inputs = inputs


def _wrap(angle):
    """Wrap angle(s) in rad to (-π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


@dataclass(frozen=True)
class PlannerLimits:
    """Reference limits. Planar limits bound the norm of the (x, y) derivative (SI units)."""

    v_max: float = 2.5  # planar speed, m/s
    a_max: float = 3.0  # planar acceleration, m/s^2
    j_max: float = 15.0  # planar jerk, m/s^3
    yaw_rate_max: float = 3.0  # rad/s
    yaw_acc_max: float = 12.0  # rad/s^2
    yaw_jerk_max: float = 60.0  # rad/s^3

    def __post_init__(self):
        for name in ("v_max", "a_max", "j_max", "yaw_rate_max", "yaw_acc_max", "yaw_jerk_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PlannerLimits.{name} must be finite and > 0, got {value!r}")


CornerRule = Callable[[float, PlannerLimits], float]


@dataclass(frozen=True)
class PlannerConfig:
    """Planner configuration.

    lookahead: pass goals with the lookahead velocity (False: stop-and-go, rest at every goal).
    corner_speed_rule: "cos_half" (``v_max cos(turn/2)^corner_exponent``) or a callable
        ``(turn_rad >= 0, limits) -> speed m/s``.
    brake_margin: fraction η of ``a_max`` assumed for speeding up / shedding speed along a
        segment in the lookahead rule (η < 1 leaves room for the jerk-limited ramps).
    cross_angle_min: smallest split angle α (rad) between along- and cross-track speed limits.
    acc_split_angles: candidate split angles (rad) for the acceleration and jerk limits; each
        segment keeps the one giving the shortest segment.
    replan_error / replan_yaw_error: tracking-error bounds (m, rad) that trigger a replan.
    dt, horizon_steps: default step (s) and length of :meth:`LookaheadPlanner.sample_horizon`.
    """

    limits: PlannerLimits = field(default_factory=PlannerLimits)
    lookahead: bool = True
    corner_speed_rule: Union[str, CornerRule] = "cos_half"
    corner_exponent: float = 1.0
    brake_margin: float = 0.5
    cross_angle_min: float = math.radians(10.0)
    acc_split_angles: tuple[float, ...] = tuple(math.radians(d) for d in (15.0, 30.0, 45.0, 60.0))
    replan_error: float = 0.3
    replan_yaw_error: float = 0.5
    dt: float = 0.02
    horizon_steps: int = 10

    def __post_init__(self):
        if not (callable(self.corner_speed_rule) or self.corner_speed_rule == "cos_half"):
            raise ValueError(
                f"corner_speed_rule must be 'cos_half' or a callable, got {self.corner_speed_rule!r}"
            )
        for name in ("corner_exponent", "replan_error", "replan_yaw_error", "dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PlannerConfig.{name} must be finite and > 0, got {value!r}")
        if not 0.0 < self.brake_margin <= 1.0:
            raise ValueError(f"PlannerConfig.brake_margin must be in (0, 1], got {self.brake_margin}")
        if not 0.0 < self.cross_angle_min < math.pi / 4:
            raise ValueError("PlannerConfig.cross_angle_min must be in (0, π/4) rad")
        if not self.acc_split_angles or not all(0.0 < b < math.pi / 2 for b in self.acc_split_angles):
            raise ValueError("PlannerConfig.acc_split_angles must be non-empty, each in (0, π/2) rad")
        if int(self.horizon_steps) < 1:
            raise ValueError("PlannerConfig.horizon_steps must be >= 1")

    def corner_speed(self, turn: float) -> float:
        """Speed (m/s) allowed through a goal where the path turns by ``|turn|`` rad."""
        turn = abs(float(turn))
        if callable(self.corner_speed_rule):
            v = float(self.corner_speed_rule(turn, self.limits))
        else:
            v = self.limits.v_max * max(0.0, math.cos(turn / 2.0)) ** self.corner_exponent
        return min(max(v, 0.0), self.limits.v_max)


@dataclass(frozen=True)
class Reference:
    """Reference base state in the world frame, components (x m, y m, yaw rad).

    pos, vel, acc: shape (3,) for one time or (T, 3) for T times; yaw is unwrapped.
    """

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray

    def as_array(self) -> np.ndarray:
        """(..., 9) array [x, y, yaw, vx, vy, yaw_rate, ax, ay, yaw_acc]."""
        return np.concatenate([self.pos, self.vel, self.acc], axis=-1)


@dataclass(frozen=True)
class _Segment:
    traj: Trajectory
    rot: np.ndarray  # (2, 2) columns: along-track u, cross-track w (world frame)
    t0: float  # start time relative to the chain start, s
    duration: float


class ChainTrajectory:
    """A chain of ruckig segments, one per goal, sampled across segment boundaries.

    Times are absolute (same clock as ``t_start``). Before ``t_start`` the start state is held,
    after the end the final state (at rest at the last goal).
    """

    def __init__(self, segments: list[_Segment], t_start: float, pass_velocities_w: np.ndarray):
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
        for n, (i, tt) in enumerate(zip(idx.tolist(), tau.tolist())):
            seg = segs[i]
            raw[n] = seg.traj.at_time(min(max(tt - seg.t0, 0.0), seg.duration))
            after[n] = tt > seg.t0 + seg.duration  # after the end: hold the final pose at rest
        rot = self._rots[idx]  # (T, 2, 2)
        out = raw.copy()
        out[:, :, :2] = (rot[:, None] @ raw[:, :, :2, None])[..., 0]
        out[after, 1:] = 0.0
        return Reference(out[:, 0], out[:, 1], out[:, 2])


def _check_state(state_w) -> np.ndarray:
    state = np.asarray(state_w, dtype=float)
    if state.shape != (6,):
        raise ValueError(f"state_w must have shape (6,) = (x, y, yaw, vx, vy, yaw_rate), got {state.shape}")
    if not np.all(np.isfinite(state)):
        raise ValueError(f"state_w must be finite, got {state}")
    return state


def _check_goals(goals_w) -> np.ndarray:
    goals = np.asarray(goals_w, dtype=float)
    if goals.ndim != 2 or goals.shape[1] != 3 or goals.shape[0] < 1:
        raise ValueError(f"goals_w must have shape (N >= 1, 3) = (x, y, yaw), got {goals.shape}")
    if not np.all(np.isfinite(goals)):
        raise ValueError("goals_w must be finite")
    return goals


def _unit(d: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-9 else fallback


def pass_through_velocities(start_xy, start_vel_xy, goals_w, config: PlannerConfig) -> np.ndarray:
    """Planar velocity (N, 2) m/s (world) at which each goal is passed; the last is zero.

    start_xy, start_vel_xy: (2,) start position m and planar velocity m/s; goals_w: (N, 3).
    Implements the lookahead rule of the module docstring (all zeros when ``lookahead`` is off).
    """
    goals = _check_goals(goals_w)
    lim = config.limits
    n = goals.shape[0]
    out = np.zeros((n, 2))
    if not config.lookahead or n < 2:
        return out
    pts = np.vstack([np.asarray(start_xy, dtype=float).reshape(1, 2), goals[:, :2]])
    deltas = np.diff(pts, axis=0)  # (N, 2): segment i ends at goal i
    lengths = np.linalg.norm(deltas, axis=1)
    dirs = [_unit(deltas[i], np.array([math.cos(goals[i, 2]), math.sin(goals[i, 2])])) for i in range(n)]
    a_eff = config.brake_margin * lim.a_max
    v_top = lim.v_max * math.cos(config.cross_angle_min)  # along-track box limit, see above
    speed = np.zeros(n)
    for i in range(n - 1):
        turn = abs(float(_wrap(math.atan2(dirs[i + 1][1], dirs[i + 1][0]) - math.atan2(dirs[i][1], dirs[i][0]))))
        speed[i] = min(config.corner_speed(turn), v_top)
    for i in range(n - 2, -1, -1):  # backward: the goals after i must stay reachable
        speed[i] = min(speed[i], math.sqrt(speed[i + 1] ** 2 + 2.0 * a_eff * lengths[i + 1]))
    v_prev = min(float(np.linalg.norm(start_vel_xy)), lim.v_max)
    for i in range(n - 1):  # forward: reachable from the start speed
        speed[i] = min(speed[i], math.sqrt(v_prev**2 + 2.0 * a_eff * lengths[i]))
        v_prev = speed[i]
        out[i] = speed[i] * _unit(dirs[i] + dirs[i + 1], dirs[i])
    return out


def _solve(inp: InputParameter, ndof: int = 3) -> Trajectory:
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
    if result not in (Result.Working, Result.Finished):
        raise PlannerError(f"ruckig failed with {result}", inputs)
    return traj


def plan_through_goals(
    start_state_w, goals_w, config: PlannerConfig | None = None, t_start: float = 0.0,
    start_acc_w=None,
) -> ChainTrajectory:
    """Plan a jerk-limited reference from ``start_state_w`` through every goal of ``goals_w``.

    start_state_w: (6,) (x m, y m, yaw rad, vx m/s, vy m/s, yaw_rate rad/s), world frame.
    goals_w: (N, 3) goals (x m, y m, yaw rad), world frame, in the order to pass them.
    start_acc_w: optional (3,) start acceleration (ax, ay m/s^2, yaw_acc rad/s^2), default 0;
        it is clipped into the first segment's limits.
    Returns a :class:`ChainTrajectory`; goal i is passed at ``segment_end_times[i]``.
    Raises ValueError for malformed or non-finite inputs, PlannerError if ruckig fails.
    """
    config = PlannerConfig() if config is None else config
    lim = config.limits
    state = _check_state(start_state_w)
    goals = _check_goals(goals_w)
    acc = np.zeros(3) if start_acc_w is None else np.asarray(start_acc_w, dtype=float).reshape(3)
    if not np.all(np.isfinite(acc)) or not math.isfinite(t_start):
        raise ValueError("start_acc_w and t_start must be finite")
    v_pass = pass_through_velocities(state[:2], state[3:5], goals, config)

    pos, vel = state[:3].copy(), state[3:].copy()
    segments: list[_Segment] = []
    t0 = 0.0
    for i, goal in enumerate(goals):
        heading = np.array([math.cos(goal[2]), math.sin(goal[2])])
        u = _unit(goal[:2] - pos[:2], _unit(vel[:2], heading))
        rot = np.column_stack([u, [-u[1], u[0]]])  # world <- segment frame
        v0_uv = rot.T @ vel[:2]
        v1_uv = rot.T @ v_pass[i]
        a0_uv = rot.T @ acc[:2]
        cross = max(abs(v0_uv[1]), abs(v1_uv[1])) / lim.v_max
        alpha = max(config.cross_angle_min, math.asin(min(cross, 1.0)))
        share = np.array([math.cos(alpha), math.sin(alpha)])
        yaw_target = pos[2] + float(_wrap(goal[2] - pos[2]))

        v_box = np.array([*(lim.v_max * share), lim.yaw_rate_max])
        inp = InputParameter(3)
        inp.current_position = [*(rot.T @ pos[:2]), pos[2]]
        inp.current_velocity = [*v0_uv, vel[2]]
        inp.target_position = [*(rot.T @ goal[:2]), yaw_target]
        # The target fits its box by construction except when the start velocity needs a wider
        # cross-track share than the target; then scale it down, keeping its direction.
        scale = min([1.0, *(v_box[j] / abs(v1_uv[j]) for j in range(2) if abs(v1_uv[j]) > 1e-12)])
        v1_uv = v1_uv * scale
        inp.target_velocity = [*v1_uv, 0.0]
        inp.target_acceleration = [0.0, 0.0, 0.0]
        inp.max_velocity = list(v_box)
        traj = None
        for beta in config.acc_split_angles:  # keep the split that gives the shortest segment
            share_a = np.array([math.cos(beta), math.sin(beta)])
            a_box = np.array([*(lim.a_max * share_a), lim.yaw_acc_max])
            inp.current_acceleration = list(np.clip([*a0_uv, acc[2]], -a_box, a_box))
            inp.max_acceleration = list(a_box)
            inp.max_jerk = [*(lim.j_max * share_a), lim.yaw_jerk_max]
            candidate = _solve(inp)
            if traj is None or candidate.duration < traj.duration:
                traj = candidate
        segments.append(_Segment(traj, rot, t0, float(traj.duration)))
        t0 += float(traj.duration)
        pos = np.array([goal[0], goal[1], yaw_target])
        vel = np.array([*(rot @ v1_uv), 0.0])
        v_pass[i] = vel[:2]
        acc = np.zeros(3)
    return ChainTrajectory(segments, t_start, v_pass)


class LookaheadPlanner:
    """Receding reference generator: replans the chain through the remaining goals.

    Usage: ``reset(goals_w, state_w, t)``, then each control step ``update(t, state_w, k)`` and
    ``sample(t)`` / ``sample_horizon(t)`` for the controller. ``k`` is the index of the goal the
    robot is currently heading to (e.g. from the task's GoalTracker). A replan happens when ``k``
    changes or the tracking error exceeds ``replan_error`` (m, planar) or ``replan_yaw_error``
    (rad); it starts from the measured position and velocity, with the reference's acceleration.
    """

    def __init__(self, config: PlannerConfig | None = None):
        self.config = PlannerConfig() if config is None else config
        self.goals_w: np.ndarray | None = None
        self.trajectory: ChainTrajectory | None = None
        self.goal_index = 0
        #: number of replans since :meth:`reset` (the initial plan is not counted).
        self.replan_count = 0
        #: why the last replan happened: None, "goal_index" or "tracking_error".
        self.last_replan_reason: str | None = None

    def reset(self, goals_w, state_w, t: float = 0.0) -> None:
        """Plan from ``state_w`` (6,) through all ``goals_w`` (N, 3) starting at time ``t`` s."""
        self.goals_w = _check_goals(goals_w).copy()
        self.goal_index = 0
        self.replan_count = 0
        self.last_replan_reason = None
        self.trajectory = plan_through_goals(state_w, self.goals_w, self.config, t_start=t)

    def _require_plan(self) -> ChainTrajectory:
        if self.trajectory is None:
            raise RuntimeError("call reset(goals_w, state_w) before using the planner")
        return self.trajectory

    def tracking_error(self, t: float, state_w, ref_now: Reference | None = None) -> tuple[float, float]:
        """(planar position error m, |yaw error| rad) of ``state_w`` (6,) against the reference at ``t``
        (``ref_now``: that reference when the caller has already sampled it)."""
        ref = self._require_plan().at_time(t) if ref_now is None else ref_now
        state = _check_state(state_w)
        dx, dy = state[0] - ref.pos[0], state[1] - ref.pos[1]
        return (math.hypot(dx, dy), abs(float(_wrap(state[2] - ref.pos[2]))))

    def update(self, t: float, state_w, goal_index: int, ref_now: Reference | None = None) -> bool:
        """Replan if the goal index changed or the tracking error grew past the bounds; returns
        whether it replanned. ``ref_now``: the current plan's reference at ``t`` if the caller has
        it (saves sampling it again)."""
        traj = self._require_plan()
        state = _check_state(state_w)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        n = self.goals_w.shape[0]
        k = int(goal_index)
        if not 0 <= k <= n:
            raise ValueError(f"goal_index must be in [0, {n}], got {goal_index}")
        if k != self.goal_index:
            reason = "goal_index"
        else:
            e_xy, e_yaw = self.tracking_error(t, state, ref_now)
            big = e_xy > self.config.replan_error or e_yaw > self.config.replan_yaw_error
            reason = "tracking_error" if big else None
        self.goal_index = k
        if reason is None or k >= n:  # all goals reached: keep the plan, which ends at rest
            return False
        ref = traj.at_time(t)
        start = state.copy()
        start[2] = ref.pos[2] + float(_wrap(state[2] - ref.pos[2]))  # keep yaw continuous
        self.trajectory = plan_through_goals(start, self.goals_w[k:], self.config, t_start=t, start_acc_w=ref.acc)
        self.replan_count += 1
        self.last_replan_reason = reason
        return True

    def sample(self, t: float) -> Reference:
        """Reference at time ``t`` s: pos/vel/acc arrays of shape (3,)."""
        return self._require_plan().at_time(t)

    def sample_horizon(self, t0: float, dt: float | None = None, steps: int | None = None) -> Reference:
        """Reference at ``t0 + dt * i``, i = 0..steps-1 (MPC horizon): arrays of shape (steps, 3).

        Crosses segment boundaries into the following goals' plan; defaults from the config.
        """
        dt = self.config.dt if dt is None else float(dt)
        steps = self.config.horizon_steps if steps is None else int(steps)
        if not (math.isfinite(dt) and dt > 0.0 and steps >= 1):
            raise ValueError(f"need dt > 0 and steps >= 1, got dt={dt}, steps={steps}")
        return self._require_plan().sample(t0 + dt * np.arange(steps))


class StopAndGoPlanner(LookaheadPlanner):
    """:class:`LookaheadPlanner` that reaches every goal at rest (``lookahead=False``)."""

    def __init__(self, config: PlannerConfig | None = None):
        config = PlannerConfig() if config is None else config
        super().__init__(replace(config, lookahead=False))
