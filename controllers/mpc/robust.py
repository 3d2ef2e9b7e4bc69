"""What makes the convex MPC hold a robot that is not the nominal one: the switches of :class:`RobustConfig`.

Each is off by default (the shipped MPC) and can be switched on alone:

* **delay compensation** (``latency_s`` > 0): the controller acts on the state predicted
  ``latency_s`` ahead (:func:`predict_state`): the clock advanced, so the gait schedule, the
  reference and the swing trajectories are those of the moment the command takes effect, and the
  joints moved on at their measured velocities; with ``reference_scale`` < 1 the reference is
  slower (:func:`robust_planner`): at 20 ms the shipped limits leave no margin. Solving the MPC more
  often helps as much (``MPCControllerConfig.mpc_every`` 2, every 10 ms: on 150zigzag at 20 ms, 8
  episodes, 4 fell at the shipped 25 ms and none at 10 ms, reference × 0.83 in both);
* **latency estimate** (``latency_estimate``): :class:`LatencyEstimator` times each lift-off from the
  command to the first state that reads the foot unloaded; the median lag less the robot's own (one
  control step) is each env's latency, added to ``latency_s`` in the prediction above. Until
  ``min_count`` lift-offs are timed (about 0.65 s) the robot is not compensated, so every env starts on
  a cautious reference: planar speed × yaw rate at most ``latency_turn_speed_product`` and the speed,
  acceleration and jerk limits × ``latency_reference_scale`` (at 20 ms a robot that ran the shipped
  reference until measured fell near 1 s). An env measured at ``latency_turn_from`` or more keeps it;
  one measured below replans on the shipped reference (the bound alone costs 19 % on 150zigzag without
  latency, the cautious start up to 0.1 s);
* **disturbance observer** (``observer``): :class:`DisturbanceObserver` low-passes the gap between
  the measured trunk accelerations (linear and angular, world frame) and the SRB model's under the
  forces sent; the MPC's dynamics carry the estimate as a constant acceleration
  (:func:`.srb.condense_blocks` ``disturbance``). A payload shows up as a downward acceleration and
  its CoM offset as an angular one; weak motors as forces that fall short;
* **mass estimate** (``mass_estimate``): :class:`MassEstimator` weighs the robot with its foot
  force sensors (the vertical momentum balance, low-passed over gait cycles); the MPC plans for the
  model's mass and the forces sent are scaled by the estimated mass over it (exact for a load that
  scales mass and inertia alike, as the evaluation's payload does on the trunk), their bounds
  scaled down to match;
* **torque-limit-aware force bounds** (``torque_bounds``): every stance foot-step's force ``f``
  satisfies ``|J_legᵀ f| ≤ s τ_max`` (:func:`torque_rows`, J the leg's current world-aligned
  Jacobian, ``s = motor_strength`` the motors' known strength); with ``s`` ≠ 1 the commands are
  divided by ``s`` (the motors deliver ``s`` × the command: the evaluation's ``motor`` axis), with or
  without the bounds;
* **motor-strength estimate** (``strength_estimate``): :class:`StrengthEstimator` compares the feet's
  measured normal forces with the stance forces sent (the motors deliver ``s`` × the command, so the
  ratio of the two, low-passed, is ``s``); the commands are divided by the estimate and the torque
  bounds use it, as if ``s`` were told;
* **swing tracking in the motors** (``swing_joint_kp`` > 0): a swing leg's feedback moves from the
  Cartesian PD in the torque command, computed on the state the controller read, to the motors' own
  joint PD (target ``q + J⁻¹ (p_d − p)``, stiffness ``swing_joint_kp``), which acts on the joints'
  present state at every physics step. A sensing-to-actuation latency then delays only the swing's
  target, not its feedback loop; the legs' gravity and Coriolis terms stay in the torque;
* **friction-aware cone** (``friction_mu`` > 0): the MPC's pyramid uses this conservative μ, and the
  reference planner's acceleration, jerk and speed × yaw-rate limits shrink with it
  (:func:`robust_planner`), so that the reference asks for no more than the floor can give;
* **friction estimate** (``friction_estimate``): :class:`SlipDetector` watches the stance feet's
  speed. Each env's pyramid μ starts cautious (``friction_mu_start``) and climbs to the nominal
  until the feet first slide; while they slide it drops toward ``friction_slip_margin`` × the force
  ratio they slid at (not below ``friction_mu_min``), and after a slide it recovers only slowly.
  The reference is left as planned: the robot then accelerates as the floor allows, and the planner
  replans when it falls behind.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from smoothturn import go2
from smoothturn.geometry import cross
from smoothturn.planners import PlannerConfig
from smoothturn.sim import RobotState

from .srb import GRAVITY


@dataclass(frozen=True)
class RobustConfig:
    """The MPC's robustness switches (all off: the shipped MPC); see the module docstring."""

    #: delay compensation: the sensing-to-actuation latency the state is predicted over [s] (0: off)
    latency_s: float = 0.0
    #: the reference planner's speed, acceleration and jerk limits × this (the shipped MPC at 3 m/s has
    #: no margin left for a 20-ms latency)
    reference_scale: float = 1.0
    observer: bool = False  #: disturbance observer on the trunk's linear and angular accelerations
    observer_time_constant: float = 0.25  #: its low-pass time constant [s]
    #: bounds on the estimate: linear [m/s²] and angular [rad/s²] (a push is an impulse, not a load)
    observer_max_acc: tuple = (3.0, 30.0)
    #: online mass estimate from the feet's force sensors (:class:`MassEstimator`): the QP's forces
    #: scaled by the estimated mass over the model's (a payload needs more force for every acceleration)
    mass_estimate: bool = False
    mass_time_constant: float = 0.5  #: its low-pass time constant [s]
    torque_bounds: bool = False  #: stance forces bounded by the motors' torque limits through J_legᵀ
    #: the motors' strength s the controller knows (the ``motor`` axis scales the delivered torque and
    #: PD gains): commands divided by s, and the torque bounds ``s τ_max``
    motor_strength: float = 1.0
    #: online estimate of the motors' strength from the feet's force sensors (:class:`StrengthEstimator`),
    #: on top of ``motor_strength``
    strength_estimate: bool = False
    strength_time_constant: float = 0.3  #: its low-pass time constant [s]
    #: it reads only while the robot is slower than this [m/s] (a fast trot's leg dynamics bias the ratio)
    strength_max_speed: float = 1.0
    #: friction-aware cone: the conservative μ of the MPC's pyramid (0: ``MPCConfig.mu``), the
    #: planner's limits scaled with it
    friction_mu: float = 0.0
    #: friction estimate: each env's pyramid μ lowered while its stance feet slide (:class:`SlipDetector`)
    friction_estimate: bool = False
    #: a slide: the stance feet's mean speed, low-passed over ``slip_time_constant``, above this [m/s]
    slip_speed: float = 1.0
    slip_time_constant: float = 0.05  #: [s]
    friction_mu_min: float = 0.22  #: the lowest μ the estimate goes to
    #: a slide at a force ratio r (tangential ÷ normal of the forces sent) bounds the floor's μ below r:
    #: the estimate falls toward this × r
    friction_slip_margin: float = 0.8
    friction_drop_rate: float = 10.0  #: how fast μ falls while sliding [1/s]
    friction_recover_rate: float = 0.02  #: how fast it returns to the nominal μ while gripping, after a slide [1/s]
    #: the μ an episode starts from (0: the nominal): a robot on an unknown floor starts cautious and
    #: climbs to the nominal μ at ``friction_probe_rate`` until its feet first slide
    friction_mu_start: float = 0.3
    friction_probe_rate: float = 0.4  #: [1/s]
    #: swing legs tracked by the motors' joint PD at this stiffness [N·m/rad] instead of the Cartesian PD
    #: in the torque command (0: off); the damping is ``SwingConfig.joint_kd``
    swing_joint_kp: float = 0.0
    #: latency estimate (:class:`LatencyEstimator`): the state is predicted over ``latency_s`` plus each
    #: env's measured sensing-to-actuation latency; each env starts on the cautious reference (planar speed
    #: × yaw rate at most ``latency_turn_speed_product`` [m·rad/s²], speed, acceleration and jerk limits ×
    #: ``latency_reference_scale``) and keeps it if measured at ``latency_turn_from`` [s] or more
    latency_estimate: bool = False
    latency_turn_from: float = 0.0075
    latency_turn_speed_product: float = 3.0
    latency_reference_scale: float = 1.0

    def __post_init__(self):
        if not (self.latency_s >= 0 and math.isfinite(self.latency_s)):
            raise ValueError(f"RobustConfig.latency_s must be finite and >= 0, got {self.latency_s!r}")
        if not self.motor_strength > 0:
            raise ValueError(f"RobustConfig.motor_strength must be > 0, got {self.motor_strength!r}")
        for name in ("reference_scale", "latency_reference_scale"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"RobustConfig.{name} must be in (0, 1], got {getattr(self, name)!r}")
        if not self.friction_mu >= 0:
            raise ValueError(f"RobustConfig.friction_mu must be >= 0, got {self.friction_mu!r}")
        if not (self.latency_turn_from >= 0 and math.isfinite(self.latency_turn_from)):
            raise ValueError(f"RobustConfig.latency_turn_from must be finite and >= 0, got {self.latency_turn_from!r}")
        if not self.latency_turn_speed_product > 0:
            raise ValueError("RobustConfig.latency_turn_speed_product must be > 0, "
                             f"got {self.latency_turn_speed_product!r}")
        if not (self.swing_joint_kp >= 0 and math.isfinite(self.swing_joint_kp)):
            raise ValueError(f"RobustConfig.swing_joint_kp must be finite and >= 0, got {self.swing_joint_kp!r}")
        for name in ("strength_time_constant", "slip_time_constant", "friction_mu_min", "friction_drop_rate"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"RobustConfig.{name} must be finite and > 0, got {v!r}")
        if not 0 < self.friction_slip_margin <= 1:
            raise ValueError(f"RobustConfig.friction_slip_margin must be in (0, 1], got {self.friction_slip_margin!r}")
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


