"""The evaluation: controllers × tracks × thresholds (× perturbations), E seeded episodes per cell.

:func:`evaluate` builds every controller once, plans the cells, reuses the finished ones of
``out_dir`` (eval/cache.py), runs the rest (eval/schedule.py: here, in worker processes or as Ray
tasks; eval/cells.py: one cell; eval/episode.py: one batch of episodes) and writes the reports
(eval/report.py) as cells finish.
"""
from __future__ import annotations

import os
import sys
from collections import defaultdict
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from smoothturn import __version__, go2
from smoothturn.controllers import DEFAULT_EVAL_CONTROLLERS, Controller, load_builtin_modules, make
from smoothturn.sim import Randomization, SimConfig
from smoothturn.task import PAPER_THRESHOLDS, Thresholds
from smoothturn.tracks import PAPER_TRACKS, Track, load_track

from .cache import (
    cell_dirname,
    cell_key,
    controller_identity,
    identity_digest,
    jsonable,
    load_cell,
    package_versions,
    save_cell,
)
from .cells import CellResult, default_episodes, run_cell, thresholds_dict
from .episode import EpisodeBatch, EvalError, decimation_for, episode_seed
from .perturb import Perturbation
from .progress import CostProgress, prior_seconds_per_episode
from .report import write_plots, write_reports
from .schedule import CellPlan, Entry, ray_cpus, ray_init, run_cells

#: What ``smoothturn.eval.runner`` offers, with names of eval/episode.py and eval/cells.py that it has
#: always offered (prefer importing them from ``smoothturn.eval``).
__all__ = ["EpisodeBatch", "EvalError", "Results", "decimation_for", "default_controllers", "episode_seed",
           "evaluate", "run_cell"]


def default_controllers() -> list[str]:
    """The shipped comparison, ``DEFAULT_EVAL_CONTROLLERS`` (in order), after building each once.

    Raises EvalError naming every default controller that cannot be built and why (e.g. a shipped
    policy missing from the install), rather than comparing fewer controllers; EvalError too when
    none is registered.
    """
    load_builtin_modules()
    names = list(DEFAULT_EVAL_CONTROLLERS)
    if not names:
        raise EvalError("no controllers are registered for the default comparison; name them with --controller")
    broken = []
    for name in names:
        try:
            make(name)
        except Exception as exc:  # noqa: BLE001 — any reason is reported, with the controller's name
            why = (str(exc).strip().splitlines() or [""])[0]
            broken.append(f"controller {name!r} cannot be built ({type(exc).__name__}: {why})")
    if broken:
        raise EvalError(f"the default comparison ({', '.join(names)}) cannot run: {'; '.join(broken)}. "
                        f"Reinstall smoothturn (the shipped policies are package data), or choose controllers "
                        f"with --controller")
    return names


@dataclass
class Results:
    """What :func:`evaluate` returns: the run's config, one summary row per cell, and the cells."""

    config: dict
    cells: list[CellResult]
    out_dir: Path | None = None
    metrics: bool = False  #: table.md shows the effort/quality columns

    @property
    def runs(self) -> list[dict]:
        return [c.row for c in self.cells]

    def table(self) -> str:
        """The Table-1 style markdown (what ``table.md`` holds)."""
        from .report import table_markdown
        return table_markdown(self)

    def to_json(self) -> dict:
        return {"config": self.config, "runs": self.runs}


