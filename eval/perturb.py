"""Perturbations of an evaluation episode: pushes, slippery floors, payloads, weak motors, latency, noise.

One :class:`Perturbation` is one axis at one level (``push=0.5``). It acts on an
:class:`~smoothturn.eval.episode.EpisodeBatch` in two ways:

* through the episode randomization (:meth:`Perturbation.randomization`): ``friction`` scales the
  floor/foot friction each episode draws, ``payload`` adds kg to the trunk (the simulation scales
  the trunk inertia with its mass, a load spread like the trunk);
* through an :class:`EpisodePerturbation` layer the batch calls each control step: ``push``
  (velocity impulses on the trunk), ``motor`` (torque limits and delivered torque × s),
  ``latency`` (old state in, late command out) and ``noise`` (noise on what the controller reads).

Everything random is drawn per episode from ``SeedSequence([seed, episode, tag])`` with a tag per
axis, never from the episode's randomization stream: every controller meets the same pushes at
the same times, the same noise, and the neutral level (0, or 1 for the scales ``friction`` and
``motor``) builds no layer and changes no range, so it reproduces the plain evaluation exactly.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from smoothturn.geometry import quat_rotate_inverse
from smoothturn.sim import MotorCommand, Randomization, RobotState

#: Axis → (neutral level, unit, what a level means).
AXES = {
    "push": (0.0, "m/s", "trunk velocity impulse magnitude, random horizontal direction, every 1–2 s"),
    "friction": (1.0, "×", "scale of the floor/foot friction coefficient each episode draws"),
    "payload": (0.0, "kg", "mass added to the trunk (its inertia scaled with it)"),
    "motor": (1.0, "×", "motor strength: torque limits and delivered torque (PD gains and feedforward) × s"),
    "latency": (0.0, "ms", "sensing-to-actuation delay: half on the state read, half on the command sent"),
    "noise": (0.0, "×", "scale of uniform sensor noise on the state the controller reads"),
}
#: Pushes are applied at multiples of this period [s], so that every controller whose control period
#: divides it (the policies' 20 ms, the MPC's 5 ms) is pushed at the same physics instant.
PUSH_GRID = 0.02
#: First push time U(lo, hi) [s], then gaps U(lo, hi) [s] until the episode's time limit.
PUSH_FIRST = (0.5, 1.5)
PUSH_GAP = (1.0, 2.0)
#: Uniform noise half-widths at noise level 1 (legged_gym's noise scales where it has one).
NOISE_SCALES = {"base_pos": 0.02, "lin_vel": 0.1, "ang_vel": 0.2, "orientation": 0.05,
                "joint_pos": 0.01, "joint_vel": 1.5}
_TAGS = {"push": 0x505553, "noise": 0x4E4F49}  # SeedSequence tags, one per random axis


class PerturbationError(ValueError):
    """A malformed ``AXIS=LEVEL``, an unknown axis or a level outside the axis's range."""


@dataclass(frozen=True)
class Perturbation:
    """One axis at one level, e.g. ``Perturbation("push", 0.5)``; see :data:`AXES`."""

    axis: str
    level: float

    def __post_init__(self):
        if self.axis not in AXES:
            raise PerturbationError(f"unknown perturbation axis {self.axis!r}; choose one of {', '.join(AXES)}")
        lv = float(self.level)
        if not math.isfinite(lv):
            raise PerturbationError(f"{self.axis} level must be a finite number, got {self.level!r}")
        if self.axis in ("friction", "motor") and not lv > 0:
            raise PerturbationError(f"{self.axis} is a scale: its level must be > 0 (1 = unperturbed), got {lv:g}")
        if self.axis in ("push", "payload", "latency", "noise") and lv < 0:
            raise PerturbationError(f"{self.axis} level must be >= 0 (0 = unperturbed), got {lv:g}")
        object.__setattr__(self, "level", lv)

    @classmethod
    def parse(cls, text: str) -> Perturbation:
        """``"AXIS=LEVEL"`` → Perturbation; PerturbationError naming what is wrong."""
        axis, sep, level = str(text).partition("=")
        axis = axis.strip()
        if not sep or not axis or not level.strip():
            raise PerturbationError(f"perturbation {text!r} is not AXIS=LEVEL (axes: {', '.join(AXES)})")
        return cls(axis, parse_level(axis, level))

    @property
    def neutral(self) -> bool:
        """True at the axis's neutral level (0, or 1 for scales): the plain evaluation."""
        return self.level == AXES[self.axis][0]

    @property
    def label(self) -> str:
        return f"{self.axis}={self.level:g}"

    def to_json(self) -> dict:
        return {"axis": self.axis, "level": self.level}

    def randomization(self, rand: Randomization) -> Randomization:
        """The episode randomization under this perturbation (``rand`` itself unless friction/payload)."""
        if self.neutral:
            return rand
        if self.axis == "friction":
            lo, hi = rand.friction
            return replace(rand, friction=(self.level * lo, self.level * hi))
        if self.axis == "payload":
            lo, hi = rand.added_mass
            return replace(rand, added_mass=(lo + self.level, hi + self.level))
        return rand

    def sim_decimation(self, decimation: int, dt: float) -> int:
        """Physics steps per :meth:`Simulation.step` the layer needs (latency switches mid control period)."""
        if self.axis != "latency" or self.neutral:
            return decimation
        obs, cmd = latency_steps(self.level, dt)
        return math.gcd(decimation, obs % decimation, cmd % decimation)

    def layer(self, sim, episodes, seed: int, control_dt: float, time_limit: float) -> EpisodePerturbation | None:
        """The per-step layer for a batch (None when the randomization alone does it, or neutral)."""
        if self.neutral or self.axis in ("friction", "payload"):
            return None
        return EpisodePerturbation(self, sim, episodes, seed, control_dt, time_limit)


