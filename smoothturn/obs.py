"""The policies' observation: one table of terms, read by training (``smoothturn.rl.env``: the
observation and its noise) and deployment (``smoothturn.controllers.policy``), so that the two
cannot drift apart.

Layout (47 + 3n floats, in table order; 46 + 3n without ``time_left``, see below); each entry is
``(value − offset) × scale``:

====================  ====  =====================================================  ==================
term                  size  value                                                  training noise [1]
====================  ====  =====================================================  ==================
foot_contact            4   :func:`filtered_contact` (this or the previous step)    0
base_ang_vel_b          3   gyro [rad/s] × 0.25                                     0.2 rad/s
projected_gravity_b     3   unit gravity direction in the base frame                0.05
joint_pos              12   q − q0 [rad]                                            0.01 rad
joint_vel              12   dq [rad/s] × 0.05                                       1.5 rad/s
last_action            12   previous policy output (unscaled)                       0
time_left               1   remaining episode time / episode length, in [0, 1]      0
goal_i (i < n)          3   lookahead goal i (Δx, Δy [m], Δθ [rad]) in the yaw frame  0.05 m, 0.05 m, 0.02 rad
====================  ====  =====================================================  ==================

``time_left`` is optional: a policy trained with ``EnvConfig.actor_time_left = False`` has no
``time_left`` entry in its ``obs_layout`` (its critic still sees the remaining time, as a privileged
input), so its actions cannot depend on the time limit. The controller reads each policy with the
layout its ``policy.json`` declares.

[1] Half-width of the uniform noise added to the actor's observation in training (legged_gym /
ABS values), in the term's own units before scaling. :data:`OBS_VERSION` numbers the layout: a
policy exported for another version or layout is refused when loaded.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoothturn import go2
from smoothturn.sim import MotorCommand

#: Version of the observation contract below; bump it when a term, its order, scale or meaning changes.
OBS_VERSION = 1
#: Joint targets are ``q0 + ACTION_SCALE · action``, tracked by PD gains ``KP``, ``KD`` at 50 Hz.
ACTION_SCALE = 0.25
KP, KD = go2.PD_KP, go2.PD_KD


#: How a term maps under the robot's left-right mirror (the x-z plane of the base: y → −y):
#: ``legs``: one value per leg, FL↔FR and RL↔RR; ``joints``: 12 joint values, legs swapped and hip
#: angles negated; ``vector``: (x, −y, z); ``pseudovector`` (angular velocity): (−x, y, −z);
#: ``goal``: (Δx, −Δy, −Δθ); ``none``: unchanged.
_LEG_SWAP = (1, 0, 3, 2)  # FL FR RL RR → FR FL RR RL
#: (permutation, sign) of one term's values under each mirror ("none": identity of any size)
_MIRROR = {
    "legs": (_LEG_SWAP, (1.0,) * 4),
    "joints": (tuple(3 * leg + j for leg in _LEG_SWAP for j in range(3)), (-1.0, 1.0, 1.0) * 4),
    "vector": ((0, 1, 2), (1.0, -1.0, 1.0)),
    "pseudovector": ((0, 1, 2), (-1.0, 1.0, -1.0)),
    "goal": ((0, 1, 2), (1.0, -1.0, -1.0)),
}
MIRRORS = (*_MIRROR, "none")


@dataclass(frozen=True)
class ObsTerm:
    """One block of the observation: ``size`` floats of ``(value − offset) × scale``; ``noise`` is
    the half-width of the training noise in the value's units (scalar or per element); ``mirror``
    is the term's left-right mirror (:data:`MIRRORS`)."""

    name: str
    size: int
    scale: float = 1.0
    noise: float | tuple[float, ...] = 0.0
    mirror: str = "none"


PROPRIO_TERMS = (
    ObsTerm("foot_contact", 4, mirror="legs"),
    ObsTerm("base_ang_vel_b", 3, scale=0.25, noise=0.2, mirror="pseudovector"),
    ObsTerm("projected_gravity_b", 3, noise=0.05, mirror="vector"),
    ObsTerm("joint_pos", 12, noise=0.01, mirror="joints"),  # offset: go2.DEFAULT_JOINT_POS (mirror-symmetric)
    ObsTerm("joint_vel", 12, scale=0.05, noise=1.5, mirror="joints"),
    ObsTerm("last_action", 12, mirror="joints"),
    ObsTerm("time_left", 1),
)
GOAL_TERM = ObsTerm("goal", 3, noise=(0.05, 0.05, 0.02), mirror="goal")
#: The critic's privileged input after its copy of the (noise-free) actor observation.
PRIVILEGED_TERMS = (
    ObsTerm("base_lin_vel_b", 3, mirror="vector"),
    ObsTerm("base_height", 1),
    ObsTerm("friction", 1),
    ObsTerm("added_mass", 1),
)
_SCALE = {t.name: t.scale for t in PROPRIO_TERMS}
ANG_VEL_SCALE = _SCALE["base_ang_vel_b"]
JOINT_VEL_SCALE = _SCALE["joint_vel"]


