"""Convex-MPC Go2 controller for B envs at once: planner reference → SRB MPC forces → stance Jᵀ f, swing PD.

``MPCController`` is batched (``batched = True``): one ``act`` call computes the motor commands of
every env of an evaluation batch, and the evaluation steps them in the same ``mujoco.rollout`` as
the policies. One call per 5 ms (200 Hz leg control, ``control_dt`` 0.005); the MPC is solved every
``mpc_every`` calls (default 5 → 40 Hz, its step ``MPCConfig.dt`` = 0.025 s, horizon 12 = 0.3 s).
Between solves each env's stance forces follow its solved force sequence in time.

Per call, vectorized over envs (and legs):

1. :class:`.kinematics.LegKinematics` (constants from the Pinocchio model of the same URDF as
   MuJoCo): foot positions, world-aligned foot Jacobians, CoM, the legs' nonlinear effects. The
   MPC's inertia is the trunk's plus a fraction of the legs' (``ccrba`` at the stand pose ``go2.DEFAULT_JOINT_POS``).
2. Gait clocks (trot, :class:`.gait.GaitScheduler`): an env stands (all feet down) when its
   reference is at rest and the robot is slow, and trots otherwise.
3. Every ``mpc_every`` calls: each env's planner (per env, ruckig) gives the reference over the
   horizon → ``X_ref``; lever arms from the current stance feet and the planned footholds; the B
   QPs are condensed in one numpy call and solved in parallel (:class:`.srb.BatchedConvexMPC`).
4. Stance legs: ``τ = −J_legᵀ f``. Swing legs: ``τ = J_legᵀ (Kp (p_d − p) + Kd (v_d − v)) + h``
   (``h`` the leg's gravity/Coriolis terms) plus joint damping toward the Jacobian-mapped swing
   velocity; footholds by the Raibert heuristic (:mod:`.swing`).

The planner is :class:`smoothturn.planners.LookaheadPlanner` (``mpc``) or
:class:`~smoothturn.planners.StopAndGoPlanner` (``mpc-stop``). Failures stay in their env: a
planner error keeps that env's last plan or holds its current pose; a failed QP uses that env's
fallback (:class:`.srb.BatchedConvexMPC`); an env whose state or command is non-finite gets a PD
stand command, and so does an env whose robot has fallen (``state.fallen``: no QP is solved for
it). An exception in the vectorized code returns a PD stand command for every env. All are
counted per env in :meth:`MPCController.episode_events`.

:class:`.unbatched.UnbatchedMPCController` is the one-env implementation on Pinocchio and CasADi
that this controller replaced; the tests compare the two.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smoothturn import go2
from smoothturn.geometry import rpy_from_matrix, wrap_to_pi
from smoothturn.kinematics import LegKinematics
from smoothturn.planners import LookaheadPlanner, Reference
from smoothturn.sim import MotorCommand, RobotState

from ..base import Commands, Controller, config_fingerprint
from .gait import GaitConfig, GaitScheduler
from .srb import BatchedConvexMPC, MPCConfig
from .swing import SwingConfig, raibert_foothold, swing_point

#: PD stand command gains of the fallbacks [N·m/rad, N·m·s/rad]
STAND_KP, STAND_KD = go2.STAND_KP, go2.STAND_KD
_COUNTERS = ("mpc_solves", "qp_failures", "qp_fallback_shift", "qp_fallback_static", "planner_errors",
             "controller_errors", "fallen_stand")


@dataclass(frozen=True)
class MPCControllerConfig:
    """Settings of the convex-MPC controller (batched and unbatched alike)."""

    mpc: MPCConfig = field(default_factory=MPCConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    swing: SwingConfig = field(default_factory=SwingConfig)
    mpc_every: int = 5  #: act() calls per MPC solve (control_dt · mpc_every should equal mpc.dt)
    base_height: float = 0.30  #: reference base height [m]
    #: planner limits. History (docs/benchmarks.md): v 1.6–1.8 m/s, a 2.0–2.5 m/s², yaw 1.5 rad/s and a
    #: speed × yaw-rate bound of 1.35 m·rad/s² until 2026-12-18, because the trot fell when the body
    #: yawed at speed. That was a foothold bug (swing.py: the turning term was √(g/h) ≈ 5.7× too
    #: large), not the trot. With it fixed, the diamond friction cone, faster gait and tracking
    #: gains, the limits below run the paper tracks in 4.21–5.38 s (was 6.44–8.75) with, since the
    #: MPC's height weight went to 500, no fall in the 64-episode grid (seeds 0 and 1) or on the
    #: random six-goal tracks (docs/benchmarks.md, "The foothold bug and what it unlocked" and
    #: "No fall on the paper tracks").
    v_max: float = 3.0  #: planner planar speed limit [m/s]
    a_max: float = 5.0  #: planner planar acceleration limit [m/s²] (the trot reaches ~4; replans absorb the lag)
    yaw_rate_max: float = 3.0  #: planner yaw rate limit [rad/s]
    #: planner yaw acceleration limit [rad/s²]: 8 (with the height weight 200 of then, 12 fell in 4 of
    #: 320 random six-goal episodes, 8 in 3; with 500, 8 in none)
    yaw_acc_max: float = 8.0
    #: planner corner speed ``v_max cos(turn/2)^corner_exponent`` at a goal (PlannerConfig)
    corner_exponent: float = 1.0
    #: corner speeds scale with min(v_max, corner_v_max) (1.6 until 2026-12-18, when the 60° corners
    #: fell at 1.8 m/s on floors of μ ≈ 0.6)
    corner_v_max: float = 3.0
    #: planner yaw timing (PlannerConfig.yaw_timing): "synchronized" (yaw spread over the segment)
    #: or "independent" (turn as fast as the yaw limits allow; fell at speed, docs/benchmarks.md)
    yaw_timing: str = "synchronized"
    #: search the pass velocities below the corner rule (PlannerConfig.pass_speed_fractions)
    pass_search: bool = True
    #: replan a missed goal to a stop this long after its planned pass time [s] (PlannerConfig.miss_grace)
    miss_grace: float = 0.15
    #: planner bound on planar speed × |yaw rate| [m·rad/s²] (PlannerConfig.turn_speed_product); none
    #: since the foothold fix (1.35 before: the buggy trot held only ~1.1–1.6, docs/benchmarks.md)
    turn_speed_product: float = math.inf
    #: pass the last goal moving, at rest this far beyond it [m] (PlannerConfig.run_out; mpc only):
    #: the task ends at the last goal, so braking to rest on it only costs time (0.3–0.4 s at 3 m/s)
    run_out: float = 1.0
    max_pos_error: float = 0.25  #: reference position clipped to this distance from the robot [m]
    #: cross-track feedback [1/s] (:func:`add_cross_track_feedback`): the velocity reference gains this
    #: times the robot's offset from the reference across the reference velocity. Without it the
    #: MPC and the Raibert footholds (which follow the velocity reference) left a steady 0.1-m
    #: sideways offset at 2 m/s, and at (0.1 m, 5°) `mpc` missed a goal's 0.1 m by it in up to 47 %
    #: of the episodes (120zigzag; 8 % with it), each miss costing a stop and ~1.5 s (docs/benchmarks.md)
    cross_track_gain: float = 2.0
    #: the yaw reference is the planner's yaw this many seconds ahead [s]. The planner
    #: time-synchronizes yaw with the position, so after a sharp corner the heading lags the path
    #: and the robot would trot sideways at > 1 m/s; leading the yaw turns it into the new segment.
    #: 0.15 (was 0.3): a shorter lead spreads the corner's spin over more of the segment
    yaw_preview: float = 0.15
    #: the previewed yaw stops at the current goal's heading until that goal's pass time
    preview_stops_at_goal: bool = True
    stand_when_idle: bool = True  #: stand (no stepping) when the reference is at rest
    always_trot: bool = False  #: never stand (tests)
    #: MPC inertia = trunk inertia + this fraction of (composite − trunk). With the feet on the
    #: ground the legs barely rotate with the trunk, so the full composite inertia (fraction 1)
    #: overestimates the roll inertia ~7× and the MPC's roll loop oscillates at its own rate.
    leg_inertia_fraction: float = 0.3
    #: threads for the QPs of one MPC tick (0: all cores). 1 by default: on the 2-core machine a
    #: second thread made a 64-env cell slower (20.1 s against 14.75 s, docs/benchmarks.md); the
    #: evaluation uses the cores with worker processes instead
    qp_threads: int = 1
    #: how the QPs of one tick are solved in parallel (:class:`.srb.BatchedConvexMPC`): ``"threads"``
    #: (``solve_no_gil`` on a thread pool) or ``"batchqp"`` (``BatchQP`` + ``solve_in_parallel``)
    qp_backend: str = "threads"




#: reference speeds below this get no cross-track feedback (no direction to be across) [m/s]
CROSS_TRACK_MIN_SPEED = 0.3


def add_cross_track_feedback(vel: np.ndarray, offset_xy: np.ndarray, gain: float) -> None:
    """Add ``gain`` × the part of ``offset_xy`` (reference − robot, planar) across the reference velocity
    ``vel[0, :2]`` to every planar velocity of ``vel (N+1, 3)``, in place; nothing along the path (the
    position reference is clipped to ``max_pos_error`` there) and nothing below ``CROSS_TRACK_MIN_SPEED``."""
    if gain <= 0:
        return
    v0 = vel[0, :2]
    speed = float(np.hypot(v0[0], v0[1]))
    if speed < CROSS_TRACK_MIN_SPEED:
        return
    u = v0 / speed
    d = np.asarray(offset_xy, dtype=float)
    vel[:, :2] += gain * (d - (d @ u) * u)


def mpc_inertia(model, leg_inertia_fraction: float) -> np.ndarray:
    """``(3, 3)`` MPC body inertia [kg·m²]: trunk + fraction × (composite at the stand pose − trunk)."""
    import pinocchio as pin

    q0 = go2.mj_to_pin_q(go2.standing_qpos())
    data = model.createData()
    pin.ccrba(model, data, q0, np.zeros(model.nv))
    composite = np.array(data.Ig.inertia)  # about the CoM, standing pose
    trunk = np.array(model.inertias[1].inertia)  # base link about its own CoM
    return trunk + leg_inertia_fraction * (composite - trunk)


def make_planner(cfg: MPCControllerConfig, stop_and_go: bool = False) -> LookaheadPlanner:
    """The reference planner of one env: ruckig lookahead (or stop-and-go) with the config's limits."""
    from smoothturn.planners import PlannerConfig, PlannerLimits, StopAndGoPlanner

    limits = PlannerLimits(v_max=cfg.v_max, a_max=cfg.a_max, j_max=6 * cfg.a_max, yaw_rate_max=cfg.yaw_rate_max,
                           yaw_acc_max=cfg.yaw_acc_max, yaw_jerk_max=6 * cfg.yaw_acc_max)
    extra = {} if cfg.pass_search else {"pass_speed_fractions": ()}
    pc = PlannerConfig(limits=limits, dt=cfg.mpc.dt, horizon_steps=cfg.mpc.horizon,
                       corner_exponent=cfg.corner_exponent, yaw_timing=cfg.yaw_timing, miss_grace=cfg.miss_grace,
                       turn_speed_product=cfg.turn_speed_product, corner_speed_max=cfg.corner_v_max,
                       run_out=0.0 if stop_and_go else cfg.run_out,
                       **extra)
    return StopAndGoPlanner(pc) if stop_and_go else LookaheadPlanner(pc)


