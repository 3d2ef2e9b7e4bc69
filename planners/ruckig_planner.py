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
    is picked per segment from ``acc_split_angles`` as the one giving the shortest segment. Yaw is
    a third DoF with its own limits: time-synchronized with the position by ruckig
    (``yaw_timing="synchronized"``, the default: the heading turns over the whole segment), or its
    own time-optimal move (``"independent"``: the heading arrives early and holds; the segment
    lasts at least as long as the yaw move).

Lookahead rule (pass-through velocity at goal i, for every goal but the last)
    direction: the bisector of the incoming and outgoing segment directions;
    speed: ``min(v_max cos α_min, v_corner(turn_i), v_turn_i, v_brake_i, v_reach_i)`` where
    ``turn_i`` is the angle between the two segments, ``v_corner = min(v_max, corner_speed_max) ·
    cos(turn/2)^p`` (``corner_exponent`` p; ``corner_speed_rule="lateral"``: the speed of the largest
    arc that fits the corner at a lateral acceleration, :meth:`PlannerConfig.corner_speed`; a
    callable may replace it), ``v_turn_i =
    sqrt(C L_{i+1} / |Δψ_{i+1}|)`` with C = ``turn_speed_product`` and Δψ_{i+1} the heading change
    of the next segment (its mean speed L/T times its mean yaw rate Δψ/T stays ≤ C),
    ``v_brake_i = sqrt(v_{i+1}^2 + 2 η a_max L_{i+1})`` (a backward pass
    from the last goal, reached at rest, so the speed can always be shed before the goals after
    it; η = ``brake_margin`` covers the jerk-limited ramps) and ``v_reach_i`` the same rule forward
    from the start speed. The yaw rate at every goal is 0, so each goal's heading is met exactly at
    its pass time and each segment's turn is one jerk-limited rest-to-rest yaw move.
    (``v_max cos α_min`` is the along-track speed limit of a straight segment, see above; a pass
    velocity that does not fit the next segment's limit box is scaled down.)
    The stop-and-go variant (``lookahead=False``) passes every goal at rest.

Pass-velocity search (near time-optimal pass states)
    The rule's velocity is an upper bound, not the answer: for each of the first two goals of a
    chain, the speeds ``pass_speed_fractions`` × the rule's and the directions
    ``pass_direction_offsets`` from the bisector are tried in turn (earlier goals fixed, later
    ones by the rule) and the one giving the shortest whole chain is kept. The rule is one of the
    candidates, so the chain is never slower than the rule's (default limits: 90ccw plans 5.76 s
    against 5.91 s, 150zigzag 6.68 s against 6.82 s).

Turning while moving (``turn_speed_product`` C)
    Each segment is sampled (33 points); where ``planar speed · |yaw rate|`` exceeds C it is
    stretched in time (ruckig ``minimum_duration``, up to four times), which slows both. With
    ``v_turn`` above the reference keeps ``|v| |ω| ≤ C`` within 2–3 %. Limit: it also slows long
    segments with large heading changes (150zigzag at the MPC's limits: 8.71 s planned at C = 1.5
    against 5.28 s without), because the synchronized yaw turns over the whole segment rather
    than at low speed near the corner.

Reach regions (``reach_slack``)
    Given the task's thresholds (``LookaheadPlanner.reset(..., thresholds=)``), each plan passes
    every goal at a point inside its reach disc and with a yaw inside its heading window, less
    margins (:func:`.reach.pass_targets`: the shortest path through the discs, the least heading
    travel through the windows), rather than at its centre with its yaw. A missed goal is still
    recovered at its centre. ``benchmarks/bench_planner.py`` compares both with the point-mass bound.

Missed goals, holding, yaw unwrapping (:class:`LookaheadPlanner`)
    Goal yaws are unwrapped once per goal sequence (:func:`unwrap_goal_yaws`: the short way; a
    heading change within 3° of 180° turns toward the side the goal lies on) and every replan
    keeps them, so noise in the measured yaw cannot flip a half turn. A goal the task has not
    reported reached ``miss_grace`` s after its planned pass time is replanned alone, reached at
    rest and held until reported (the stop switch can fire); with ``miss_recovery="through"`` the
    first miss instead replans from the measured state through the goal's centre and on, moving,
    and only a second miss of that goal stops there; :class:`StopAndGoPlanner` always
    plans to the current goal only and holds it. ``run_out`` > 0 passes the last goal moving.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from smoothturn.geometry import wrap_to_pi

