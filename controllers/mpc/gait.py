"""Periodic gait scheduler (trot by default) with a stand mode, for B envs at once.

Each leg (FL, FR, RL, RR) of env b has a phase ``φ = (cycle_b + offset) mod 1``, where ``cycle_b``
accumulates ``dt / period_b``; the leg is in stance while ``φ < duty``, in swing for the rest of the
cycle. Trot: offsets (0, ½, ½, 0), the diagonal pairs alternate. *Standing* keeps the clock running
but a leg whose swing would start while ``standing`` is set stays on the ground (a swing already
under way finishes), so switching between trot and stand never lifts a leg mid-phase.

Every array is batch first: ``(B,)`` per env, ``(B, 4)`` per leg.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GaitConfig:
    """Gait timing: period [s], stance fraction, per-leg phase offsets (FL, FR, RL, RR)."""

    period: float = 0.3
    duty: float = 0.5
    offsets: tuple = (0.0, 0.5, 0.5, 0.0)
    #: at planar reference speeds above ``fast_speed`` [m/s] the period shrinks to ``fast_period``
    fast_speed: float = 2.0
    fast_period: float = 0.2  #: gait period at and above ``fast_speed`` [s] (0.1-s swings)

    def __post_init__(self):  # a list (JSON, TOML) becomes a tuple, so that the config hashes
        offsets = tuple(float(x) for x in self.offsets)
        if len(offsets) != 4:
            raise ValueError(f"GaitConfig.offsets needs 4 phase offsets (FL, FR, RL, RR), got {len(offsets)}")
        object.__setattr__(self, "offsets", offsets)

    @property
    def stance_time(self) -> float:
        return self.period * self.duty

    @property
    def swing_time(self) -> float:
        return self.period * (1.0 - self.duty)


class GaitScheduler:
    """Phase clocks for the four legs of ``num_envs`` envs; stance flags now and over a horizon."""

    def __init__(self, cfg: GaitConfig = GaitConfig(), num_envs: int = 1):
        self.cfg = cfg
        self.offsets = np.asarray(cfg.offsets, dtype=float)
        self.resize(num_envs)

    def resize(self, num_envs: int) -> None:
        """Allocate ``num_envs`` clocks, all reset at t = 0 and standing."""
        B = self.num_envs = int(num_envs)
        self.cycle = np.zeros(B)  # phase accumulated by each clock, in cycles
        self.t_last = np.zeros(B)
        self.period = np.full(B, self.cfg.period)
        self.standing = np.ones(B, dtype=bool)
        self.swing_enabled = np.zeros((B, 4), dtype=bool)  # this leg's current swing phase is walked
        self._prev_swing_clock = self._clock_swing(self.phase())

    def reset(self, t, standing=True, env_ids=None) -> None:
        """Restart the clocks of ``env_ids`` (default all) at time(s) ``t`` [s]."""
        ids = np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids, dtype=int)
        self.cycle[ids] = 0.0
        self.t_last[ids] = t
        self.period[ids] = self.cfg.period
        self.standing[ids] = standing
        self.swing_enabled[ids] = False
        self._prev_swing_clock[ids] = self._clock_swing(self.phase())[ids]

    def phase(self) -> np.ndarray:
        """``(B, 4)`` per-leg phase in [0, 1)."""
        return np.mod(self.cycle[:, None] + self.offsets, 1.0)

    def _clock_swing(self, phase: np.ndarray) -> np.ndarray:
        return phase >= self.cfg.duty

    def set_speed(self, speed, env_ids=None) -> None:
        """Adapt the periods of ``env_ids`` (default all) to their reference speeds [m/s] (linear
        between 0 and ``fast_speed``)."""
        ids = slice(None) if env_ids is None else np.asarray(env_ids, dtype=int)
        a = np.clip(np.asarray(speed, dtype=float) / self.cfg.fast_speed, 0.0, 1.0)
        self.period[ids] = self.cfg.period + a * (self.cfg.fast_period - self.cfg.period)

    def advance(self, t) -> None:
        """Move the clocks to time(s) ``t`` [s]; legs entering swing take their env's stand flag."""
        t = np.broadcast_to(np.asarray(t, dtype=float), (self.num_envs,))
        dt = np.maximum(t - self.t_last, 0.0)
        self.t_last = t.copy()
        self.cycle = self.cycle + dt / self.period
        sw = self._clock_swing(self.phase())
        started = sw & ~self._prev_swing_clock
        walk = np.broadcast_to(~self.standing[:, None], sw.shape)
        self.swing_enabled = np.where(started, walk, self.swing_enabled) & sw
        self._prev_swing_clock = sw

    def stance(self) -> np.ndarray:
        """``(B, 4)`` bool: leg is (scheduled to be) on the ground now."""
        return ~(self._clock_swing(self.phase()) & self.swing_enabled)

    def swing_progress(self) -> np.ndarray:
        """``(B, 4)`` in [0, 1]: fraction of the current swing done (0 for stance legs)."""
        ph = self.phase()
        s = (ph - self.cfg.duty) / (1.0 - self.cfg.duty)
        return np.where(self.stance(), 0.0, np.clip(s, 0.0, 1.0))

    def swing_duration(self) -> np.ndarray:
        """``(B,)`` swing time [s] at the current periods."""
        return self.period * (1.0 - self.cfg.duty)

    def stance_duration(self) -> np.ndarray:
        """``(B,)`` stance time [s] at the current periods."""
        return self.period * self.cfg.duty

    def horizon(self, dt: float, steps: int) -> np.ndarray:
        """``(B, steps, 4)`` bool stance schedule at ``t + dt·(k+1)``, k = 0..steps-1.

        A leg swings at step k if the clock says swing and either that swing is the current one
        (already enabled) or it starts later and the gait is not standing.
        """
        ph0 = self.phase()[:, None, :]  # (B, 1, 4)
        dc = (dt * (np.arange(steps) + 1.0))[None, :, None] / self.period[:, None, None]  # (B, steps, 1)
        sw = self._clock_swing(np.mod(ph0 + dc, 1.0))
        same = self._clock_swing(ph0) & (dc < 1.0 - ph0)  # same swing as now: no stance start crossed
        walk = np.where(same, self.swing_enabled[:, None, :], ~self.standing[:, None, None])
        return ~(sw & walk)
