"""ONNX export of a policy directory: ``policy.onnx`` beside ``policy.pt`` (``smoothturn export``).

The ONNX model is the TorchScript policy's network, observation normalizer inside, with the same
input and output as ``policy.pt``:

- input ``obs``: float32 ``(B, obs_dim)``, the observation of ``policy.json``'s ``obs_layout``
  (:mod:`smoothturn.obs`; 47 + 3n floats), B dynamic;
- output ``actions``: float32 ``(B, 12)``, unscaled, joint order ``go2.JOINT_NAMES``; the PD target
  is ``default_joint_pos + action_scale · clip(a, ±action_clip)`` (kp, kd in ``policy.json``).

Every ``policy.json`` entry is copied into the model's ``metadata_props`` (JSON-encoded values), so
the ``.onnx`` file alone carries what a deployment stack needs (layout, gains, default pose).

How: ``policy.pt`` (rsl-rl's exported MLP: empirical normalizer, Linear/ELU layers, identity
output) is rebuilt as a plain ``torch.nn`` module, checked against the TorchScript, and exported
with torch's ``torch.export``-based ONNX exporter (it needs ``onnxscript``). Before the file is
written, ``onnx``'s reference evaluator runs it on random observations and must reproduce the
TorchScript's actions (``atol``); otherwise :class:`PolicyExportError`.
"""
from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from smoothturn.fileio import atomic_path
from smoothturn.policy_meta import PolicyMeta, read_policy_dir

ONNX_INPUT, ONNX_OUTPUT = "obs", "actions"
OPSET = 18


class PolicyExportError(ValueError):
    """A policy directory that cannot be exported (missing files, unknown network, mismatch)."""


class Normalize(nn.Module):
    """``(x − mean) / (std + eps)``: rsl-rl's ``EmpiricalNormalization`` at inference."""

    mean: torch.Tensor  # buffers (register_buffer below)
    std: torch.Tensor

    def __init__(self, mean: torch.Tensor, std: torch.Tensor, eps: float):
        super().__init__()
        self.register_buffer("mean", mean.detach().clone().float())
        self.register_buffer("std", std.detach().clone().float())
        self.eps = float(eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / (self.std + self.eps)


def module_from_torchscript(script) -> nn.Sequential:
    """A plain ``torch.nn.Sequential`` equal to a TorchScript policy exported by ``smoothturn train``.

    Supports rsl-rl's ``_TorchMLPModel``: ``obs_normalizer`` (``_mean``, ``_std``, ``eps``) or an
    identity, ``mlp`` of Linear / ELU / Tanh / ReLU layers, an identity ``deterministic_output``.
    Raises PolicyExportError for anything else.
    """
    children = dict(script.named_children())
    if set(children) - {"obs_normalizer", "mlp", "deterministic_output"} or "mlp" not in children:
        raise PolicyExportError(f"not an rsl-rl MLP policy (submodules {sorted(children)})")
    layers: list[nn.Module] = []
    norm = children.get("obs_normalizer")
    if norm is not None and norm.original_name == "EmpiricalNormalization":
        layers.append(Normalize(norm._mean, norm._std, float(norm.eps)))
    elif norm is not None and norm.original_name != "Identity":
        raise PolicyExportError(f"unknown observation normalizer {norm.original_name!r}")
    for name, c in children["mlp"].named_children():
        kind = c.original_name
        if kind == "Linear":
            lin = nn.Linear(c.weight.shape[1], c.weight.shape[0], bias=c.bias is not None)
            with torch.no_grad():
                lin.weight.copy_(c.weight)
                if c.bias is not None:
                    lin.bias.copy_(c.bias)
            layers.append(lin)
        elif kind == "ELU":
            layers.append(nn.ELU(alpha=float(c.alpha)))
        elif kind in ("Tanh", "ReLU", "Identity"):
            layers.append(getattr(nn, kind)())
        else:
            raise PolicyExportError(f"unknown layer mlp.{name} ({kind!r})")
    out = children.get("deterministic_output")
    if out is not None and out.original_name not in ("Identity", "_IdentityDeterministicOutput"):
        raise PolicyExportError(f"unknown output module {out.original_name!r}")
    return nn.Sequential(*layers).eval()


def sample_observations(script, num: int = 256, seed: int = 0) -> np.ndarray:
    """``(num, obs_dim)`` float32 random observations for equivalence checks.

    Drawn around the policy's normalizer statistics (mean ± 3 std, Gaussian) so that they cover what
    the network sees in use and beyond; a policy without a normalizer gets N(0, 1).
    """
    rng = np.random.default_rng(seed)
    norm = dict(script.named_children()).get("obs_normalizer")
    if norm is not None and hasattr(norm, "_mean"):
        mean = norm._mean.detach().numpy().reshape(-1)
        std = norm._std.detach().numpy().reshape(-1)
    else:
        dim = next(c for _, c in dict(script.named_children())["mlp"].named_children()
                   if c.original_name == "Linear").weight.shape[1]
        mean, std = np.zeros(dim), np.ones(dim)
    return (mean + 3.0 * std * rng.standard_normal((num, mean.size))).astype(np.float32)


def _load(policy_dir: Path) -> tuple[torch.jit.ScriptModule, PolicyMeta]:
    pt, meta = read_policy_dir(policy_dir, PolicyExportError)
    try:
        script = torch.jit.load(str(pt), map_location="cpu").eval()
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds
        raise PolicyExportError(f"{pt}: cannot load TorchScript policy ({exc})") from None
    return script, meta


def _torch_export(module: nn.Module, obs_dim: int, path: Path) -> None:
    quiet = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.ERROR)  # "torchvision is not installed" and progress notes
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # deprecations inside torch.export, not ours
            torch.onnx.export(module, (torch.zeros(2, obs_dim),), str(path), dynamo=True, external_data=False,
                              input_names=[ONNX_INPUT], output_names=[ONNX_OUTPUT], opset_version=OPSET,
                              dynamic_shapes=({0: torch.export.Dim("batch")},), verbose=False)
    finally:
        for lg, lv in zip(quiet, levels, strict=True):
            lg.setLevel(lv)


