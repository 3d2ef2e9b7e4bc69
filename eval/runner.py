"""The evaluation runner: controllers × tracks × thresholds, E seeded episodes per cell.

One control step of an episode batch, top to bottom (:meth:`EpisodeBatch.step`)::

    commands  = GoalTracker lookahead + time left          (controllers.Commands)
    cmd       = controller.act(state, commands)            exception → every active env errors
    bad rows  = non-finite commands                        → those envs error, get a stand command
    state     = sim.step(cmd)
    tracker.update(pose, speed, yaw rate)
    outcomes  : error > fall > success > timeout           (first one wins, the env is then ignored)

Episode ``i`` of a run with seed ``s`` draws its randomization from ``SeedSequence([s, i])`` alone,
so every controller, track and threshold setting faces the same initial states and frictions.
"""
from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from smoothturn import __version__, go2
from smoothturn.controllers import DEFAULT_EVAL_CONTROLLERS, Commands, Controller, make
from smoothturn.fileio import atomic_path, json_number, write_text_atomic
from smoothturn.sim import MotorCommand, Randomization, SimConfig, Simulation
from smoothturn.task import PAPER_THRESHOLDS, GoalTracker, Thresholds
from smoothturn.tracks import PAPER_TRACKS, Track, load_track

from .effort import SAMPLE_PERIOD, EffortMeter
from .metrics import lower_bound_time, summarize
from .perturb import Perturbation

#: Largest batch for batched controllers (the paper evaluates 512 envs at once).
MAX_BATCH = 512
#: Trajectories kept per cell for the plots (the first episodes).
NUM_TRAJECTORIES = 8
#: Environment variable that caps the threads a controller may start (set to 1 in worker processes).
THREADS_ENV = "SMOOTHTURN_THREADS"
#: Bump when a cell's stored content changes meaning, so old cells are not reused.
CELL_FORMAT = 2  # 2: effort metrics in rows and records


class EvalError(ValueError):
    """A bad evaluation setting (e.g. a control period that is not a multiple of the sim dt)."""


def episode_seed(seed: int, episode: int) -> np.random.SeedSequence:
    """The randomization seed of episode ``episode`` in a run seeded ``seed`` (both ≥ 0)."""
    return np.random.SeedSequence([int(seed), int(episode)])


def decimation_for(control_dt: float, sim_dt: float, name: str = "controller") -> int:
    """Physics steps per control step, ``round(control_dt / sim_dt)``; EvalError if not a multiple."""
    dec = int(round(control_dt / sim_dt))
    if dec < 1 or abs(dec * sim_dt - control_dt) > 1e-9 * max(1.0, control_dt):
        raise EvalError(f"controller {name!r}: control_dt {control_dt:g} s is not a multiple of the sim dt "
                        f"{sim_dt:g} s; choose --sim-dt dividing {control_dt:g}")
    return dec


def default_controllers() -> list[str]:
    """The shipped comparison, ``DEFAULT_EVAL_CONTROLLERS`` (in order), after building each once.

    Raises EvalError naming every default controller that cannot be built and why (e.g. a shipped
    policy missing from the install), rather than comparing fewer controllers; EvalError too when
    none is registered.
    """
    from smoothturn.controllers.base import _load_builtin_modules
    _load_builtin_modules()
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


# --------------------------------------------------------------------------- thresholds in files


def thresholds_dict(th: Thresholds) -> dict:
    """``{"xy", "yaw_deg", "xy_stop", "yaw_stop_deg"}`` [m, deg] (:meth:`Thresholds.to_json`)."""
    return th.to_json()


def thresholds_slug(th: Thresholds) -> str:
    d = thresholds_dict(th)
    return "-".join(f"{d[k]:g}" if not isinstance(d[k], str) else d[k] for k in ("xy", "yaw_deg", "xy_stop", "yaw_stop_deg"))


# --------------------------------------------------------------------------- one batch of episodes


def _stand_rows(n: int) -> tuple[np.ndarray, ...]:
    c = MotorCommand.pd(np.tile(go2.DEFAULT_JOINT_POS, (n, 1)), go2.STAND_KP, go2.STAND_KD)
    return c.q, c.dq, c.kp, c.kd, c.tau


def _one_line(exc: BaseException, where: str) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__} in {where}: {msg[0] if msg else ''}".rstrip(": ")


