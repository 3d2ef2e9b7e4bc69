"""Effort and motion-quality metrics of evaluation episodes (every episode record and row has them).

* ``cost_of_transport``: positive mechanical joint work ÷ (m g × path length), dimensionless. The work
  is ``Σ_physics steps Σ_joints max(τ_j Δq_j, 0)`` with ``τ`` the motor torque MuJoCo applies in that
  physics step (the PD law on the state at the step's start, clamped to the torque limit) and ``Δq``
  the joint's displacement over the step; ``m`` the robot's total mass (payload included); the path
  is the base's planar path length. 0 when the robot did no positive work; ``None`` when it did
  work but did not move.
* ``peak_torque_ratio``: the largest ``|τ_j| ÷ limit_j`` over the episode (1 = a joint saturated at
  the limit in force, a weakened one under the ``motor`` perturbation).
* ``foot_slip``: mean horizontal speed [m/s] of the feet in contact (touch > the contact
  threshold), sampled every :data:`SAMPLE_PERIOD` of sim time.
* ``base_angular_jerk``: RMS of ``d²ω/dt²`` [rad/s³] of the world-frame base angular velocity,
  second differences over the same samples; lower is smoother.

Samples every :data:`SAMPLE_PERIOD` (20 ms, a multiple of every shipped control period) so that a
controller stepping at 200 Hz and one at 50 Hz are measured on the same grid.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from smoothturn.geometry import quat_rotate
from smoothturn.sim import MotorCommand, RobotState

if TYPE_CHECKING:  # imported when first used: it loads Pinocchio
    from smoothturn.kinematics import LegKinematics

GRAVITY = 9.81
#: Sampling period [s] of foot slip and angular jerk.
SAMPLE_PERIOD = 0.02
#: The keys each episode record and row gets.
EFFORT_KEYS = ("cost_of_transport", "positive_work", "peak_torque_ratio", "foot_slip", "base_angular_jerk")


def positive_work(tau: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Positive mechanical work [J] per row: ``tau (..., T, J)`` held over the steps from
    ``q[..., t, :]`` to ``q[..., t + 1, :]`` (``q (..., T + 1, J)``); ``Σ max(τ Δq, 0)``."""
    dq = np.diff(np.asarray(q, dtype=float), axis=-2)
    return np.clip(np.asarray(tau, dtype=float) * dq, 0.0, None).sum(axis=(-2, -1))


def cost_of_transport(work: float, mass: float, path_length: float, gravity: float = GRAVITY) -> float | None:
    """``work / (mass · gravity · path_length)``; 0 without work, None with work but no path."""
    if work <= 0.0:
        return 0.0
    if path_length <= 1e-9:
        return None
    return float(work / (mass * gravity * path_length))


_KIN: list[LegKinematics] = []


def _kinematics():
    """One :class:`~smoothturn.controllers.mpc.kinematics.LegKinematics` per process (foot velocities)."""
    if not _KIN:
        from smoothturn.kinematics import LegKinematics
        _KIN.append(LegKinematics())
    return _KIN[0]


class EffortMeter:
    """Accumulates the effort metrics of a batch's envs step by step (see the module docstring)."""

    def __init__(self, sim):
        self.sim = sim
        B = sim.num_envs
        nq = sim.model.nq
        self._jq = slice(1 + 7, 1 + nq)
        self._jv = slice(1 + nq + 6, 1 + nq + sim.model.nv)
        self.mass = np.array([float(m.body_mass.sum()) for m in sim.models])
        self.limit = np.stack([m.jnt_actfrcrange[1:, 1].copy() for m in sim.models])  # (B, 12)
        self.work = np.zeros(B)
        self.peak = np.zeros(B)
        self.slip_sum = np.zeros(B)
        self.slip_n = np.zeros(B, dtype=int)
        self.jerk_sq = np.zeros(B)
        self.jerk_n = np.zeros(B, dtype=int)
        self._omega: list[np.ndarray] = []  # last two samples of the world angular velocity
        self.last_tau = np.zeros((B, 0, 12))  # (B, dec, 12): the torques of the last step, per physics step
        self._kin = _kinematics()

    def step(self, sim_step, cmd: MotorCommand, active: np.ndarray) -> RobotState:
        """``sim_step(cmd)``, accumulating work and peak torque of the ``active`` envs."""
        sim = self.sim
        start = sim.state.copy()
        state = sim_step(cmd)
        sub = sim._out_state  # (B, dec, nstate): the state after each physics step of that step()
        states = np.concatenate([start[:, None], sub], axis=1)
        q = states[:, :, self._jq]
        qd = states[:, :-1, self._jv]
        B = sim.num_envs
        c_q, c_dq, kp, kd, c_tau = cmd.as_arrays(B)
        ctrl = kp * (c_q - sim.joint_offset) + kd * c_dq + c_tau
        tau = ctrl[:, None] - kp[:, None] * q[:, :-1] - kd[:, None] * qd
        tau = np.clip(tau, -self.limit[:, None], self.limit[:, None])
        self.last_tau = tau
        act = active & np.isfinite(states).all(axis=(1, 2))
        self.work[act] += positive_work(tau[act], q[act])
        self.peak[act] = np.maximum(self.peak[act], (np.abs(tau[act]) / self.limit[act, None]).max(axis=(1, 2)))
        return state

    def sample(self, state: RobotState, active: np.ndarray) -> None:
        """Foot slip and angular jerk sample of ``active`` envs (call every :data:`SAMPLE_PERIOD`)."""
        sim = self.sim
        kin = self._kin.compute(state.base_pos_w, state.base_quat_w, state.base_lin_vel_b, state.base_ang_vel_b,
                                state.joint_pos - sim.joint_offset, state.joint_vel)
        speed = np.linalg.norm(kin.foot_vel_w[:, :, :2], axis=-1)  # (B, 4)
        contact = state.foot_contact & active[:, None]
        self.slip_sum += np.where(contact, speed, 0.0).sum(1)
        self.slip_n += contact.sum(1)
        omega = quat_rotate(state.base_quat_w, state.base_ang_vel_b)
        if len(self._omega) == 2:
            jerk = (omega - 2 * self._omega[1] + self._omega[0]) / SAMPLE_PERIOD ** 2
            sq = np.sum(jerk ** 2, axis=1)
            ok = active & np.isfinite(sq)
            self.jerk_sq[ok] += sq[ok]
            self.jerk_n[ok] += 1
        self._omega = (self._omega + [omega])[-2:]

    def record(self, j: int, path_length: float) -> dict:
        """The metrics of env ``j`` for its episode record."""
        cot = cost_of_transport(float(self.work[j]), float(self.mass[j]), path_length)
        return {"cost_of_transport": None if cot is None else round(cot, 6),
                "positive_work": round(float(self.work[j]), 6),
                "peak_torque_ratio": round(float(self.peak[j]), 6),
                "foot_slip": round(float(self.slip_sum[j] / self.slip_n[j]), 6) if self.slip_n[j] else None,
                "base_angular_jerk": (round(float(np.sqrt(self.jerk_sq[j] / self.jerk_n[j])), 4)
                                      if self.jerk_n[j] else None)}