class MPCController(Controller):
    """Convex MPC for B Go2 robots at once (``batched = True``), reference from per-env ruckig planners."""

    name = "mpc"
    control_dt = 0.005
    batched = True
    n_lookahead = 1
    #: episodes per cell of the default comparison (an MPC episode costs several policy episodes)
    default_episodes = 64

    def __init__(self, cfg: MPCControllerConfig = MPCControllerConfig(), stop_and_go: bool = False,
                 planner=None):
        import pinocchio as pin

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
        self.mpc = BatchedConvexMPC(self.mass, self.inertia_b, cfg.mpc, threads=cfg.qp_threads, backend=cfg.qp_backend)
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

    def _make_planner(self):
        return make_planner(self.cfg, self.stop_and_go)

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
        for counter in (self.mpc.fail_count, self.mpc.fallback_shift_count, self.mpc.fallback_static_count,
                        self.mpc.retry_count):
            counter[ids] = 0
        planar = self._planar_state(state)
        for e in ids:
            if self._shared_planner is not None:
                self.planners[e] = self._shared_planner
                continue
            self.planners[e] = self._make_planner()
            n = int(commands.num_goals[e])
            try:
                self.planners[e].reset(np.asarray(commands.goals_w[e, :n], dtype=float), planar[e], t=float(state.time[e]))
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
        return config_fingerprint(self.cfg, self.stop_and_go, planner)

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
                tau, dq_des, kd, ok = self._act(state, commands)
        except Exception:  # noqa: BLE001 — a bug must not kill the evaluation: stand everywhere
            self.counters["controller_errors"] += 1
            return MotorCommand.pd(np.tile(go2.DEFAULT_JOINT_POS, (B, 1)), STAND_KP, STAND_KD)
        stand = ~ok
        kp = np.zeros((B, 12))
        q = np.zeros((B, 12))
        if stand.any():
            q[stand] = go2.DEFAULT_JOINT_POS
            kp[stand] = STAND_KP
            kd[stand] = STAND_KD
            dq_des[stand] = 0.0
            tau[stand] = 0.0
        return MotorCommand(q=q, dq=dq_des, kp=kp, kd=kd, tau=tau)

    def _reference(self, envs: np.ndarray, state: RobotState, commands: Commands | None) -> None:
        """Fill ``ref_pos``/``ref_vel (B, N+1, 3)`` of ``envs`` at t, t + dt, …, t + N dt from their planners."""
        cfg = self.cfg
        N, dt = cfg.mpc.horizon, cfg.mpc.dt
        m = cfg.yaw_preview / dt
        m_int = int(round(m)) if abs(m - round(m)) < 1e-9 else None  # preview on the horizon's grid
        steps = N + 1 + (m_int if cfg.yaw_preview > 0 and m_int is not None else 0)
        planar = self._planar_state(state)
        for e in envs:
            planner = self.planners[e]
            if not self.holding[e] and planner is not None:
                t = float(state.time[e])
                try:
                    ref = planner.sample_horizon(t, dt, steps)
                    if commands is not None and hasattr(planner, "update"):
                        k = int(commands.k[e])
                        if isinstance(planner, LookaheadPlanner):  # it can reuse the sample at t
                            # the MPC tracks the previewed heading, so the robot's heading leads the
                            # planner's by the preview's lead; judge (and replan) the heading net of it
                            # (at 3 rad/s a 0.15-s lead is 0.45 rad, near replan_yaw_error)
                            seen = planar[e].copy()
                            lead = self._yaw_lead(planner, t, ref)
                            if lead is not None:
                                seen[2] -= lead[0]
                                seen[5] -= lead[1]
                            replanned = planner.update(t, seen, k,
                                                       ref_now=Reference(ref.pos[0], ref.vel[0], ref.acc[0]))
                        else:
                            replanned = planner.update(t, planar[e], k) is not False
                        if replanned:
                            ref = planner.sample_horizon(t, dt, steps)
                    pos, vel = np.array(ref.pos[:N + 1], dtype=float), np.array(ref.vel[:N + 1], dtype=float)
                    traj = getattr(planner, "trajectory", None)
                    if cfg.yaw_preview > 0 and cfg.preview_stops_at_goal and traj is not None:
                        # heading leads the planner's yaw, but not past the current goal's heading
                        # before its pass time (the direct switch wants that heading at the goal)
                        ahead = traj.sample(self._preview_times(traj, t + dt * np.arange(N + 1)))
                        pos[:, 2] = ahead.pos[:, 2]
                        vel[:, 2] = ahead.vel[:, 2]
                    elif cfg.yaw_preview > 0:  # heading leads the planner's yaw (see config)
                        if m_int is not None:
                            ahead_pos, ahead_vel = ref.pos[m_int:m_int + N + 1], ref.vel[m_int:m_int + N + 1]
                        else:
                            ahead = planner.sample_horizon(t + cfg.yaw_preview, dt, N + 1)
                            ahead_pos, ahead_vel = ahead.pos, ahead.vel
                        pos[:, 2] = np.asarray(ahead_pos, dtype=float)[:, 2]
                        vel[:, 2] = np.asarray(ahead_vel, dtype=float)[:, 2]
                    add_cross_track_feedback(vel, pos[0, :2] - planar[e, :2], cfg.cross_track_gain)
                    if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
                        raise FloatingPointError("non-finite reference")
                    self.ref_pos[e], self.ref_vel[e] = pos, vel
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

    def _preview_times(self, traj, tau: np.ndarray) -> np.ndarray:
        """Times at which the heading reference samples ``traj`` for times ``tau``: ``yaw_preview`` ahead, but
        (``preview_stops_at_goal``) not past the current goal's pass time before it."""
        ty = tau + self.cfg.yaw_preview
        if self.cfg.preview_stops_at_goal:
            t_goal = float(traj.segment_end_times[0])
            ty = np.where(tau <= t_goal, np.minimum(ty, t_goal), ty)
        return ty

    def _yaw_lead(self, planner, t: float, ref) -> tuple[float, float] | None:
        """(heading, yaw rate) by which the previewed yaw reference leads the planner's at ``t`` (None: no preview)."""
        traj = getattr(planner, "trajectory", None)
        if self.cfg.yaw_preview <= 0 or traj is None:
            return None
        ahead = traj.sample(self._preview_times(traj, np.array([t])))
        return float(ahead.pos[0, 2] - ref.pos[0, 2]), float(ahead.vel[0, 2] - ref.vel[0, 2])

    def _act(self, state: RobotState, commands: Commands | None):
        cfg = self.cfg
        B = state.num_envs
        t = state.time
        kin = self.kin.compute(state.base_pos_w, state.base_quat_w, state.base_lin_vel_b, state.base_ang_vel_b,
                               state.joint_pos, state.joint_vel)
        finite = (np.isfinite(state.base_pos_w).all(1) & np.isfinite(state.base_quat_w).all(1)
                  & np.isfinite(state.base_lin_vel_b).all(1) & np.isfinite(state.base_ang_vel_b).all(1)
                  & np.isfinite(state.joint_pos).all(1) & np.isfinite(state.joint_vel).all(1))
        live = finite & ~state.fallen
        self.counters["controller_errors"][~finite] += 1
        self.counters["fallen_stand"][finite & state.fallen] += 1

        # ---- MPC ticks: reference, gait mode
        tick = live & ((self.calls % cfg.mpc_every == 0) | ~self.has_forces)
        envs = np.flatnonzero(tick)
        if envs.size:
            self._reference(envs, state, commands)
            rv = self.ref_vel[envs]
            speed = np.hypot(rv[:, 0, 0], rv[:, 0, 1])
            moving = (speed > 0.05) | (np.abs(rv[:, 0, 2]) > 0.05) | (np.abs(rv[:, :, :2]).max((1, 2)) > 0.05)
            robot_moving = (state.planar_speed[envs] > 0.15) | (np.abs(state.yaw_rate[envs]) > 0.3)
            pose_err = np.hypot(*(state.base_pos_w[envs, :2] - self.ref_pos[envs, 0, :2]).T)
            self.gait.standing[envs] = (cfg.stand_when_idle and not cfg.always_trot) & ~moving & ~robot_moving \
                & (pose_err < 0.05)
            self.gait.set_speed(speed, envs)
        self.gait.advance(t)
        stance = self.gait.stance()

        # lift-off bookkeeping, then footholds of swinging legs (every call)
        lift = self.was_stance & ~stance
        self.swing_start[lift] = kin.feet_w[lift]
        self.was_stance = stance.copy()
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
            self._solve_mpc(envs, state, kin, stance)
        self.calls += 1

        # ---- joint torques
        N = cfg.mpc.horizon
        k = np.clip(((t - self.t_solve) / cfg.mpc.dt + 1e-9).astype(int), 0, N - 1)
        f_now = self.forces[np.arange(B), k]  # (B, 4, 3)
        J = kin.jac_w  # (B, 4, 3, 3)
        Jt = np.swapaxes(J, -1, -2)
        tau_st = -(Jt @ f_now[..., None])[..., 0]
        p_d, v_d = swing_point(self.swing_start, self.footholds, prog, t_sw[:, None], cfg.swing.apex)
        f_sw = np.asarray(cfg.swing.kp) * (p_d - kin.feet_w) + np.asarray(cfg.swing.kd) * (v_d - kin.foot_vel_w)
        tau_sw = (Jt @ f_sw[..., None])[..., 0] + kin.nle.reshape(B, 4, 3)
        det = np.linalg.det(J)
        regular = np.abs(det) > 1e-12
        J_safe = np.where(regular[..., None, None], J, np.eye(3))
        dq_sw = np.linalg.solve(J_safe, (v_d - kin.foot_vel_base_w)[..., None])[..., 0] * regular[..., None]
        swing = ~stance[..., None]
        tau = np.where(swing, tau_sw, tau_st).reshape(B, 12)
        dq_des = np.where(swing, dq_sw, 0.0).reshape(B, 12)
        kd = np.where(swing, cfg.swing.joint_kd, 0.0) * np.ones((B, 4, 3))
        tau = np.clip(tau, -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)
        dq_des = np.clip(dq_des, -go2.VELOCITY_LIMIT, go2.VELOCITY_LIMIT)
        out_ok = np.isfinite(tau).all(1) & np.isfinite(dq_des).all(1)
        self.counters["controller_errors"][finite & ~out_ok] += 1
        return tau, dq_des, kd.reshape(B, 12), live & out_ok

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
        forces, _ = self.mpc.solve(x0, xref, r, yaw_ref, contacts, envs)
        self.forces[envs] = forces
        self.has_forces[envs] = True
        self.t_solve[envs] = state.time[envs]
        self.counters["mpc_solves"][envs] += 1