class EpisodeBatch:
    """``len(episodes)`` episodes of one controller on one track, stepped together in one Simulation.

    Build it, then call :meth:`step` until it returns False (or use :meth:`run`); :meth:`records`
    gives one dict per episode. ``traj_episodes`` are the episode indices whose ``(x, y, speed)`` is
    kept every control step.
    """

    def __init__(self, controller: Controller, track: Track, thresholds: Thresholds, episodes, seed: int,
                 time_limit: float, sim_config: SimConfig = SimConfig(),
                 randomization: Randomization | None = None, nthread: int = 1, traj_episodes=(),
                 perturbation: Perturbation | None = None):
        self.controller = controller
        self.track = track
        self.time_limit = float(time_limit)
        self.episodes = np.asarray(list(episodes), dtype=int)
        B = self.num_envs = len(self.episodes)
        dec = decimation_for(controller.control_dt, sim_config.dt, getattr(controller, "name", "controller"))
        self.control_dt = dec * sim_config.dt
        self.num_steps = int(math.ceil(self.time_limit / self.control_dt - 1e-9))
        rand = Randomization.evaluation() if randomization is None else randomization
        p = self.perturbation = perturbation
        if p is not None:
            rand = p.randomization(rand)
            sim_dec = p.sim_decimation(dec, sim_config.dt)
        else:
            sim_dec = dec
        self.sim = Simulation(B, replace(sim_config, decimation=sim_dec, nthread=max(1, min(nthread, B))), rand)
        start = np.tile(np.asarray(track.start_w, dtype=float), (B, 1))
        self.state = self.sim.reset(None, start, seeds=[episode_seed(seed, i) for i in self.episodes])
        # what the controller reads (the true state unless a latency/noise perturbation intervenes)
        self.layer = p.layer(self.sim, self.episodes, seed, self.control_dt, self.time_limit) if p is not None else None
        self.seen = self.layer.observe(self.state) if self.layer is not None else self.state
        self.effort = EffortMeter(self.sim)
        self._sample_every = max(1, int(round(SAMPLE_PERIOD / self.control_dt)))
        self.initial = {"pose_w": self.state.pose_w.copy(), "lin_vel_w": self.state.base_lin_vel_w[:, :2].copy(),
                        "friction": self.sim.friction.copy(), "added_mass": self.sim.added_mass.copy()}
        self.tracker = GoalTracker(B, track.num_goals, thresholds, max(1, int(controller.n_lookahead)))
        self.tracker.reset(np.arange(B), np.repeat(np.asarray(track.goals_w, dtype=float)[None], B, axis=0))
        self.n = 0  # control steps taken
        self.outcome = np.full(B, None, dtype=object)
        self.reason = np.full(B, None, dtype=object)
        self.detail = np.full(B, None, dtype=object)
        self.end_time = np.zeros(B)
        self.end_k = np.zeros(B, dtype=int)
        self.events: list[dict] = [{} for _ in range(B)]
        self.path_length = np.zeros(B)
        self.max_speed = np.zeros(B)
        self._xy = self.state.base_pos_w[:, :2].copy()
        keep = set(map(int, traj_episodes))
        self._traj_rows = {int(e): j for j, e in enumerate(self.episodes) if int(e) in keep}
        self.traj = {e: [self._sample(j)] for e, j in self._traj_rows.items()}
        try:
            controller.reset(np.arange(B), self.commands(), self.seen)
        except Exception as exc:  # noqa: BLE001 — a plug-in's failure fails its episodes, not the run
            self._finish(self.active, "error", _one_line(exc, "reset()"), traceback.format_exc())

    @property
    def active(self) -> np.ndarray:
        """``(B,)`` True for episodes still running."""
        return self.outcome == None  # noqa: E711 — elementwise on an object array

    @property
    def time(self) -> float:
        return self.n * self.control_dt

    def commands(self) -> Commands:
        tr = self.tracker
        B = self.num_envs
        return Commands(lookahead_b=tr.lookahead(self.seen.pose_w), goals_w=tr.goals_w.copy(),
                        num_goals=tr.num_goals.copy(), k=tr.k.copy(),
                        time_left=np.full(B, max(self.time_limit - self.time, 0.0)),
                        episode_length=np.full(B, self.time_limit))

    def _sample(self, j: int) -> tuple[float, float, float, float]:
        s = self.state
        return (self.time, float(s.base_pos_w[j, 0]), float(s.base_pos_w[j, 1]), float(s.planar_speed[j]))

    def _finish(self, mask, outcome: str, reason: str | None = None, detail: str | None = None) -> None:
        for j in np.flatnonzero(mask & self.active):
            self.outcome[j] = outcome
            self.reason[j] = reason
            self.detail[j] = detail
            self.end_time[j] = self.time
            self.end_k[j] = self.tracker.k[j]
            try:
                self.events[j] = dict(self.controller.episode_events(int(j)) or {})
            except Exception as exc:  # noqa: BLE001
                self.events[j] = {"episode_events_error": _one_line(exc, "episode_events()")}

    def step(self) -> bool:
        """One control step for every env; returns whether any episode is still running."""
        active = self.active
        if not active.any():
            return False
        B = self.num_envs
        rows = None
        try:
            cmd = self.controller.act(self.seen, self.commands())
            if not isinstance(cmd, MotorCommand):
                raise TypeError(f"act() returned {type(cmd).__name__}, expected MotorCommand")
            rows = [a.copy() for a in cmd.as_arrays(B)]
        except Exception as exc:  # noqa: BLE001
            self._finish(active, "error", _one_line(exc, "act()"), traceback.format_exc())
        if rows is None:
            rows = list(_stand_rows(B))
        else:
            finite = MotorCommand(*rows).finite_mask()
            bad = ~finite & self.active
            if bad.any():
                names = ("q", "dq", "kp", "kd", "tau")
                for j in np.flatnonzero(bad):
                    which = [n for n, a in zip(names, rows) if not np.isfinite(a[j]).all()]
                    self._finish(np.arange(B) == j, "error", f"non-finite MotorCommand ({', '.join(which)}) "
                                 f"at t={self.time:.2f} s")
        idle = ~self.active  # finished envs (and the ones just failed) hold a stand command
        if idle.any():
            for a, s in zip(rows, _stand_rows(int(idle.sum()))):
                a[idle] = s
        moving = self.active
        step = lambda c: self.effort.step(self.sim.step, c, moving)  # noqa: E731
        if self.layer is None:
            self.state = self.seen = step(MotorCommand(*rows))
        else:
            self.state = self.layer.step(MotorCommand(*rows), self.time, step)
            self.seen = self.layer.observe(self.state)
        self.n += 1
        s = self.state
        if self.n % self._sample_every == 0:
            self.effort.sample(s, moving)
        xy = s.base_pos_w[:, :2]
        act = self.active
        self.path_length[act] += np.linalg.norm(xy - self._xy, axis=1)[act]
        self.max_speed[act] = np.maximum(self.max_speed[act], s.planar_speed[act])
        self._xy = xy.copy()
        for e, j in self._traj_rows.items():
            if act[j]:
                self.traj[e].append(self._sample(j))
        self.tracker.update(s.pose_w, s.planar_speed, s.yaw_rate)
        self._finish(s.diverged, "error", f"physics diverged at t={self.time:.2f} s")
        self._finish(s.fallen, "fall", "fall: base/knee ground contact or tilt past the limit")
        self._finish(self.tracker.done, "success")
        if self.n >= self.num_steps:
            self._finish(self.active, "timeout", f"time limit {self.time_limit:g} s reached with "
                         "goals left")
        return bool(self.active.any())

    def run(self, on_step=None) -> EpisodeBatch:
        while self.step():
            if on_step is not None:
                on_step(self)
        return self

    def records(self) -> list[dict]:
        """One JSON-ready dict per episode (see docs/eval.md for the fields)."""
        ini = self.initial
        out = []
        for j, e in enumerate(self.episodes):
            t = float(self.end_time[j])
            out.append({
                "episode": int(e), "outcome": self.outcome[j], "time": round(t, 6),
                "goals_reached": int(self.end_k[j]), "num_goals": int(self.track.num_goals),
                "path_length": round(float(self.path_length[j]), 6),
                "mean_speed": round(float(self.path_length[j]) / t, 6) if t > 0 else 0.0,
                "max_speed": round(float(self.max_speed[j]), 6),
                "reason": self.reason[j],
                "events": self.events[j],
                "initial": {"pose_w": [round(float(v), 9) for v in ini["pose_w"][j]],
                            "lin_vel_w": [round(float(v), 9) for v in ini["lin_vel_w"][j]],
                            "friction": round(float(ini["friction"][j]), 9),
                            "added_mass": round(float(ini["added_mass"][j]), 9)},
                **self.effort.record(j, float(self.path_length[j])),
                **({"perturb": {**self.perturbation.to_json(), **self.layer.episode_info(j, t)}}
                   if self.layer is not None else {}),
                **({"traceback": self.detail[j][-4000:]} if self.detail[j] else {}),
            })
        return out