from .config import PlannerConfig, PlannerError, PlannerLimits, Reference, check_goals, check_state
from .reach import pass_targets
from .segments import ChainTrajectory, Segment, plan_segment, unit_or

__all__ = [
    "PlannerError",
    "PlannerLimits",
    "PlannerConfig",
    "Reference",
    "ChainTrajectory",
    "plan_through_goals",
    "pass_through_velocities",
    "unwrap_goal_yaws",
    "LookaheadPlanner",
    "StopAndGoPlanner",
]


def unwrap_goal_yaws(start_yaw: float, goals_w, start_xy=None) -> np.ndarray:
    """Continuous target yaws (N,) rad for ``goals_w`` (N, 3): each goal's yaw the short way from the
    previous target (the first from ``start_yaw``).

    A heading change of (nearly) 180° has no short way; it turns toward the side of the goal's
    position (left if the goal lies left of the previous heading), so the direction does not flip
    with noise in the measured yaw. The planner unwraps once per goal sequence and replans keep
    these targets, so a replan never reverses a turn under way.
    """
    goals = check_goals(goals_w)
    prev_xy = np.zeros(2) if start_xy is None else np.asarray(start_xy, dtype=float)[:2]
    out = np.empty(goals.shape[0])
    prev = float(start_yaw)
    for i, g in enumerate(goals):
        d = float(wrap_to_pi(g[2] - prev))
        if abs(d) > math.pi - math.radians(3.0):
            rel = g[:2] - prev_xy
            side = math.cos(prev) * rel[1] - math.sin(prev) * rel[0]
            if abs(side) > 1e-3:
                d = math.copysign(abs(d), side)
        prev = prev + d
        out[i] = prev
        prev_xy = g[:2]
    return out


def pass_through_velocities(start_xy, start_vel_xy, goals_w, config: PlannerConfig) -> np.ndarray:
    """Planar velocity (N, 2) m/s (world) at which each goal is passed by the rule; the last is zero.

    start_xy, start_vel_xy: (2,) start position m and planar velocity m/s; goals_w: (N, 3).
    Implements the lookahead rule of the module docstring (all zeros when ``lookahead`` is off);
    :func:`plan_through_goals` searches below these speeds for the fastest chain.
    """
    goals = check_goals(goals_w)
    lim = config.limits
    n = goals.shape[0]
    out = np.zeros((n, 2))
    if not config.lookahead or n < 2:
        return out
    pts = np.vstack([np.asarray(start_xy, dtype=float).reshape(1, 2), goals[:, :2]])
    deltas = np.diff(pts, axis=0)  # (N, 2): segment i ends at goal i
    lengths = np.linalg.norm(deltas, axis=1)
    dirs = [unit_or(deltas[i], np.array([math.cos(goals[i, 2]), math.sin(goals[i, 2])])) for i in range(n)]
    a_eff = config.brake_margin * lim.a_max
    v_top = lim.v_max * math.cos(config.cross_angle_min)  # along-track box limit, see above
    speed = np.zeros(n)
    for i in range(n - 1):
        turn = abs(float(wrap_to_pi(math.atan2(dirs[i + 1][1], dirs[i + 1][0]) - math.atan2(dirs[i][1], dirs[i][0]))))
        # the first segment starts at the robot, often part-way along its leg: its length does not
        # bound the corner's arc (the forward pass below bounds the speed reachable from the start)
        speed[i] = min(config.corner_speed(turn, lengths[i] if i > 0 else math.inf, lengths[i + 1]), v_top)
        if math.isfinite(config.turn_speed_product):  # the next segment turns the heading by dpsi
            dpsi = abs(float(wrap_to_pi(goals[i + 1, 2] - goals[i, 2])))
            if dpsi > 1e-6:  # mean speed L/T and yaw rate dpsi/T with L dpsi / T^2 <= C
                speed[i] = min(speed[i], math.sqrt(config.turn_speed_product * lengths[i + 1] / dpsi))
    for i in range(n - 2, -1, -1):  # backward: the goals after i must stay reachable
        speed[i] = min(speed[i], math.sqrt(speed[i + 1] ** 2 + 2.0 * a_eff * lengths[i + 1]))
    v_prev = min(float(np.linalg.norm(start_vel_xy)), lim.v_max)
    for i in range(n - 1):  # forward: reachable from the start speed
        speed[i] = min(speed[i], math.sqrt(v_prev**2 + 2.0 * a_eff * lengths[i]))
        v_prev = speed[i]
        out[i] = speed[i] * unit_or(dirs[i] + dirs[i + 1], dirs[i])
    return out


