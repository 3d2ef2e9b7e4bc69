"""The one-env reference implementation of the convex MPC (``batched = False``).

:class:`smoothturn.controllers.mpc.MPCController` (the batched controller registered as ``mpc`` and
``mpc-stop``) does the same per env for B envs at once. This class is the previous, one-robot
implementation on Pinocchio and CasADi, kept as the independent reference the tests compare the
batched kinematics, condensing and commands with, and as the unbatched baseline of
``benchmarks/bench_mpc.py``. It is not registered.

One ``act`` call per 5 ms (200 Hz leg control, ``control_dt`` 0.005); the MPC is solved every
``mpc_every`` calls (default 5 → 40 Hz, its step ``MPCConfig.dt`` = 0.025 s, horizon 12 = 0.3 s).
Between solves the stance forces follow the solved force sequence in time.

Per call:
1. Pinocchio (same URDF as MuJoCo): foot positions, foot Jacobians (world-aligned), CoM, the
   leg's nonlinear effects; the composite inertia for the MPC comes from ``ccrba`` at the stand
   pose ``go2.DEFAULT_JOINT_POS``.
2. Gait clock (trot, :mod:`.gait`); it stands (all feet down) when the reference is at rest and
   the robot is slow, and trots otherwise.
3. Every ``mpc_every`` calls: the planner's reference over the horizon → ``X_ref``; lever arms
   from the current stance feet and the planned footholds; the QP (:mod:`.srb`).
4. Stance legs: ``τ = −J_legᵀ f``. Swing legs: ``τ = J_legᵀ (Kp (p_d − p) + Kd (v_d − v)) + h``
   (``h`` the leg's gravity/Coriolis terms) plus joint damping toward the Jacobian-mapped swing
   velocity; footholds by the Raibert heuristic (:mod:`.swing`).

The planner is :class:`smoothturn.planners.LookaheadPlanner` (``mpc``) or
:class:`~smoothturn.planners.StopAndGoPlanner` (``mpc-stop``). A planner error keeps the last plan
or holds the current pose; a QP failure uses :class:`.srb.ConvexMPC`'s fallback; an exception
anywhere else returns a PD stand command. All are counted in :meth:`episode_events`.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from smoothturn import go2
from smoothturn.geometry import rpy_from_matrix, wrap_to_pi
from smoothturn.sim import MotorCommand, RobotState

from ..base import Commands, Controller, config_fingerprint
from .controller import MPCControllerConfig, add_cross_track_feedback, make_planner, mpc_inertia
from .gait import GaitScheduler
from .srb import ConvexMPC
from .swing import raibert_foothold, swing_point


class UnbatchedMPCController(Controller):
    """Convex MPC for one Go2 (``batched = False``), reference from a ruckig planner."""

    name = "mpc"
    control_dt = 0.005
    batched = False
    n_lookahead = 1

    def __init__(self, cfg: MPCControllerConfig = MPCControllerConfig(), stop_and_go: bool = False,
                 planner=None):
        self.cfg = cfg
        self.stop_and_go = stop_and_go
        if stop_and_go:
            self.name = "mpc-stop"
        self.model = go2.build_pinocchio_model()
        self.data = self.model.createData()
        self.foot_ids = [self.model.getFrameId(n) for n in go2.FOOT_NAMES]
        q0 = go2.mj_to_pin_q(go2.standing_qpos())
        self.mass = float(pin.computeTotalMass(self.model))
        self.inertia_b = mpc_inertia(self.model, cfg.leg_inertia_fraction)
        com0 = pin.centerOfMass(self.model, self.data, q0)
        self.com_offset_b = com0 - q0[:3]  # CoM relative to the base at the standing pose
        pin.framesForwardKinematics(self.model, self.data, q0)
        self.nominal_feet_b = np.array([self.data.oMf[f].translation[:2] - q0[:2] for f in self.foot_ids])
        self.mpc = ConvexMPC(self.mass, self.inertia_b, cfg.mpc)
        self.gait = GaitScheduler(cfg.gait)
        self._planner = planner
        self._counters = {}
        self.reset_internal(0.0)

    # --------------------------------------------------------------- planner
    def _make_planner(self):
        return make_planner(self.cfg, self.stop_and_go)

    # ----------------------------------------------------------------- reset
    def reset_internal(self, t: float) -> None:
        self.mpc.reset()
        self.gait.reset(t, standing=not self.cfg.always_trot)
        self.calls = 0
        self.forces = None  # (N, 4, 3) last MPC solution
        self.t_solve = t
        self.swing_start = np.zeros((4, 3))
        self.footholds = np.zeros((4, 3))
        self.was_stance = np.ones(4, dtype=bool)
        self.ref_hold = None  # (3,) pose to hold if the planner fails
        self._counters = dict(mpc_solves=0, qp_failures=0, qp_fallback_shift=0, qp_fallback_static=0,
                              planner_errors=0, controller_errors=0)
        self._fail0 = (self.mpc.fail_count, self.mpc.fallback_shift_count, self.mpc.fallback_static_count)

    def reset(self, env_ids, commands: Commands, state: RobotState) -> None:
        t = float(state.time[0])
        self.reset_internal(t)
        if self._planner is None:
            self._planner = self._make_planner()
        n = int(commands.num_goals[0])
        goals = np.asarray(commands.goals_w[0, :n], dtype=float)
        try:
            self._planner.reset(goals, self._planar_state(state), t=t)
        except Exception:
            self._counters["planner_errors"] += 1
            self.ref_hold = state.pose_w[0].copy()

    def set_planner(self, planner) -> None:
        """Use any object with ``sample_horizon(t0, dt, steps)`` (and optionally ``update``)."""
        self._planner = planner

    def fingerprint(self) -> str:
        """Hash of the MPC's configuration and mode (the code's own version is not part of it)."""
        planner = type(self._planner).__name__ if self._planner is not None else None
        return config_fingerprint(self.cfg, self.stop_and_go, planner)

    def episode_events(self, env_id: int = 0) -> dict:
        c = dict(self._counters)
        c["qp_failures"] = self.mpc.fail_count - self._fail0[0]
        c["qp_fallback_shift"] = self.mpc.fallback_shift_count - self._fail0[1]
        c["qp_fallback_static"] = self.mpc.fallback_static_count - self._fail0[2]
        return c

    @staticmethod
    def _planar_state(state: RobotState) -> np.ndarray:
        return np.array([state.base_pos_w[0, 0], state.base_pos_w[0, 1], state.yaw[0],
                         state.base_lin_vel_w[0, 0], state.base_lin_vel_w[0, 1], state.yaw_rate[0]])

    # ------------------------------------------------------------------- act
    def act(self, state: RobotState, commands: Commands) -> MotorCommand:
        try:
            return self._act(state, commands)
        except Exception:
            self._counters["controller_errors"] += 1
            return MotorCommand.pd(go2.DEFAULT_JOINT_POS[None], go2.STAND_KP, go2.STAND_KD)

    def _reference(self, t: float, state: RobotState, commands: Commands | None):
        """``(N+1, 3)`` pose and ``(N+1, 3)`` rate reference at t, t + dt, …, t + N dt."""
        N, dt = self.cfg.mpc.horizon, self.cfg.mpc.dt
        if self.ref_hold is None and self._planner is not None:
            try:
                if commands is not None and hasattr(self._planner, "update"):
                    self._planner.update(t, self._planar_state(state), int(commands.k[0]))
                ref = self._planner.sample_horizon(t, dt, N + 1)
                pos, vel = np.array(ref.pos, dtype=float), np.array(ref.vel, dtype=float)
                if self.cfg.yaw_preview > 0:  # heading leads the planner's yaw (see config)
                    ahead = self._planner.sample_horizon(t + self.cfg.yaw_preview, dt, N + 1)
                    pos[:, 2] = np.asarray(ahead.pos, dtype=float)[:, 2]
                    vel[:, 2] = np.asarray(ahead.vel, dtype=float)[:, 2]
                add_cross_track_feedback(vel, pos[0, :2] - state.base_pos_w[0, :2], self.cfg.cross_track_gain)
                if np.isfinite(pos).all() and np.isfinite(vel).all():
                    return pos, vel
                raise FloatingPointError("non-finite reference")
            except Exception:
                self._counters["planner_errors"] += 1
                self.ref_hold = state.pose_w[0].copy()
        if self.ref_hold is None:
            self.ref_hold = state.pose_w[0].copy()
        return np.tile(self.ref_hold, (N + 1, 1)), np.zeros((N + 1, 3))

    def _act(self, state: RobotState, commands: Commands | None) -> MotorCommand:
        cfg = self.cfg
        t = float(state.time[0])
        model, data = self.model, self.data
        quat = state.base_quat_w[0]
        q = np.concatenate([state.base_pos_w[0], quat[[1, 2, 3, 0]], state.joint_pos[0]])
        v = np.concatenate([state.base_lin_vel_b[0], state.base_ang_vel_b[0], state.joint_vel[0]])
        pin.forwardKinematics(model, data, q, v)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        com = pin.centerOfMass(model, data, q, v)
        nle = pin.nonLinearEffects(model, data, q, v)[6:]
        R = data.oMi[1].rotation
        feet = np.array([data.oMf[f].translation for f in self.foot_ids])
        J = [pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3] for f in self.foot_ids]
        foot_vel = np.array([J[i] @ v for i in range(4)])

        # ---- MPC (every mpc_every calls): reference, gait, QP
        if self.calls % cfg.mpc_every == 0 or self.forces is None:
            ref_pos, ref_vel = self._reference(t, state, commands)
            self.ref_pos, self.ref_vel = ref_pos, ref_vel
            speed = float(np.hypot(*ref_vel[0, :2]))
            moving = speed > 0.05 or abs(ref_vel[0, 2]) > 0.05 or np.abs(ref_vel[:, :2]).max() > 0.05
            robot_moving = state.planar_speed[0] > 0.15 or abs(state.yaw_rate[0]) > 0.3
            pose_err = np.hypot(*(state.base_pos_w[0, :2] - ref_pos[0, :2]))
            self.gait.standing[0] = (cfg.stand_when_idle and not cfg.always_trot and not moving
                                     and not robot_moving and pose_err < 0.05)
            self.gait.set_speed(speed)
        self.gait.advance(t)
        stance = self.gait.stance()[0]

        # lift-off / touch-down bookkeeping
        for i in range(4):
            if self.was_stance[i] and not stance[i]:
                self.swing_start[i] = feet[i]
        self.was_stance = stance.copy()

        # ---- footholds of swinging legs (updated every call)
        yaw = rpy_from_matrix(R[None])[0][2]
        ref_v_w = np.array([self.ref_vel[0, 0], self.ref_vel[0, 1], 0.0])
        ref_w = float(self.ref_vel[0, 2])
        prog = self.gait.swing_progress()[0]
        t_sw = float(self.gait.swing_duration()[0])
        for i in range(4):
            if not stance[i]:
                t_td = (1.0 - prog[i]) * t_sw
                self.footholds[i] = raibert_foothold(self.nominal_feet_b[i], state.base_pos_w[0], yaw,
                                                     state.base_lin_vel_w[0], ref_v_w, ref_w, t_td,
                                                     self.gait.stance_duration(), cfg.base_height, cfg.swing,
                                                     ground_z=go2.FOOT_RADIUS)

        if self.calls % cfg.mpc_every == 0 or self.forces is None:
            self._solve_mpc(state, R, com, feet, stance)
        self.calls += 1

        # ---- joint torques
        tau = np.zeros(12)
        dq_des = np.zeros(12)
        kd = np.zeros(12)
        k = min(int((t - self.t_solve) / cfg.mpc.dt + 1e-9), self.forces.shape[0] - 1)
        f_now = self.forces[k]
        kp_c = np.asarray(cfg.swing.kp)
        kd_c = np.asarray(cfg.swing.kd)
        for i in range(4):
            cols = slice(6 + 3 * i, 9 + 3 * i)
            Jl = J[i][:, cols]
            js = slice(3 * i, 3 * i + 3)
            if stance[i]:
                tau[js] = -Jl.T @ f_now[i]
            else:
                p_d, v_d = swing_point(self.swing_start[i], self.footholds[i], prog[i], t_sw, cfg.swing.apex)
                f = kp_c * (p_d - feet[i]) + kd_c * (v_d - foot_vel[i])
                tau[js] = Jl.T @ f + nle[js]
                # joint velocity that realizes v_d given the base motion
                v_base = J[i][:, :6] @ v[:6]
                try:
                    dq_des[js] = np.linalg.solve(Jl, v_d - v_base)
                except np.linalg.LinAlgError:
                    dq_des[js] = 0.0
                kd[js] = cfg.swing.joint_kd
        tau = np.clip(tau, -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)
        dq_des = np.clip(dq_des, -go2.VELOCITY_LIMIT, go2.VELOCITY_LIMIT)
        return MotorCommand(q=np.zeros((1, 12)), dq=dq_des[None], kp=np.zeros((1, 12)), kd=kd[None], tau=tau[None])

    def _solve_mpc(self, state: RobotState, R: np.ndarray, com: np.ndarray, feet: np.ndarray,
                   stance: np.ndarray) -> None:
        cfg = self.cfg
        N, dt = cfg.mpc.horizon, cfg.mpc.dt
        ref_pos, ref_vel = self.ref_pos, self.ref_vel
        rpy = rpy_from_matrix(R[None])[0]
        yaw = ref_pos[0, 2] + wrap_to_pi(rpy[2] - ref_pos[0, 2])  # unwrapped next to the reference
        rpy[2] = yaw
        omega_w = R @ state.base_ang_vel_b[0]
        x0 = np.concatenate([rpy, com, omega_w, state.base_lin_vel_w[0], [1.0]])
        # reference at t + dt (k+1), k = 0..N-1
        xref = np.zeros((13, N))
        yaw_ref = ref_pos[1:, 2]
        c, s = np.cos(yaw_ref), np.sin(yaw_ref)
        off = self.com_offset_b
        xy = ref_pos[1:, :2] + np.stack([c * off[0] - s * off[1], s * off[0] + c * off[1]], axis=1)
        # keep the reference within reach of the robot (the planner replans on larger errors)
        d = xy[0] - com[:2]
        nd = np.linalg.norm(d)
        if nd > cfg.max_pos_error:
            xy -= d * (1 - cfg.max_pos_error / nd)
        xref[2] = yaw_ref
        xref[3:5] = xy.T
        xref[5] = cfg.base_height + off[2]
        xref[8] = ref_vel[1:, 2]
        xref[9:11] = ref_vel[1:, :2].T
        xref[12] = 1.0
        contacts = self.gait.horizon(dt, N)[0]
        # lever arms: stance feet where they are, swinging feet at their footholds
        foot_pts = np.where(stance[:, None], feet, self.footholds)
        com_traj = np.vstack([com[:2] + (xy[k] - xy[0]) for k in range(N)])
        r = np.zeros((12, N))
        for k in range(N):
            for i in range(4):
                r[3 * i:3 * i + 2, k] = foot_pts[i, :2] - com_traj[k]
                r[3 * i + 2, k] = foot_pts[i, 2] - xref[5, k]
        # the first control interval uses the current stance (forces act now)
        sched = contacts.copy()
        sched[0] = stance
        forces, ok = self.mpc.solve(x0, xref, r, yaw_ref, sched)
        self.forces = forces
        self.t_solve = float(state.time[0])
        self._counters["mpc_solves"] += 1
