"""What makes the convex MPC hold a robot that is not the nominal one: four switches of :class:`RobustConfig`.

Each is off by default (the shipped MPC) and can be switched on alone:

* **delay compensation** (``latency_s`` > 0): the controller acts on the state predicted
  ``latency_s`` ahead (:func:`predict_state`): the trunk and the joints moved on at their measured
  velocities and the clock advanced, so the gait schedule, the reference, the swing legs and the
  MPC's initial state are those of the moment the command takes effect;
* **disturbance observer** (``observer``): :class:`DisturbanceObserver` low-passes the gap between
  the measured trunk accelerations (linear and angular, world frame) and the SRB model's under the
  forces sent; the MPC's dynamics carry the estimate as a constant acceleration
  (:func:`.srb.condense_blocks` ``disturbance``). A payload shows up as a downward acceleration and
  its CoM offset as an angular one; weak motors as forces that fall short;
* **torque-limit-aware force bounds** (``torque_bounds``): every stance foot-step's force ``f``
  satisfies ``|J_legᵀ f| ≤ s τ_max`` (:func:`torque_rows`, J the leg's current world-aligned
  Jacobian, ``s = motor_strength`` the motors' known strength); with ``s`` ≠ 1 the commands are
  divided by ``s`` (the motors deliver ``s`` × the command: the evaluation's ``motor`` axis), with or
  without the bounds;
* **friction-aware cone** (``friction_mu`` > 0): the MPC's pyramid uses this conservative μ, and the
  reference planner's acceleration, jerk and speed × yaw-rate limits shrink with it
  (:func:`friction_planner`), so that the reference asks for no more than the floor can give.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from smoothturn import go2
from smoothturn.geometry import cross, quat_rotate_inverse
from smoothturn.planners import PlannerConfig
from smoothturn.sim import RobotState

from .srb import GRAVITY


@dataclass(frozen=True)
class RobustConfig:
    """The MPC's robustness switches (all off: the shipped MPC); see the module docstring."""

    #: delay compensation: the sensing-to-actuation latency the state is predicted over [s] (0: off);
    #: a multiple of the controller's 5-ms step
    latency_s: float = 0.0
    observer: bool = False  #: disturbance observer on the trunk's linear and angular accelerations
    observer_time_constant: float = 0.25  #: its low-pass time constant [s]
    #: bounds on the estimate: linear [m/s²] and angular [rad/s²] (a push is an impulse, not a load)
    observer_max_acc: tuple = (3.0, 30.0)
    torque_bounds: bool = False  #: stance forces bounded by the motors' torque limits through J_legᵀ
    #: the motors' strength s the controller knows (the ``motor`` axis scales the delivered torque and
    #: PD gains): commands divided by s, and the torque bounds ``s τ_max``
    motor_strength: float = 1.0
    #: friction-aware cone: the conservative μ of the MPC's pyramid (0: ``MPCConfig.mu``), the
    #: planner's limits scaled with it
    friction_mu: float = 0.0

    def __post_init__(self):
        if not (self.latency_s >= 0 and math.isfinite(self.latency_s)):
            raise ValueError(f"RobustConfig.latency_s must be finite and >= 0, got {self.latency_s!r}")
        if not self.motor_strength > 0:
            raise ValueError(f"RobustConfig.motor_strength must be > 0, got {self.motor_strength!r}")
        if not self.friction_mu >= 0:
            raise ValueError(f"RobustConfig.friction_mu must be >= 0, got {self.friction_mu!r}")
        object.__setattr__(self, "observer_max_acc", tuple(float(a) for a in self.observer_max_acc))