# --------------------------------------------------------------------------- one cell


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


def _single_thread_worker() -> None:
    """Pool initializer: one thread per worker process (torch, OpenMP, the controllers' QP pools)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ[THREADS_ENV] = "1"
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass


def _worker_cell(args):
    """Pool task: a chunk of a cell's episodes in this (single-threaded) process; returns
    ``(plan index, CellResult, start, end)`` (``time.time()`` stamps)."""
    n, spec, track, thresholds, episodes, ids, seed, time_limit, sim_config, rand, perturb = args
    start = time.time()
    cell = run_cell(spec, track, thresholds, episodes, seed, time_limit, sim_config, rand, jobs=1, episode_ids=ids,
                    perturbation=perturb)
    return n, cell, start, time.time()


def _chunks(costs: list[float], episodes: list[int], jobs: int, min_chunk) -> list[int]:
    """Chunks per cell for ``jobs`` workers: 1 each when there are enough cells to keep the workers
    busy (≥ 2 per worker); otherwise a cell is split in proportion to its share of the estimated
    cost (at most ``jobs`` chunks of ≥ ``min_chunk[i]`` episodes), so that an expensive cell (an
    MPC's) does not run alone on one core while the others idle."""
    if len(costs) >= 2 * jobs or jobs <= 1:
        return [1] * len(costs)
    share = sum(costs) / jobs
    return [int(max(1, min(jobs, round(c / share) if share > 0 else 1, e // m)))
            for c, e, m in zip(costs, episodes, min_chunk)]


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
             time_limit: float = 10.0, sim_config: SimConfig = SimConfig(), randomization=None,
             jobs: int = 1, pool=None, on_episodes=None, episode_ids=None,
             perturbation: Perturbation | None = None) -> CellResult:
    """Run one cell. ``controller`` is a spec (``controllers.make``) or a Controller instance.

    Batched controllers run ``min(episodes, MAX_BATCH)`` envs at once with ``jobs`` physics threads;
    unbatched ones one env at a time, spread over ``pool`` (a multiprocessing pool, specs only) when
    given. ``on_episodes(n)`` is called as episodes finish (progress). ``episode_ids``: run only
    these episodes of the cell's ``episodes`` (a chunk; :func:`merge_chunks` joins chunks).
    ``perturbation``: one :class:`~smoothturn.eval.perturb.Perturbation` for every episode (eval/perturb.py).
    """
    rand = Randomization.evaluation() if randomization is None else randomization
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
    name = controller if isinstance(controller, str) else ctrl.name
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


# --------------------------------------------------------------------------- the whole evaluation


def _controller_key(c) -> str:
    if isinstance(c, str):
        return c
    return f"{type(c).__module__}.{type(c).__qualname__}[{c.name}]"


def cell_key(controller, track: Track, thresholds: Thresholds, episodes: int, seed: int, time_limit: float,
             sim_config: SimConfig, randomization: Randomization, perturbation: Perturbation | None = None,
             fingerprint: str | None = None) -> dict:
    """Everything a cell's numbers depend on; a finished cell is reused only when this matches exactly.
    A neutral perturbation (level 0, or 1 for scales) is the plain cell and has its key.
    ``fingerprint``: the controller's :meth:`~smoothturn.controllers.base.Controller.fingerprint` (a
    policy file's hash), so a retrained policy under the same name never reuses the old cells."""
    p = perturbation if perturbation is not None and not perturbation.neutral else None
    rand = p.randomization(randomization) if p else randomization
    fp = {"controller_fingerprint": fingerprint} if fingerprint is not None else {}
    return {"format": CELL_FORMAT, "controller": _controller_key(controller), **fp, "track": track.to_json_dict(),
            "thresholds": thresholds_dict(thresholds), "episodes": int(episodes), "seed": int(seed),
            "time_limit": float(time_limit), "sim": asdict(replace(sim_config, decimation=0, nthread=0)),
            "randomization": _jsonable(asdict(rand)), **({"perturb": p.to_json()} if p else {})}


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return json_number(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def _cell_dirname(key: dict) -> str:
    import re
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    th = key["thresholds"]
    th_s = "-".join(str(th[k]) for k in ("xy", "yaw_deg", "xy_stop", "yaw_stop_deg"))
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{key['controller']}__{key['track']['name']}__{th_s}")[:80]
    if "perturb" in key:
        slug += re.sub(r"[^A-Za-z0-9._=-]+", "-", f"__{key['perturb']['axis']}={key['perturb']['level']:g}")
    return f"{slug}__{digest}"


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


def _save_cell(d: Path, key: dict, cell: CellResult) -> None:
    d.mkdir(parents=True, exist_ok=True)
    with atomic_path(d / "episodes.jsonl") as tmp, open(tmp, "w", encoding="utf-8") as f:
        for r in cell.records:
            f.write(json.dumps(r, default=str) + "\n")
    arrays = {f"ep{e}": a for e, a in cell.trajectories.items()}
    np.savez_compressed(d / "traj.npz", **arrays)  # (T, 4): t, x, y, speed per kept episode
    write_text_atomic(d / "cell.json", json.dumps({"key": key, "row": cell.row}, indent=1))  # written last = done


def _load_cell(d: Path, key: dict) -> CellResult | None:
    try:
        saved = json.loads((d / "cell.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if saved.get("key") != json.loads(json.dumps(key)):
        return None
    trajs = {}
    try:
        with np.load(d / "traj.npz") as z:
            trajs = {int(k[2:]): z[k] for k in z.files}
    except (OSError, ValueError):
        pass
    return CellResult(saved["row"], [], trajs, resumed=True)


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


def evaluate(controllers=None, tracks=None, thresholds=None, episodes: int | None = None, seed: int = 0,
             out_dir=None, jobs: int | None = None, time_limit: float | None = None,
             sim_config: SimConfig | None = None, progress: bool = True, plots: bool = True,
             randomization: Randomization | None = None, perturb=None, backend: str = "local",
             address: str | None = None, metrics: bool = False) -> Results:
    """Evaluate every controller on every track under every threshold setting.

    Args:
        controllers: specs (``"stand"``, ``"name:arg"``, ``"module:Class"``) or Controller instances;
            ``None`` = the shipped comparison (:func:`default_controllers`; EvalError when one of it
            cannot be built).
        tracks: names, track files or :class:`Track` objects; ``None`` = the four paper tracks.
        thresholds: :class:`Thresholds` or ``"XY,YAW_DEG,XY_STOP,YAW_STOP_DEG"`` strings; ``None`` = the paper's four.
        episodes: episodes per cell; episode ``i`` is randomized from ``(seed, i)`` alone. ``None`` =
            each controller's :func:`default_episodes` (256 for the policies, 64 for the MPCs).
        out_dir: where results, per-episode records and plots go (``None`` = keep in memory). Finished
            cells found there with the same settings are reused, not rerun.
        jobs: cores; ``None`` = all. With controllers given as specs, cells (or, when there are
            fewer than two per worker, chunks of the expensive cells' episodes: :func:`_chunks`) run
            in ``jobs`` single-threaded worker processes; otherwise one cell at a time in this
            process with ``jobs`` physics threads. The numbers do not depend on it (episode seeding).
        time_limit: episode limit [s] for every track; ``None`` = each track's own
            (:meth:`Track.effective_time_limit`: its file's ``time_limit``, else 10 s for the paper's
            tracks and ``max(10 s, length / 1 m/s + turning / 2 rad/s)`` for others).
        sim_config: physics (its ``dt``; decimation follows each controller).
        plots: write PNG plots to ``out_dir/plots`` at the end.
        perturb: a :class:`~smoothturn.eval.perturb.Perturbation` (or ``"AXIS=LEVEL"``), or a list of
            them: every cell runs under each (eval/perturb.py). ``None`` = none (the plain evaluation,
            which a neutral level reproduces exactly).
        backend: ``"local"`` (worker processes on this machine) or ``"ray"`` (cells and episode chunks
            as Ray tasks, one CPU each, on the cluster at ``address``; ``None`` = a local Ray
            instance). The numbers are the same (episode seeding).
        metrics: add the effort/quality columns to ``table.md``.
    Returns:
        :class:`Results`; rows as described in docs/eval.md.
    Raises:
        UnknownControllerError, TrackFileError, ValueError (bad thresholds, perturbations), EvalError.
    """
    if controllers is None:
        controllers = default_controllers()
    elif isinstance(controllers, (str, Controller)):
        controllers = [controllers]
    controllers = list(controllers)
    track_list = _as_tracks(tracks)
    th_list = _as_thresholds(thresholds)
    perts = _as_perturbations(perturb)
    sim_config = SimConfig() if sim_config is None else sim_config
    rand = Randomization.evaluation() if randomization is None else randomization
    if backend not in ("local", "ray"):
        raise EvalError(f"unknown backend {backend!r}; choose local or ray")
    if backend == "ray" and not all(isinstance(c, str) for c in controllers):
        raise EvalError("the ray backend needs controllers given as specs (names), not instances")
    if backend == "local" and address is not None:
        raise EvalError("--address is for --backend ray")
    ray = _ray_init(address) if backend == "ray" else None
    jobs = int(jobs or (_ray_cpus(ray) if ray is not None else None) or os.cpu_count() or 1)
    if episodes is not None and episodes < 1:
        raise EvalError("--episodes must be >= 1")
    if seed < 0:
        raise EvalError("--seed must be >= 0")
    if time_limit is not None and not time_limit > 0:
        raise EvalError("--time-limit must be > 0")
    limits = {t.name: float(time_limit) if time_limit is not None else t.effective_time_limit() for t in track_list}
    for p in perts:  # a latency that is not a multiple of the sim dt fails before any work
        if p is not None:
            p.sim_decimation(1, sim_config.dt)
    # Build each controller once up front: unknown names and bad control periods fail before any work.
    probes = {}
    for c in controllers:
        ctrl = make(c) if isinstance(c, str) else c
        decimation_for(ctrl.control_dt, sim_config.dt, _controller_key(c))
        probes[_controller_key(c)] = ctrl
    n_episodes = {k: int(episodes) if episodes is not None else default_episodes(p) for k, p in probes.items()}
    config = {
        "controllers": [_controller_key(c) for c in controllers],
        "tracks": [t.to_json_dict() for t in track_list],
        "thresholds": [thresholds_dict(t) for t in th_list],
        "episodes": n_episodes, "seed": int(seed),
        "time_limit": float(time_limit) if time_limit is not None else _one_or_per_track(limits),
        "sim": _jsonable(asdict(replace(sim_config, nthread=jobs))), "randomization": _jsonable(asdict(rand)),
        "jobs": jobs, "smoothturn_version": __version__, "packages": package_versions(),
        "lower_bound": {"v_max": go2.TOP_SPEED, "friction": max(rand.friction), "gravity": 9.81,
                        "method": "point mass, bang-bang from the initial-speed noise, turns ignored; "
                                  "see docs/eval.md"},
    }
    if perturb is not None:
        config["perturb"] = [p.to_json() for p in perts]
    if ray is not None:
        config["backend"] = "ray"
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    results = Results(config, [], out, metrics=metrics)
    plan = [(th, c, t, p) for th in th_list for c in controllers for p in perts for t in track_list]
    from .report import write_plots, write_reports
    priors = {k: _prior_seconds_per_episode(p, max(limits.values())) for k, p in probes.items()}
    bar = _CostProgress([(_controller_key(c), n_episodes[_controller_key(c)]) for _, c, _, _ in plan], priors,
                        progress)
    todo = []  # (plan index, key, cell dir) of the cells to run
    slots: list[CellResult | None] = [None] * len(plan)
    for n, (th, c, t, p) in enumerate(plan):
        ck = _controller_key(c)
        key = cell_key(c, t, th, n_episodes[ck], seed, limits[t.name], sim_config, rand, p,
                       getattr(probes[ck], "fingerprint", lambda: None)())
        cell_dir = out / "cells" / _cell_dirname(key) if out is not None else None
        cell = _load_cell(cell_dir, key) if cell_dir is not None else None
        if cell is None:
            todo.append((n, key, cell_dir))
        else:
            cell.perturbation = p
            slots[n] = cell

    def finished(n: int, cell: CellResult, key: dict, cell_dir: Path | None) -> None:
        ck = _controller_key(plan[n][1])
        bar.cell_done(ck, n_episodes[ck], cell.row["wall_s"])
        cell.row["cell"] = cell_dir.name if cell_dir is not None else None
        if cell_dir is not None:
            _save_cell(cell_dir, key, cell)
        slots[n] = cell
        results.cells = [x for x in slots if x is not None]
        if out is not None:
            write_reports(results, out)

    pool = None
    try:
        for n, cell in enumerate(slots):
            if cell is not None:  # reused from disk
                ck = _controller_key(plan[n][1])
                bar.cell_done(ck, n_episodes[ck], None, refresh=False)
        results.cells = [x for x in slots if x is not None]
        if out is not None and results.cells:
            write_reports(results, out)
        eps = [n_episodes[_controller_key(plan[n][1])] for n, _, _ in todo]
        k = _chunks([e * priors[_controller_key(plan[n][1])] for (n, _, _), e in zip(todo, eps)], eps, jobs,
                    [16 if probes[_controller_key(plan[n][1])].batched else 1 for n, _, _ in todo])
        cell_pool = jobs > 1 and sum(k) > 1 and all(isinstance(plan[n][1], str) for n, _, _ in todo)
        if cell_pool or (ray is not None and todo):
            # Cells (or chunks of a cell's episodes, see _chunks) in `jobs` single-threaded worker
            # processes (or Ray tasks): the controllers' Python work then runs on every core, not
            # just the physics and the QPs. Episode seeding makes the numbers the same as in one process.
            tasks = [(n, plan[n][1], plan[n][2], plan[n][0], e, ids.tolist(), seed, limits[plan[n][2].name],
                      sim_config, rand, plan[n][3])
                     for (n, _, _), e, kn in zip(todo, eps, k) for ids in np.array_split(np.arange(e), kn)]
            where = {n: (key, d) for n, key, d in todo}
            parts: dict[int, list] = {n: [] for n, _, _ in todo}
            need = {n: kn for (n, _, _), kn in zip(todo, k)}
            if ray is not None:
                bar.set_description(f"{len(todo)} cells as {len(tasks)} Ray tasks")
                done_iter = _ray_unordered(ray, tasks)
            else:
                pool = mp.get_context("spawn").Pool(min(jobs, len(tasks)), initializer=_single_thread_worker)
                bar.set_description(f"{len(todo)} cells on {min(jobs, len(tasks))} processes")
                done_iter = pool.imap_unordered(_worker_cell, tasks)
            for n, chunk, start, end in done_iter:
                parts[n].append((chunk, start, end))
                if len(parts[n]) == need[n]:
                    th, c, t, p = plan[n]
                    finished(n, merge_chunks(parts.pop(n), t, th, seed, limits[t.name], sim_config, rand, p),
                             *where[n])
        else:
            for n, key, cell_dir in todo:
                th, c, t, p = plan[n]
                ck = _controller_key(c)
                episodes = n_episodes[ck]
                bar.set_description(f"{ck} {t.name} {thresholds_slug(th)}" + (f" {p.label}" if p else ""))
                use_pool = isinstance(c, str) and not probes[c].batched and jobs > 1 and episodes > 1
                if use_pool and pool is None:
                    pool = mp.get_context("spawn").Pool(min(jobs, episodes))
                cell = run_cell(c, t, th, episodes, seed, limits[t.name], sim_config, rand, jobs,
                                pool if use_pool else None, on_episodes=lambda k, ck=ck: bar.episodes(ck, k),
                                perturbation=p)
                finished(n, cell, key, cell_dir)
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
            pool.join()
    if out is not None and plots:
        write_plots(results, out)
    skipped = sum(c.resumed for c in results.cells)
    if skipped and progress:
        print(f"smoothturn eval: reused {skipped} finished cell(s) from {out}", file=sys.stderr)
    return results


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


# --------------------------------------------------------------------------- the Ray backend


def _ray_init(address: str | None):
    """The ``ray`` module, connected to ``address`` (``None``: a local instance started here)."""
    try:
        import ray
    except ImportError:
        raise EvalError("--backend ray needs Ray: pip install 'smoothturn[ray]'") from None
    if not ray.is_initialized():
        kwargs = {"address": address} if address else {}
        # Workers on this machine import this interpreter's smoothturn; on a cluster, install it on every node.
        ray.init(**kwargs, include_dashboard=False, log_to_driver=False, configure_logging=False,
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", THREADS_ENV: "1"}})
    return ray


def _ray_cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _ray_cell(args):
    """Ray task: :func:`_worker_cell` in a single-threaded worker."""
    _single_thread_worker()
    return _worker_cell(args)


def _ray_unordered(ray, tasks):
    """Results of ``_worker_cell`` over ``tasks`` as Ray tasks (one CPU each), in completion order."""
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_cell)
    pending = [remote.remote(t) for t in tasks]
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        for ref in pending:  # interrupted: stop the rest
            ray.cancel(ref, force=True)


def _one_or_per_track(limits: dict[str, float]):
    """One number when every track has the same time limit, else ``{track: seconds}``."""
    values = set(limits.values())
    return values.pop() if len(values) == 1 else dict(limits)


#: The installed packages whose versions the numbers can depend on (physics, kinematics, QP, planner,
#: policies), recorded in ``results.json``'s ``config.packages``.
NUMERIC_PACKAGES = ("mujoco", "numpy", "pin", "proxsuite", "casadi", "ruckig", "torch", "onnxruntime")


def package_versions() -> dict[str, str | None]:
    """``{distribution: installed version or None}`` for :data:`NUMERIC_PACKAGES`, so that two
    evaluations with equal cell keys can be checked for a change of versions before comparing them."""
    from importlib.metadata import PackageNotFoundError, version
    out = {}
    for name in NUMERIC_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _prior_seconds_per_episode(ctrl: Controller, time_limit: float) -> float:
    """A first guess of a controller's wall seconds per episode, before one of its cells has run.

    Proportional to its control steps per episode; one-env-at-a-time controllers are not amortized
    over a batch. Replaced by the measured rate after the controller's first cell.
    """
    steps = time_limit / max(float(ctrl.control_dt), 1e-6)
    return steps * (2e-5 if ctrl.batched else 2e-3)


class _CostProgress:
    """Progress bar over all cells whose time estimate weights each episode by its controller's cost.

    The bar counts estimated wall seconds of work: a cell of E episodes of controller c weighs
    ``E × rate[c]``, with ``rate[c]`` c's mean measured seconds per episode over its finished cells
    (before the first, :func:`_prior_seconds_per_episode`). So an MPC episode, several times a
    policy episode's cost, moves the bar by that much more, and the remaining time shown is the
    sum over the remaining cells of their controllers' costs. The postfix counts episodes.
    """

    def __init__(self, cells: list[tuple[str, int]], priors: dict[str, float], enabled: bool):
        from tqdm.auto import tqdm

        self.rate = dict(priors)
        self.remaining: dict[str, int] = {}  # episodes of cells not finished yet, per controller
        for k, e in cells:
            self.remaining[k] = self.remaining.get(k, 0) + e
        self._wall: dict[str, float] = {}  # measured wall seconds and episodes per controller
        self._eps: dict[str, int] = {}
        self.next_cell = 0  # cells finished, in any order
        self.done_work = 0.0  # estimated seconds of the finished cells, at the rates then known
        self.cell_episodes = 0  # episodes of the running cell reported through episodes()
        self.episodes_done = 0
        self.episodes_total = sum(e for _, e in cells)
        self.bar = tqdm(total=self._total(), unit="s", disable=not enabled, dynamic_ncols=True,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]")
        self._postfix()

    def _total(self) -> float:
        rest = sum(e * self.rate[k] for k, e in self.remaining.items())
        return max(self.done_work + rest, 1e-9)

    def _postfix(self) -> None:
        self.bar.set_postfix_str(f"{self.episodes_done}/{self.episodes_total} ep", refresh=False)

    def set_description(self, text: str) -> None:
        self.bar.set_description(text, refresh=False)

    def episodes(self, key: str, n: int) -> None:
        """``n`` episodes of the running cell (controller ``key``) finished."""
        self.cell_episodes += n
        self.episodes_done += n
        self.bar.update(n * self.rate[key])
        self._postfix()

    def cell_done(self, key: str, episodes: int, wall_s: float | None, refresh: bool = True) -> None:
        """A cell of controller ``key`` finished (``wall_s`` its wall time; None when reused from disk)."""
        if wall_s is not None and episodes > 0:  # the mean over this controller's cells so far
            self._wall[key] = self._wall.get(key, 0.0) + float(wall_s)
            self._eps[key] = self._eps.get(key, 0) + episodes
            self.rate[key] = max(self._wall[key], 1e-6) / self._eps[key]
        self.episodes_done += episodes - self.cell_episodes  # those not reported through episodes()
        self.done_work += episodes * self.rate[key]
        self.remaining[key] -= episodes
        self.next_cell += 1
        self.cell_episodes = 0
        self.bar.total = self._total()
        self.bar.n = self.done_work
        self._postfix()
        if refresh:
            self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
