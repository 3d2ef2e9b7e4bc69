"""The cell cache of an ``--out`` folder: what a cell's key holds, and saving and loading finished cells.

A finished cell lives in ``cells/<slug>__<digest>/`` as ``episodes.jsonl`` (one record per
episode), ``traj.npz`` (the kept trajectories) and ``cell.json`` (``{"key", "row"}``, written last:
its presence marks the cell done). It is reused only when its key equals the key of the cell about
to run; a cell whose files are damaged or do not match is run again, with a warning.
"""
from __future__ import annotations

import hashlib
import inspect
import json
import re
import warnings
import zipfile
from dataclasses import asdict, replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from smoothturn import __version__
from smoothturn.controllers import Controller
from smoothturn.fileio import atomic_path, json_number, write_text_atomic
from smoothturn.sim import Randomization, SimConfig
from smoothturn.task import Thresholds
from smoothturn.tracks import Track

from .cells import NUM_TRAJECTORIES, CellResult, threshold_key, thresholds_dict
from .perturb import Perturbation

#: Bump when a cell's stored content changes meaning, so old cells are not reused.
CELL_FORMAT = 3  # 3: package versions, the controller's identity (source hash of a plug-in) in the key

#: The installed packages whose versions the numbers can depend on (physics, kinematics, QP, planner,
#: policies): recorded in ``results.json``'s ``config.packages`` and part of every cell's key.
NUMERIC_PACKAGES = ("mujoco", "numpy", "pin", "proxsuite", "casadi", "ruckig", "torch", "onnxruntime")


class CellCacheWarning(UserWarning):
    """A finished cell in ``--out`` is damaged or does not match its key; it is run again."""


def package_versions() -> dict[str, str | None]:
    """``{distribution: installed version or None}`` for :data:`NUMERIC_PACKAGES`."""
    out: dict[str, str | None] = {}
    for name in NUMERIC_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def source_hash(cls: type) -> str | None:
    """sha256 (16 hex digits) of the file that defines ``cls``; None when it has no source file."""
    try:
        path = inspect.getsourcefile(cls)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16] if path else None
    except (OSError, TypeError):
        return None


def controller_identity(spec: str | Controller, ctrl: Controller) -> dict:
    """What a controller's numbers depend on besides the package versions: its spec (or, for an
    instance, class and name), its :meth:`~smoothturn.controllers.base.Controller.fingerprint`, and
    for a plug-in (a class defined outside the smoothturn package) a hash of its module's source, so
    that an edited plug-in never reuses the cells of its previous code."""
    cls = type(ctrl)
    ident: dict = {"controller": spec if isinstance(spec, str) else f"{cls.__module__}.{cls.__qualname__}[{ctrl.name}]"}
    fp = ctrl.fingerprint()
    if fp is not None:
        ident["fingerprint"] = fp
    if cls.__module__.split(".")[0] != "smoothturn":
        ident["source"] = source_hash(cls)
    return ident


def identity_digest(ident: dict) -> str:
    """6 hex digits naming a controller identity (the label suffix of same-named controllers)."""
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:6]


def cell_key(identity: dict, track: Track, thresholds: Thresholds, episodes: int, seed: int, time_limit: float,
             sim_config: SimConfig, randomization: Randomization, perturbation: Perturbation | None = None,
             versions: dict | None = None) -> dict:
    """Everything a cell's numbers depend on; a finished cell is reused only when this matches exactly.

    ``identity``: :func:`controller_identity`; ``versions``: ``{"smoothturn", **package_versions()}``
    (default: the installed ones). A neutral perturbation (level 0, or 1 for scales) is the plain
    cell and has its key.
    """
    p = perturbation if perturbation is not None and not perturbation.neutral else None
    rand = p.randomization(randomization) if p else randomization
    versions = versions if versions is not None else {"smoothturn": __version__, **package_versions()}
    return {"format": CELL_FORMAT, **identity, "versions": versions, "track": track.to_json_dict(),
            "thresholds": thresholds_dict(thresholds), "episodes": int(episodes), "seed": int(seed),
            "time_limit": float(time_limit), "sim": asdict(replace(sim_config, decimation=0, nthread=0)),
            "randomization": jsonable(asdict(rand)), **({"perturb": p.to_json()} if p else {})}


