"""Batched Go2 simulation in MuJoCo behind a Unitree-style motor command.

Contracts (also in docs/api.md):

``MotorCommand`` — per joint, arrays ``(B, 12)`` in :data:`smoothturn.go2.JOINT_NAMES` order:
``q`` [rad], ``dq`` [rad/s], ``kp`` [N·m/rad], ``kd`` [N·m·s/rad], ``tau`` [N·m]. At *every* physics
step the joint torque is ``kp (q - q_j) + kd (dq - dq_j) + tau``, clamped to the Go2 torque limits
(inside MuJoCo, through the joint's ``actfrcrange``).

``RobotState`` — what a controller may read after a control step, batch first ``(B, ...)``.

``Simulation`` — ``B`` envs stepped together through ``mujoco.rollout`` threads. Each env owns a
copy of the model so that friction and added mass can differ per env. ``step(cmd)`` holds the
command for ``config.decimation`` physics steps of ``config.dt``.
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass, fields

import mujoco
import mujoco.rollout
import numpy as np

from . import go2
from .geometry import quat_rotate, quat_rotate_inverse, yaw_to_quat

_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass
class MotorCommand:
    """Unitree low-level command for B robots; each field is ``(B, 12)``.

    Torque per joint and physics step: ``kp (q - q_j) + kd (dq - dq_j) + tau``, clamped to
    :data:`smoothturn.go2.TORQUE_LIMIT`.
    """

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray

    @classmethod
    def zeros(cls, num_envs: int) -> MotorCommand:
        z = np.zeros((num_envs, go2.NUM_JOINTS))
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    @classmethod
    def pd(cls, q: np.ndarray, kp: float, kd: float, tau: np.ndarray | None = None) -> MotorCommand:
        """Position targets ``q (B, 12)`` with scalar gains, zero target velocity."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        ones = np.ones_like(q)
        return cls(q, np.zeros_like(q), kp * ones, kd * ones, np.zeros_like(q) if tau is None else tau)

    @classmethod
    def stand(cls, num_envs: int, kp: float = go2.STAND_KP, kd: float = go2.STAND_KD) -> MotorCommand:
        """PD to the stand pose :data:`smoothturn.go2.DEFAULT_JOINT_POS` for ``num_envs`` robots, at
        the stand gains by default (what the `stand` controller, the evaluator's settle and the
        MPC's fallback hold)."""
        return cls.pd(np.tile(go2.DEFAULT_JOINT_POS, (num_envs, 1)), kp, kd)

    def as_arrays(self, num_envs: int) -> tuple[np.ndarray, ...]:
        """Fields broadcast to ``(num_envs, 12)`` float arrays; raises on a wrong shape."""
        out = []
        for f in fields(self):
            a = np.asarray(getattr(self, f.name), dtype=float)
            try:
                out.append(np.broadcast_to(a, (num_envs, go2.NUM_JOINTS)))
            except ValueError:
                raise ValueError(f"MotorCommand.{f.name} has shape {a.shape}, expected ({num_envs}, 12)") from None
        return tuple(out)

    def torque(self, joint_pos: np.ndarray, joint_vel: np.ndarray) -> np.ndarray:
        """``(B, 12)`` torque this command gives at the measured ``joint_pos``/``joint_vel``:
        ``kp (q - q_j) + kd (dq - dq_j) + tau``, clamped to the torque limits [N·m]. (The simulation
        applies the same law inside MuJoCo at every physics step; this is its one NumPy form.)"""
        return np.clip(self.kp * (self.q - joint_pos) + self.kd * (self.dq - joint_vel) + self.tau,
                       -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)

    def finite_mask(self) -> np.ndarray:
        """``(B,)`` True where every field of that env's command is finite."""
        return np.all([np.isfinite(np.asarray(getattr(self, f.name), dtype=float)).reshape(-1, go2.NUM_JOINTS).all(1)
                       for f in fields(self)], axis=0)