def predict_state(state: RobotState, ahead) -> RobotState:
    """``state`` as the controller takes it ``ahead`` seconds on (a float or one per env; delay
    compensation): the clock advanced and the joints moved on at their measured velocities; the
    trunk's state as measured.

    The joints carry the legs' fast loops (swing tracking, touch-down) and the schedule the clock;
    the trunk is left as read: moving it on too, at its measured velocities or by the SRB model
    under the forces sent, made the falls more frequent on 90ccw under 20 ms (3 of 4 episodes
    against none, reference scaled 0.83; the model's roll rate 20 ms on missed the measured by ~2.5×
    more than holding it did: the MPC's inertia is deliberately small).
    """
    a = np.broadcast_to(np.asarray(ahead, dtype=float), state.time.shape)
    return replace(state, time=state.time + a, joint_pos=state.joint_pos + state.joint_vel * a[:, None])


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


class MassEstimator:
    """The mass of B robots from their feet's normal forces: ``Σ F_z = m (g + a_z)`` low-passed.

    :meth:`update` every control step with the measured foot forces and the trunk's vertical velocity
    (its change gives ``a_z``; the legs' own vertical motion averages out over a gait cycle). ``scale
    (B,)``: the estimate over ``nominal``, clipped to ``SCALE_RANGE``; 1 until the first update.
    """

    SCALE_RANGE = (0.7, 1.6)

    def __init__(self, nominal: float, tau: float):
        self.nominal = float(nominal)
        self.tau = float(tau)
        self.resize(1)

    def resize(self, B: int) -> None:
        self.force = np.full(B, self.nominal * GRAVITY)  # low-passed Σ F_z [N]
        self.accel = np.full(B, GRAVITY)  # low-passed g + a_z [m/s²]
        self.last_vz = np.zeros(B)
        self.last_time = np.zeros(B)
        self.primed = np.zeros(B, dtype=bool)

    def reset(self, ids) -> None:
        self.force[ids] = self.nominal * GRAVITY
        self.accel[ids] = GRAVITY
        self.primed[ids] = False

    @property
    def scale(self) -> np.ndarray:
        return np.clip(self.force / (self.nominal * np.maximum(self.accel, 1.0)), *self.SCALE_RANGE)

    def update(self, time: np.ndarray, foot_force: np.ndarray, vz: np.ndarray) -> None:
        dt = time - self.last_time
        ready = self.primed & (dt > 1e-9)
        gain = np.where(ready, np.minimum(dt / self.tau, 1.0), 0.0)
        a = GRAVITY + (vz - self.last_vz) / np.where(ready, dt, 1.0)
        self.force += gain * (foot_force.sum(1) - self.force)
        self.accel += gain * (a - self.accel)
        self.last_vz, self.last_time = vz.copy(), time.copy()
        self.primed[:] = True


