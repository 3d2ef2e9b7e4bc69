"""Where the cells of an evaluation run: in this process, in worker processes, or as Ray tasks.

:func:`run_cells` takes the cells still to run and calls ``finished(cell plan, CellResult)`` as
each completes, in any order. Episode seeding makes the numbers independent of where they ran.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smoothturn.controllers import Controller
from smoothturn.sim import Randomization, SimConfig
from smoothturn.task import Thresholds
from smoothturn.tracks import Track

from .cells import CellResult, merge_chunks, run_cell, thresholds_slug
from .episode import EvalError
from .perturb import Perturbation
from .progress import CostProgress

#: Environment variable that caps the threads a controller may start (set to 1 in worker processes).
THREADS_ENV = "SMOOTHTURN_THREADS"


@dataclass
class Entry:
    """One controller of an evaluation: its table label (unique in the evaluation), its spec or
    instance, the instance built from it up front, what its cells' keys hold about it, and its
    episodes per cell. ``name`` (the spec, or the instance's name) names its cell folders."""

    label: str
    name: str
    spec: str | Controller
    probe: Controller
    identity: dict
    episodes: int


@dataclass
class CellPlan:
    """One cell of an evaluation: where it is in the plan, what it runs, its key and folder."""

    n: int
    entry: Entry
    track: Track
    thresholds: Thresholds
    perturbation: Perturbation | None
    time_limit: float
    key: dict
    cell_dir: Path | None


def single_thread_worker() -> None:
    """Pool initializer: one thread per worker process (torch, OpenMP, the controllers' QP pools)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ[THREADS_ENV] = "1"
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass


def worker_cell(args):
    """Pool task: a chunk of a cell's episodes in this (single-threaded) process; returns
    ``(plan index, CellResult, start, end)`` (``time.time()`` stamps)."""
    n, spec, label, track, thresholds, episodes, ids, seed, time_limit, sim_config, rand, perturb = args
    start = time.time()
    cell = run_cell(spec, track, thresholds, episodes, seed, time_limit, sim_config, rand, jobs=1, episode_ids=ids,
                    perturbation=perturb, label=label)
    return n, cell, start, time.time()


def chunk_counts(costs: list[float], episodes: list[int], jobs: int, min_chunk: list[int]) -> list[int]:
    """Chunks per cell for ``jobs`` workers: 1 each when there are enough cells to keep the workers
    busy (≥ 2 per worker); otherwise a cell is split in proportion to its share of the estimated
    cost (at most ``jobs`` chunks of ≥ ``min_chunk[i]`` episodes), so that an expensive cell (an
    MPC's) does not run alone on one core while the others idle."""
    if len(costs) >= 2 * jobs or jobs <= 1:
        return [1] * len(costs)
    share = sum(costs) / jobs
    return [int(max(1, min(jobs, round(c / share) if share > 0 else 1, e // m)))
            for c, e, m in zip(costs, episodes, min_chunk, strict=True)]


def run_cells(todo: list[CellPlan], jobs: int, seed: int, sim_config: SimConfig, rand: Randomization,
              bar: CostProgress, finished: Callable[[CellPlan, CellResult], None], ray=None) -> None:
    """Run the cells of ``todo``, calling ``finished`` for each.

    With controllers given as specs, cells (or, when there are fewer than two per worker, chunks of
    the expensive cells' episodes: :func:`chunk_counts`) run in ``jobs`` single-threaded worker
    processes, or as Ray tasks when ``ray`` (the module) is given; otherwise one cell at a time in
    this process with ``jobs`` physics threads.
    """
    if not todo:
        return
    eps = [c.entry.episodes for c in todo]
    counts = chunk_counts([e * bar.rate[c.entry.label] for c, e in zip(todo, eps, strict=True)], eps, jobs,
                          [16 if c.entry.probe.batched else 1 for c in todo])
    if ray is not None or (jobs > 1 and sum(counts) > 1 and all(isinstance(c.entry.spec, str) for c in todo)):
        _run_in_workers(todo, counts, jobs, seed, sim_config, rand, bar, finished, ray)
    else:
        _run_here(todo, jobs, seed, sim_config, rand, bar, finished)


def _run_in_workers(todo, counts, jobs, seed, sim_config, rand, bar, finished, ray) -> None:
    """Cells (or chunks of a cell's episodes) in worker processes or Ray tasks: the controllers'
    Python work then runs on every core, not just the physics and the QPs."""
    tasks = [(i, c.entry.spec, c.entry.label, c.track, c.thresholds, c.entry.episodes, ids.tolist(), seed,
              c.time_limit, sim_config, rand, c.perturbation)
             for i, (c, k) in enumerate(zip(todo, counts, strict=True))
             for ids in np.array_split(np.arange(c.entry.episodes), k)]
    parts: dict[int, list] = {i: [] for i in range(len(todo))}
    pool = None
    try:
        if ray is not None:
            bar.set_description(f"{len(todo)} cells as {len(tasks)} Ray tasks")
            done_iter = _ray_unordered(ray, tasks)
        else:
            pool = mp.get_context("spawn").Pool(min(jobs, len(tasks)), initializer=single_thread_worker)
            bar.set_description(f"{len(todo)} cells on {min(jobs, len(tasks))} processes")
            done_iter = pool.imap_unordered(worker_cell, tasks)
        for i, chunk, start, end in done_iter:
            parts[i].append((chunk, start, end))
            if len(parts[i]) == counts[i]:
                c = todo[i]
                finished(c, merge_chunks(parts.pop(i), c.track, c.thresholds, seed, c.time_limit, sim_config, rand,
                                         c.perturbation))
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def _run_here(todo, jobs, seed, sim_config, rand, bar, finished) -> None:
    """One cell at a time in this process; an unbatched spec's episodes over a process pool."""
    pool = None
    try:
        for c in todo:
            e = c.entry
            bar.set_description(f"{e.label} {c.track.name} {thresholds_slug(c.thresholds)}"
                                + (f" {c.perturbation.label}" if c.perturbation else ""))
            use_pool = isinstance(e.spec, str) and not e.probe.batched and jobs > 1 and e.episodes > 1
            if use_pool and pool is None:
                pool = mp.get_context("spawn").Pool(min(jobs, e.episodes))
            cell = run_cell(e.spec, c.track, c.thresholds, e.episodes, seed, c.time_limit, sim_config, rand, jobs,
                            pool if use_pool else None, on_episodes=lambda k, label=e.label: bar.episodes(label, k),
                            perturbation=c.perturbation, label=e.label)
            finished(c, cell)
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


# --------------------------------------------------------------------------- the Ray backend


def ray_init(address: str | None):
    """The ``ray`` module, connected to ``address`` (``None``: a local instance started here)."""
    try:
        import ray
    except ImportError:
        raise EvalError("--backend ray needs Ray: pip install 'smoothturn[ray]'") from None
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"address": address} if address else {}
        # Workers on this machine import this interpreter's smoothturn; on a cluster, install it on every node.
        ray.init(**kwargs, include_dashboard=False, log_to_driver=False, configure_logging=False,
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", THREADS_ENV: "1"}})
    return ray


def ray_cpus(ray) -> int:
    """The CPUs of the Ray cluster (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _ray_cell(args):
    """Ray task: :func:`worker_cell` in a single-threaded worker."""
    single_thread_worker()
    return worker_cell(args)


def _ray_unordered(ray, tasks):
    """Results of ``worker_cell`` over ``tasks`` as Ray tasks (one CPU each), in completion order."""
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_cell)
    pending = [remote.remote(t) for t in tasks]
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        for ref in pending:  # interrupted: stop the rest
            ray.cancel(ref, force=True)
