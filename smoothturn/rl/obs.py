"""The policies' observation layout, shared by training (``smoothturn.rl.env``) and deployment
(``smoothturn.controllers.policy``) so that the two can never drift apart.

Layout (47 + 3n floats, in this order):

====================  ====  ==========================================================
term                  size  scale / meaning
====================  ====  ==========================================================
foot_contact            4   filtered contacts (this or the previous step), 0/1, FL FR RL RR
base_ang_vel_b          3   gyro [rad/s] × 0.25
projected_gravity_b     3   unit gravity direction in the base frame
joint_pos              12   q − q0 [rad]
joint_vel              12   dq [rad/s] × 0.05
last_action            12   previous policy output (unscaled)
time_left               1   remaining episode time / episode length, in [0, 1]
goals                  3n   n lookahead goals (Δx, Δy [m], Δθ [rad]) in the yaw frame
====================  ====  ==========================================================
"""
from __future__ import annotations

import numpy as np

from smoothturn import go2

ANG_VEL_SCALE = 0.25
JOINT_VEL_SCALE = 0.05
ACTION_SCALE = 0.25
KP, KD = 25.0, 0.6
PROPRIO_DIM = 47
LAYOUT = (("foot_contact", 4), ("base_ang_vel_b", 3), ("projected_gravity_b", 3), ("joint_pos", 12),
          ("joint_vel", 12), ("last_action", 12), ("time_left", 1))


def obs_dim(n_lookahead: int) -> int:
    return PROPRIO_DIM + 3 * n_lookahead


def layout(n_lookahead: int) -> list[tuple[str, int]]:
    """``[(name, size), ...]`` of the observation for ``n_lookahead`` goals (stored in exports)."""
    return list(LAYOUT) + [(f"goal_{i}", 3) for i in range(n_lookahead)]


def policy_observation(contact_filt, ang_vel_b, gravity_b, joint_pos, joint_vel, last_action, time_left_frac,
                       lookahead_b) -> np.ndarray:
    """``(B, 47 + 3n)`` float32 observation from batch-first arrays (see module table)."""
    B = contact_filt.shape[0]
    return np.concatenate([
        contact_filt.astype(np.float32),
        ang_vel_b * ANG_VEL_SCALE,
        gravity_b,
        joint_pos - go2.DEFAULT_JOINT_POS,
        joint_vel * JOINT_VEL_SCALE,
        last_action,
        np.asarray(time_left_frac, dtype=np.float64).reshape(B, 1),
        lookahead_b.reshape(B, -1),
    ], axis=1).astype(np.float32)


def action_to_targets(action: np.ndarray) -> np.ndarray:
    """Joint position targets ``q0 + 0.25 a`` (B, 12)."""
    return go2.DEFAULT_JOINT_POS + ACTION_SCALE * action