class LatencyEstimator:
    """Each of B robots' sensing-to-actuation latency, timed at its feet's lift-offs.

    :meth:`update` every control step with the time of the state read, its feet's measured normal
    forces and the legs this step's command sends into swing: a lift-off whose foot the state reads
    loaded (above ``LOADED`` N) is timed until a later state reads it unloaded (below ``UNLOADED``
    N). The lag holds the latency (the command reaches the motors late, and its effect is read late)
    plus the legs' own lag, ``NOMINAL_LAG`` on the robot without latency (one control step).
    ``estimate (B,)`` [s]: the median of the last ``window`` lags less that, in whole control steps,
    clipped to [0, ``MAX_LATENCY``]; 0 until ``min_count`` lift-offs are timed. Under a latency single
    lags spread widely (from 5 to 40 ms at 20 ms: a foot also unloads before its lift-off takes effect,
    or stays loaded past it); their median reads the evaluation's 20 ms as 20–30 ms after 1.5 s.
    """

    LOADED, UNLOADED = 30.0, 5.0
    NOMINAL_LAG = 0.005
    MAX_LATENCY = 0.04

    def __init__(self, window: int = 32, min_count: int = 8):
        self.window, self.min_count = int(window), int(min_count)
        self.resize(1)

    def resize(self, B: int) -> None:
        self.lags = np.full((B, self.window), np.nan)  # ring of the last lags [s]
        self.count = np.zeros(B, dtype=int)
        self.t_cmd = np.full((B, 4), np.nan)  # when the pending lift-off was commanded (nan: none)
        self.estimate = np.zeros(B)

    @property
    def measured(self) -> np.ndarray:
        """``(B,)``: the estimate holds ``min_count`` lift-offs."""
        return self.count >= self.min_count

    def reset(self, ids) -> None:
        self.lags[ids] = np.nan
        self.count[ids] = 0
        self.t_cmd[ids] = np.nan
        self.estimate[ids] = 0.0

    def update(self, time: np.ndarray, lifted: np.ndarray, foot_force: np.ndarray) -> None:
        """``time (B,)`` of the state read now, its feet's normal forces ``(B, 4)``; ``lifted (B, 4)``: the
        legs this step's command sends into swing."""
        lag = time[:, None] - self.t_cmd
        done = np.isfinite(lag) & (foot_force < self.UNLOADED)
        self.t_cmd[done | (lag > 2 * self.MAX_LATENCY)] = np.nan
        for b, leg in zip(*np.nonzero(done), strict=True):
            self.lags[b, self.count[b] % self.window] = lag[b, leg]
            self.count[b] += 1
        start = lifted & (foot_force > self.LOADED)
        self.t_cmd = np.where(start, time[:, None], self.t_cmd)
        ready = self.measured
        if ready.any():
            med = np.nanmedian(self.lags[ready], axis=1)
            step = self.NOMINAL_LAG  # in whole control steps: the lags are, and a jittering estimate jitters the clock
            self.estimate[ready] = np.clip(np.round((med - self.NOMINAL_LAG) / step) * step, 0.0, self.MAX_LATENCY)