def parse_level(axis: str, text: str) -> float:
    try:
        return float(str(text).strip())
    except ValueError:
        raise PerturbationError(f"{axis} level {text!r} is not a number") from None


def parse_levels(axis: str, text: str) -> list[float]:
    """``"0,0.5,1"`` → ``[0.0, 0.5, 1.0]``, each checked for ``axis``; PerturbationError when malformed."""
    if axis not in AXES:
        raise PerturbationError(f"unknown perturbation axis {axis!r}; choose one of {', '.join(AXES)}")
    parts = [p for p in str(text).split(",")]
    if not parts or any(not p.strip() for p in parts):
        raise PerturbationError(f"--levels {text!r}: give comma-separated numbers, e.g. 0,0.5,1")
    levels = [Perturbation(axis, parse_level(axis, p)).level for p in parts]
    if len(set(levels)) != len(levels):
        raise PerturbationError(f"--levels {text!r} repeats a level")
    return levels


def latency_steps(latency_ms: float, dt: float) -> tuple[int, int]:
    """``(observation delay, command delay)`` in physics steps for a total latency [ms]: ⌊n/2⌋, ⌈n/2⌉
    of ``n = latency / dt``; PerturbationError unless the latency is a multiple of ``dt``."""
    n = latency_ms / 1000.0 / dt
    steps = int(round(n))
    if abs(steps - n) > 1e-6:
        raise PerturbationError(f"latency {latency_ms:g} ms is not a multiple of the sim dt {dt * 1000:g} ms")
    return steps // 2, steps - steps // 2


