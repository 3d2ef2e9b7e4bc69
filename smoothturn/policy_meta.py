"""The policy artefact's schema: ``policy.json`` beside ``policy.pt``, written by training and export,
read by the policy controller (:mod:`smoothturn.controllers.policy`).

:class:`PolicyMeta` is the one definition of what the file holds: the observation contract
(:mod:`smoothturn.obs`: version, layout, size, scales), the actuation contract (PD gains, action
scale and clip, default joint pose, control period), the training task (N, n, episode length,
thresholds) and free-form provenance (iterations, samples, seed, ...). :meth:`PolicyMeta.from_json`
refuses a file that is malformed; :meth:`PolicyMeta.check_compatible` refuses one made for another
observation or actuation contract than this code's.
"""
from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smoothturn import go2
from smoothturn import obs as obs_mod
from smoothturn.fileio import write_text_atomic
from smoothturn.task import Thresholds

POLICY_FILE, META_FILE = "policy.pt", "policy.json"


class PolicyLoadError(ValueError):
    """A policy directory that is missing, broken, or made for another observation layout."""


@dataclass(frozen=True)
class PolicyMeta:
    """Contents of ``policy.json``. Sizes in floats, gains in N·m/rad and N·m·s/rad, times in s;
    ``default_joint_pos`` [rad] and ``joint_names`` in :data:`smoothturn.go2.JOINT_NAMES` order.
    The PD target is ``default_joint_pos + action_scale · clip(action, ±action_clip)``."""

    task: str  #: "smoothturn" or "baseline"
    n_lookahead: int  #: goals in the observation
    num_goals: int  #: goals per training episode
    obs_layout: tuple[tuple[str, int], ...]  #: ``((term, size), ...)`` in observation order
    obs_dim: int
    control_dt: float
    action_clip: float
    episode_length_s: float
    train_thresholds: Thresholds
    train_threshold_mix: tuple[Thresholds, ...] = ()
    obs_version: int = obs_mod.OBS_VERSION
    default_joint_pos: tuple[float, ...] = tuple(go2.DEFAULT_JOINT_POS.tolist())
    joint_names: tuple[str, ...] = go2.JOINT_NAMES
    kp: float = obs_mod.KP
    kd: float = obs_mod.KD
    action_scale: float = obs_mod.ACTION_SCALE
    ang_vel_scale: float = obs_mod.ANG_VEL_SCALE
    joint_vel_scale: float = obs_mod.JOINT_VEL_SCALE
    #: provenance, written after the schema's keys (iterations, samples, wall_time_s, curriculum_c, seed, checkpoint)
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def for_training(cls, task: str, n_lookahead: int, num_goals: int, time_left: bool, control_dt: float,
                     action_clip: float, episode_length_s: float, thresholds: Thresholds,
                     threshold_mix: tuple[Thresholds, ...] = (), **extra) -> PolicyMeta:
        """The metadata of a policy trained now: this code's observation and actuation contract."""
        layout = tuple(obs_mod.layout(n_lookahead, time_left))
        return cls(task=task, n_lookahead=int(n_lookahead), num_goals=int(num_goals), obs_layout=layout,
                   obs_dim=obs_mod.obs_dim(n_lookahead, time_left), control_dt=float(control_dt),
                   action_clip=float(action_clip), episode_length_s=float(episode_length_s),
                   train_thresholds=thresholds, train_threshold_mix=tuple(threshold_mix), extra=extra)

    @property
    def time_left(self) -> bool:
        """Whether the actor reads the remaining episode time (a ``time_left`` observation term)."""
        return ("time_left", 1) in self.obs_layout

    def to_json(self) -> dict:
        """The ``policy.json`` object (JSON-ready; thresholds as :meth:`Thresholds.to_json`)."""
        return {
            "task": self.task, "obs_version": self.obs_version, "obs_dim": self.obs_dim,
            "obs_layout": [[name, size] for name, size in self.obs_layout],
            "n_lookahead": self.n_lookahead, "num_goals": self.num_goals,
            "default_joint_pos": list(self.default_joint_pos), "joint_names": list(self.joint_names),
            "kp": self.kp, "kd": self.kd, "action_scale": self.action_scale, "control_dt": self.control_dt,
            "ang_vel_scale": self.ang_vel_scale, "joint_vel_scale": self.joint_vel_scale,
            "action_clip": self.action_clip, "episode_length_s": self.episode_length_s,
            "train_thresholds": self.train_thresholds.to_json(),
            "train_threshold_mix": [t.to_json() for t in self.train_threshold_mix],
            **self.extra,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str = META_FILE) -> PolicyMeta:
        """Parse a ``policy.json`` object; raises :class:`PolicyLoadError` naming ``where`` and the
        first missing or malformed key. Keys outside the schema are kept in ``extra``."""
        if not isinstance(d, Mapping):
            raise PolicyLoadError(f"{where}: expected a JSON object, got {type(d).__name__}")

        def get(key, parse):
            if key not in d:
                raise PolicyLoadError(f"{where}: no {key!r} entry; re-export the policy with `smoothturn export`")
            try:
                return parse(d[key])
            except (TypeError, ValueError) as exc:
                raise PolicyLoadError(f"{where}: bad {key!r} entry {d[key]!r} ({exc})") from None

        def number(v) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError("expected a number")
            return float(v)

        def integer(v) -> int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise TypeError("expected an integer")
            return v

        parsed = dict(
            task=get("task", str), obs_version=get("obs_version", integer), obs_dim=get("obs_dim", integer),
            obs_layout=get("obs_layout", lambda v: tuple((str(n), integer(s)) for n, s in v)),
            n_lookahead=get("n_lookahead", integer), num_goals=get("num_goals", integer),
            default_joint_pos=get("default_joint_pos", lambda v: tuple(number(x) for x in v)),
            joint_names=get("joint_names", lambda v: tuple(str(x) for x in v)),
            kp=get("kp", number), kd=get("kd", number), action_scale=get("action_scale", number),
            control_dt=get("control_dt", number), ang_vel_scale=get("ang_vel_scale", number),
            joint_vel_scale=get("joint_vel_scale", number), action_clip=get("action_clip", number),
            episode_length_s=get("episode_length_s", number),
            train_thresholds=get("train_thresholds", Thresholds.from_json),
            train_threshold_mix=get("train_threshold_mix", lambda v: tuple(Thresholds.from_json(t) for t in v)),
        )
        return cls(**parsed, extra={k: v for k, v in d.items() if k not in parsed})

    def check_compatible(self, where: str = META_FILE) -> None:
        """Raise :class:`PolicyLoadError` unless this policy reads this code's observation
        (:mod:`smoothturn.obs`) and acts through its PD law (gains, action scale, default pose)."""
        fix = "retrain the policy, or use the smoothturn version it was trained with"
        if self.obs_version != obs_mod.OBS_VERSION:
            raise PolicyLoadError(f"{where}: observation version {self.obs_version}, this controller reads version "
                                  f"{obs_mod.OBS_VERSION} (smoothturn.obs); {fix}")
        want = tuple(obs_mod.layout(self.n_lookahead, self.time_left))
        if self.obs_layout != want:
            raise PolicyLoadError(f"{where}: observation layout {[list(x) for x in self.obs_layout]} does not match "
                                  f"this controller's layout for n={self.n_lookahead} ({[list(x) for x in want]}); "
                                  f"{fix}")
        if self.obs_dim != sum(size for _, size in want):
            raise PolicyLoadError(f"{where}: obs_dim={self.obs_dim} but its observation layout has "
                                  f"{sum(size for _, size in want)} floats; the file is inconsistent: export it again")
        this = {"kp": obs_mod.KP, "kd": obs_mod.KD, "action_scale": obs_mod.ACTION_SCALE,
                "ang_vel_scale": obs_mod.ANG_VEL_SCALE, "joint_vel_scale": obs_mod.JOINT_VEL_SCALE}
        for key, ref in this.items():
            have = getattr(self, key)
            if abs(have - ref) > 1e-9:
                raise PolicyLoadError(f"{where}: {key}={have:g} but this controller uses {key}={ref:g}; the policy "
                                      f"was trained for another PD law or observation scale: {fix}")
        if self.joint_names != go2.JOINT_NAMES:
            raise PolicyLoadError(f"{where}: joint order {list(self.joint_names)} differs from "
                                  f"smoothturn.go2.JOINT_NAMES; {fix}")
        if len(self.default_joint_pos) != go2.NUM_JOINTS or not np.allclose(self.default_joint_pos,
                                                                             go2.DEFAULT_JOINT_POS):
            raise PolicyLoadError(f"{where}: default joint positions {np.round(self.default_joint_pos, 3).tolist()} "
                                  f"differ from smoothturn.go2.DEFAULT_JOINT_POS {go2.DEFAULT_JOINT_POS.tolist()}: "
                                  f"the policy was trained at another stand pose; {fix}")

    def write(self, policy_dir: str | Path) -> Path:
        """Write ``policy_dir/policy.json`` (atomically); returns its path."""
        path = Path(policy_dir) / META_FILE
        write_text_atomic(path, json.dumps(self.to_json(), indent=2, allow_nan=False))
        return path


def read_policy_dir(path: str | Path, error: type[Exception] = PolicyLoadError) -> tuple[Path, PolicyMeta]:
    """``(policy.pt path, parsed policy.json)`` of a policy directory; raises ``error`` naming a
    missing file, invalid JSON or a malformed entry (not a contract mismatch: see
    :meth:`PolicyMeta.check_compatible`)."""
    path = Path(path)
    pt, meta_path = path / POLICY_FILE, path / META_FILE
    if not pt.exists() or not meta_path.exists():
        raise error(f"{path}: expected {POLICY_FILE} and {META_FILE} (from `smoothturn train`)")
    try:
        d = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise error(f"{meta_path}: invalid JSON ({exc})") from None
    try:
        return pt, PolicyMeta.from_json(d, str(meta_path))
    except PolicyLoadError as exc:
        if error is PolicyLoadError:
            raise
        raise error(str(exc)) from None