def evaluate(controllers=None, tracks=None, thresholds=None, episodes: int | None = None, seed: int = 0,
             out_dir=None, jobs: int | None = None, time_limit: float | None = None,
             sim_config: SimConfig | None = None, progress: bool = True, plots: bool = True,
             randomization: Randomization | None = None, perturb=None, backend: str = "local",
             address: str | None = None, metrics: bool = False, fresh: bool = False) -> Results:
    """Evaluate every controller on every track under every threshold setting.

    Args:
        controllers: specs (``"stand"``, ``"name:arg"``, ``"module:Class"``) or Controller instances;
            ``None`` = the shipped comparison (:func:`default_controllers`; EvalError when one of it
            cannot be built). A row's ``controller`` is its label: the spec, or an instance's
            ``label`` (else its ``name``); controllers that would share a label and differ (another
            configuration, class or fingerprint) get ``#`` and 6 hex digits of their identity appended.
        tracks: names, track files or :class:`Track` objects; ``None`` = the four paper tracks.
        thresholds: :class:`Thresholds` or ``"XY,YAW_DEG,XY_STOP,YAW_STOP_DEG"`` strings; ``None`` = the paper's four.
        episodes: episodes per cell; episode ``i`` is randomized from ``(seed, i)`` alone. ``None`` =
            each controller's :func:`default_episodes` (256 for the policies, 64 for the MPCs).
        out_dir: where results, per-episode records and plots go (``None`` = keep in memory). Finished
            cells found there with the same key (eval/cache.py: settings, controller identity,
            package versions) are reused, not rerun; damaged ones are rerun with a warning.
        jobs: cores (≥ 1); ``None`` = all. With controllers given as specs, cells (or chunks of the
            expensive cells' episodes) run in ``jobs`` single-threaded worker processes; otherwise one
            cell at a time in this process with ``jobs`` physics threads (eval/schedule.py).
        time_limit: episode limit [s] for every track; ``None`` = each track's own
            (:meth:`Track.effective_time_limit`: its file's ``time_limit``, else 10 s for the paper's
            tracks and ``max(10 s, length / 1 m/s + turning / 2 rad/s)`` for others).
        sim_config: physics (its ``dt``; decimation follows each controller).
        plots: write PNG plots to ``out_dir/plots`` at the end.
        perturb: a :class:`~smoothturn.eval.perturb.Perturbation` (or ``"AXIS=LEVEL"``), or a list of
            them: every cell runs under each (eval/perturb.py). ``None`` = none (the plain evaluation,
            which a neutral level reproduces exactly).
        backend: ``"local"`` (worker processes on this machine) or ``"ray"`` (cells and episode chunks
            as Ray tasks, one CPU each, on the cluster at ``address``; ``None`` = a local Ray instance).
        metrics: add the effort/quality columns to ``table.md``.
        fresh: ignore (and overwrite) the finished cells of ``out_dir``.
    Returns:
        :class:`Results`; rows as described in docs/eval.md.
    Raises:
        UnknownControllerError, TrackFileError, ValueError (bad thresholds, perturbations), EvalError.
    """
    _check_settings(episodes, seed, time_limit, jobs, backend, address)
    controllers = default_controllers() if controllers is None else controllers
    controllers = [controllers] if isinstance(controllers, (str, Controller)) else list(controllers)
    if backend == "ray" and not all(isinstance(c, str) for c in controllers):
        raise EvalError("the ray backend needs controllers given as specs (names), not instances")
    track_list, th_list, perts = _as_tracks(tracks), _as_thresholds(thresholds), _as_perturbations(perturb)
    sim_config = SimConfig() if sim_config is None else sim_config
    rand = Randomization.evaluation() if randomization is None else randomization
    ray = ray_init(address) if backend == "ray" else None
    jobs = int(jobs or (ray_cpus(ray) if ray is not None else None) or os.cpu_count() or 1)
    limits = {t.name: float(time_limit) if time_limit is not None else t.effective_time_limit() for t in track_list}
    for p in perts:  # a latency that is not a multiple of the sim dt fails before any work
        if p is not None:
            p.sim_decimation(1, sim_config.dt)
    entries = controller_entries(controllers, episodes, sim_config)
    versions = {"smoothturn": __version__, **package_versions()}
    config = _run_config(entries, track_list, th_list, perts, seed, time_limit, limits, sim_config, rand, jobs,
                         versions, ray is not None)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    cells = [(th, e, p, t) for th in th_list for e in entries for p in perts for t in track_list]
    plan = [CellPlan(n, e, t, th, p, limits[t.name], {}, None) for n, (th, e, p, t) in enumerate(cells)]
    slots = _plan_keys_and_reuse(plan, seed, sim_config, rand, versions, out, fresh)
    results = Results(config, [], out, metrics=metrics)
    priors = {e.label: prior_seconds_per_episode(e.probe, max(limits.values())) for e in entries}
    _run_plan(plan, slots, results, CostProgress([(c.entry.label, c.entry.episodes) for c in plan], priors, progress),
              jobs, seed, sim_config, rand, ray)
    if out is not None and plots:
        write_plots(results, out)
    skipped = sum(c.resumed for c in results.cells)
    if skipped and progress:
        print(f"smoothturn eval: reused {skipped} finished cell(s) from {out}", file=sys.stderr)
    return results