@dataclass
class RobotState:
    """State of B robots after a control step (ground truth unless a noise layer is applied).

    Shapes and frames: ``time (B,)`` s; ``base_pos_w (B,3)`` m; ``base_quat_w (B,4)`` (w, x, y, z);
    ``base_lin_vel_w (B,3)`` and ``base_lin_vel_b (B,3)`` m/s; ``base_ang_vel_b (B,3)`` rad/s (gyro);
    ``projected_gravity_b (B,3)`` unit gravity direction in the base frame (``(0,0,-1)`` upright);
    ``joint_pos (B,12)`` rad (as the encoders read, including any randomized offset);
    ``joint_vel (B,12)`` rad/s; ``foot_contact (B,4)`` bool and ``foot_force (B,4)`` N (FL, FR, RL, RR);
    ``fallen (B,)`` non-foot ground contact or tilt past the limit; ``diverged (B,)`` non-finite or
    reset-by-MuJoCo physics (that env is frozen until reset).
    """

    time: np.ndarray
    base_pos_w: np.ndarray
    base_quat_w: np.ndarray
    base_lin_vel_w: np.ndarray
    base_lin_vel_b: np.ndarray
    base_ang_vel_b: np.ndarray
    projected_gravity_b: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    foot_contact: np.ndarray
    foot_force: np.ndarray
    fallen: np.ndarray
    diverged: np.ndarray

    @property
    def num_envs(self) -> int:
        return self.time.shape[0]

    @property
    def yaw(self) -> np.ndarray:
        """Heading ``(B,)`` rad of the base x axis in the world."""
        w, x, y, z = self.base_quat_w.T
        return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    @property
    def pose_w(self) -> np.ndarray:
        """Planar pose ``(B, 3)``: x, y [m], yaw [rad]."""
        return np.column_stack([self.base_pos_w[:, 0], self.base_pos_w[:, 1], self.yaw])

    @property
    def planar_speed(self) -> np.ndarray:
        """``(B,)`` m/s, norm of the world-frame horizontal base velocity."""
        return np.linalg.norm(self.base_lin_vel_w[:, :2], axis=1)

    @property
    def yaw_rate(self) -> np.ndarray:
        """``(B,)`` rad/s, world-frame yaw rate."""
        return quat_rotate(self.base_quat_w, self.base_ang_vel_b)[:, 2]

    def select(self, idx) -> RobotState:
        """The state of a subset of envs (index or mask), still batch first."""
        return RobotState(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})


@dataclass(frozen=True)
class SimConfig:
    """Physics settings shared by every controller in a comparison."""

    dt: float = 0.005  #: physics step [s]
    decimation: int = 4  #: physics steps per control step (50 Hz control at the defaults)
    integrator: str = "implicitfast"  #: euler | implicit | implicitfast | rk4
    cone: str = "pyramidal"  #: pyramidal | elliptic
    nthread: int = 0  #: rollout threads; 0 = all cores
    tilt_limit: float = 1.0  #: fall when the base tilts more than this [rad] (~57°)
    ground_clearance: float = 0.02  #: fall when a trunk corner or knee is below this height [m]
    contact_threshold: float = 1.0  #: foot in contact above this normal force [N]

    @property
    def control_dt(self) -> float:
        return self.dt * self.decimation


@dataclass(frozen=True)
class Randomization:
    """Per-env randomization ranges, drawn at reset from a seeded generator.

    Defaults are none. ``training()`` gives ABS-like ranges, ``evaluation()`` the mild noise the
    comparison uses (documented in docs/api.md).
    """

    friction: tuple[float, float] = (1.0, 1.0)  #: floor/foot sliding friction, uniform
    added_mass: tuple[float, float] = (0.0, 0.0)  #: kg added to the trunk, uniform
    joint_offset: float = 0.0  #: encoder bias, uniform in ±value [rad]
    init_xy: float = 0.0  #: initial position noise, uniform in ±value [m]
    init_yaw: float = 0.0  #: initial yaw noise, uniform in ±value [rad]
    init_lin_vel: float = 0.0  #: initial base velocity noise (x, y), uniform ±value [m/s]
    init_ang_vel: float = 0.0  #: initial base angular velocity noise, uniform ±value [rad/s]
    init_joint_scale: tuple[float, float] = (1.0, 1.0)  #: joint positions × U(lo, hi)

    @classmethod
    def training(cls) -> Randomization:
        return cls(friction=(0.4, 1.25), added_mass=(-1.0, 1.5), joint_offset=0.05, init_xy=0.5,
                   init_yaw=np.pi, init_lin_vel=0.5, init_ang_vel=0.5, init_joint_scale=(0.8, 1.2))

    @classmethod
    def evaluation(cls) -> Randomization:
        return cls(friction=(0.6, 1.0), added_mass=(0.0, 0.0), joint_offset=0.0, init_xy=0.05,
                   init_yaw=0.05, init_lin_vel=0.1, init_ang_vel=0.1, init_joint_scale=(0.95, 1.05))


