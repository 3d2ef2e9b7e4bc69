"""Convex-MPC Go2 controller for B envs at once: planner reference → SRB MPC forces → stance Jᵀ f, swing PD.

``MPCController`` is batched (``batched = True``): one ``act`` call computes the motor commands of
every env of an evaluation batch, and the evaluation steps them in the same ``mujoco.rollout`` as
the policies. One call per 5 ms (200 Hz leg control, ``control_dt`` 0.005); the MPC is solved every
``mpc_every`` calls (default 5 → 40 Hz, its step ``MPCConfig.dt`` = 0.025 s, horizon 12 = 0.3 s).
Between solves each env's stance forces follow its solved force sequence in time.

Per call, vectorized over envs (and legs):

1. :class:`smoothturn.kinematics.LegKinematics` (constants from the Pinocchio model of the same URDF
   as MuJoCo): foot positions, world-aligned foot Jacobians, CoM, the legs' nonlinear effects. The
   MPC's inertia is the trunk's plus a fraction of the legs' (``ccrba`` at the stand pose ``go2.DEFAULT_JOINT_POS``).
2. Gait clocks (trot, :class:`.gait.GaitScheduler`): an env stands (all feet down) when its
   reference is at rest and the robot is slow, and trots otherwise.
3. Every ``mpc_every`` calls: each env's planner (per env, ruckig) gives the reference over the
   horizon (:func:`.horizon.horizon_reference`) → ``X_ref``; lever arms from the current stance feet
   and the planned footholds; the B QPs are built in one call and solved in parallel
   (:class:`.solver.BatchedConvexMPC`).
4. Stance legs: ``τ = −J_legᵀ f``. Swing legs: ``τ = J_legᵀ (Kp (p_d − p) + Kd (v_d − v)) + h``
   (``h`` the leg's gravity/Coriolis terms) plus joint damping toward the Jacobian-mapped swing
   velocity; footholds by the Raibert heuristic (:mod:`.swing`).

The planner is :class:`smoothturn.planners.LookaheadPlanner` (``mpc``) or
:class:`~smoothturn.planners.StopAndGoPlanner` (``mpc-stop``), configured by
``MPCControllerConfig.planner``. Failures stay in their env:

* a planner error (at reset or when sampling or replanning) makes that env hold the pose it had
  then: its reference is that pose at rest for the rest of the episode (``planner_errors``);
* a failed QP uses that env's fallback (:class:`.solver.BatchedConvexMPC`: ``qp_failures``,
  ``qp_fallback_shift``, ``qp_fallback_static``);
* an env whose state or command is non-finite gets a PD stand command (``controller_errors``), and
  so does an env whose robot has fallen (``state.fallen``: no QP is solved for it; ``fallen_stand``);
* an exception in the vectorized code returns a PD stand command for every env (``controller_errors``).

All are counted per env in :meth:`MPCController.episode_events`.

``MPCControllerConfig.robust`` (:mod:`.robust`, all off by default) adds delay compensation (the state
taken ``latency_s`` ahead, or as far as the latency measured at the feet's lift-offs), a disturbance
observer in the QP's dynamics, online estimates of the mass, the motor strength (commands ÷ it) and the
floor's friction (each env's pyramid μ), torque-aware force bounds (and commands ÷ a known motor
strength) and a conservative friction cone with the reference slowed to it.
"""
from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np

from smoothturn import go2
from smoothturn.geometry import rpy_from_matrix, wrap_to_pi
from smoothturn.kinematics import LegKinematics
from smoothturn.planners import LookaheadPlanner, StopAndGoPlanner
from smoothturn.sim import MotorCommand, RobotState

from ..base import Commands, Controller, config_fingerprint
from .config import MPCControllerConfig
from .gait import GaitScheduler
from .horizon import horizon_reference
from .robust import (
    DisturbanceObserver,
    LatencyEstimator,
    MassEstimator,
    RobustConfig,
    SlipDetector,
    StrengthEstimator,
    predict_state,
    robust_planner,
    srb_accelerations,
    torque_rows,
)
from .solver import BatchedConvexMPC
from .swing import raibert_foothold, swing_point

