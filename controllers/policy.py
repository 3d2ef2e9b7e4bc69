"""Learned policies as controllers: ``smoothturn``, ``baseline`` and ``smoothturn-robust`` (batched, TorchScript).

A policy directory holds ``policy.pt`` (TorchScript: observation → action, normalizer inside) and
``policy.json`` (:class:`smoothturn.policy_meta.PolicyMeta`, written by ``smoothturn train``:
observation layout, n, gains, action scale, default joint positions, training thresholds), and
``policy.onnx`` (the same network for ONNX runtimes; :mod:`smoothturn.rl.export`). The shipped
ones live in ``assets/policies/<name>/`` (package data: ``smoothturn/assets/policies/<name>/`` once
installed); ``--controller smoothturn:path/to/dir`` loads another one.
"""
from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np

from smoothturn import obs as obs_mod
from smoothturn.policy_meta import META_FILE, PolicyLoadError, PolicyMeta, read_policy_dir
from smoothturn.sim import MotorCommand, RobotState

from .base import Commands, Controller, register

__all__ = ["ASSETS", "PolicyController", "PolicyLoadError", "read_policy_dir"]

#: The shipped policies. In a source tree or an editable install this is the repository's
#: ``assets/policies`` (beside ``controllers/``); in a wheel or a non-editable install it is
#: ``smoothturn/assets/policies`` (beside ``smoothturn/controllers/``), where pyproject.toml puts the
#: same files as package data. One expression finds both.
ASSETS = Path(__file__).resolve().parent.parent / "assets" / "policies"


class PolicyController(Controller):
    """Runs an exported policy on B envs at once (50 Hz; PD gains and action scale of :mod:`smoothturn.obs`)."""

    batched = True

    def __init__(self, path: str | Path, name: str = "policy", expected_task: str | None = None):
        import torch

        path = Path(path)
        if path.is_file():
            path = path.parent
        pt, meta = read_policy_dir(path)
        meta_path = path / META_FILE
        meta.check_compatible(str(meta_path))
        if expected_task is not None and meta.task != expected_task:
            raise PolicyLoadError(f"{meta_path}: a {meta.task!r} policy, expected {expected_task!r}")
        blob = pt.read_bytes()  # read once: loaded and hashed (fingerprint)
        try:
            self.net = torch.jit.load(io.BytesIO(blob), map_location="cpu").eval()
        except Exception as exc:  # noqa: BLE001 - torch raises many kinds
            raise PolicyLoadError(f"{pt}: cannot load TorchScript policy ({exc})") from None
        self._fingerprint = hashlib.sha256(blob + meta_path.read_bytes()).hexdigest()[:16]
        self.meta: PolicyMeta = meta
        self.path = path
        self.name = name
        self.n_lookahead = meta.n_lookahead
        self.time_left = meta.time_left  #: the policy reads the remaining time (the paper's observation)
        self.control_dt = meta.control_dt
        self.action_clip = meta.action_clip
        self._torch = torch
        self._last_action = np.zeros((0, 12))
        self._last_contact = np.zeros((0, 4), dtype=bool)

    def fingerprint(self) -> str:
        """sha256 (16 hex digits) of the policy file and the ``policy.json`` loaded."""
        return self._fingerprint

    def _ensure(self, B: int) -> None:
        if self._last_action.shape[0] != B:
            self._last_action = np.zeros((B, 12))
            self._last_contact = np.zeros((B, 4), dtype=bool)

    def reset(self, env_ids, commands: Commands, state: RobotState) -> None:
        self._ensure(state.num_envs)
        self._last_action[env_ids] = 0.0
        self._last_contact[env_ids] = state.foot_contact[env_ids]

    def observation(self, state: RobotState, commands: Commands) -> np.ndarray:
        """The policy's ``(B, 47 + 3n)`` observation (see :mod:`smoothturn.obs`)."""
        self._ensure(state.num_envs)
        contact = obs_mod.filtered_contact(state.foot_contact, self._last_contact)
        t_left = None
        if self.time_left:
            t_left = np.clip(commands.time_left / np.maximum(commands.episode_length, 1e-9), 0.0, 1.0)
        return obs_mod.policy_observation(contact, state.base_ang_vel_b, state.projected_gravity_b, state.joint_pos,
                                          state.joint_vel, self._last_action, t_left,
                                          commands.lookahead_b[:, :self.n_lookahead])

    def act(self, state: RobotState, commands: Commands) -> MotorCommand:
        obs = self.observation(state, commands)
        with self._torch.inference_mode():
            a = self.net(self._torch.from_numpy(obs)).numpy().astype(np.float64)
        a = np.clip(a, -self.action_clip, self.action_clip)
        self._last_action = a
        self._last_contact = state.foot_contact.copy()
        return obs_mod.action_command(a)


def _factory(name: str, folder: str | None = None):
    def make(arg: str | None = None) -> PolicyController:
        path = Path(arg) if arg else ASSETS / (folder or name)
        return PolicyController(path, name=name if not arg else f"{name}:{arg}")
    return make


# Always in the default comparison: a shipped policy that is missing or broken is an error there
# (smoothturn.eval.default_controllers), never a comparison without it.
for _name in ("smoothturn", "baseline"):
    register(_name, _factory(_name), default=True, takes_arg=True)
# Trained under latency, weak motors, payloads, pushes and slippery floors (docs/results.md,
# "Robustness"); slower on a nominal robot, so not in the default comparison. Its folder is a
# package name (underscore) in a wheel.
register("smoothturn-robust", _factory("smoothturn-robust", "smoothturn_robust"), takes_arg=True)
