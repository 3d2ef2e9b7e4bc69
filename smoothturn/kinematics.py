"""Batched Go2 kinematics and leg dynamics for B robots at once (numpy), from the Pinocchio model.

The Go2 is a floating trunk with four 3-joint legs (hip about x, thigh and calf about y). For an
MPC that runs B envs in one call, Pinocchio's one-robot-per-call API costs more in Python overhead
than the maths, so the few quantities the convex MPC needs are computed here for all envs and
legs together, vectorized over ``(B, 4)``. Every constant (joint placements and axes, link masses,
centres of mass and inertias, foot frames) is read from the Pinocchio model built from the same
URDF as MuJoCo, and ``tests/test_mpc.py`` checks each output against Pinocchio.

:meth:`LegKinematics.compute` returns, with ``R`` the base rotation (body → world):

* ``feet_w (B, 4, 3)``: foot positions [m, world];
* ``jac_w (B, 4, 3, 3)``: foot Jacobians w.r.t. the leg's own three joints, world-aligned
  (Pinocchio's ``LOCAL_WORLD_ALIGNED`` frame Jacobian, leg columns);
* ``foot_vel_w (B, 4, 3)`` and ``foot_vel_base_w (B, 4, 3)``: foot velocities [m/s, world], the
  total and the part due to the base motion alone;
* ``com_w (B, 3)``: whole-body centre of mass [m];
* ``nle (B, 12)``: the legs' rows of ``C(q, v) v + g(q)`` (Pinocchio's ``nonLinearEffects``: the
  floating base at zero spatial acceleration), by recursive Newton–Euler along each leg.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoothturn import go2
from smoothturn.geometry import cross, quat_wxyz_to_matrix, skew

GRAVITY = 9.81


@dataclass
class LegState:
    """Outputs of :meth:`LegKinematics.compute` (shapes in the module docstring)."""

    R: np.ndarray
    feet_w: np.ndarray
    jac_w: np.ndarray
    foot_vel_w: np.ndarray
    foot_vel_base_w: np.ndarray
    com_w: np.ndarray
    nle: np.ndarray


class LegKinematics:
    """Vectorized foot kinematics, centre of mass and leg nonlinear effects of the Go2."""

    def __init__(self, model=None):
        import pinocchio as pin

        model = go2.build_pinocchio_model() if model is None else model
        legs = []
        for leg in go2.LEGS:
            ids = [model.getJointId(f"{leg}_{part}_joint") for part in ("hip", "thigh", "calf")]
            legs.append(ids)
        ax = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
        self.axis = np.zeros((4, 3, 3))  # (leg, joint, xyz), in the joint frame
        self.place_R = np.zeros((4, 3, 3, 3))  # joint placement in its parent: rotation
        self.place_p = np.zeros((4, 3, 3))  # and translation
        self.mass = np.zeros((4, 3))
        self.lever = np.zeros((4, 3, 3))  # link CoM in the joint frame
        self.inertia = np.zeros((4, 3, 3, 3))  # about the CoM, joint frame
        for leg, ids in enumerate(legs):
            if model.parents[ids[0]] != 1 or model.parents[ids[1]] != ids[0] or model.parents[ids[2]] != ids[1]:
                raise ValueError("expected each leg as a hip → thigh → calf chain on the base")
            for k, j in enumerate(ids):
                short = model.joints[j].shortname()
                if short not in ax:
                    raise ValueError(f"unsupported joint type {short} for {model.names[j]}")
                self.axis[leg, k] = ax[short]
                self.place_R[leg, k] = model.jointPlacements[j].rotation
                self.place_p[leg, k] = model.jointPlacements[j].translation
                self.mass[leg, k] = model.inertias[j].mass
                self.lever[leg, k] = model.inertias[j].lever
                self.inertia[leg, k] = model.inertias[j].inertia
        self.foot_p = np.zeros((4, 3))
        for leg, name in enumerate(go2.FOOT_NAMES):
            frame = model.frames[model.getFrameId(name)]
            if frame.parentJoint != legs[leg][2]:
                raise ValueError(f"foot frame {name} is not on the calf joint")
            self.foot_p[leg] = frame.placement.translation
        self.base_mass = float(model.inertias[1].mass)
        self.base_lever = np.array(model.inertias[1].lever)
        self.total_mass = float(pin.computeTotalMass(model))
        self._K = skew(self.axis)  # (4, 3, 3, 3)
        self._K2 = self._K @ self._K
        self.g = GRAVITY

    def _joint_rot(self, q: np.ndarray) -> np.ndarray:
        """``(B, 4, 3, 3, 3)``: placement rotation × joint rotation (child → parent) per joint."""
        s, c = np.sin(q)[..., None, None], np.cos(q)[..., None, None]
        rot = np.eye(3) + s * self._K + (1.0 - c) * self._K2
        return self.place_R @ rot

    def compute(self, base_pos_w, base_quat_w, base_lin_vel_b, base_ang_vel_b, joint_pos, joint_vel) -> LegState:
        """All outputs for B robots; inputs ``(B, 3)``, ``(B, 4)`` (w, x, y, z), ``(B, 3)``, ``(B, 3)``,
        ``(B, 12)``, ``(B, 12)`` (joint order :data:`smoothturn.go2.JOINT_NAMES`)."""
        B = base_pos_w.shape[0]
        R = quat_wxyz_to_matrix(base_quat_w)
        q = np.asarray(joint_pos, dtype=float).reshape(B, 4, 3)
        dq = np.asarray(joint_vel, dtype=float).reshape(B, 4, 3)
        E = self._joint_rot(q)  # (B, 4, 3, 3, 3)
        # forward kinematics in base coordinates: frame rotations Rk and origins ok
        Rk = np.empty((B, 4, 3, 3, 3))
        ok = np.empty((B, 4, 3, 3))
        Rk[:, :, 0] = E[:, :, 0]
        ok[:, :, 0] = self.place_p[:, 0]
        for k in (1, 2):
            ok[:, :, k] = ok[:, :, k - 1] + (Rk[:, :, k - 1] @ self.place_p[:, k, :, None])[..., 0]
            Rk[:, :, k] = Rk[:, :, k - 1] @ E[:, :, k]
        foot_b = ok[:, :, 2] + (Rk[:, :, 2] @ self.foot_p[:, :, None])[..., 0]  # (B, 4, 3)
        z_b = (Rk @ self.axis[..., None])[..., 0]  # joint axes in base coordinates (B, 4, 3, 3)
        cols = cross(z_b, foot_b[:, :, None, :] - ok)  # (B, 4, joint, xyz)
        jac_b = np.swapaxes(cols, -1, -2)  # (B, 4, xyz, joint)
        jac_w = R[:, None] @ jac_b
        feet_w = base_pos_w[:, None, :] + (R[:, None] @ foot_b[..., None])[..., 0]
        v_base_b = base_lin_vel_b[:, None, :] + cross(base_ang_vel_b[:, None, :], foot_b)
        foot_vel_base_w = (R[:, None] @ v_base_b[..., None])[..., 0]
        foot_vel_w = foot_vel_base_w + (jac_w @ dq[..., None])[..., 0]
        # centre of mass
        com_links = ok + (Rk @ self.lever[..., None])[..., 0]  # (B, 4, 3, 3)
        com_b = (self.base_mass * self.base_lever
                 + np.einsum("lk,blkx->bx", self.mass, com_links)) / self.total_mass
        com_w = base_pos_w + (R @ com_b[..., None])[..., 0]
        nle = self._rnea(R, E, dq, base_lin_vel_b, base_ang_vel_b)
        return LegState(R, feet_w, jac_w, foot_vel_w, foot_vel_base_w, com_w, nle)

    def _rnea(self, R, E, dq, v_b, w_b) -> np.ndarray:
        """Leg rows of ``nonLinearEffects``: RNEA with zero joint and base spatial accelerations."""
        B = R.shape[0]
        # base: classical acceleration of the origin = ω × v (zero spatial acceleration) + gravity trick
        a = cross(w_b, v_b) + (np.swapaxes(R, 1, 2) @ np.array([0.0, 0.0, self.g]))
        w = np.broadcast_to(w_b[:, None, :], (B, 4, 3))
        al = np.zeros((B, 4, 3))
        a = np.broadcast_to(a[:, None, :], (B, 4, 3))
        F, N = [], []
        for k in range(3):
            Et = np.swapaxes(E[:, :, k], -1, -2)
            p = self.place_p[:, k]
            a = (Et @ (a + cross(al, p) + cross(w, cross(w, p)))[..., None])[..., 0]
            w_par = (Et @ w[..., None])[..., 0]
            sq = self.axis[:, k] * dq[:, :, k, None]
            w = w_par + sq
            al = (Et @ al[..., None])[..., 0] + cross(w_par, sq)
            c = self.lever[:, k]
            inertia = self.inertia[:, k]
            a_c = a + cross(al, c) + cross(w, cross(w, c))
            Fk = self.mass[:, k, None] * a_c
            Iw = (inertia @ w[..., None])[..., 0]
            Nk = (inertia @ al[..., None])[..., 0] + cross(w, Iw) + cross(c, Fk)
            F.append(Fk)
            N.append(Nk)
        tau = np.empty((B, 4, 3))
        Ft, Nt = F[2], N[2]
        tau[:, :, 2] = np.einsum("lx,blx->bl", self.axis[:, 2], Nt)
        for k in (1, 0):
            Ec = E[:, :, k + 1]
            Fc = (Ec @ Ft[..., None])[..., 0]
            Nt = N[k] + (Ec @ Nt[..., None])[..., 0] + cross(self.place_p[:, k + 1], Fc)
            Ft = F[k] + Fc
            tau[:, :, k] = np.einsum("lx,blx->bl", self.axis[:, k], Nt)
        return tau.reshape(B, 12)