def jsonable(x):
    """``x`` with numpy scalars as Python numbers and non-finite floats as JSON-safe values."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return json_number(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def cell_dirname(name: str, key: dict) -> str:
    """``<name>__<track>__<thresholds>[__<axis>=<level>]__<digest of the key>``: the folder of a cell
    of controller ``name`` (a spec or an instance's name; the digest tells same-named ones apart)."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    th_s = "-".join(threshold_key(key["thresholds"]))
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{name}__{key['track']['name']}__{th_s}")[:80]
    if "perturb" in key:
        slug += re.sub(r"[^A-Za-z0-9._=-]+", "-", f"__{key['perturb']['axis']}={key['perturb']['level']:g}")
    return f"{slug}__{digest}"


def save_cell(d: Path, key: dict, cell: CellResult) -> None:
    """Write a finished cell to ``d`` (``cell.json`` last: a cell without it is not finished)."""
    d.mkdir(parents=True, exist_ok=True)
    with atomic_path(d / "episodes.jsonl") as tmp, open(tmp, "w", encoding="utf-8") as f:
        for r in cell.records:
            f.write(json.dumps(r, default=str) + "\n")
    arrays: dict[str, Any] = {f"ep{e}": a for e, a in cell.trajectories.items()}
    with atomic_path(d / "traj.npz") as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)  # (T, 4): t, x, y, speed per kept episode
    write_text_atomic(d / "cell.json", json.dumps({"key": key, "row": cell.row}, indent=1))


class _Damaged(Exception):
    """Why a stored cell cannot be reused."""


def load_cell(d: Path, key: dict) -> CellResult | None:
    """The finished cell in ``d`` if its key is ``key``; None when ``d`` holds no finished cell.

    A cell whose ``cell.json``, ``episodes.jsonl`` or ``traj.npz`` is unreadable, incomplete or
    does not match ``key`` gives None too, after a :class:`CellCacheWarning` naming the problem
    (the caller runs the cell again and overwrites it).
    """
    if not (d / "cell.json").exists():
        return None
    try:
        return _read_cell(d, key)
    except _Damaged as exc:
        warnings.warn(f"cell {d.name} in {d.parent} {exc}; running it again", CellCacheWarning, stacklevel=3)
        return None


def _read_cell(d: Path, key: dict) -> CellResult:
    try:
        saved = json.loads((d / "cell.json").read_text(encoding="utf-8"))
        row, stored = saved["row"], saved["key"]
        episodes = int(row["episodes"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise _Damaged(f"has an unreadable cell.json ({type(exc).__name__})") from None
    if stored != json.loads(json.dumps(key)):
        raise _Damaged("was computed under other settings (its cell.json key differs)")
    try:
        lines = (d / "episodes.jsonl").read_text(encoding="utf-8").splitlines()
        records = [json.loads(line) for line in lines if line.strip()]
    except (OSError, ValueError) as exc:
        raise _Damaged(f"has an unreadable episodes.jsonl ({type(exc).__name__})") from None
    if [r.get("episode") for r in records] != list(range(episodes)):
        raise _Damaged(f"has {len(records)} of its {episodes} episode records")
    try:
        with np.load(d / "traj.npz") as z:
            trajs = {int(k[2:]): z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise _Damaged(f"has an unreadable traj.npz ({type(exc).__name__})") from None
    if sorted(trajs) != list(range(min(NUM_TRAJECTORIES, episodes))):
        raise _Damaged("has a traj.npz without its trajectories")
    return CellResult(row, records, trajs, resumed=True)