class StrengthEstimator:
    """The motors' strength ``s`` of B robots: the feet's measured normal forces over the stance forces sent.

    The motors deliver ``s`` × the commanded torque, so a stance leg commanded ``−J_legᵀ f`` pushes the
    ground with about ``s f``. :meth:`update` every control step with the vertical forces that were sent
    on the last step ``f_z (B, 4)`` (after the division by the strength then in use; the controller passes
    0 for feet in their touch-down's impact, the first 30 % of a stance, and for a robot faster than
    ``RobustConfig.strength_max_speed``, whose leg dynamics bias the ratio) and the normal forces
    measured now; it reads only steps where the feet in contact are exactly the feet passed a force,
    and low-passes both sums (time constant ``tau``). ``scale (B,)``: their ratio, clipped to
    ``SCALE_RANGE``; 1 until the commanded force has built up.
    """

    SCALE_RANGE = (0.5, 1.25)
    #: the low-passed commanded force [N] below which the ratio is not trusted (the robot is not standing)
    MIN_FORCE = 20.0

    def __init__(self, tau: float):
        self.tau = float(tau)
        self.resize(1)

    def resize(self, B: int) -> None:
        self.sent = np.zeros(B)  # low-passed Σ f_z sent [N]
        self.measured = np.zeros(B)  # low-passed Σ F_z measured on the same feet [N]
        self.last_time = np.zeros(B)
        self.primed = np.zeros(B, dtype=bool)

    def reset(self, ids) -> None:
        self.sent[ids] = 0.0
        self.measured[ids] = 0.0
        self.primed[ids] = False

    @property
    def scale(self) -> np.ndarray:
        ratio = self.measured / np.maximum(self.sent, 1e-9)
        return np.where(self.sent > self.MIN_FORCE, np.clip(ratio, *self.SCALE_RANGE), 1.0)

    def update(self, time: np.ndarray, sent_fz: np.ndarray, foot_force: np.ndarray) -> None:
        dt = time - self.last_time
        ready = self.primed & (dt > 1e-9)
        gain = np.where(ready, np.minimum(dt / self.tau, 1.0), 0.0)
        both = (sent_fz > 0) & (foot_force > 0)
        # read only when the feet on the ground are exactly those sent a force: a commanded foot in the air
        # (or an uncommanded one touching) shifts the load onto (off) the others
        agree = ((sent_fz > 0) == (foot_force > 0)).all(1) & both.any(1)
        gain = np.where(agree, gain, 0.0)
        self.sent += gain * (np.where(both, sent_fz, 0.0).sum(1) - self.sent)
        self.measured += gain * (np.where(both, foot_force, 0.0).sum(1) - self.measured)
        self.last_time = time.copy()
        self.primed[:] = True