#: PD stand command gains of the fallbacks [N·m/rad, N·m·s/rad]
STAND_KP, STAND_KD = go2.STAND_KP, go2.STAND_KD
_COUNTERS = ("mpc_solves", "qp_failures", "qp_fallback_shift", "qp_fallback_static", "planner_errors",
             "controller_errors", "fallen_stand")


def mpc_inertia(model, leg_inertia_fraction: float) -> np.ndarray:
    """``(3, 3)`` MPC body inertia [kg·m²]: trunk + fraction × (composite at the stand pose − trunk)."""
    import pinocchio as pin

    q0 = go2.mj_to_pin_q(go2.standing_qpos())
    data = model.createData()
    pin.ccrba(model, data, q0, np.zeros(model.nv))
    composite = np.array(data.Ig.inertia)  # about the CoM, standing pose
    trunk = np.array(model.inertias[1].inertia)  # base link about its own CoM
    return trunk + leg_inertia_fraction * (composite - trunk)


class MPCController(Controller):
    """Convex MPC for B Go2 robots at once (``batched = True``), reference from per-env ruckig planners."""

    name = "mpc"
    control_dt = 0.005
    batched = True
    n_lookahead = 1
    #: episodes per cell of the default comparison (an MPC episode costs several policy episodes)
    default_episodes = 64

    def __init__(self, cfg: MPCControllerConfig | None = None, stop_and_go: bool = False, planner=None):
        import pinocchio as pin

        cfg = MPCControllerConfig() if cfg is None else cfg
        self.cfg = cfg
        self.stop_and_go = stop_and_go
        if stop_and_go:
            self.name = "mpc-stop"
        model = go2.build_pinocchio_model()
        data = model.createData()
        self.kin = LegKinematics(model)
        q0 = go2.mj_to_pin_q(go2.standing_qpos())
        self.mass = float(pin.computeTotalMass(model))
        self.inertia_b = mpc_inertia(model, cfg.leg_inertia_fraction)
        self.com_offset_b = pin.centerOfMass(model, data, q0) - q0[:3]  # CoM − base at the standing pose
        pin.framesForwardKinematics(model, data, q0)
        self.nominal_feet_b = np.array([data.oMf[model.getFrameId(n)].translation[:2] - q0[:2]
                                        for n in go2.FOOT_NAMES])
        rob = cfg.robust
        mpc_cfg = replace(cfg.mpc, mu=rob.friction_mu) if rob.friction_mu > 0 else cfg.mpc
        self.planner_cfg = robust_planner(cfg.planner, rob, cfg.mpc.mu)
        self.mpc = BatchedConvexMPC(self.mass, self.inertia_b, mpc_cfg, threads=cfg.qp_threads, backend=cfg.qp_backend)
        self.observer = DisturbanceObserver(rob.observer_time_constant, rob.observer_max_acc) if rob.observer else None
        self.weigher = MassEstimator(self.mass, rob.mass_time_constant) if rob.mass_estimate else None
        self.strength = StrengthEstimator(rob.strength_time_constant) if rob.strength_estimate else None
        self.slip = SlipDetector(mpc_cfg.mu, rob) if rob.friction_estimate else None
        self.latency = LatencyEstimator() if rob.latency_estimate else None
        #: the reference of an env until its latency is measured, and after if measured at
        #: ``latency_turn_from`` or more (:meth:`_settle_latency`)
        lat_cfg = robust_planner(cfg.planner, replace(rob, reference_scale=rob.reference_scale
                                                      * rob.latency_reference_scale), cfg.mpc.mu)
        self.latency_planner_cfg = replace(lat_cfg, turn_speed_product=min(
            lat_cfg.turn_speed_product, rob.latency_turn_speed_product))
        self.gait = GaitScheduler(cfg.gait)
        self._shared_planner = planner
        self.planners: list = []
        self._resize(1)

    # --------------------------------------------------------------- memory
    def _resize(self, B: int) -> None:
        N = self.cfg.mpc.horizon
        self.num_envs = B
        self.gait.resize(B)
        self.mpc.resize(B)
        self.calls = np.zeros(B, dtype=int)
        self.forces = np.zeros((B, N, 4, 3))  # last MPC solution per env
        self.has_forces = np.zeros(B, dtype=bool)
        self.t_solve = np.zeros(B)
        self.swing_start = np.zeros((B, 4, 3))
        self.footholds = np.zeros((B, 4, 3))
        self.was_stance = np.ones((B, 4), dtype=bool)
        self.ref_pos = np.zeros((B, N + 1, 3))
        self.ref_vel = np.zeros((B, N + 1, 3))
        self.holding = np.zeros(B, dtype=bool)  # planner failed: hold ref_hold
        self.ref_hold = np.zeros((B, 3))
        self.counters = {k: np.zeros(B, dtype=int) for k in _COUNTERS}
        self.planners = [self._shared_planner] * B
        self.sent_fz = np.zeros((B, 4))  # the stance forces' z sent on the last step, after ÷ strength [N]
        self.sent_ratio = np.zeros((B, 4))  # their (|f_x| + |f_y|) / f_z
        self.latency_adapted = np.zeros(B, dtype=bool)  # on latency_planner_cfg
        self.latency_settled = np.zeros(B, dtype=bool)  # its latency measured, its reference chosen
        for est in (self.observer, self.weigher, self.strength, self.slip, self.latency):
            if est is not None:
                est.resize(B)

    def _make_planner(self, config=None) -> LookaheadPlanner:
        config = self.planner_cfg if config is None else config
        return StopAndGoPlanner(config) if self.stop_and_go else LookaheadPlanner(config)

    # ----------------------------------------------------------------- reset
    def reset(self, env_ids, commands: Commands, state: RobotState) -> None:
        B = state.num_envs
        if B != self.num_envs:
            self._resize(B)
        ids = np.arange(B) if env_ids is None else np.atleast_1d(np.asarray(env_ids, dtype=int))
        t = state.time[ids]
        self.gait.reset(t, standing=not self.cfg.always_trot, env_ids=ids)
        self.mpc.reset(ids)
        self.calls[ids] = 0
        self.has_forces[ids] = False
        self.t_solve[ids] = t
        self.swing_start[ids] = 0.0
        self.footholds[ids] = 0.0
        self.was_stance[ids] = True
        self.holding[ids] = False
        for k in self.counters:
            self.counters[k][ids] = 0
        self.sent_fz[ids] = 0.0
        self.sent_ratio[ids] = 0.0
        self.latency_adapted[ids] = self.latency is not None
        self.latency_settled[ids] = False
        for est in (self.observer, self.weigher, self.strength, self.slip, self.latency):
            if est is not None:
                est.reset(ids)
        for counter in (self.mpc.fail_count, self.mpc.fallback_shift_count, self.mpc.fallback_static_count,
                        self.mpc.retry_count):
            counter[ids] = 0
        planar = self._planar_state(state)
        for e in ids:
            if self._shared_planner is not None:
                self.planners[e] = self._shared_planner
                continue
            self.planners[e] = self._make_planner(self.latency_planner_cfg if self.latency_adapted[e]
                                                  else self.planner_cfg)
            n = int(commands.num_goals[e])
            try:
                goals = np.asarray(commands.goals_w[e, :n], dtype=float)
                self.planners[e].reset(goals, planar[e], t=float(state.time[e]),
                                       thresholds=commands.thresholds_of(int(e)))
            except Exception:  # noqa: BLE001 — a planner failure holds this env's pose
                self.counters["planner_errors"][e] += 1
                self.holding[e] = True
                self.ref_hold[e] = state.pose_w[e]

    def set_planner(self, planner, env_ids=None) -> None:
        """Drive ``env_ids`` (default all) from ``planner``: any object with ``sample_horizon(t0, dt,
        steps)`` (and optionally ``update``). One object serves every env given (fine for stateless
        references such as :class:`.reference.TwistReference`)."""
        ids = range(self.num_envs) if env_ids is None else np.atleast_1d(env_ids)
        for e in ids:
            self.planners[int(e)] = planner
            self.holding[int(e)] = False

    def fingerprint(self) -> str:
        """Hash of the MPC's configuration and mode (the code's own version is not part of it)."""
        planner = type(self._shared_planner).__name__ if self._shared_planner is not None else None
        cfg = asdict(self.cfg)
        if self.cfg.robust == RobustConfig():  # the shipped MPC keeps the fingerprint it had without the switches
            del cfg["robust"]
        return config_fingerprint(cfg, self.stop_and_go, planner)

    def episode_events(self, env_id: int = 0) -> dict:
        e = int(env_id)
        c = {k: int(v[e]) for k, v in self.counters.items()}
        c["qp_failures"] = int(self.mpc.fail_count[e])
        c["qp_fallback_shift"] = int(self.mpc.fallback_shift_count[e])
        c["qp_fallback_static"] = int(self.mpc.fallback_static_count[e])
        planner = self.planners[e] if e < len(self.planners) else None
        if planner is not None and self._shared_planner is None:
            c["replans"] = int(getattr(planner, "replan_count", 0))
            c["missed_goals"] = int(getattr(planner, "miss_count", 0))
        return c

    @staticmethod
    def _planar_state(state: RobotState) -> np.ndarray:
        """``(B, 6)``: x, y, yaw, vx, vy (world), yaw rate."""
        return np.column_stack([state.base_pos_w[:, :2], state.yaw, state.base_lin_vel_w[:, :2], state.yaw_rate])

    # ------------------------------------------------------------------- act
    def act(self, state: RobotState, commands: Commands | None = None) -> MotorCommand:
        B = state.num_envs
        if B != self.num_envs:
            raise ValueError(f"act() got {B} envs but reset() was called with {self.num_envs}")
        try:
            with np.errstate(all="ignore"):
                tau, dq_des, kd, q, kp, ok = self._act(state, commands)
        except Exception:  # noqa: BLE001 — a bug must not kill the evaluation: stand everywhere
            self.counters["controller_errors"] += 1
            self.sent_fz[:] = 0.0
            return MotorCommand.pd(np.tile(go2.DEFAULT_JOINT_POS, (B, 1)), STAND_KP, STAND_KD)
        stand = ~ok
        if stand.any():
            q[stand] = go2.DEFAULT_JOINT_POS
            kp[stand] = STAND_KP
            kd[stand] = STAND_KD
            dq_des[stand] = 0.0
            tau[stand] = 0.0
        s = self.motor_strength()
        if self.strength is not None:
            self.sent_fz = np.where(stand[:, None], 0.0, self.sent_fz / s[:, None])
        if (s != 1.0).any():  # the motors deliver s × the command
            k = s[:, None]
            kp, kd, tau = kp / k, kd / k, np.clip(tau / k, -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)
        return MotorCommand(q=q, dq=dq_des, kp=kp, kd=kd, tau=tau)

    def motor_strength(self) -> np.ndarray:
        """``(B,)`` the strength the commands are divided by: ``robust.motor_strength`` × the online estimate."""
        s = np.full(self.num_envs, self.cfg.robust.motor_strength)
        return s if self.strength is None else s * self.strength.scale

    def _reference(self, envs: np.ndarray, state: RobotState, commands: Commands | None) -> None:
        """Fill ``ref_pos``/``ref_vel (B, N+1, 3)`` of ``envs`` at t, t + dt, …, t + N dt from their planners."""
        planar = self._planar_state(state)
        for e in envs:
            planner = self.planners[e]
            if not self.holding[e] and planner is not None:
                k = None if commands is None else int(commands.k[e])
                try:
                    self.ref_pos[e], self.ref_vel[e] = horizon_reference(planner, float(state.time[e]), planar[e],
                                                                         k, self.cfg)
                    continue
                except Exception:  # noqa: BLE001 — this env holds its pose from now on
                    self.counters["planner_errors"][e] += 1
                    self.holding[e] = True
                    self.ref_hold[e] = state.pose_w[e]
            if not self.holding[e]:
                self.holding[e] = True
                self.ref_hold[e] = state.pose_w[e]
            self.ref_pos[e] = self.ref_hold[e]
            self.ref_vel[e] = 0.0

    def _act(self, state: RobotState, commands: Commands | None):
        cfg = self.cfg
        t_read = state.time
        ahead = cfg.robust.latency_s + (0.0 if self.latency is None else self.latency.estimate)
        if np.any(ahead > 0):  # act on the state at the time the command takes effect
            state = predict_state(state, ahead)
        t = state.time
        if self.weigher is not None:
            self.weigher.update(t, state.foot_force, state.base_lin_vel_w[:, 2])
        kin = self.kin.compute(state.base_pos_w, state.base_quat_w, state.base_lin_vel_b, state.base_ang_vel_b,
                               state.joint_pos, state.joint_vel)
        if self.strength is not None:
            self.strength.update(t, self.sent_fz, state.foot_force)
        finite = (np.isfinite(state.base_pos_w).all(1) & np.isfinite(state.base_quat_w).all(1)
                  & np.isfinite(state.base_lin_vel_b).all(1) & np.isfinite(state.base_ang_vel_b).all(1)
                  & np.isfinite(state.joint_pos).all(1) & np.isfinite(state.joint_vel).all(1))
        live = finite & ~state.fallen
        self.counters["controller_errors"][~finite] += 1
        self.counters["fallen_stand"][finite & state.fallen] += 1

        # ---- MPC ticks: reference, gait mode
        tick = live & ((self.calls % cfg.mpc_every == 0) | ~self.has_forces)
        if self.latency is not None:
            self._settle_latency(np.flatnonzero(tick & self.latency.measured & ~self.latency_settled), t)
        envs = np.flatnonzero(tick)
        if envs.size:
            self._reference(envs, state, commands)
            rv = self.ref_vel[envs]
            speed = np.hypot(rv[:, 0, 0], rv[:, 0, 1])
            moving = (speed > 0.05) | (np.abs(rv[:, 0, 2]) > 0.05) | (np.abs(rv[:, :, :2]).max((1, 2)) > 0.05)
            robot_moving = (state.planar_speed[envs] > 0.15) | (np.abs(state.yaw_rate[envs]) > 0.3)
            pose_err = np.hypot(*(state.base_pos_w[envs, :2] - self.ref_pos[envs, 0, :2]).T)
            self.gait.standing[envs] = (not cfg.always_trot) & ~moving & ~robot_moving & (pose_err < 0.05)
            self.gait.set_speed(speed, envs)
        self.gait.advance(t)
        stance = self.gait.stance()
        if self.slip is not None:  # settled stance: past the touch-down, before the lift-off, loaded
            ph = self.gait.phase() / cfg.gait.duty
            settled = stance & ~self.gait.standing[:, None] & (ph > 0.3) & (ph < 0.9) & (state.foot_force > 20.0)
            self.slip.update(t, np.hypot(kin.foot_vel_w[..., 0], kin.foot_vel_w[..., 1]), settled, self.sent_ratio)

        # lift-off bookkeeping, then footholds of swinging legs (every call)
        lift = self.was_stance & ~stance
        self.swing_start[lift] = kin.feet_w[lift]
        self.was_stance = stance.copy()
        if self.latency is not None:
            self.latency.update(t_read, lift, state.foot_force)
        yaw = rpy_from_matrix(kin.R)[:, 2]
        prog = self.gait.swing_progress()
        t_sw = self.gait.swing_duration()
        t_td = (1.0 - prog) * t_sw[:, None]
        ref_v = self.ref_vel[:, 0]  # (B, 3): vx, vy, yaw rate
        fh = raibert_foothold(self.nominal_feet_b[None], state.base_pos_w[:, None], yaw[:, None],
                              state.base_lin_vel_w[:, None], ref_v[:, None, :2], ref_v[:, None, 2], t_td,
                              self.gait.stance_duration()[:, None], cfg.base_height, cfg.swing,
                              ground_z=go2.FOOT_RADIUS)
        self.footholds = np.where(stance[..., None], self.footholds, fh)

        if envs.size:
            if self.observer is not None:
                omega_w = (kin.R[envs] @ state.base_ang_vel_b[envs][..., None])[..., 0]
                self.observer.update(envs, state.time[envs], omega_w, state.base_lin_vel_w[envs])
            self._solve_mpc(envs, state, kin, stance)
        self.calls += 1
        tau, dq_des, kd, q_des, kp, f_sent = self._joint_commands(t, kin, stance, prog, t_sw, state.joint_pos)
        if self.strength is not None:  # divided by the strength in act(); the estimate reads slow gaits past
            # the touch-down's impact only (a foot in contact that was sent no force makes it skip the step)
            slow = state.planar_speed < cfg.robust.strength_max_speed
            past_impact = self.gait.standing[:, None] | (self.gait.phase() > 0.3 * cfg.gait.duty)
            self.sent_fz = np.where(stance & past_impact & slow[:, None], f_sent[..., 2], 0.0)
        if self.slip is not None:
            self.sent_ratio = np.abs(f_sent[..., :2]).sum(-1) / np.maximum(f_sent[..., 2], 1.0)
        if self.observer is not None:
            lever = kin.feet_w - kin.com_w[:, None]
            k = 1.0 if self.weigher is None else self.weigher.scale[:, None, None]
            self.observer.record(*srb_accelerations(self.mass, self.inertia_b, kin.R, lever, f_sent / k))
        out_ok = np.isfinite(tau).all(1) & np.isfinite(dq_des).all(1) & np.isfinite(q_des).all(1)
        self.counters["controller_errors"][finite & ~out_ok] += 1
        return tau, dq_des, kd, q_des, kp, live & out_ok

    def _settle_latency(self, envs: np.ndarray, t: np.ndarray) -> None:
        """``envs``' latency is now measured: those below ``latency_turn_from`` replan on the nominal
        reference, the others keep ``latency_planner_cfg`` (once per episode)."""
        assert self.latency is not None
        self.latency_settled[envs] = True
        nominal = envs[self.latency.estimate[envs] < self.cfg.robust.latency_turn_from]
        self.latency_adapted[nominal] = False
        for e in nominal:
            planner = self.planners[e]
            if self.holding[e] or planner is None or planner is self._shared_planner:
                continue
            try:
                planner.reconfigure(self.planner_cfg, float(t[e]))
            except Exception:  # noqa: BLE001 — this env holds its pose from now on
                self.counters["planner_errors"][e] += 1
                self.holding[e] = True
                self.ref_hold[e] = self.ref_pos[e, 0]

    def _joint_commands(self, t: np.ndarray, kin, stance: np.ndarray, prog: np.ndarray, t_sw: np.ndarray,
                        joint_pos: np.ndarray):
        """``tau, dq_des, kd, q_des, kp (B, 12)``: stance legs ``−J_legᵀ f`` of the MPC forces due now, swing
        legs Cartesian PD on the swing trajectory plus the legs' nonlinear effects, joint damping toward
        the swing's joint velocity (with ``robust.swing_joint_kp``: the motors' joint PD toward the swing
        point instead of the Cartesian PD); and the stance forces ``(B, 4, 3)`` sent (0 on swing legs)."""
        cfg = self.cfg
        B = t.shape[0]
        N = cfg.mpc.horizon
        k = np.clip(((t - self.t_solve) / cfg.mpc.dt + 1e-9).astype(int), 0, N - 1)
        f_now = self.forces[np.arange(B), k]  # (B, 4, 3)
        J = kin.jac_w  # (B, 4, 3, 3)
        Jt = np.swapaxes(J, -1, -2)
        tau_st = -(Jt @ f_now[..., None])[..., 0]
        p_d, v_d = swing_point(self.swing_start, self.footholds, prog, t_sw[:, None], cfg.swing.apex)
        det = np.linalg.det(J)
        regular = np.abs(det) > 1e-12
        J_safe = np.where(regular[..., None, None], J, np.eye(3))
        dq_sw = np.linalg.solve(J_safe, (v_d - kin.foot_vel_base_w)[..., None])[..., 0] * regular[..., None]
        joint_kp = cfg.robust.swing_joint_kp
        swing = ~stance[..., None]
        q_des = np.zeros((B, 4, 3))
        kp = np.zeros((B, 4, 3))
        if joint_kp > 0:  # the motors' PD closes the loop on the joints' present state
            tau_sw = kin.nle.reshape(B, 4, 3)
            step = np.linalg.solve(J_safe, (p_d - kin.feet_w)[..., None])[..., 0] * regular[..., None]
            q_des = np.where(swing, joint_pos.reshape(B, 4, 3) + step, 0.0)
            kp = np.where(swing, joint_kp, 0.0) * np.ones((B, 4, 3))
        else:
            f_sw = np.asarray(cfg.swing.kp) * (p_d - kin.feet_w) + np.asarray(cfg.swing.kd) * (v_d - kin.foot_vel_w)
            tau_sw = (Jt @ f_sw[..., None])[..., 0] + kin.nle.reshape(B, 4, 3)
        tau = np.where(swing, tau_sw, tau_st).reshape(B, 12)
        dq_des = np.where(swing, dq_sw, 0.0).reshape(B, 12)
        kd = np.where(swing, cfg.swing.joint_kd, 0.0) * np.ones((B, 4, 3))
        tau = np.clip(tau, -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)
        dq_des = np.clip(dq_des, -go2.VELOCITY_LIMIT, go2.VELOCITY_LIMIT)
        return (tau, dq_des, kd.reshape(B, 12), q_des.reshape(B, 12), kp.reshape(B, 12),
                np.where(swing, 0.0, f_now))

    def _solve_mpc(self, envs: np.ndarray, state: RobotState, kin, stance: np.ndarray) -> None:
        cfg = self.cfg
        N, dt = cfg.mpc.horizon, cfg.mpc.dt
        E = envs.size
        ref_pos, ref_vel = self.ref_pos[envs], self.ref_vel[envs]
        R = kin.R[envs]
        com = kin.com_w[envs]
        rpy = rpy_from_matrix(R)
        rpy[:, 2] = ref_pos[:, 0, 2] + wrap_to_pi(rpy[:, 2] - ref_pos[:, 0, 2])  # unwrapped next to the reference
        omega_w = (R @ state.base_ang_vel_b[envs][..., None])[..., 0]
        x0 = np.concatenate([rpy, com, omega_w, state.base_lin_vel_w[envs], np.ones((E, 1))], axis=1)
        # reference at t + dt (k+1), k = 0..N-1
        yaw_ref = ref_pos[:, 1:, 2]  # (E, N)
        c, s = np.cos(yaw_ref), np.sin(yaw_ref)
        off = self.com_offset_b
        xy = ref_pos[:, 1:, :2] + np.stack([c * off[0] - s * off[1], s * off[0] + c * off[1]], axis=-1)
        # keep the reference within reach of the robot (the planner replans on larger errors)
        d = xy[:, 0] - com[:, :2]
        nd = np.linalg.norm(d, axis=1)
        shrink = np.where(nd > cfg.max_pos_error, 1 - cfg.max_pos_error / np.maximum(nd, 1e-12), 0.0)
        xy = xy - (d * shrink[:, None])[:, None, :]
        xref = np.zeros((E, 13, N))
        xref[:, 2] = yaw_ref
        xref[:, 3:5] = np.swapaxes(xy, 1, 2)
        xref[:, 5] = cfg.base_height + off[2]
        xref[:, 8] = ref_vel[:, 1:, 2]
        xref[:, 9:11] = np.swapaxes(ref_vel[:, 1:, :2], 1, 2)
        xref[:, 12] = 1.0
        contacts = self.gait.horizon(dt, N)[envs]
        st = stance[envs]
        # lever arms: stance feet where they are, swinging feet at their footholds
        foot_pts = np.where(st[..., None], kin.feet_w[envs], self.footholds[envs])  # (E, 4, 3)
        com_traj = com[:, None, :2] + (xy - xy[:, :1])  # (E, N, 2)
        r = np.empty((E, N, 4, 3))
        r[..., :2] = foot_pts[:, None, :, :2] - com_traj[:, :, None, :]
        r[..., 2] = foot_pts[:, None, :, 2] - xref[:, 5, :, None]
        r = np.swapaxes(r.reshape(E, N, 12), 1, 2)
        # the first control interval uses the current stance (forces act now)
        contacts[:, 0] = st
        rob = cfg.robust
        disturbance = None if self.observer is None else self.observer.estimate[envs]
        k = np.ones(E) if self.weigher is None else self.weigher.scale[envs]  # forces planned for the model's mass
        torque = None
        if rob.torque_bounds:
            A, b = torque_rows(kin.jac_w[envs], 1.0)
            torque = (A, b * (self.motor_strength()[envs] / k)[:, None, None])
        mu = None if self.slip is None else self.slip.mu[envs]
        forces, _ = self.mpc.solve(x0, xref, r, yaw_ref, contacts, envs, disturbance=disturbance, torque=torque, mu=mu)
        if self.weigher is not None:
            forces = forces * k[:, None, None, None]
        self.forces[envs] = forces
        self.has_forces[envs] = True
        self.t_solve[envs] = state.time[envs]
        self.counters["mpc_solves"][envs] += 1