class Simulation:
    """``num_envs`` Go2 robots stepped in parallel by ``mujoco.rollout``.

    >>> sim = Simulation(4, seed=0)
    >>> state = sim.reset()
    >>> state = sim.step(MotorCommand.stand(4))
    """

    def __init__(self, num_envs: int, config: SimConfig = SimConfig(),
                 randomization: Randomization = Randomization(), seed: int = 0):
        if num_envs < 1:
            raise ValueError("num_envs must be >= 1")
        self.num_envs = num_envs
        self.config = config
        self.randomization = randomization
        self._rng = np.random.default_rng(seed)
        base = copy.copy(go2.build_mj_model())
        base.opt.timestep = config.dt
        base.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{config.integrator.upper()}")
        base.opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{config.cone.upper()}")
        self.model = base
        self.models = [copy.copy(base) for _ in range(num_envs)]
        self._trunk_id = base.body("base").id
        self._trunk_mass = float(base.body_mass[self._trunk_id])
        self._floor_id = base.geom("floor").id
        self._foot_geom_ids = [base.geom(n).id for n in go2.FOOT_NAMES]
        nthread = config.nthread or os.cpu_count() or 1
        self.nthread = min(nthread, num_envs)
        self._datas = [mujoco.MjData(base) for _ in range(self.nthread)]
        self._runner = mujoco.rollout.Rollout(nthread=self.nthread) if self.nthread > 1 else None
        self.nstate = mujoco.mj_stateSize(base, _STATE_SPEC)
        self.state = np.zeros((num_envs, self.nstate))
        self.sensordata = np.zeros((num_envs, base.nsensordata))
        self._out_state = np.zeros((num_envs, config.decimation, self.nstate))
        self._out_sens = np.zeros((num_envs, config.decimation, base.nsensordata))
        self._ctrl = np.zeros((num_envs, config.decimation, base.nu))
        self.kp = np.full((num_envs, go2.NUM_JOINTS), go2.PD_KP)
        self.kd = np.full((num_envs, go2.NUM_JOINTS), go2.PD_KD)
        self.joint_offset = np.zeros((num_envs, go2.NUM_JOINTS))
        self.friction = np.ones(num_envs)
        self.added_mass = np.zeros(num_envs)
        self.diverged = np.zeros(num_envs, dtype=bool)
        #: envs reset since the last step (their rollout outputs are of the episode before)
        self._fresh = np.ones(num_envs, dtype=bool)
        self._last_ctrl = np.zeros((num_envs, base.nu))
        self._fall_site_z = slice(4, base.nsensordata)
        for i in range(num_envs):
            self._set_gains(i)
        self.reset()

    # ------------------------------------------------------------------ reset
    def reset(self, env_ids=None, start_poses_w: np.ndarray | None = None,
              seeds: np.ndarray | None = None) -> RobotState:
        """Reset ``env_ids`` (default all) to the standing pose at ``start_poses_w (E,3)`` plus noise.

        Randomization for env ``env_ids[j]`` is drawn from ``np.random.default_rng(seeds[j])``
        when ``seeds`` is given (so an episode depends on its seed alone), otherwise from the
        simulation's own generator (seeded at construction). Returns the state of all envs.
        """
        ids = np.arange(self.num_envs) if env_ids is None else np.atleast_1d(np.asarray(env_ids, dtype=int))
        if start_poses_w is None:
            start_poses_w = np.zeros((len(ids), 3))
        start_poses_w = np.asarray(start_poses_w, dtype=float).reshape(len(ids), 3)
        r = self.randomization
        m = self.model
        for j, i in enumerate(ids):
            rng = self._rng if seeds is None else np.random.default_rng(seeds[j])
            u = rng.uniform(-1.0, 1.0, size=40)  # fixed number of draws per env → reproducible layout
            fric = r.friction[0] + (r.friction[1] - r.friction[0]) * (u[0] + 1) / 2
            mass = r.added_mass[0] + (r.added_mass[1] - r.added_mass[0]) * (u[1] + 1) / 2
            self.joint_offset[i] = r.joint_offset * u[2:14]
            scale = r.init_joint_scale[0] + (r.init_joint_scale[1] - r.init_joint_scale[0]) * (u[14:26] + 1) / 2
            x0, y0, yaw0 = start_poses_w[j]
            yaw = yaw0 + r.init_yaw * u[26]
            qpos = go2.standing_qpos()
            qpos[0] = x0 + r.init_xy * u[27]
            qpos[1] = y0 + r.init_xy * u[28]
            qpos[3:7] = yaw_to_quat(np.array([yaw]))[0]
            lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
            qpos[7:] = np.clip(go2.DEFAULT_JOINT_POS * scale, lo, hi)
            qvel = np.zeros(m.nv)
            c, s = np.cos(yaw), np.sin(yaw)
            vx_b, vy_b = r.init_lin_vel * u[29], r.init_lin_vel * u[30]
            qvel[0:2] = [c * vx_b - s * vy_b, s * vx_b + c * vy_b]
            qvel[3:6] = r.init_ang_vel * u[31:34]
            self._set_env_params(int(i), fric, mass)
            self.state[i] = self._make_state(qpos, qvel)
            self.diverged[i] = False
            self._fresh[i] = True
        self._refresh_sensors(ids)
        return self.get_state()

    def _make_state(self, qpos, qvel) -> np.ndarray:
        d = self._datas[0]
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        st = np.empty(self.nstate)
        mujoco.mj_getState(self.model, d, st, _STATE_SPEC)
        return st

    def _set_env_params(self, i: int, friction: float, added_mass: float) -> None:
        mi = self.models[i]
        self.friction[i] = friction
        self.added_mass[i] = added_mass
        mi.geom_friction[self._floor_id, 0] = friction
        for g in self._foot_geom_ids:
            mi.geom_friction[g, 0] = friction
        mi.body_mass[self._trunk_id] = self._trunk_mass + added_mass
        mi.body_inertia[self._trunk_id] = self.model.body_inertia[self._trunk_id] * (
            (self._trunk_mass + added_mass) / self._trunk_mass)

    def _set_gains(self, i: int) -> None:
        self.models[i].actuator_biasprm[:, 1] = -self.kp[i]
        self.models[i].actuator_biasprm[:, 2] = -self.kd[i]

    def _refresh_sensors(self, ids) -> None:
        """Sensor values of freshly reset envs (forward kinematics only, no time advance)."""
        d = self._datas[0]
        for i in ids:
            mujoco.mj_setState(self.models[i], d, self.state[i], _STATE_SPEC)
            mujoco.mj_forward(self.models[i], d)
            self.sensordata[i] = d.sensordata

    # ------------------------------------------------------------------- step
    def step(self, cmd: MotorCommand, hold_steps: np.ndarray | None = None) -> RobotState:
        """Apply ``cmd`` for ``decimation`` physics steps to every env; return the new state.

        Diverged envs are not stepped (their state stays frozen) until they are reset. A command
        with non-finite entries raises ``ValueError`` naming the envs: callers decide what a bad
        command means (the evaluation fails that episode). ``hold_steps`` ``(B,)`` in
        ``[0, decimation]``: env ``b``'s previous command stays on its motors for the first
        ``hold_steps[b]`` physics steps (actuation latency; an env reset since its last step has
        no previous command and takes ``cmd`` at once).
        """
        B = self.num_envs
        q, dq, kp, kd, tau = cmd.as_arrays(B)
        bad = ~np.isfinite(np.stack([q, dq, kp, kd, tau])).all(axis=(0, 2))
        if bad.any():
            raise ValueError(f"non-finite MotorCommand for envs {np.flatnonzero(bad).tolist()}")
        changed = np.flatnonzero(np.any((kp != self.kp) | (kd != self.kd), axis=1))
        if changed.size:
            self.kp[changed] = kp[changed]
            self.kd[changed] = kd[changed]
            for i in changed:
                self._set_gains(int(i))
        ctrl = kp * (q - self.joint_offset) + kd * dq + tau
        self._ctrl[:] = ctrl[:, None, :]
        if hold_steps is not None:
            hold = np.where(self._fresh, 0, np.asarray(hold_steps, dtype=int))
            if hold.shape != (B,) or hold.min() < 0 or hold.max() > self.config.decimation:
                raise ValueError(f"hold_steps must be (B,) ints in [0, {self.config.decimation}]")
            held = np.arange(self.config.decimation)[None, :] < hold[:, None]
            self._ctrl[held] = np.broadcast_to(self._last_ctrl[:, None, :], self._ctrl.shape)[held]
        self._last_ctrl = ctrl
        self._fresh[:] = False
        t_expected = self.state[:, 0] + self.config.decimation * self.config.dt
        self._rollout()
        new_state = self._out_state[:, -1]
        new_sens = self._out_sens[:, -1]
        # MuJoCo resets a diverging mjData (time back to 0); a NaN can also slip through.
        bad = ~np.isfinite(new_state).all(1) | (np.abs(new_state[:, 0] - t_expected) > 1e-6)
        bad |= self.diverged
        self.diverged |= bad
        ok = ~self.diverged
        self.state[ok] = new_state[ok]
        self.sensordata[ok] = new_sens[ok]
        return self.get_state()

    def _rollout(self) -> None:
        kwargs = dict(control_spec=mujoco.mjtState.mjSTATE_CTRL, skip_checks=True, nstep=self.config.decimation,
                      state=self._out_state, sensordata=self._out_sens)
        if self._runner is not None:
            self._runner.rollout(self.models, self._datas, self.state, self._ctrl, **kwargs)
        else:
            mujoco.rollout.rollout(self.models, self._datas[0], self.state, self._ctrl, **kwargs)

    # ---------------------------------------------------------------- readout
    def get_state(self) -> RobotState:
        """Current :class:`RobotState` of all envs (computed from the physics state, vectorized)."""
        return self._state_from(self.state, self.sensordata)

    def delayed_state(self, steps: np.ndarray) -> RobotState:
        """The state of ``steps[b]`` ``(B,)`` physics steps ago, ``0 <= steps < decimation`` (sensing
        latency within the last :meth:`step`). Envs reset or diverged since then read their current state."""
        steps = np.asarray(steps, dtype=int)
        g = self.config.decimation
        if steps.shape != (self.num_envs,) or steps.min() < 0 or steps.max() >= g:
            raise ValueError(f"steps must be (B,) ints in [0, {g - 1}]")
        steps = np.where(self._fresh | self.diverged, 0, steps)
        rows = np.arange(self.num_envs)
        state = np.where((steps == 0)[:, None], self.state, self._out_state[rows, g - 1 - steps])
        sens = np.where((steps == 0)[:, None], self.sensordata, self._out_sens[rows, g - 1 - steps])
        return self._state_from(state, sens)

    def set_motor_strength(self, env_ids, strength) -> None:
        """Joint torque limits of ``env_ids`` × ``strength`` (the PD gains and feedforward are the caller's)."""
        ids = np.atleast_1d(env_ids)
        limits = np.column_stack([-go2.TORQUE_LIMIT, go2.TORQUE_LIMIT])
        for i, s in zip(ids, np.broadcast_to(strength, ids.shape), strict=True):
            self.models[int(i)].jnt_actfrcrange[1:] = limits * s

    def _state_from(self, s: np.ndarray, sensordata: np.ndarray) -> RobotState:
        nq = self.model.nq
        qpos = s[:, 1:1 + nq]
        qvel = s[:, 1 + nq:1 + nq + self.model.nv]
        quat = qpos[:, 3:7]
        with np.errstate(invalid="ignore"):
            quat = quat / np.linalg.norm(quat, axis=1, keepdims=True).clip(1e-9)
        lin_w = qvel[:, 0:3]
        ang_b = qvel[:, 3:6]
        grav_b = quat_rotate_inverse(quat, np.broadcast_to([0.0, 0.0, -1.0], lin_w.shape))
        force = sensordata[:, :4]
        site_z = sensordata[:, self._fall_site_z].reshape(self.num_envs, -1, 3)[:, :, 2]
        tilt_exceeded = grav_b[:, 2] > -np.cos(self.config.tilt_limit)
        fallen = tilt_exceeded | (site_z < self.config.ground_clearance).any(1)
        return RobotState(
            time=s[:, 0].copy(),
            base_pos_w=qpos[:, 0:3].copy(),
            base_quat_w=quat,
            base_lin_vel_w=lin_w.copy(),
            base_lin_vel_b=quat_rotate_inverse(quat, lin_w),
            base_ang_vel_b=ang_b.copy(),
            projected_gravity_b=grav_b,
            joint_pos=qpos[:, 7:] + self.joint_offset,
            joint_vel=qvel[:, 6:].copy(),
            foot_contact=force > self.config.contact_threshold,
            foot_force=force.copy(),
            fallen=fallen | self.diverged,
            diverged=self.diverged.copy(),
        )
