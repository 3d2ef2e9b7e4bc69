"""One evaluation cell: E seeded episodes of one controller on one track under one threshold setting.

:func:`run_cell` runs a cell (or a chunk of its episodes, joined by :func:`merge_chunks`) and
returns a :class:`CellResult`: its summary row, episode records and kept trajectories.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from smoothturn.controllers import Controller, make
from smoothturn.sim import Randomization, SimConfig
from smoothturn.task import Thresholds
from smoothturn.tracks import Track

from .episode import EpisodeBatch, decimation_for
from .metrics import lower_bound_time, summarize
from .perturb import Perturbation

#: Largest batch for batched controllers (the paper evaluates 512 envs at once).
MAX_BATCH = 512
#: Trajectories kept per cell for the plots (the first episodes).
NUM_TRAJECTORIES = 8

#: Episodes per cell when ``episodes`` is None and the controller sets no ``default_episodes``: 256 for
#: batched controllers (the paper used 512), fewer for one-env-at-a-time controllers.
DEFAULT_EPISODES_BATCHED = 256
DEFAULT_EPISODES_UNBATCHED = 16


def default_episodes(ctrl: Controller) -> int:
    """Episodes per cell for ``ctrl`` when none are asked for: its ``default_episodes`` if set, else
    :data:`DEFAULT_EPISODES_BATCHED` / :data:`DEFAULT_EPISODES_UNBATCHED`."""
    n = getattr(ctrl, "default_episodes", None)
    if n is not None:
        return int(n)
    return DEFAULT_EPISODES_BATCHED if ctrl.batched else DEFAULT_EPISODES_UNBATCHED


def thresholds_dict(th: Thresholds) -> dict:
    """``{"xy", "yaw_deg", "xy_stop", "yaw_stop_deg"}`` [m, deg] (:meth:`Thresholds.to_json`)."""
    return th.to_json()


def threshold_key(d: dict) -> tuple[str, ...]:
    """A threshold setting in file form (:func:`thresholds_dict`) as a hashable key of strings."""
    return tuple(str(d[k]) for k in Thresholds.JSON_KEYS)


def thresholds_slug(th: Thresholds) -> str:
    """``0.2-30-0.5-60``: a threshold setting in a name."""
    d = thresholds_dict(th)
    return "-".join(f"{d[k]:g}" if not isinstance(d[k], str) else d[k] for k in Thresholds.JSON_KEYS)


@dataclass
class CellResult:
    """One (controller, track, thresholds) cell: its summary row, episode records and trajectories.

    ``trajectories`` maps an episode index to an ``(T, 4)`` array of ``(t [s], x [m], y [m], speed [m/s])``.
    """

    row: dict
    records: list[dict] = field(default_factory=list)
    trajectories: dict[int, np.ndarray] = field(default_factory=dict)
    resumed: bool = False
    perturbation: Perturbation | None = None  #: what the cell ran under (None: plain)


_WORKER_CONTROLLERS: dict[str, Controller] = {}


def _worker_episode(args):
    """Pool task: one unbatched episode in this process (its controller built once per spec)."""
    spec, track, thresholds, episode, seed, time_limit, sim_config, rand, keep_traj, perturb = args
    ctrl = _WORKER_CONTROLLERS.get(spec)
    if ctrl is None:
        ctrl = _WORKER_CONTROLLERS[spec] = make(spec)
    b = EpisodeBatch(ctrl, track, thresholds, [episode], seed, time_limit, sim_config, rand, 1,
                     [episode] if keep_traj else [], perturb).run()
    return b.records(), {e: np.array(v) for e, v in b.traj.items()}


def run_cell(controller, track: Track, thresholds: Thresholds, episodes: int, seed: int = 0,
             time_limit: float = 10.0, sim_config: SimConfig | None = None, randomization=None,
             jobs: int = 1, pool=None, on_episodes=None, episode_ids=None,
             perturbation: Perturbation | None = None, label: str | None = None) -> CellResult:
    """Run one cell. ``controller`` is a spec (``controllers.make``) or a Controller instance.

    Batched controllers run ``min(episodes, MAX_BATCH)`` envs at once with ``jobs`` physics threads;
    unbatched ones one env at a time, spread over ``pool`` (a multiprocessing pool, specs only) when
    given. ``on_episodes(n)`` is called as episodes finish (progress). ``episode_ids``: run only
    these episodes of the cell's ``episodes`` (a chunk; :func:`merge_chunks` joins chunks).
    ``perturbation``: one :class:`~smoothturn.eval.perturb.Perturbation` for every episode (eval/perturb.py).
    ``label``: the row's ``controller`` (default: the spec, or the instance's ``name``).
    """
    rand = Randomization.evaluation() if randomization is None else randomization
    sim_config = SimConfig() if sim_config is None else sim_config
    ctrl = make(controller) if isinstance(controller, str) else controller
    traj_ids = list(range(min(NUM_TRAJECTORIES, episodes)))
    ids_all = list(range(episodes)) if episode_ids is None else [int(e) for e in episode_ids]
    records: list[dict] = []
    trajs: dict[int, np.ndarray] = {}
    t0 = time.perf_counter()
    if ctrl.batched:
        for lo in range(0, len(ids_all), MAX_BATCH):
            ids = ids_all[lo:lo + MAX_BATCH]
            b = EpisodeBatch(ctrl, track, thresholds, ids, seed, time_limit, sim_config, rand, jobs, traj_ids,
                             perturbation).run()
            records += b.records()
            trajs.update({e: np.array(v) for e, v in b.traj.items()})
            if on_episodes:
                on_episodes(len(ids))
    elif pool is not None and isinstance(controller, str):
        tasks = [(controller, track, thresholds, e, seed, time_limit, sim_config, rand, e in traj_ids, perturbation)
                 for e in ids_all]
        for recs, tr in pool.imap_unordered(_worker_episode, tasks):
            records += recs
            trajs.update(tr)
            if on_episodes:
                on_episodes(len(recs))
    else:
        for e in ids_all:
            b = EpisodeBatch(ctrl, track, thresholds, [e], seed, time_limit, sim_config, rand, 1,
                             [e] if e in traj_ids else [], perturbation).run()
            records += b.records()
            trajs.update({k: np.array(v) for k, v in b.traj.items()})
            if on_episodes:
                on_episodes(1)
    name = label or (controller if isinstance(controller, str) else ctrl.name)
    return _cell_result(name, ctrl.control_dt, track, thresholds, records, trajs, seed, time_limit, sim_config,
                        rand, time.perf_counter() - t0, perturbation)


def _cell_result(name: str, control_dt: float, track: Track, thresholds: Thresholds, records: list[dict], trajs,
                 seed: int, time_limit: float, sim_config: SimConfig, rand: Randomization, wall_s: float,
                 perturbation: Perturbation | None = None) -> CellResult:
    records = sorted(records, key=lambda r: r["episode"])
    dec = decimation_for(control_dt, sim_config.dt, name)
    p = perturbation if perturbation is not None and not perturbation.neutral else None
    row = {"controller": name, "track": track.name,
           "thresholds": thresholds_dict(thresholds), **summarize(records),
           "lower_bound_time": round(_lower_bound(track, thresholds, p.randomization(rand) if p else rand), 6),
           "control_dt": dec * sim_config.dt, "seed": int(seed), "time_limit": float(time_limit),
           "sim_dt": sim_config.dt, "wall_s": round(wall_s, 3), **({"perturb": p.to_json()} if p else {})}
    return CellResult(row, records, dict(trajs), perturbation=perturbation)


def merge_chunks(parts: list[tuple[CellResult, float, float]], track: Track, thresholds: Thresholds, seed: int,
                 time_limit: float, sim_config: SimConfig, rand: Randomization,
                 perturbation: Perturbation | None = None) -> CellResult:
    """One cell from chunks ``(CellResult, start, end)`` (``time.time()`` stamps) of its episodes.

    The row is computed from all records as :func:`run_cell` would; ``wall_s`` is the elapsed time
    from the first chunk's start to the last one's end.
    """
    records = [r for c, _, _ in parts for r in c.records]
    trajs = {e: a for c, _, _ in parts for e, a in c.trajectories.items()}
    first = parts[0][0].row
    wall = max(e for _, _, e in parts) - min(b for _, b, _ in parts)
    return _cell_result(first["controller"], first["control_dt"], track, thresholds, records, trajs, seed,
                        time_limit, sim_config, rand, wall, perturbation)


def _lower_bound(track: Track, thresholds: Thresholds | None, rand: Randomization) -> float:
    return lower_bound_time(track, thresholds, friction=max(rand.friction), init_xy=rand.init_xy,
                            init_speed=rand.init_lin_vel * math.sqrt(2))

