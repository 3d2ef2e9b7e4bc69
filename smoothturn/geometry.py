"""Rotations and small vector math shared by the simulator, the task, the controllers and the evaluation.

Quaternions are MuJoCo's (w, x, y, z); angles in radians; batch dimension first.
"""
from __future__ import annotations

import numpy as np


def wrap_to_pi(a):
    """Angle(s) ``a`` [rad] mapped to ``(-pi, pi]``; same shape as ``a``."""
    r = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(r <= -np.pi, r + 2.0 * np.pi, r)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (broadcasting); the same values as ``np.cross``, 2× faster on
    the small batches of a control step."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def quat_rotate(quat_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v (B,3)`` by unit quaternions ``(B,4)`` (w, x, y, z): body → world."""
    w = quat_wxyz[:, :1]
    u = quat_wxyz[:, 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def quat_rotate_inverse(quat_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v (B,3)`` by the inverse of ``quat_wxyz (B,4)``: world → body."""
    w = quat_wxyz[:, :1]
    u = -quat_wxyz[:, 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """``(B,)`` yaw → ``(B,4)`` quaternion (w, x, y, z)."""
    yaw = np.asarray(yaw, dtype=float)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices of ``v (..., 3)``."""
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def quat_wxyz_to_matrix(quat: np.ndarray) -> np.ndarray:
    """``(B, 3, 3)`` rotation matrices (body → world) of unit quaternions ``(B, 4)`` (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(quat, dtype=float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """``(B, 3)`` ZYX Euler angles (roll, pitch, yaw) of rotation matrices ``(B, 3, 3)``."""
    return np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(np.clip(R[:, 2, 0], -1, 1)),
                     np.arctan2(R[:, 1, 0], R[:, 0, 0])], -1)


def rpy_matrix(rpy) -> np.ndarray:
    """URDF ``rpy`` (fixed-axis roll, pitch, yaw [rad]) → rotation matrix ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])