def srb_accelerations(mass: float, inertia_b: np.ndarray, R: np.ndarray, r: np.ndarray,
                      f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The SRB model's ``(angular (B, 3), linear (B, 3))`` world accelerations under foot forces ``f (B, 4, 3)``
    at lever arms ``r (B, 4, 3)`` (foot − CoM), trunk rotation ``R (B, 3, 3)``: ``I_w⁻¹ Σ r × f``,
    ``Σ f / m + g`` (the MPC's dynamics, :mod:`.srb`, with the full rotation instead of the yaw)."""
    Iw_inv = R @ np.linalg.inv(inertia_b) @ np.swapaxes(R, 1, 2)
    ang = (Iw_inv @ cross(r, f).sum(1)[..., None])[..., 0]
    lin = f.sum(1) / mass
    lin[:, 2] -= GRAVITY
    return ang, lin


def _quat_step(quat: np.ndarray, omega_b: np.ndarray, h: float) -> np.ndarray:
    """Unit quaternions ``(B, 4)`` turned by the body rates ``omega_b (B, 3)`` for ``h`` seconds."""
    angle = np.linalg.norm(omega_b, axis=1, keepdims=True) * h
    axis = omega_b / np.maximum(np.linalg.norm(omega_b, axis=1, keepdims=True), 1e-12)
    dq = np.column_stack([np.cos(angle / 2), axis * np.sin(angle / 2)])
    w1, v1, w2, v2 = quat[:, :1], quat[:, 1:], dq[:, :1], dq[:, 1:]
    q = np.column_stack([w1 * w2 - np.sum(v1 * v2, 1, keepdims=True), w1 * v2 + w2 * v1 + cross(v1, v2)])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def predict_state(state: RobotState, ahead: float) -> RobotState:
    """``state`` predicted ``ahead`` seconds on (delay compensation): the trunk at its measured linear and
    angular velocities (the position integrated, the orientation turned on the rotation group), the
    joints at theirs, the clock advanced. Velocities, contacts, forces and the fallen flag are the
    measured ones.

    Constant velocities, not the SRB model under the forces sent: on a trot over 20 ms the model's
    prediction missed the measured roll rate by ~2.5× more than holding it did (the MPC's inertia is
    deliberately small, and the legs' reaction is not in the model), and the vertical velocity by ~1.5×.
    """
    quat = _quat_step(state.base_quat_w, state.base_ang_vel_b, ahead)
    vel = state.base_lin_vel_w
    return replace(state, time=state.time + ahead, base_pos_w=state.base_pos_w + vel * ahead, base_quat_w=quat,
                   base_lin_vel_b=quat_rotate_inverse(quat, vel),
                   projected_gravity_b=quat_rotate_inverse(quat, np.broadcast_to([0.0, 0.0, -1.0], vel.shape)),
                   joint_pos=state.joint_pos + state.joint_vel * ahead)


class DisturbanceObserver:
    """Constant-acceleration disturbance of B trunks, estimated from the SRB model's residual.

    :meth:`record` adds, every control step, the model's accelerations under the forces sent;
    :meth:`update` (every MPC tick) compares their mean with the measured change of the trunk's
    world velocities since the last update and low-passes the residual (time constant ``tau``),
    each update's residual clipped to the bounds (a push's impulse moves the estimate by little).
    ``estimate (B, 6)``: angular [rad/s²], linear [m/s²] world accelerations the model lacks.
    """

    def __init__(self, tau: float, max_acc: tuple):
        self.tau = float(tau)
        self.bound = np.r_[np.full(3, max_acc[1]), np.full(3, max_acc[0])]
        self.resize(1)

    def resize(self, B: int) -> None:
        self.estimate = np.zeros((B, 6))
        self.model_sum = np.zeros((B, 6))
        self.count = np.zeros(B, dtype=int)
        self.last_vel = np.zeros((B, 6))
        self.last_time = np.zeros(B)
        self.primed = np.zeros(B, dtype=bool)

    def reset(self, ids) -> None:
        self.estimate[ids] = 0.0
        self.model_sum[ids] = 0.0
        self.count[ids] = 0
        self.primed[ids] = False

    def record(self, ang: np.ndarray, lin: np.ndarray) -> None:
        """The model's accelerations ``(B, 3)`` under the forces sent this step."""
        self.model_sum += np.concatenate([ang, lin], axis=1)
        self.count += 1

    def update(self, envs: np.ndarray, time: np.ndarray, omega_w: np.ndarray, vel_w: np.ndarray) -> None:
        """Fold in the measurements of ``envs``: ``time (E,)``, world angular and linear velocities ``(E, 3)``."""
        vel = np.concatenate([omega_w, vel_w], axis=1)
        dt = time - self.last_time[envs]
        ready = self.primed[envs] & (self.count[envs] > 0) & (dt > 1e-9)
        if ready.any():
            e = envs[ready]
            measured = (vel[ready] - self.last_vel[e]) / dt[ready, None]
            residual = np.clip(measured - self.model_sum[e] / self.count[e, None], -self.bound, self.bound)
            gain = np.minimum(dt[ready] / self.tau, 1.0)[:, None]
            self.estimate[e] = np.clip(self.estimate[e] + gain * (residual - self.estimate[e]), -self.bound,
                                       self.bound)
        self.last_vel[envs] = vel
        self.last_time[envs] = time
        self.primed[envs] = True
        self.model_sum[envs] = 0.0
        self.count[envs] = 0


def torque_rows(jac_w: np.ndarray, strength: float) -> tuple[np.ndarray, np.ndarray]:
    """Per leg ``(A (B, 4, 3, 3), b (4, 3))`` with ``|A f| ≤ b`` ⇔ the joint torques ``−J_legᵀ f`` of foot
    force ``f`` within ``strength ×`` the Go2's torque limits (``jac_w (B, 4, 3, 3)`` world-aligned)."""
    return np.swapaxes(jac_w, -1, -2), strength * go2.TORQUE_LIMIT.reshape(4, 3)


def friction_planner(planner: PlannerConfig, mu: float, mu_nominal: float) -> PlannerConfig:
    """``planner`` with its planar acceleration and jerk scaled by ``mu / mu_nominal`` (when below 1) and its
    speed × yaw-rate product (the centripetal acceleration) bounded by the scaled acceleration."""
    k = min(1.0, mu / mu_nominal)
    if k >= 1.0:
        return planner
    lim = planner.limits
    limits = replace(lim, a_max=lim.a_max * k, j_max=lim.j_max * k)
    return replace(planner, limits=limits, turn_speed_product=min(planner.turn_speed_product, limits.a_max))