def search_directions(v_rule: np.ndarray, d_next: np.ndarray, config: PlannerConfig) -> list[np.ndarray]:
    """Candidate pass velocities: the rule's, scaled by ``pass_speed_fractions`` and turned by
    ``pass_direction_offsets`` (positive toward the next segment's direction ``d_next``)."""
    speed = float(np.linalg.norm(v_rule))
    if speed < 1e-6 or not config.pass_speed_fractions:
        return [v_rule]
    base = math.atan2(v_rule[1], v_rule[0])
    side = 1.0 if (v_rule[0] * d_next[1] - v_rule[1] * d_next[0]) >= 0.0 else -1.0
    out = []
    for off in config.pass_direction_offsets or (0.0,):
        a = base + side * off
        for f in config.pass_speed_fractions:
            out.append(f * speed * np.array([math.cos(a), math.sin(a)]))
    return out


#: goals of a chain whose pass velocity is searched (the later ones are replanned at each goal)
_SEARCH_GOALS = 2


def plan_through_goals(
    start_state_w, goals_w, config: PlannerConfig | None = None, t_start: float = 0.0,
    start_acc_w=None, goal_yaws=None,
) -> ChainTrajectory:
    """Plan a jerk-limited reference from ``start_state_w`` through every goal of ``goals_w``.

    start_state_w: (6,) (x m, y m, yaw rad, vx m/s, vy m/s, yaw_rate rad/s), world frame.
    goals_w: (N, 3) goals (x m, y m, yaw rad), world frame, in the order to pass them.
    start_acc_w: optional (3,) start acceleration (ax, ay m/s^2, yaw_acc rad/s^2), default 0;
        it is clipped into the first segment's limits.
    goal_yaws: optional (N,) continuous target yaws (default :func:`unwrap_goal_yaws` from the start).
    Returns a :class:`ChainTrajectory`; goal i is passed at ``segment_end_times[i]``.
    Raises ValueError for malformed or non-finite inputs, PlannerError if ruckig fails.

    Pass velocities: the lookahead rule's (:func:`pass_through_velocities`) is an upper bound;
    for each of the first goals, the candidates of ``pass_speed_fractions`` ×
    ``pass_direction_offsets`` are tried in turn (coordinate search, earlier goals fixed, later
    goals passed by the rule) and the one giving the shortest chain is kept; the rule's own
    velocity is a candidate, so the search never plans a slower chain than the rule.
    """
    config = PlannerConfig() if config is None else config
    state = check_state(start_state_w)
    goals = check_goals(goals_w)
    acc = np.zeros(3) if start_acc_w is None else np.asarray(start_acc_w, dtype=float).reshape(3)
    if not np.all(np.isfinite(acc)) or not math.isfinite(t_start):
        raise ValueError("start_acc_w and t_start must be finite")
    yaws = unwrap_goal_yaws(state[2], goals, state[:2]) if goal_yaws is None else np.asarray(goal_yaws, dtype=float)
    if yaws.shape != (goals.shape[0],) or not np.all(np.isfinite(yaws)):
        raise ValueError("goal_yaws must be finite with one entry per goal")
    v_pass = pass_through_velocities(state[:2], state[3:5], goals, config)
    n = goals.shape[0]

    def build(targets, splits=None):
        pos, vel, a0 = state[:3].copy(), state[3:].copy(), acc.copy()
        segs, used, t0 = [], [], 0.0
        for i, goal in enumerate(goals):
            traj, yaw_traj, rot, dur, v_used = plan_segment(pos, vel, a0, goal[:2], yaws[i], targets[i], config, splits)
            segs.append(Segment(traj, rot, t0, dur, yaw_traj))
            used.append(v_used)
            t0 += dur
            pos = np.array([goal[0], goal[1], yaws[i]])
            vel = np.array([*v_used, 0.0])
            a0 = np.zeros(3)
        return segs, np.array(used), t0

    targets = [v for v in v_pass]
    if config.lookahead and config.pass_speed_fractions:
        for i in range(min(n - 1, _SEARCH_GOALS)):
            if np.linalg.norm(v_pass[i]) < 1e-6:
                continue
            d_next = unit_or(goals[i + 1, :2] - goals[i, :2], v_pass[i])
            best = None
            for cand in search_directions(v_pass[i], d_next, config):
                trial = targets[:i] + [cand] + targets[i + 1:]
                try:
                    total = build(trial)[2]
                except PlannerError:
                    continue
                if best is None or total < best[0] - 1e-6:
                    best = (total, cand)
            if best is not None:
                targets[i] = best[1]
    segments, v_used, _ = build(targets)
    v_pass = v_used
    return ChainTrajectory(segments, t_start, v_pass)