class SlipDetector:
    """Each of B robots' friction coefficient, lowered while its stance feet slide.

    :meth:`update` every control step with the feet's horizontal speeds ``(B, 4)`` [m/s], which feet are in
    settled stance ``(B, 4)`` (scheduled on the ground, past the touch-down, loaded) and the force ratio
    ``(B, 4)`` (``(|f_x| + |f_y|) / f_z``, the diamond's) of the forces they were sent: their mean speed is
    low-passed (``slip_time_constant``); above ``slip_speed`` the env's ``mu`` falls at
    ``friction_drop_rate`` per second toward ``friction_slip_margin`` × their mean ratio (a floor that slides
    at ratio r has μ < r), not below ``friction_mu_min``. Otherwise it climbs to ``mu_nominal``: from
    ``friction_mu_start`` at ``friction_probe_rate`` until the first slide, at ``friction_recover_rate``
    after. A push's one slide, at the large ratio of the recovery, lowers μ by little; a slippery floor's
    slides recur, each at a lower ratio, until μ is the floor's.
    A foot that grips moves only by its sphere's roll; a trot at 3 m/s on the nominal floors stays below
    1 m/s, on 0.4 × friction the feet slide at 2–4 m/s.
    """

    def __init__(self, mu_nominal: float, cfg: RobustConfig):
        self.mu_nominal = float(mu_nominal)
        self.cfg = cfg
        self.mu_start = min(cfg.friction_mu_start, self.mu_nominal) if cfg.friction_mu_start > 0 else self.mu_nominal
        self.resize(1)

    def resize(self, B: int) -> None:
        self.mu = np.full(B, self.mu_start)
        self.speed = np.zeros(B)  # low-passed mean stance-foot speed [m/s]
        self.slid = np.zeros(B, dtype=bool)  # a slide seen since the reset
        self.last_time = np.zeros(B)
        self.primed = np.zeros(B, dtype=bool)

    def reset(self, ids) -> None:
        self.mu[ids] = self.mu_start
        self.speed[ids] = 0.0
        self.slid[ids] = False
        self.primed[ids] = False

    def update(self, time: np.ndarray, foot_speed: np.ndarray, settled: np.ndarray, ratio: np.ndarray) -> None:
        c = self.cfg
        dt = np.where(self.primed, np.maximum(time - self.last_time, 0.0), 0.0)
        n = settled.sum(1)
        mean = np.where(settled, foot_speed, 0.0).sum(1) / np.maximum(n, 1)
        bound = c.friction_slip_margin * np.where(settled, ratio, 0.0).sum(1) / np.maximum(n, 1)
        target = np.maximum(c.friction_mu_min, np.minimum(self.mu, bound))
        gain = np.where(n > 0, np.minimum(dt / c.slip_time_constant, 1.0), 0.0)
        self.speed += gain * (mean - self.speed)
        sliding = self.speed > c.slip_speed
        self.slid |= sliding
        climb = np.where(self.slid, c.friction_recover_rate, c.friction_probe_rate)
        self.mu = np.where(sliding, np.maximum(self.mu - c.friction_drop_rate * dt, target),
                           np.minimum(self.mu + climb * dt, self.mu_nominal))
        self.last_time = time.copy()
        self.primed[:] = True


