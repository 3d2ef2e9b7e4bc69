"""Footholds (Raibert heuristic) and swing-foot trajectories, world frame.

Foothold for a leg touching down in ``t_td`` seconds::

    p = p_hip(t_td) + v_des T_st / 2 + k_v (v - v_des) + ½ (h/g) (v × ω_des)

``p_hip(t_td)`` is the hip's nominal foot point carried forward along the reference (position
plus the yaw turned by ``ω_des t_td``); the second term centres the stance on the hip; the third
is the velocity feedback; the last the centripetal (turning) correction of MIT's Cheetah
controller: a linear inverted pendulum of height h accelerates at (g/h) × (CoM − foot), so a
turn's centripetal acceleration ω × v wants the feet (h/g) ω × v outside it (½ of that, MIT's
gain). The term is a length (h/g has units s²), proportional to h; a body yawing on a straight
line needs no centripetal force, and the term then only follows the commanded turn. The offset
from the hip is clipped to ``max_reach`` m.

Swing: horizontal cubic Bézier (control points p0, p0, pf, pf: zero velocity at both ends),
vertical two cubic Béziers up to ``apex`` above the higher end and down again.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81


@dataclass(frozen=True)
class SwingConfig:
    """Foothold rule and swing-leg tracking gains."""

    apex: float = 0.06  #: swing height above the higher of the lift-off/touch-down points [m] (MIT: 0.06)
    k_v: float = 0.08  #: Raibert velocity feedback gain [s]
    max_reach: float = 0.25  #: max horizontal foothold offset from the nominal point [m]
    #: the hip point is turned by the yaw rate over the time to touch-down plus this fraction of the
    #: stance (MIT's Cheetah controller: ½, the stance centred on the turning hip; 0: to touch-down only)
    yaw_stance_fraction: float = 0.5
    kp: tuple = (500.0, 500.0, 400.0)  #: Cartesian stiffness [N/m] (x, y, z)
    kd: tuple = (12.0, 12.0, 10.0)  #: Cartesian damping [N·s/m]
    #: extra joint damping on swing legs toward the swing's joint velocity, applied every physics step
    #: [N·m·s/rad]; strong enough that the 0.1-s swings of the fast gait keep up
    joint_kd: float = 2.0

    def __post_init__(self):  # lists (JSON, TOML) become tuples, so that the config hashes
        for name in ("kp", "kd"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3:
                raise ValueError(f"SwingConfig.{name} needs 3 values (x, y, z), got {len(v)}")
            object.__setattr__(self, name, v)


def raibert_foothold(nominal_b, base_pos_w, yaw, v_w, v_des_w, yaw_rate_des, t_td, t_stance,
                     height: float, cfg: SwingConfig, ground_z: float = 0.0) -> np.ndarray:
    """Footholds ``(..., 3)`` [m, world]; ``nominal_b (..., 2)`` foot point under the hip (yaw frame).

    Broadcasts over leading axes (e.g. ``(B, 4)`` envs × legs): ``base_pos_w``, ``v_w``,
    ``v_des_w (..., ≥2)`` [m, m/s, world], ``yaw``, ``yaw_rate_des``, ``t_td``, ``t_stance (...)``
    [rad, rad/s, s, s].
    """
    nominal_b = np.asarray(nominal_b, dtype=float)
    yaw_td = np.asarray(yaw, dtype=float) + np.asarray(yaw_rate_des, dtype=float) * (
        t_td + cfg.yaw_stance_fraction * np.asarray(t_stance, dtype=float))
    c, s = np.cos(yaw_td), np.sin(yaw_td)
    v_des = np.asarray(v_des_w, dtype=float)[..., :2]
    hip = np.asarray(base_pos_w, dtype=float)[..., :2] + v_des * np.asarray(t_td)[..., None] + np.stack(
        [c * nominal_b[..., 0] - s * nominal_b[..., 1], s * nominal_b[..., 0] + c * nominal_b[..., 1]], -1)
    v = np.asarray(v_w, dtype=float)[..., :2]
    k = 0.5 * (height / GRAVITY) * np.asarray(yaw_rate_des, dtype=float)  # [s²·rad/s]: (h/g) v ω is a length
    centripetal = np.stack([v[..., 1] * k, -v[..., 0] * k], -1)
    off = v_des * (np.asarray(t_stance)[..., None] / 2) + cfg.k_v * (v - v_des) + centripetal
    n = np.linalg.norm(off, axis=-1, keepdims=True)
    off = off * np.minimum(1.0, cfg.max_reach / np.maximum(n, 1e-12))
    xy = hip + off
    return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), float(ground_z))], -1)


def swing_point(p0, pf, s, duration, apex: float):
    """Position and velocity ``(..., 3)`` at swing progress ``s (...) ∈ [0, 1]`` of ``duration (...)`` s swings.

    ``p0``, ``pf (..., 3)``: lift-off and touch-down points [m, world]; broadcasts over leading axes.
    """
    p0, pf = np.asarray(p0, dtype=float), np.asarray(pf, dtype=float)
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)[..., None]
    duration = np.asarray(duration, dtype=float)[..., None]
    b = 3 * s * s - 2 * s ** 3  # cubic Bézier with doubled end points
    db = (6 * s - 6 * s * s) / duration
    pos = p0 + (pf - p0) * b
    vel = (pf - p0) * db
    z_top = np.maximum(p0[..., 2:], pf[..., 2:]) + apex
    up = s < 0.5
    u = np.where(up, 2 * s, 2 * s - 1)
    bz, dbz = 3 * u * u - 2 * u ** 3, (6 * u - 6 * u * u) * 2 / duration
    z_from = np.where(up, p0[..., 2:], z_top)
    z_to = np.where(up, z_top, pf[..., 2:])
    pos[..., 2:] = z_from + (z_to - z_from) * bz
    vel[..., 2:] = (z_to - z_from) * dbz
    return pos, vel
