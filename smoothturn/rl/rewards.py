"""Reward terms of the training env, mjlab style: one function per term over a :class:`RewardContext`,
its weight and parameters in one :class:`RewardTerm` entry of ``EnvConfig.rewards``; the env sums
``weight × term × dt`` over the entries (:meth:`smoothturn.rl.env.NavEnv.step`).

A config file names a term's function as ``"module:name"``, e.g. ``"smoothturn.rl.rewards:seq"``;
``"smoothturn.rl.env:NAME"`` (the env module, as the shipped runs' ``config.json`` files write it)
names the same function here.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from smoothturn import go2
from smoothturn.sim import RobotState
from smoothturn.task import (
    GoalTracker,
    SeqRewardConfig,
    pose_error,
    sequential_reward,
    single_goal_tracking,
    wrap_to_pi,
)

#: Modules a config file may name for the terms of this one.
_MODULE_ALIASES = {"smoothturn.rl.env": __name__}


@dataclass
class RewardContext:
    """What a reward term may read at one control step, after the physics and the goal update.

    Arrays are batch-first over the ``B`` envs; ``pose_w`` is (x, y, yaw) [m, rad] and
    ``heading_err`` is robot yaw − current goal yaw, wrapped to (−π, π].
    """

    state: RobotState
    tau: np.ndarray  #: (B, 12) PD torque of this step's command at the new state [N·m]
    fallen: np.ndarray  #: (B,) bool
    actions: np.ndarray  #: (B, 12) this step's (clipped) actions
    last_actions: np.ndarray  #: (B, 12)
    last_dq: np.ndarray  #: (B, 12) joint velocities one control step earlier [rad/s]
    dt: float  #: control step [s]
    tracker: GoalTracker
    goal_w: np.ndarray  #: (B, 3) current goal
    d_xy: np.ndarray  #: (B,) distance to the current goal [m]
    heading_err: np.ndarray  #: (B,) [rad]
    t_left: np.ndarray  #: (B,) remaining episode time [s]
    t_elapsed: np.ndarray  #: (B,) time since the episode started [s]
    joint_range: np.ndarray  #: (12, 2) hard joint limits [rad]


# Each term maps a RewardContext (and its parameters) to (B,) per-second values; the env adds
# weight × value × dt. Task terms first, then regularization (legged_gym / ABS forms).

def seq(ctx, lambda_theta: float, sigma_theta: float, sigma_g: float):
    """SmoothTurn's sequential goal-reaching reward (paper Eqs. 4-6), in (0, 1]."""
    e = pose_error(ctx.d_xy, np.abs(ctx.heading_err), lambda_theta, sigma_theta)
    return sequential_reward(ctx.tracker.k, ctx.tracker.num_goals, e, sigma_g)


def progress(ctx, v_cap: float):
    """Planar velocity toward the current goal [m/s], clipped to ±``v_cap``; 0 once all goals are reached."""
    pose, goal = ctx.state.pose_w, ctx.goal_w
    d = goal[:, :2] - pose[:, :2]
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
    rate = np.clip(np.sum(ctx.state.base_lin_vel_w[:, :2] * u, axis=1), -v_cap, v_cap)
    return np.where(ctx.tracker.done, 0.0, rate)


def heading_progress(ctx, w_cap: float, radius: float):
    """Rate at which ``|heading_err|`` shrinks [rad/s], clipped to ±``w_cap``, within ``radius`` m
    of the goal; 0 farther away."""
    rate = np.clip(-np.sign(ctx.heading_err) * ctx.state.yaw_rate, -w_cap, w_cap)
    return np.where(ctx.d_xy < radius, rate, 0.0)


def goal_position(ctx, sigma: float, gate_s: float):
    """ABS position tracking ``ρ_σ(d_xy)`` in the last ``gate_s`` seconds, ÷ ``gate_s`` (paper Eq. 1)."""
    return single_goal_tracking(ctx.d_xy, sigma, ctx.t_left, gate_s)


def goal_heading(ctx, sigma: float, gate_s: float, within: float):
    """ABS heading tracking ``ρ_σ(|Δθ|)`` in the last ``gate_s`` seconds, only within ``within`` m."""
    return single_goal_tracking(np.abs(ctx.heading_err), sigma, ctx.t_left, gate_s) * (ctx.d_xy < within)


