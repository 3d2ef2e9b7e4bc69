"""Periodic gait scheduler (trot by default) with a stand mode.

Each leg (FL, FR, RL, RR) has a phase ``φ = ((t - t0) / period + offset) mod 1``; it is in stance
while ``φ < duty``, in swing for the rest of the cycle. Trot: offsets (0, ½, ½, 0), the diagonal
pairs alternate. *Standing* keeps the clock running but a leg whose swing would start while
``standing`` is set stays on the ground (a swing already under way finishes), so switching
between trot and stand never lifts a leg mid-phase.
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
    fast_speed: float = 1.5
    fast_period: float = 0.26

    @property
    def stance_time(self) -> float:
        return self.period * self.duty

    @property
    def swing_time(self) -> float:
        return self.period * (1.0 - self.duty)


class GaitScheduler:
    """Phase clock for four legs; query stance flags now and over an MPC horizon."""

    def __init__(self, cfg: GaitConfig = GaitConfig()):
        self.cfg = cfg
        self.offsets = np.asarray(cfg.offsets, dtype=float)
        self.reset(0.0)

    def reset(self, t: float, standing: bool = True) -> None:
        self.cycle = 0.0  # phase accumulated by the clock, in cycles
        self.t_last = float(t)
        self.period = self.cfg.period
        self.standing = standing
        self.swing_enabled = np.zeros(4, dtype=bool)  # this leg's current swing phase is walked
        self._prev_swing_clock = self._clock_swing(self.phase())

    def phase(self, cycle: float | None = None) -> np.ndarray:
        """``(4,)`` per-leg phase in [0, 1)."""
        c = self.cycle if cycle is None else cycle
        return np.mod(c + self.offsets, 1.0)

    def _clock_swing(self, phase: np.ndarray) -> np.ndarray:
        return phase >= self.cfg.duty

    def set_speed(self, speed: float) -> None:
        """Adapt the period to the reference speed [m/s] (linear between 0 and ``fast_speed``)."""
        a = min(max(speed / self.cfg.fast_speed, 0.0), 1.0)
        self.period = self.cfg.period + a * (self.cfg.fast_period - self.cfg.period)

    def advance(self, t: float) -> None:
        """Move the clock to time ``t`` [s]; legs entering swing take the current stand flag."""
        dt = max(float(t) - self.t_last, 0.0)
        self.t_last = float(t)
        self.cycle += dt / self.period
        sw = self._clock_swing(self.phase())
        started = sw & ~self._prev_swing_clock
        self.swing_enabled[started] = not self.standing
        self.swing_enabled[~sw] = False
        self._prev_swing_clock = sw

    def stance(self) -> np.ndarray:
        """``(4,)`` bool: leg is (scheduled to be) on the ground now."""
        return ~(self._clock_swing(self.phase()) & self.swing_enabled)

    def swing_progress(self) -> np.ndarray:
        """``(4,)`` in [0, 1]: fraction of the current swing done (0 for stance legs)."""
        ph = self.phase()
        s = (ph - self.cfg.duty) / (1.0 - self.cfg.duty)
        return np.where(self.stance(), 0.0, np.clip(s, 0.0, 1.0))

    def swing_duration(self) -> float:
        return self.period * (1.0 - self.cfg.duty)

    def stance_duration(self) -> float:
        return self.period * self.cfg.duty

    def horizon(self, dt: float, steps: int) -> np.ndarray:
        """``(steps, 4)`` bool stance schedule at ``t + dt·(k+1)``, k = 0..steps-1.

        A leg swings at step k if the clock says swing and either that swing is the current one
        (already enabled) or it starts later and the gait is not standing.
        """
        out = np.empty((steps, 4), dtype=bool)
        ph0 = self.phase()
        in_swing_now = self._clock_swing(ph0)
        for k in range(steps):
            dc = dt * (k + 1) / self.period
            ph = np.mod(ph0 + dc, 1.0)
            sw = self._clock_swing(ph)
            # same swing as now: no stance phase boundary crossed since
            to_stance = (1.0 - ph0)  # cycles until this leg's phase wraps to 0 (stance start)
            same = in_swing_now & (dc < to_stance)
            walk = np.where(same, self.swing_enabled, not self.standing)
            out[k] = ~(sw & walk)
        return out
