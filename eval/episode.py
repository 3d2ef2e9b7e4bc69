"""One batch of evaluation episodes: a controller on a track, its envs stepped together.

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

import math
import traceback
from dataclasses import replace

import numpy as np

from smoothturn.controllers import Commands, Controller
from smoothturn.sim import MotorCommand, Randomization, SimConfig, Simulation
from smoothturn.task import GoalTracker, Thresholds
from smoothturn.tracks import Track

from .effort import SAMPLE_PERIOD, EffortMeter
from .perturb import Perturbation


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



def _stand_rows(n: int) -> tuple[np.ndarray, ...]:
    c = MotorCommand.stand(n)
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
                 time_limit: float, sim_config: SimConfig | None = None,
                 randomization: Randomization | None = None, nthread: int = 1, traj_episodes=(),
                 perturbation: Perturbation | None = None):
        sim_config = SimConfig() if sim_config is None else sim_config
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
        seeds = [episode_seed(seed, i) for i in self.episodes]
        # Simulation.reset takes one seed (SeedSequence) per env; its annotation says ndarray
        self.state = self.sim.reset(None, start, seeds=seeds)  # type: ignore[arg-type]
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
                        episode_length=np.full(B, self.time_limit), thresholds=tr.thresholds)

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
                for i in np.flatnonzero(bad):
                    which = [n for n, a in zip(names, rows, strict=True) if not np.isfinite(a[i]).all()]
                    self._finish(np.arange(B) == i, "error", f"non-finite MotorCommand ({', '.join(which)}) "
                                 f"at t={self.time:.2f} s")
        idle = ~self.active  # finished envs (and the ones just failed) hold a stand command
        if idle.any():
            for a, stand in zip(rows, _stand_rows(int(idle.sum())), strict=True):
                a[idle] = stand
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
        p, layer = self.perturbation, self.layer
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
                **({"perturb": {**p.to_json(), **layer.episode_info(j, t)}}
                   if p is not None and layer is not None else {}),
                **({"traceback": self.detail[j][-4000:]} if self.detail[j] else {}),
            })
        return out

