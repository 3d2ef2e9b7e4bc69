"""Perturbations the training env draws per episode, so a policy learns what a real Go2 meets:
sensing-to-actuation latency, weak motors and pushes (payload and slippery floors are the
randomization's ``added_mass`` and ``friction`` ranges). All off by default.

They act as the evaluation's stress axes do (:mod:`smoothturn.eval.perturb`), at per-env levels:

* ``latency_ms``: a total delay of n = L / dt physics steps, split as the evaluation splits it: the
  policy reads the state of ⌊n/2⌋ physics steps ago (:meth:`Simulation.delayed_state`) and its
  command reaches the motors ⌈n/2⌉ physics steps after it is sent (the previous command holds
  until then, ``Simulation.step(hold_steps=...)``). n ≤ 2 · decimation − 1 (35 ms at 5 ms × 4).
* ``motor_strength``: torque limits and the delivered torque (``kp``, ``kd`` and ``tau``) × s.
* ``push_max``: every U(``push_interval``) s, the trunk's horizontal velocity gets U(0, push_max)
  m/s in a random direction.
* ``probability``: the fraction of episodes that get these at all; the others run the nominal robot
  (no latency, full strength, no pushes), so that the nominal robot stays in the training data.

The draws come from a generator of their own (``SeedSequence([seed, 1])``), so switching them on
leaves the goals, start states and randomization of every episode as they were.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoothturn.sim import MotorCommand, RobotState, Simulation


@dataclass(frozen=True)
class TrainingPerturbation:
    """Per-episode perturbation ranges of the training env (uniform; neutral = off)."""

    latency_ms: tuple[float, float] = (0.0, 0.0)  #: total sensing-to-actuation delay [ms]
    motor_strength: tuple[float, float] = (1.0, 1.0)  #: × torque limits and delivered torque
    push_max: float = 0.0  #: largest push [m/s]
    push_interval: tuple[float, float] = (1.0, 2.0)  #: seconds between pushes (the first too)
    probability: float = 1.0  #: fraction of episodes perturbed; the rest nominal

    def __post_init__(self):
        for name in ("latency_ms", "motor_strength", "push_interval"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi or not np.isfinite(hi):
                raise ValueError(f"TrainingPerturbation.{name} must be 0 <= lo <= hi < inf, got {(lo, hi)!r}")
        if self.motor_strength[0] <= 0.0 or self.push_interval[0] <= 0.0 or not 0.0 <= self.push_max < np.inf:
            raise ValueError(f"TrainingPerturbation: motor strength and push interval must be > 0 and "
                             f"push_max >= 0: {self}")
        if not 0.0 < self.probability <= 1.0:
            raise ValueError(f"TrainingPerturbation.probability must be in (0, 1], got {self.probability!r}")

    @property
    def active(self) -> bool:
        return self.latency_ms[1] > 0.0 or self.motor_strength != (1.0, 1.0) or self.push_max > 0.0


class Perturber:
    """Draws and applies a :class:`TrainingPerturbation` for every env of one simulation."""

    def __init__(self, cfg: TrainingPerturbation, sim: Simulation, seed: int, control_dt: float):
        self.cfg = cfg
        self.sim = sim
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
        B, g = sim.num_envs, sim.config.decimation
        if round(cfg.latency_ms[1] / 1000.0 / sim.config.dt) > 2 * g - 1:
            raise ValueError(f"TrainingPerturbation.latency_ms up to {cfg.latency_ms[1]:g} ms: at most "
                             f"{(2 * g - 1) * sim.config.dt * 1000:g} ms with this sim dt and decimation")
        self.control_dt = control_dt
        self.obs_delay = np.zeros(B, dtype=int)
        self.cmd_delay = np.zeros(B, dtype=int)
        self.strength = np.ones(B)
        self.next_push = np.full(B, np.inf)
        self.time = np.zeros(B)

    def reset(self, ids: np.ndarray) -> None:
        c, n = self.cfg, ids.size
        steps = np.round(self.rng.uniform(*c.latency_ms, n) / 1000.0 / self.sim.config.dt).astype(int)
        strength = self.rng.uniform(*c.motor_strength, n)
        push = self.rng.uniform(*c.push_interval, n) if c.push_max > 0 else np.full(n, np.inf)
        if c.probability < 1.0:  # an extra draw only then: probability 1 keeps the stream as it was
            nominal = self.rng.uniform(0.0, 1.0, n) >= c.probability
            steps[nominal], strength[nominal], push[nominal] = 0, 1.0, np.inf
        self.obs_delay[ids], self.cmd_delay[ids] = steps // 2, steps - steps // 2
        self.strength[ids] = strength
        self.sim.set_motor_strength(ids, self.strength[ids])
        self.time[ids] = 0.0
        self.next_push[ids] = push

    def command(self, cmd: MotorCommand) -> MotorCommand:
        """``cmd`` as weak motors deliver it."""
        s = self.strength[:, None]
        return MotorCommand(cmd.q, cmd.dq, cmd.kp * s, cmd.kd * s, cmd.tau * s)

    def push(self) -> None:
        """Apply the pushes due in this control step (before its physics steps); advance the clocks."""
        due = np.flatnonzero(self.time >= self.next_push - 1e-9)
        if due.size:
            angle = self.rng.uniform(0.0, 2 * np.pi, due.size)
            dv = self.rng.uniform(0.0, self.cfg.push_max, due.size)[:, None] * np.column_stack(
                [np.cos(angle), np.sin(angle)])
            i = 1 + self.sim.model.nq
            self.sim.state[due, i:i + 2] += dv
            self.next_push[due] += self.rng.uniform(*self.cfg.push_interval, due.size)
        self.time += self.control_dt

    def step(self, cmd: MotorCommand) -> RobotState:
        """One control step of the simulation under the perturbations; returns the true state."""
        self.push()
        return self.sim.step(self.command(cmd), hold_steps=self.cmd_delay)

    def observed(self) -> RobotState:
        """The state the policy reads (``obs_delay`` physics steps old)."""
        return self.sim.delayed_state(self.obs_delay)