def push_schedule(seed: int, episode: int, time_limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Push times [s] (multiples of :data:`PUSH_GRID`, in ``(0, time_limit)``) and unit horizontal
    directions ``(P, 2)`` of one episode; the same for every controller and level."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(episode), _TAGS["push"]]))
    n = int(math.ceil(time_limit / PUSH_GAP[0])) + 1  # enough draws, fixed count → reproducible
    u = rng.uniform(0.0, 1.0, size=(n, 2))
    gaps = np.where(np.arange(n) == 0, PUSH_FIRST[0] + (PUSH_FIRST[1] - PUSH_FIRST[0]) * u[:, 0],
                    PUSH_GAP[0] + (PUSH_GAP[1] - PUSH_GAP[0]) * u[:, 0])
    times = np.round(np.cumsum(gaps) / PUSH_GRID) * PUSH_GRID
    angle = 2 * np.pi * u[:, 1]
    keep = times < time_limit - 1e-9
    return times[keep], np.column_stack([np.cos(angle), np.sin(angle)])[keep]


class EpisodePerturbation:
    """Per-control-step hooks for one batch (built by :meth:`Perturbation.layer`).

    The batch calls :meth:`observe` on the true state to get what the controller reads, and
    :meth:`step` instead of ``sim.step`` (which it receives as ``sim_step``) to apply a command.
    """

    def __init__(self, p: Perturbation, sim, episodes, seed: int, control_dt: float, time_limit: float):
        self.p = p
        self.sim = sim
        self.B = sim.num_envs
        self.dt = sim.config.dt
        self.control_dt = control_dt
        self.level = p.level
        self.episodes = [int(e) for e in episodes]
        self._pushes = None
        #: (time, dvx, dvy) of the pushes applied, per env
        self.pushes_done: list[list[tuple[float, float, float]]] = [[] for _ in range(self.B)]
        if p.axis == "push":
            self._pushes = [push_schedule(seed, e, time_limit) for e in self.episodes]
            self._next = np.zeros(self.B, dtype=int)
        if p.axis == "motor":
            sim.set_motor_strength(np.arange(sim.num_envs), p.level)
        if p.axis == "noise":
            self._rngs = [np.random.default_rng(np.random.SeedSequence([int(seed), e, _TAGS["noise"]]))
                          for e in self.episodes]
        if p.axis == "latency":
            self.obs_delay, self.cmd_delay = latency_steps(p.level, self.dt)
            self.substeps = int(round(control_dt / self.dt)) // sim.config.decimation
            self._history: deque = deque()  # (physics step index, RobotState), oldest first
            self._pending: deque = deque()  # (physics step index it takes effect, MotorCommand)
            self._active: MotorCommand | None = None
            self._phys = 0  # physics steps taken

    # ------------------------------------------------------------------ observation
    def observe(self, state: RobotState) -> RobotState:
        """What the controller reads in place of the true ``state``."""
        if self.p.axis == "latency":
            if not self._history or self._history[-1][0] != self._phys:
                self._history.append((self._phys, state))
            want = self._phys - self.obs_delay
            while len(self._history) > 1 and self._history[1][0] <= want:
                self._history.popleft()
            return self._history[0][1]
        if self.p.axis == "noise":
            return self._noisy(state)
        return state

    def _noisy(self, s: RobotState) -> RobotState:
        u = np.stack([r.uniform(-1.0, 1.0, size=36) for r in self._rngs]) * self.level
        k = NOISE_SCALES
        lin_w = s.base_lin_vel_w + k["lin_vel"] * u[:, 3:6]
        rotvec = k["orientation"] * u[:, 9:12]
        angle = np.linalg.norm(rotvec, axis=1, keepdims=True)
        axis = rotvec / np.maximum(angle, 1e-12)
        dq = np.column_stack([np.cos(angle / 2), axis * np.sin(angle / 2)])  # body-frame rotation noise
        w1, v1 = s.base_quat_w[:, :1], s.base_quat_w[:, 1:]
        w2, v2 = dq[:, :1], dq[:, 1:]
        quat = np.column_stack([w1 * w2 - np.sum(v1 * v2, 1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)])
        grav = quat_rotate_inverse(quat, np.broadcast_to([0.0, 0.0, -1.0], lin_w.shape))
        return replace(s, base_pos_w=s.base_pos_w + k["base_pos"] * u[:, 0:3], base_quat_w=quat,
                       base_lin_vel_w=lin_w, base_lin_vel_b=quat_rotate_inverse(quat, lin_w),
                       base_ang_vel_b=s.base_ang_vel_b + k["ang_vel"] * u[:, 6:9], projected_gravity_b=grav,
                       joint_pos=s.joint_pos + k["joint_pos"] * u[:, 12:24],
                       joint_vel=s.joint_vel + k["joint_vel"] * u[:, 24:36])

    # ------------------------------------------------------------------ stepping
    def step(self, cmd: MotorCommand, time: float, sim_step) -> RobotState:
        """Apply ``cmd`` (sent at sim time ``time``) for one control period; returns the true state."""
        if self.p.axis == "push":
            self._push(time)
        elif self.p.axis == "motor":
            s = self.level
            cmd = MotorCommand(cmd.q, cmd.dq, cmd.kp * s, cmd.kd * s, cmd.tau * s)
        if self.p.axis != "latency":
            return sim_step(cmd)
        # latency: the command takes effect cmd_delay physics steps after it is sent; before the
        # first one arrives the motors hold the first command.
        self._pending.append((self._phys + self.cmd_delay, cmd))
        if self._active is None:
            self._active = cmd
        state: RobotState | None = None
        g = self.sim.config.decimation
        for _ in range(self.substeps):
            while self._pending and self._pending[0][0] <= self._phys:
                self._active = self._pending.popleft()[1]
            state = sim_step(self._active)
            self._phys += g
            self._history.append((self._phys, state))
        assert state is not None  # substeps >= 1
        return state

    def _push(self, time: float) -> None:
        """Add each push due in ``[time, time + control_dt)`` to the trunk's world-frame velocity."""
        nq = self.sim.model.nq
        for j, (times, dirs) in enumerate(self._pushes or []):
            k = self._next[j]
            while k < len(times) and times[k] < time + self.control_dt - 1e-9:
                if times[k] >= time - 1e-9:
                    dv = self.level * dirs[k]
                    self.sim.state[j, 1 + nq:1 + nq + 2] += dv
                    self.pushes_done[j].append((round(float(times[k]), 6), float(dv[0]), float(dv[1])))
                k += 1
            self._next[j] = k

    def episode_info(self, j: int, end_time: float) -> dict:
        """Extra fields for env ``j``'s episode record (its episode ended at sim time ``end_time``)."""
        if self.p.axis == "push":  # the pushes before the end (finished envs are still stepped, and pushed)
            return {"pushes": sum(t < end_time - 1e-9 for t, _, _ in self.pushes_done[j])}
        return {}