def agility(ctx, v_max: float, heading_tol: float, radius: float):
    """ABS: forward speed / ``v_max`` while the goal's bearing is within ``heading_tol`` rad and
    d > ``radius``; 1 inside ``radius``."""
    far = np.clip(ctx.state.base_lin_vel_b[:, 0], 0, None) / v_max * (np.abs(_goal_bearing(ctx)) < heading_tol)
    return np.where(ctx.d_xy > radius, far, 1.0)


def _goal_bearing(ctx):
    """(B,) direction to the goal relative to the robot's heading, wrapped to (−π, π] [rad]."""
    pose, goal = ctx.state.pose_w, ctx.goal_w
    return wrap_to_pi(np.arctan2(goal[:, 1] - pose[:, 1], goal[:, 0] - pose[:, 0]) - pose[:, 2])


def stall(ctx, speed: float, yaw_rate: float, distance: float, facing_cos: float | None = None):
    """ABS ``nomove``: 1 when slower than ``speed`` and ``yaw_rate`` while farther than ``distance``
    from the goal; with ``facing_cos``, only while the goal's bearing has a cosine below it (facing away)."""
    st = ctx.state
    still = (st.planar_speed < speed) & (np.abs(st.yaw_rate) < yaw_rate) & (ctx.d_xy > distance)
    if facing_cos is not None:
        still &= np.cos(_goal_bearing(ctx)) < facing_cos
    return still.astype(float)


def stand(ctx, radius: float, yaw: float, gate_s: float | None = None, bias: tuple | None = None):
    """ABS ``stand_still_pos``: joint pose error from the default pose (+ ``bias`` per (hip, thigh,
    calf), ABS: (0, 0.2, −0.3)) when at the goal (d < ``radius``, |Δθ| < ``yaw``); with ``gate_s``,
    only in the episode's last ``gate_s`` seconds and ÷ ``gate_s`` (ABS's duration mask)."""
    near = (ctx.d_xy < radius) & (np.abs(ctx.heading_err) < yaw)
    target = go2.DEFAULT_JOINT_POS if bias is None else go2.DEFAULT_JOINT_POS + np.tile(bias, 4)
    r = np.sum(np.abs(ctx.state.joint_pos - target), axis=1) * near
    if gate_s is not None:
        r = r * (ctx.t_left < gate_s) / gate_s
    return r


def torques(ctx):
    """Sum of squared joint torques [N²m²]."""
    return np.sum(ctx.tau ** 2, axis=1)


def joint_vel(ctx):
    """Sum of squared joint velocities."""
    return np.sum(ctx.state.joint_vel ** 2, axis=1)


def joint_acc(ctx):
    """Sum of squared joint accelerations (finite difference over one control step)."""
    return np.sum(((ctx.state.joint_vel - ctx.last_dq) / ctx.dt) ** 2, axis=1)


def action_rate(ctx):
    """Sum of squared action changes."""
    return np.sum((ctx.actions - ctx.last_actions) ** 2, axis=1)


def lin_vel_z(ctx):
    """Squared vertical base velocity."""
    return ctx.state.base_lin_vel_b[:, 2] ** 2


def ang_vel_xy(ctx):
    """Squared roll and pitch rates."""
    return np.sum(ctx.state.base_ang_vel_b[:, :2] ** 2, axis=1)


def orientation(ctx):
    """Squared horizontal components of projected gravity (tilt)."""
    return np.sum(ctx.state.projected_gravity_b[:, :2] ** 2, axis=1)


def joint_pos_limits(ctx, soft: float):
    """Radians beyond the soft joint limits (the middle ``soft`` fraction of each joint's range)."""
    lo, hi = ctx.joint_range[:, 0], ctx.joint_range[:, 1]
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    q = ctx.state.joint_pos
    return np.sum(np.clip(mid - soft * half - q, 0, None) + np.clip(q - (mid + soft * half), 0, None), axis=1)


def joint_vel_limits(ctx, soft: float):
    """rad/s beyond ``soft`` × the joint speed limits."""
    return np.sum(np.clip(np.abs(ctx.state.joint_vel) - soft * go2.VELOCITY_LIMIT, 0, None), axis=1)


def torque_limits(ctx, soft: float):
    """N·m beyond ``soft`` × the torque limits."""
    return np.sum(np.clip(np.abs(ctx.tau) - soft * go2.TORQUE_LIMIT, 0, None), axis=1)


def no_contact(ctx, after_s: float = 0.0):
    """1 when no foot touches the ground (after the episode's first ``after_s`` seconds; ABS 0.5)."""
    r = (~ctx.state.foot_contact.any(axis=1)).astype(float)
    return r * (ctx.t_elapsed > after_s) if after_s > 0 else r


