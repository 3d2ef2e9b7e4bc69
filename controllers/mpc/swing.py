"""Footholds (Raibert heuristic) and swing-foot trajectories, world frame.

Foothold for a leg touching down in ``t_td`` seconds::

    p = p_hip(t_td) + v_des T_st / 2 + k_v (v - v_des) + ½ √(h/g) (v × ω_des)

``p_hip(t_td)`` is the hip's nominal foot point carried forward along the reference (position
plus the yaw turned by ``ω_des t_td``); the second term centres the stance on the hip; the third
is the velocity feedback; the last the centripetal (turning) correction. The offset from the hip
is clipped to ``max_reach`` m.

Swing: horizontal cubic Bézier (control points p0, p0, pf, pf: zero velocity at both ends),
vertical two cubic Béziers up to ``apex`` above the higher end and down again.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81


@dataclass(frozen=True)
class SwingConfig:
    apex: float = 0.08  #: swing height above the lift-off/touch-down points [m]
    k_v: float = 0.08  #: Raibert velocity feedback gain [s]
    max_reach: float = 0.25  #: max horizontal foothold offset from the nominal point [m]
    kp: tuple = (500.0, 500.0, 400.0)  #: Cartesian stiffness [N/m] (x, y, z)
    kd: tuple = (12.0, 12.0, 10.0)  #: Cartesian damping [N·s/m]
    joint_kd: float = 0.5  #: extra joint damping on swing legs, applied every physics step [N·m·s/rad]


def raibert_foothold(nominal_b: np.ndarray, base_pos_w: np.ndarray, yaw: float, v_w: np.ndarray,
                     v_des_w: np.ndarray, yaw_rate_des: float, t_td: float, t_stance: float,
                     height: float, cfg: SwingConfig, ground_z: float = 0.0) -> np.ndarray:
    """Foothold ``(3,)`` [m, world] for one leg; ``nominal_b (2,)`` foot point under the hip (yaw frame)."""
    yaw_td = yaw + yaw_rate_des * t_td
    c, s = np.cos(yaw_td), np.sin(yaw_td)
    hip = base_pos_w[:2] + v_des_w[:2] * t_td + np.array([c * nominal_b[0] - s * nominal_b[1],
                                                          s * nominal_b[0] + c * nominal_b[1]])
    v = v_w[:2]
    centripetal = 0.5 * np.sqrt(height / GRAVITY) * np.array([v[1] * yaw_rate_des, -v[0] * yaw_rate_des])
    off = v_des_w[:2] * t_stance / 2 + cfg.k_v * (v - v_des_w[:2]) + centripetal
    n = np.linalg.norm(off)
    if n > cfg.max_reach:
        off *= cfg.max_reach / n
    return np.array([hip[0] + off[0], hip[1] + off[1], ground_z])


def swing_point(p0: np.ndarray, pf: np.ndarray, s: float, duration: float, apex: float):
    """Position and velocity ``(3,), (3,)`` at swing progress ``s ∈ [0, 1]`` of a ``duration`` s swing."""
    s = min(max(s, 0.0), 1.0)
    b = 3 * s * s - 2 * s ** 3  # cubic Bézier with doubled end points
    db = (6 * s - 6 * s * s) / duration
    pos = p0 + (pf - p0) * b
    vel = (pf - p0) * db
    z_top = max(p0[2], pf[2]) + apex
    if s < 0.5:
        u = 2 * s
        bz, dbz = 3 * u * u - 2 * u ** 3, (6 * u - 6 * u * u) * 2 / duration
        pos[2] = p0[2] + (z_top - p0[2]) * bz
        vel[2] = (z_top - p0[2]) * dbz
    else:
        u = 2 * s - 1
        bz, dbz = 3 * u * u - 2 * u ** 3, (6 * u - 6 * u * u) * 2 / duration
        pos[2] = z_top + (pf[2] - z_top) * bz
        vel[2] = (pf[2] - z_top) * dbz
    return pos, vel