def onnx_actions(model, obs: np.ndarray) -> np.ndarray:
    """Run an ONNX policy (``onnx.ModelProto``) with onnx's reference evaluator: ``(B, obs_dim)`` → ``(B, 12)``."""
    from onnx.reference import ReferenceEvaluator

    with np.errstate(over="ignore"):  # ELU's expm1 of large positive inputs (np.where discards it)
        out = ReferenceEvaluator(model).run(None, {ONNX_INPUT: obs.astype(np.float32)})
    return np.asarray(out[ONNX_OUTPUT] if isinstance(out, dict) else out[0])


def export_onnx(policy_dir: str | Path, samples: int = 256, atol: float = 1e-4) -> tuple[Path, float]:
    """Write ``policy_dir/policy.onnx`` from ``policy.pt`` and ``policy.json``; see the module docstring.

    Returns the path and the largest ``|ONNX − TorchScript|`` action difference over ``samples``
    random observations (:func:`sample_observations`). Raises PolicyExportError when the directory
    is not a policy, the network is not one this exporter knows, or the difference exceeds ``atol``.
    """
    import onnx

    policy_dir = Path(policy_dir)
    if policy_dir.is_file():
        policy_dir = policy_dir.parent
    script, meta = _load(policy_dir)
    module = module_from_torchscript(script)
    obs = sample_observations(script, samples)
    with torch.inference_mode():
        ref = script(torch.from_numpy(obs)).numpy()
        rebuilt = module(torch.from_numpy(obs)).numpy()
    if rebuilt.shape != ref.shape or not np.allclose(rebuilt, ref, atol=1e-6, rtol=0):
        raise PolicyExportError(f"{policy_dir / 'policy.pt'}: the rebuilt network differs from the TorchScript")
    with atomic_path(policy_dir / "policy.onnx") as tmp:
        _torch_export(module, obs.shape[1], tmp)
        model = onnx.load(str(tmp))
        del model.metadata_props[:]
        for key, value in meta.to_json().items():
            model.metadata_props.add(key=str(key), value=json.dumps(value))
        onnx.checker.check_model(model)
        err = float(np.max(np.abs(onnx_actions(model, obs) - ref)))
        if not err <= atol:
            raise PolicyExportError(f"{policy_dir}: ONNX actions differ from TorchScript by {err:.2e} (> {atol:g})")
        onnx.save(model, str(tmp))
    return policy_dir / "policy.onnx", err