def _run_plan(plan: list[CellPlan], slots: list[CellResult | None], results: Results, bar: CostProgress, jobs: int,
              seed: int, sim_config: SimConfig, rand: Randomization, ray) -> None:
    """Run the cells of ``plan`` not in ``slots`` (the reused ones), saving each and rewriting the
    reports of ``results.out_dir`` as it finishes."""
    out = results.out_dir

    def finished(c: CellPlan, cell: CellResult) -> None:
        bar.cell_done(c.entry.label, c.entry.episodes, cell.row["wall_s"])
        cell.row["cell"] = c.cell_dir.name if c.cell_dir is not None else None
        if c.cell_dir is not None:
            save_cell(c.cell_dir, c.key, cell)
        slots[c.n] = cell
        results.cells = [x for x in slots if x is not None]
        if out is not None:
            write_reports(results, out)

    try:
        for c in plan:
            if slots[c.n] is not None:  # reused from disk
                bar.cell_done(c.entry.label, c.entry.episodes, None, refresh=False)
        results.cells = [x for x in slots if x is not None]
        if out is not None and results.cells:
            write_reports(results, out)
        run_cells([c for c in plan if slots[c.n] is None], jobs, seed, sim_config, rand, bar, finished, ray)
    finally:
        bar.close()


def _check_settings(episodes, seed, time_limit, jobs, backend, address) -> None:
    """EvalError for a setting out of range, before any work."""
    if backend not in ("local", "ray"):
        raise EvalError(f"unknown backend {backend!r}; choose local or ray")
    if backend == "local" and address is not None:
        raise EvalError("--address is for --backend ray")
    if jobs is not None and jobs < 1:
        raise EvalError(f"--jobs must be >= 1 (got {jobs}); leave it out to use every core")
    if episodes is not None and episodes < 1:
        raise EvalError("--episodes must be >= 1")
    if seed < 0:
        raise EvalError("--seed must be >= 0")
    if time_limit is not None and not time_limit > 0:
        raise EvalError("--time-limit must be > 0")


def controller_entries(controllers: list, episodes: int | None, sim_config: SimConfig) -> list[Entry]:
    """Each controller built once (unknown names and bad control periods fail before any work),
    labelled uniquely: controllers that would share a label and differ in identity get
    ``#<6 hex digits of the identity>`` appended; the same controller given twice is an EvalError."""
    entries = []
    for c in controllers:
        ctrl = make(c) if isinstance(c, str) else c
        label = c if isinstance(c, str) else (getattr(ctrl, "label", None) or ctrl.name)
        decimation_for(ctrl.control_dt, sim_config.dt, label)
        n = int(episodes) if episodes is not None else default_episodes(ctrl)
        name = c if isinstance(c, str) else ctrl.name
        entries.append(Entry(label, name, c, ctrl, controller_identity(c, ctrl), n))
    groups = defaultdict(list)
    for e in entries:
        groups[e.label].append(e)
    for label, group in groups.items():
        if len(group) > 1:
            digests = [identity_digest(e.identity) for e in group]
            if len(set(digests)) < len(group):
                raise EvalError(f"controller {label!r} is given twice (same class, configuration and code)")
            for e, d in zip(group, digests, strict=True):
                e.label = f"{label}#{d}"
    if len({e.label for e in entries}) < len(entries):
        raise EvalError(f"two controllers share a label: {', '.join(e.label for e in entries)}; set their label")
    return entries


