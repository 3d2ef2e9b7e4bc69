"""Planner settings, the reference type and input checks (see :mod:`.ruckig_planner`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


class PlannerError(RuntimeError):
    """Ruckig could not compute a segment; ``inputs`` holds the offending ruckig inputs."""

    def __init__(self, message: str, inputs: dict):
        super().__init__(f"{message}; ruckig inputs: {inputs}")
        self.inputs = inputs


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
    corner_speed_rule: "cos_half" (``v_max cos(turn/2)^corner_exponent``), "lateral" (the speed at
        which the corner's largest fitting arc needs ``corner_lateral_acc``: see :meth:`corner_speed`)
        or a callable ``(turn_rad >= 0, limits) -> speed m/s``.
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
    corner_speed_rule: str | CornerRule = "cos_half"
    corner_exponent: float = 1.0
    #: the "cos_half" rule's speed scale is min(v_max, corner_speed_max) [m/s]: straights may be
    #: faster than what a corner is entered with
    corner_speed_max: float = math.inf
    #: the "lateral" rule's lateral acceleration through a corner [m/s²] (0: ``limits.a_max``)
    corner_lateral_acc: float = 0.0
    #: the "lateral" rule's arc is tangent to both segments this fraction of the shorter one from the goal
    corner_tangent_fraction: float = 0.5
    brake_margin: float = 0.5
    cross_angle_min: float = math.radians(10.0)
    acc_split_angles: tuple[float, ...] = tuple(math.radians(d) for d in (15.0, 30.0, 45.0, 60.0))
    replan_error: float = 0.3
    replan_yaw_error: float = 0.5
    dt: float = 0.02
    horizon_steps: int = 10
    #: "independent": yaw is its own time-optimal jerk-limited move per segment (the heading turns
    #: as fast as the yaw limits allow after a goal, then holds the next goal's yaw; the goal is
    #: passed when both position and yaw have arrived). "synchronized": yaw time-synchronized
    #: with the position (the heading turns over the whole segment).
    yaw_timing: str = "synchronized"
    #: pass speeds searched at each goal, as fractions of the rule's speed (module docstring);
    #: () keeps the rule's speed
    pass_speed_fractions: tuple[float, ...] = (1.0, 0.8, 0.6)
    #: pass directions searched at each goal, offsets (rad) from the bisector toward the next segment
    pass_direction_offsets: tuple[float, ...] = (0.0, math.radians(15.0), -math.radians(15.0))
    #: goal missed: this long after a goal's planned pass time with the goal not reached, the
    #: planner replans (``miss_recovery``; by default to that goal alone, reached at rest, where the
    #: stop switch can then fire) [s]
    miss_grace: float = 0.35
    #: what a missed goal is replanned to: ``"stop"`` (that goal alone, reached at rest) or
    #: ``"through"`` (from the measured state through that goal's centre and on through the rest,
    #: moving; a second miss of the same goal replans to the stop)
    miss_recovery: str = "stop"
    #: bound on planar speed × |yaw rate| [m·rad/s²] along every segment (inf: none): a segment
    #: whose reference turns the heading fast while moving fast is stretched in time
    turn_speed_product: float = math.inf
    #: the last goal is passed moving along its heading, with rest this far beyond it [m] (0: at
    #: rest at the last goal). A task ends when the last goal is reached; a robot that misses it
    #: comes back and stops there (``miss_grace``).
    run_out: float = 0.0
    #: pass each goal anywhere inside its reach region (:mod:`.reach`) instead of at its centre with
    #: its yaw, when the planner knows the thresholds (``LookaheadPlanner.reset(..., thresholds=)``)
    reach_slack: bool = False
    #: distance kept inside ε_xy by the pass points [m]
    reach_xy_margin: float = 0.08
    #: heading kept inside ε_θ by the pass yaws [rad]
    reach_yaw_margin: float = math.radians(10.0)
    #: largest offset of a pass yaw from the goal's yaw [rad] (caps ε_θ = inf)
    reach_yaw_max: float = math.radians(45.0)

    def __post_init__(self):
        if not (callable(self.corner_speed_rule) or self.corner_speed_rule in ("cos_half", "lateral")):
            raise ValueError(
                f"corner_speed_rule must be 'cos_half', 'lateral' or a callable, got {self.corner_speed_rule!r}"
            )
        if not (math.isfinite(self.corner_lateral_acc) and self.corner_lateral_acc >= 0.0):
            raise ValueError(f"PlannerConfig.corner_lateral_acc must be finite and >= 0, got {self.corner_lateral_acc}")
        if not 0.0 < self.corner_tangent_fraction <= 1.0:
            raise ValueError("PlannerConfig.corner_tangent_fraction must be in (0, 1]")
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
        if self.yaw_timing not in ("independent", "synchronized"):
            raise ValueError("PlannerConfig.yaw_timing must be 'independent' or 'synchronized', "
                             f"got {self.yaw_timing!r}")
        if not all(0.0 < f <= 1.0 for f in self.pass_speed_fractions):
            raise ValueError("PlannerConfig.pass_speed_fractions must each be in (0, 1]")
        if not (math.isfinite(self.miss_grace) and self.miss_grace >= 0.0):
            raise ValueError("PlannerConfig.miss_grace must be finite and >= 0")
        if self.miss_recovery not in ("stop", "through"):
            raise ValueError(f"PlannerConfig.miss_recovery must be 'stop' or 'through', got {self.miss_recovery!r}")
        for name in ("reach_xy_margin", "reach_yaw_margin", "reach_yaw_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"PlannerConfig.{name} must be finite and >= 0, got {value!r}")

    def corner_speed(self, turn: float, length_in: float = math.inf, length_out: float = math.inf) -> float:
        """Speed (m/s) allowed through a goal where the path turns by ``|turn|`` rad between segments of
        ``length_in`` and ``length_out`` m.

        "lateral": the arc tangent to both segments at ``corner_tangent_fraction`` × the shorter one
        from the goal has radius ``R = t / tan(turn / 2)``; the speed is ``sqrt(a R)`` with ``a`` =
        ``corner_lateral_acc`` (the friction cone's share for turning), capped by the "cos_half" scale.
        """
        turn = abs(float(turn))
        scale = min(self.limits.v_max, self.corner_speed_max)
        if callable(self.corner_speed_rule):
            v = float(self.corner_speed_rule(turn, self.limits))
        elif self.corner_speed_rule == "lateral":
            t = self.corner_tangent_fraction * min(float(length_in), float(length_out))
            half = min(turn, math.pi) / 2.0
            if half < 1e-9 or not math.isfinite(t):
                v = scale
            else:
                acc = self.corner_lateral_acc if self.corner_lateral_acc > 0.0 else self.limits.a_max
                v = min(scale, math.sqrt(acc * t * max(math.cos(half), 0.0) / math.sin(half)))
        else:
            v = min(self.limits.v_max, self.corner_speed_max) * max(0.0, math.cos(turn / 2.0)) ** self.corner_exponent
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


def check_state(state_w) -> np.ndarray:
    state = np.asarray(state_w, dtype=float)
    if state.shape != (6,):
        raise ValueError(f"state_w must have shape (6,) = (x, y, yaw, vx, vy, yaw_rate), got {state.shape}")
    if not np.all(np.isfinite(state)):
        raise ValueError(f"state_w must be finite, got {state}")
    return state


def check_goals(goals_w) -> np.ndarray:
    goals = np.asarray(goals_w, dtype=float)
    if goals.ndim != 2 or goals.shape[1] != 3 or goals.shape[0] < 1:
        raise ValueError(f"goals_w must have shape (N >= 1, 3) = (x, y, yaw), got {goals.shape}")
    if not np.all(np.isfinite(goals)):
        raise ValueError("goals_w must be finite")
    return goals