class LookaheadPlanner:
    """Receding reference generator: replans the chain through the remaining goals.

    Usage: ``reset(goals_w, state_w, t)``, then each control step ``update(t, state_w, k)`` and
    ``sample(t)`` / ``sample_horizon(t)`` for the controller. ``k`` is the index of the goal the
    robot is currently heading to (e.g. from the task's GoalTracker). A replan happens when ``k``
    changes or the tracking error exceeds ``replan_error`` (m, planar) or ``replan_yaw_error``
    (rad). It starts from the reference's state (the reference stays continuous and the trot's sway
    in the measured velocity and yaw rate does not enter the plan), except that the position and
    velocity come from the measured state when the position error is past its bound, and the
    heading and yaw rate when the heading error is; always with the reference's acceleration.

    Missed goal: when ``miss_grace`` s have passed after goal k's planned pass time and the task
    still reports k, the planner replans to goal k alone, reached at rest, and holds there until
    k changes (the stop switch can fire; ``miss_count`` counts these); with
    ``PlannerConfig.miss_recovery="through"`` the first miss of k replans from the measured position
    and velocity through k's centre and the rest, and a second miss of k to the stop. Target yaws are unwrapped
    once per :meth:`reset` (:func:`unwrap_goal_yaws`) and kept by every replan.
    """

    #: plan only to the current goal and hold there until the task reports it reached
    hold_at_goal = False

    def __init__(self, config: PlannerConfig | None = None):
        self.config = PlannerConfig() if config is None else config
        self.goals_w: np.ndarray = np.zeros((0, 3))  #: (N, 3) goals of the last reset
        self.goal_yaws: np.ndarray = np.zeros(0)  #: (N,) their unwrapped target yaws
        self.thresholds = None  #: the task's reach thresholds of the last reset (None: aim at centres)
        self.trajectory: ChainTrajectory | None = None
        self.goal_index = 0
        #: number of replans since :meth:`reset` (the initial plan is not counted).
        self.replan_count = 0
        #: why the last replan happened: None, "goal_index", "tracking_error", "missed_goal" or "reconfigure".
        self.last_replan_reason: str | None = None
        #: goals missed at their pass time since :meth:`reset` (each replanned as ``miss_recovery`` says)
        self.miss_count = 0
        #: misses of the current goal so far (0: none; with ``miss_recovery="through"`` the first
        #: replans through the goal's centre, the second to a stop there)
        self._misses = 0

    @property
    def _recovering(self) -> bool:
        """The plan ends at rest on the missed current goal."""
        through = self.config.miss_recovery == "through"
        return self._misses >= (2 if through else 1)

    def _plan(self, start, k: int, t: float, start_acc=None) -> ChainTrajectory:
        stop_here = self.hold_at_goal or self._recovering
        n = self.goals_w.shape[0]
        end = k + 1 if stop_here else n
        goals, yaws = self.goals_w[k:end], self.goal_yaws[k:end]
        d = self.config.run_out
        beyond = None
        if not stop_here and end == n and d > 0.0 and self.config.lookahead:
            # pass the last goal moving, along its heading, and come to rest d metres beyond it
            last = goals[-1]
            beyond = np.array([last[0] + d * math.cos(last[2]), last[1] + d * math.sin(last[2]), last[2]])
        th = self.thresholds
        if th is not None and self.config.reach_slack and self.config.lookahead and not stop_here:
            c = self.config
            points, yaws = pass_targets(start[:2], float(start[2]), goals, yaws, float(th.xy), float(th.yaw),
                                        c.reach_xy_margin, c.reach_yaw_margin, c.reach_yaw_max,
                                        None if beyond is None else beyond[:2])
            if self._misses:  # the goal missed once: its centre, with its yaw
                points[0], yaws[0] = goals[0, :2], self.goal_yaws[k]
            goals = np.column_stack([points, yaws])
        if beyond is not None:
            goals = np.vstack([goals, beyond])
            yaws = np.append(yaws, yaws[-1])
        return plan_through_goals(start, goals, self.config, t_start=t, start_acc_w=start_acc, goal_yaws=yaws)

    def reset(self, goals_w, state_w, t: float = 0.0, thresholds=None) -> None:
        """Plan from ``state_w`` (6,) through all ``goals_w`` (N, 3) starting at time ``t`` s.

        ``thresholds``: the task's reach thresholds (:class:`smoothturn.task.Thresholds`, its
        direct-switch ``xy`` and ``yaw``); with ``PlannerConfig.reach_slack`` the plans pass each
        goal inside that region (:mod:`.reach`) rather than at its centre.
        """
        self.goals_w = check_goals(goals_w).copy()
        self.thresholds = thresholds
        state = check_state(state_w)
        self.goal_yaws = unwrap_goal_yaws(state[2], self.goals_w, state[:2])
        self.goal_index = 0
        self.replan_count = 0
        self.miss_count = 0
        self._misses = 0
        self.last_replan_reason = None
        self.trajectory = self._plan(state, 0, t)

    def _require_plan(self) -> ChainTrajectory:
        if self.trajectory is None:
            raise RuntimeError("call reset(goals_w, state_w) before using the planner")
        return self.trajectory

    def tracking_error(self, t: float, state_w, ref_now: Reference | None = None) -> tuple[float, float]:
        """(planar position error m, |yaw error| rad) of ``state_w`` (6,) against the reference at ``t``
        (``ref_now``: that reference when the caller has already sampled it)."""
        ref = self._require_plan().at_time(t) if ref_now is None else ref_now
        state = check_state(state_w)
        dx, dy = state[0] - ref.pos[0], state[1] - ref.pos[1]
        return (math.hypot(dx, dy), abs(float(wrap_to_pi(state[2] - ref.pos[2]))))

    def update(self, t: float, state_w, goal_index: int, ref_now: Reference | None = None) -> bool:
        """Replan if the goal index changed, the current goal was missed or the tracking error grew
        past the bounds; returns whether it replanned. ``ref_now``: the current plan's reference at
        ``t`` if the caller has it (saves sampling it again)."""
        traj = self._require_plan()
        state = check_state(state_w)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        n = self.goals_w.shape[0]
        k = int(goal_index)
        if not 0 <= k <= n:
            raise ValueError(f"goal_index must be in [0, {n}], got {goal_index}")
        if k != self.goal_index:
            reason = "goal_index"
            self._misses = 0
        elif (not self._recovering and not self.hold_at_goal and k < n
              and t > traj.segment_end_times[0] + self.config.miss_grace):
            reason = "missed_goal"
            self._misses += 1
            self.miss_count += 1
        else:
            reason = None
        e_xy, e_yaw = self.tracking_error(t, state, ref_now)
        off_path, off_heading = e_xy > self.config.replan_error, e_yaw > self.config.replan_yaw_error
        if reason == "missed_goal" and not self._recovering:  # back through the goal from where the robot is
            off_path = True
        if reason is None and (off_path or off_heading):
            reason = "tracking_error"
        self.goal_index = k
        if reason is None or k >= n:  # all goals reached: keep the plan, which ends at rest
            return False
        ref = traj.at_time(t) if ref_now is None else ref_now
        # from the reference (no jump, no measured trot sway), except on the axes that diverged: the
        # position and velocity from the measured state when the position error is large, the
        # heading and yaw rate when the heading error is. A position replan that restarted the yaw
        # from the measured heading and the trot's momentary yaw rate made the heading reference
        # jump by up to 30° and threw the robot over (docs/benchmarks.md)
        start = np.concatenate([ref.pos, ref.vel])
        if off_path:
            start[[0, 1, 3, 4]] = state[[0, 1, 3, 4]]
        if off_heading:  # yaw continuous with the reference
            start[2] = ref.pos[2] + float(wrap_to_pi(state[2] - ref.pos[2]))
            start[5] = state[5]
        self.trajectory = self._plan(start, k, t, ref.acc)
        self.replan_count += 1
        self.last_replan_reason = reason
        return True

    def reconfigure(self, config: PlannerConfig, t: float) -> None:
        """Plan on under ``config`` from the current plan's reference at ``t`` (its position, velocity and
        acceleration: no jump) through the goals left; after the last goal the plan is kept."""
        ref = self._require_plan().at_time(t)
        self.config = config
        if self.goal_index >= self.goals_w.shape[0]:
            return
        self.trajectory = self._plan(np.concatenate([ref.pos, ref.vel]), self.goal_index, t, ref.acc)
        self.replan_count += 1
        self.last_replan_reason = "reconfigure"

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
    """:class:`LookaheadPlanner` that reaches every goal at rest (``lookahead=False``) and holds it
    until the task reports it reached (its plan ends at the current goal)."""

    hold_at_goal = True

    def __init__(self, config: PlannerConfig | None = None):
        config = PlannerConfig() if config is None else config
        super().__init__(replace(config, lookahead=False))