def termination(ctx, near_goal_extra: float = 0.0, gate_s: float = 1.0, radius: float = 0.5):
    """1 on a fall; ABS adds ``near_goal_extra`` (4: a 5× penalty) for a fall within ``radius`` of
    the goal in the episode's last ``gate_s`` seconds (× 1/``gate_s``, its duration mask)."""
    r = ctx.fallen.astype(float)
    if near_goal_extra:
        r = r * (1.0 + near_goal_extra * (ctx.t_left < gate_s) / gate_s * (ctx.d_xy < radius))
    return r


@dataclass(frozen=True)
class RewardTerm:
    """One reward term: ``weight × func(ctx, **params) × dt`` per control step.

    ``func`` is a callable or its ``"module:name"`` (imported at once); weights are per second (legged_gym/ABS
    convention); a weight of 0 switches the term off. ``clip=False`` keeps the term out of
    ``only_positive_rewards``' clip at 0 (the fall penalty must stay negative).
    """

    func: Callable
    weight: float
    params: Mapping[str, Any] = field(default_factory=dict)
    clip: bool = True

    def __post_init__(self):
        if isinstance(self.func, str):  # "module:name" from a config file
            module, _, name = self.func.partition(":")
            module = _MODULE_ALIASES.get(module, module)
            try:
                func = getattr(importlib.import_module(module), name)
            except (ImportError, AttributeError, ValueError) as exc:
                raise ValueError(f"reward function {self.func!r} not found ({exc}); expected 'module:function'") \
                    from None
            object.__setattr__(self, "func", func)
        if not callable(self.func):
            raise ValueError(f"reward function {self.func!r} is not callable")

    def to_dict(self) -> dict:
        return {"func": f"{self.func.__module__}:{self.func.__qualname__}", "weight": self.weight,
                "params": dict(self.params), "clip": self.clip}


#: Regularization shared by both policies (ABS's values), in this order after the task terms.
REGULARIZATION = {
    "torques": RewardTerm(torques, -5e-4),
    "joint_vel": RewardTerm(joint_vel, -5e-4),
    "joint_acc": RewardTerm(joint_acc, -2e-7),
    "action_rate": RewardTerm(action_rate, -0.01),
    "lin_vel_z": RewardTerm(lin_vel_z, -2.0),
    "ang_vel_xy": RewardTerm(ang_vel_xy, -0.05),
    "orientation": RewardTerm(orientation, -20.0),
    "joint_pos_limits": RewardTerm(joint_pos_limits, -20.0, {"soft": 0.95}),
    "joint_vel_limits": RewardTerm(joint_vel_limits, -20.0, {"soft": 0.9}),
    "torque_limits": RewardTerm(torque_limits, -20.0, {"soft": 0.85}),
    "no_contact": RewardTerm(no_contact, -20.0),
    "termination": RewardTerm(termination, -100.0, clip=False),
}
#: SmoothTurn: the paper's sequential reward (weight ours) plus our ``progress`` shaping term
#: (docs/training.md gives the reasons and the measurements behind every weight that is not ABS's).
SMOOTHTURN_REWARDS = {
    "seq": RewardTerm(seq, 10.0, asdict(SeqRewardConfig())),
    "progress": RewardTerm(progress, 2.0, {"v_cap": 3.0}),
    **REGULARIZATION,
}
#: The single-goal baseline: ABS's terms (``goal_position`` twice: soft and tight; heading,
#: agility, stall, stand) plus ``progress`` and ``heading_progress`` (ours; docs/training.md).
BASELINE_REWARDS = {
    "progress": RewardTerm(progress, 5.0, {"v_cap": 3.0}),
    "heading_progress": RewardTerm(heading_progress, 5.0, {"w_cap": 3.0, "radius": 0.5}),
    "pos_soft": RewardTerm(goal_position, 60.0, {"sigma": 2.0, "gate_s": 2.0}),
    "pos_tight": RewardTerm(goal_position, 60.0, {"sigma": 0.5, "gate_s": 1.0}),
    "heading": RewardTerm(goal_heading, 30.0, {"sigma": 1.0, "gate_s": 2.0, "within": 2.0}),
    "agility": RewardTerm(agility, 10.0, {"v_max": 4.5, "heading_tol": 1.0, "radius": 0.5}),
    "stall": RewardTerm(stall, -20.0, {"speed": 0.1, "yaw_rate": 0.1, "distance": 2.0}),
    "stand": RewardTerm(stand, -1.0, {"radius": 0.25, "yaw": 0.5}),
    **REGULARIZATION,
}