def terms(n_lookahead: int, time_left: bool = True) -> list[ObsTerm]:
    """The observation's terms for ``n_lookahead`` goals, in order (without ``time_left`` if not ``time_left``)."""
    return ([t for t in PROPRIO_TERMS if time_left or t.name != "time_left"]
            + [ObsTerm(f"goal_{i}", GOAL_TERM.size, GOAL_TERM.scale, GOAL_TERM.noise, GOAL_TERM.mirror)
               for i in range(n_lookahead)])


def privileged_terms(actor_time_left: bool = True) -> list[ObsTerm]:
    """The critic's privileged terms; the remaining time joins them when the actor does not see it."""
    return list(PRIVILEGED_TERMS) + ([] if actor_time_left else [ObsTerm("time_left", 1)])


def mirror_map(term_list: list[ObsTerm]) -> tuple[np.ndarray, np.ndarray]:
    """``(perm, sign)`` with ``mirrored = x[..., perm] * sign`` for the concatenation of ``term_list``."""
    perm, sign = [], []
    start = 0
    for t in term_list:
        if t.mirror == "none":
            p, s = tuple(range(t.size)), (1.0,) * t.size
        elif t.mirror in _MIRROR:
            p, s = _MIRROR[t.mirror]
        else:
            raise ValueError(f"observation term {t.name!r}: unknown mirror {t.mirror!r}; expected one of {MIRRORS}")
        if len(p) != t.size:
            raise ValueError(f"observation term {t.name!r}: mirror {t.mirror!r} needs size {len(p)}, not {t.size}")
        perm += [start + i for i in p]
        sign += list(s)
        start += t.size
    return np.array(perm), np.array(sign, dtype=np.float32)


#: Mirror of the 12 actions (joint targets): legs swapped, hips negated.
ACTION_MIRROR = mirror_map([ObsTerm("action", 12, mirror="joints")])


def obs_dim(n_lookahead: int, time_left: bool = True) -> int:
    return sum(t.size for t in terms(n_lookahead, time_left))


def layout(n_lookahead: int, time_left: bool = True) -> list[tuple[str, int]]:
    """``[(name, size), ...]`` of the observation for ``n_lookahead`` goals (stored in exports)."""
    return [(t.name, t.size) for t in terms(n_lookahead, time_left)]


def noise_scale(n_lookahead: int, time_left: bool = True) -> np.ndarray:
    """``(obs_dim,)`` float32 half-widths of the training noise, in observation (scaled) units."""
    return np.concatenate([np.broadcast_to(np.asarray(t.noise, dtype=float) * t.scale, (t.size,))
                           for t in terms(n_lookahead, time_left)]).astype(np.float32)


def filtered_contact(contact: np.ndarray, last_contact: np.ndarray) -> np.ndarray:
    """``(B, 4)`` bool foot contacts: in contact at this control step or the previous one (a foot that
    bounces for one step still counts as down). The deployed controller passes the previous step's
    contacts as ``last_contact``; the training env passes this step's, so the shipped policies were
    trained on this step's contact alone (``tests/test_rl.py::test_training_and_evaluation_filter_contacts_alike``,
    an expected failure until the two agree: aligning them changes the policies' inputs)."""
    return contact | last_contact


def policy_observation(contact_filt, ang_vel_b, gravity_b, joint_pos, joint_vel, last_action, time_left_frac,
                       lookahead_b) -> np.ndarray:
    """``(B, 47 + 3n)`` float32 observation from batch-first arrays (see the module table);
    ``time_left_frac=None`` leaves the ``time_left`` term out (``(B, 46 + 3n)``)."""
    B = contact_filt.shape[0]
    values = {
        "foot_contact": contact_filt.astype(np.float32),
        "base_ang_vel_b": ang_vel_b,
        "projected_gravity_b": gravity_b,
        "joint_pos": joint_pos - go2.DEFAULT_JOINT_POS,
        "joint_vel": joint_vel,
        "last_action": last_action,
        "time_left": None if time_left_frac is None else np.asarray(time_left_frac, dtype=np.float64).reshape(B, 1),
    }
    blocks = [values[t.name] * t.scale for t in PROPRIO_TERMS if values[t.name] is not None]
    blocks.append(lookahead_b.reshape(B, -1) * GOAL_TERM.scale)
    return np.concatenate(blocks, axis=1).astype(np.float32)


def action_to_targets(action: np.ndarray) -> np.ndarray:
    """Joint position targets ``q0 + ACTION_SCALE · a`` (B, 12) [rad]."""
    return go2.DEFAULT_JOINT_POS + ACTION_SCALE * action


def action_command(action: np.ndarray) -> MotorCommand:
    """The motor command of ``(B, 12)`` (clipped) policy actions: PD to :func:`action_to_targets`
    at ``KP``, ``KD``, zero target velocity and feed-forward torque."""
    return MotorCommand.pd(action_to_targets(action), KP, KD)
