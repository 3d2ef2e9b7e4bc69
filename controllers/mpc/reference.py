"""A constant-twist reference (for tests and benchmarks): the pose follows an arc.

Any object with ``sample_horizon(t0, dt, steps) -> (pos (steps,3), vel (steps,3))`` attributes
``.pos``/``.vel`` (world x, y, yaw and their rates) can drive :class:`.controller.MPCController`;
the ruckig planners are the ones the evaluation uses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class _Ref:
    pos: np.ndarray
    vel: np.ndarray


class TwistReference:
    """Velocity ``(vx, vy)`` [m/s] and yaw rate [rad/s] from ``start_pose_w`` at ``t_start``, after a
    linear ramp of ``ramp`` seconds. ``frame="body"``: the velocity turns with the heading (an arc);
    ``"world"``: it keeps its world direction while the body yaws (a straight line, the body spinning)."""

    def __init__(self, vx: float, vy: float, yaw_rate: float, start_pose_w=(0.0, 0.0, 0.0),
                 t_start: float = 0.0, ramp: float = 1.0, frame: str = "body"):
        if frame not in ("body", "world"):
            raise ValueError(f"frame must be 'body' or 'world', got {frame!r}")
        self.frame = frame
        self.v_b = np.array([vx, vy], dtype=float)
        self.w = float(yaw_rate)
        self.start = np.asarray(start_pose_w, dtype=float)
        self.t_start = float(t_start)
        self.ramp = float(ramp)

    def _scale_integral(self, tau):
        """s(τ) = ∫ ramp factor: τ²/(2 r) in the ramp, τ − r/2 after it."""
        r = max(self.ramp, 1e-9)
        tau = np.maximum(tau, 0.0)
        return np.where(tau < r, tau * tau / (2 * r), tau - r / 2), np.clip(tau / r, 0.0, 1.0)

    def sample_horizon(self, t0: float, dt: float, steps: int) -> _Ref:
        times = t0 + dt * np.arange(steps) - self.t_start
        # integrate finely for the position along the arc
        out_p = np.zeros((steps, 3))
        out_v = np.zeros((steps, 3))
        for n, tau in enumerate(times):
            ts = np.linspace(0.0, max(tau, 0.0), 200)
            s, a = self._scale_integral(ts)
            yaw = self.start[2] + self.w * s
            if self.frame == "world":
                yaw_v = np.full_like(yaw, self.start[2])  # the velocity's frame: the start heading
            else:
                yaw_v = yaw
            vx = a * (np.cos(yaw_v) * self.v_b[0] - np.sin(yaw_v) * self.v_b[1])
            vy = a * (np.sin(yaw_v) * self.v_b[0] + np.cos(yaw_v) * self.v_b[1])
            h = ts[1] - ts[0] if len(ts) > 1 else 0.0
            x = self.start[0] + np.trapezoid(vx, dx=h) if h > 0 else self.start[0]
            y = self.start[1] + np.trapezoid(vy, dx=h) if h > 0 else self.start[1]
            out_p[n] = [x, y, yaw[-1]]
            out_v[n] = [vx[-1], vy[-1], self.w * a[-1]]
        return _Ref(out_p, out_v)