def _run_config(entries, track_list, th_list, perts, seed, time_limit, limits, sim_config, rand, jobs, versions,
                ray: bool) -> dict:
    """``results.json``'s ``config``: what the whole evaluation ran with."""
    config = {
        "controllers": [e.label for e in entries],
        "tracks": [t.to_json_dict() for t in track_list],
        "thresholds": [thresholds_dict(t) for t in th_list],
        "episodes": {e.label: e.episodes for e in entries}, "seed": int(seed),
        "time_limit": float(time_limit) if time_limit is not None else _one_or_per_track(limits),
        "sim": jsonable(asdict(replace(sim_config, nthread=jobs))), "randomization": jsonable(asdict(rand)),
        "jobs": jobs, "smoothturn_version": versions["smoothturn"],
        "packages": {k: v for k, v in versions.items() if k != "smoothturn"},
        "lower_bound": {"v_max": go2.TOP_SPEED, "friction": max(rand.friction), "gravity": 9.81,
                        "method": "point mass, bang-bang from the initial-speed noise, turns ignored; "
                                  "see docs/eval.md"},
    }
    if perts != [None]:
        config["perturb"] = [p.to_json() for p in perts]
    if ray:
        config["backend"] = "ray"
    return config


def _plan_keys_and_reuse(plan: list[CellPlan], seed, sim_config, rand, versions, out: Path | None,
                         fresh: bool) -> list[CellResult | None]:
    """Set each planned cell's key and folder; the finished cells of ``out`` (None for the others)."""
    slots: list[CellResult | None] = [None] * len(plan)
    for c in plan:
        c.key = cell_key(c.entry.identity, c.track, c.thresholds, c.entry.episodes, seed, c.time_limit, sim_config,
                         rand, c.perturbation, versions)
        if out is None:
            continue
        c.cell_dir = out / "cells" / cell_dirname(c.entry.name, c.key)
        cell = None if fresh else load_cell(c.cell_dir, c.key)
        if cell is not None:
            cell.perturbation = c.perturbation
            cell.row["controller"] = c.entry.label
            slots[c.n] = cell
    return slots


def _as_tracks(tracks) -> list[Track]:
    if tracks is None:
        tracks = PAPER_TRACKS
    if isinstance(tracks, (str, Track)):
        tracks = [tracks]
    return [t if isinstance(t, Track) else load_track(t) for t in tracks]


def _as_thresholds(thresholds) -> list[Thresholds]:
    if thresholds is None:
        return list(PAPER_THRESHOLDS)
    if isinstance(thresholds, (str, Thresholds)):
        thresholds = [thresholds]
    return [t if isinstance(t, Thresholds) else Thresholds.parse(t) for t in thresholds]


def _as_perturbations(perturb) -> list:
    """``[None]`` (plain), or the Perturbations of ``perturb`` (one or a list; ``"AXIS=LEVEL"`` strings parsed)."""
    if perturb is None:
        return [None]
    if isinstance(perturb, (str, Perturbation)):
        perturb = [perturb]
    perts = [p if isinstance(p, Perturbation) else Perturbation.parse(p) for p in perturb]
    if not perts:
        raise EvalError("no perturbation levels given")
    if len({(p.axis, p.level) for p in perts}) != len(perts):
        raise EvalError("a perturbation is given twice")
    return perts


def _one_or_per_track(limits: dict[str, float]):
    """One number when every track has the same time limit, else ``{track: seconds}``."""
    values = set(limits.values())
    return values.pop() if len(values) == 1 else dict(limits)