def torque_rows(jac_w: np.ndarray, strength: float) -> tuple[np.ndarray, np.ndarray]:
    """Per leg ``(A (B, 4, 3, 3), b (B, 4, 3))`` with ``|A f| ≤ b`` ⇔ the joint torques ``−J_legᵀ f`` of foot
    force ``f`` within ``strength ×`` the Go2's torque limits (``jac_w (B, 4, 3, 3)`` world-aligned).

    Each row is ``J`` 's column over its length (a force [N] along it, bounded by τ_max / length): rows
    in N·m of lever arms ~0.2 m made proxsuite report feasible QPs (f = 0 is feasible) infeasible."""
    A = np.swapaxes(jac_w, -1, -2)
    norm = np.maximum(np.linalg.norm(A, axis=-1), 1e-9)
    return A / norm[..., None], strength * go2.TORQUE_LIMIT.reshape(4, 3) / norm


def robust_planner(planner: PlannerConfig, cfg: RobustConfig, mu_nominal: float) -> PlannerConfig:
    """``planner`` under ``cfg``: speed, acceleration and jerk limits × ``reference_scale``; with
    ``friction_mu`` below ``mu_nominal`` the acceleration and jerk × ``friction_mu / mu_nominal`` as well and
    the speed × yaw-rate product (the centripetal acceleration) bounded by the scaled acceleration."""
    lim = planner.limits
    k_v = cfg.reference_scale
    k_a = k_v * (min(1.0, cfg.friction_mu / mu_nominal) if cfg.friction_mu > 0 else 1.0)
    if k_v == 1.0 and k_a == 1.0:
        return planner
    limits = replace(lim, v_max=lim.v_max * k_v, a_max=lim.a_max * k_a, j_max=lim.j_max * k_a)
    turn = min(planner.turn_speed_product, limits.a_max) if k_a < k_v else planner.turn_speed_product
    return replace(planner, limits=limits, corner_speed_max=planner.corner_speed_max * k_v, turn_speed_product=turn)
