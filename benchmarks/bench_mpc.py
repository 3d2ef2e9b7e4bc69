"""Convex-MPC benchmark: batched cost per env-second, QP solve time, top speed, turn rate, tracks.

    python benchmarks/bench_mpc.py --batch        # cost per simulated env-second vs B (~3 min)
    python benchmarks/bench_mpc.py                # speed, turn, timings (~1 min)
    python benchmarks/bench_mpc.py --tracks 32    # + SR on the four paper tracks
    python benchmarks/bench_mpc.py --straight 4   # + a 20 m straight track through the eval
    python benchmarks/bench_mpc.py --variant '{"planner": {"limits": {"v_max": 2.0}}}' --eval-track 60cw
                                                  # a config variant through the eval
    python benchmarks/bench_mpc.py --plan-bounds  # planned track durations under wider limits
    python benchmarks/bench_mpc.py --spin         # trot straight while the body yaws: falls on 8 floors (~30 s)
    python benchmarks/bench_mpc.py --falls        # the hardest grid episodes: outcome and peak height (~50 s)
    python benchmarks/bench_mpc.py --cross-track 16   # (0.1 m, 5°) on the paper tracks, cross-track feedback on/off
    python benchmarks/bench_mpc.py --limits --eval-episodes 8 [--variant JSON]   # what binds on the paper tracks

``--limits``: the shipped MPC (and ``--variant``) on ``--eval-track`` (default the paper tracks) at
``--eval-threshold``, ``--eval-episodes`` each (seed 0), counting how often each limit binds: stance feet whose
first-step force is within 5 % of the friction pyramid or of ``fz_max``, MPC ticks whose reference was clipped to
``max_pos_error`` from the robot, joints commanded at the torque limit; and the mean distance between the robot
and its reference.

``--variant JSON``: ``MPCControllerConfig`` fields to override (``"mpc"``/``"gait"``/``"swing"``/``"planner"``:
dicts of ``MPCConfig``/``GaitConfig``/``SwingConfig``/``PlannerConfig`` fields, the planner's ``"limits"`` a dict
of ``PlannerLimits`` fields), evaluated in this process with ``evaluate`` (one core) on
``--eval-track`` (repeatable; default the paper tracks) at ``--eval-threshold`` (default
0.2,30,0.5,60), ``--eval-episodes`` per cell (seed 0, each track's default time limit);
``--stop`` for the stop-and-go planner. Prints SR / FR / mean time per cell and over all cells
(the variant tables of docs/benchmarks.md).

``--plan-bounds``: the planner alone (no simulation): the duration of the reference that ``mpc``'s planner
plans from rest through each paper track, with the shipped limits and with other ones (speed, acceleration,
yaw rate, the speed × yaw-rate bound C and the corner-speed scale changed together), beside a 5.5-s bar.
The evaluation's time is the plan's minus the early credit of the direct switch (the shipped plans are 0.3–0.8
s longer than the measured means at (0.2 m, 30°)(0.5 m, 60°)), so a limit set whose plan is well above the bar
cannot meet it however well the robot tracks it.

``--spin``: the shipped MPC on world-frame constant-velocity references (``TwistReference(frame="world")``: the
base goes straight while the heading turns, so no centripetal force is needed), 3.5 s, eight envs at once on floors
of μ 0.60, 0.62, 0.65, 0.70, 0.75, 0.80, 0.90, 1.0 (no other randomization), for several (speed, yaw rate) pairs:
falls out of eight and the largest sideways drift, for the shipped configuration and, in the same run, for
``swing.yaw_stance_fraction`` 0 (footholds turned to touch-down only) and ``--variant JSON`` if given.

``--falls``: six hard episodes of the 64-episode grid (``smoothturn eval --controller mpc --controller mpc-stop
--episodes 64 --seed 0``: sharp corners at 5 m/s² on low-friction floors), each run in the same process with the
shipped MPC, with a height weight (``q_weights`` z) of 200 instead of 500, without cross-track feedback
(``cross_track_gain`` 0), with both, and with ``--variant JSON`` if given: outcome, time and the base's peak height
(reference 0.30 m). With the height weight 200 the base rises to ~0.40 m (legs near straight); without the
cross-track feedback as well, every one of these episodes falls.

``--cross-track N``: the four paper tracks at (0.1 m, 5°)(0.5 m, 60°), N episodes per track (seed 0), with the
shipped ``cross_track_gain`` and, in the same run, with 0 (no cross-track feedback; all else shipped): SR, FR, mean
time and the episodes in which a goal was missed (the planner's ``missed_goals``: not reached by its pass time plus
``miss_grace``, replanned to a stop).

``--batch``: the batched ``mpc`` at B = 1, 16, 64, 256 envs (one ``EpisodeBatch`` of 60cw episodes,
``--batch-seconds`` simulated seconds, one core: one physics thread, one QP thread, as in the
evaluation's worker processes), beside the same MPC with its QPs built by their CasADi definition
(``MPCConfig.qp_builder = "casadi"``, one call per env) at B = 1 and 16 and the shipped SmoothTurn policy on
the same envs; wall seconds per simulated env-second, and the ratios to the CasADi builder and to the
policy, all measured in this run. It also times the two parallel QP paths (``threads``:
``solve_no_gil`` on a thread pool; ``batchqp``: ``BatchQP`` + ``solve_in_parallel``) at B = 64
with all cores in one process.

Everything runs in one thread (the simulation with ``nthread=1``, proxsuite's OpenMP limited to one
thread). Costs are CPU seconds of this process (``time.process_time``), so they stay meaningful on
a shared machine; wall-clock figures are printed beside them.

* straight trot: constant-twist reference at ``--speed`` m/s (1 s ramp), 11 s; the figure is the
  lowest 1-s-window mean forward speed over the last 10 s, and whether it fell.
* turn in place: yaw-rate reference ``--yaw-rate`` rad/s for 5 s; mean yaw rate of the last 3 s.
* QP: proxsuite solve time (wall, one thread) of every MPC step in both runs: median and p99,
  plus the numpy condensing time.
* straight track (``--straight N``): the registered ``mpc`` (ruckig planner) on a one-goal 20 m
  straight track through the evaluation runner (``run_cell``, 20 s limit, N episodes): the
  longest stretch over which every 1-s window mean forward speed is >= 1.5 m/s.
* cost per simulated second: controller + simulation CPU time / simulated time (real-time factor
  = its inverse).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace

import numpy as np

from smoothturn import go2
from smoothturn.controllers.base import Commands
from smoothturn.controllers.mpc import MPCConfig, MPCController, MPCControllerConfig, mpc_planner_config
from smoothturn.controllers.mpc.reference import TwistReference
from smoothturn.planners import PlannerConfig, PlannerLimits
from smoothturn.sim import SimConfig, Simulation


def _commands():
    g = np.zeros((1, 1, 3))
    return Commands(np.zeros((1, 1, 3)), g, np.array([1]), np.array([0]), np.array([99.0]), np.array([99.0]))


def run_twist(vx: float, yaw_rate: float, seconds: float):
    """Simulate the MPC on a constant-twist reference; returns a log and the controller."""
    ctrl = MPCController(MPCControllerConfig(always_trot=True))
    sim = Simulation(1, SimConfig(dt=0.005, decimation=1, nthread=1), seed=0)
    st = sim.reset()
    cm = _commands()
    ctrl.reset(np.array([0]), cm, st)
    ctrl.set_planner(TwistReference(vx, 0.0, yaw_rate, ramp=1.0))
    log = []
    fell = False
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(int(round(seconds / ctrl.control_dt))):
        st = sim.step(ctrl.act(st, cm))
        log.append((st.time[0], st.base_lin_vel_b[0, 0], st.yaw_rate[0], st.base_pos_w[0, 2]))
        if st.fallen[0]:
            fell = True
            break
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return np.array(log), ctrl, fell, cpu, wall


SPIN_CASES = ((1.0, 1.0), (1.5, 1.0), (1.5, 1.5), (2.0, 1.0), (2.0, 1.5), (1.0, 2.5))  # (m/s, rad/s)
SPIN_FRICTIONS = (0.6, 0.62, 0.65, 0.7, 0.75, 0.8, 0.9, 1.0)


def run_spin(v: float, w: float, cfg: MPCControllerConfig, seconds: float = 3.5) -> tuple[int, float]:
    """Falls of len(SPIN_FRICTIONS) envs on a world-frame straight line (+x) at ``v`` m/s, the body yawing at ``w``
    rad/s, and the largest sideways drift [m] of an env that stayed up."""
    from smoothturn.sim import Randomization

    B = len(SPIN_FRICTIONS)
    ctrl = MPCController(replace(cfg, always_trot=True))
    sim = Simulation(B, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization(), seed=0)
    st = sim.reset()
    for i, f in enumerate(SPIN_FRICTIONS):
        sim._set_env_params(i, f, 0.0)
    g = np.zeros((B, 1, 3))
    cm = Commands(g, g, np.ones(B, int), np.zeros(B, int), np.full(B, 99.0), np.full(B, 99.0))
    ctrl.reset(None, cm, st)
    ctrl.set_planner(TwistReference(v, 0.0, w, ramp=0.75, frame="world"))
    fell = np.zeros(B, dtype=bool)
    drift = np.zeros(B)
    for _ in range(int(round(seconds / ctrl.control_dt))):
        st = sim.step(ctrl.act(st, cm))
        fell |= st.fallen
        drift = np.maximum(drift, np.abs(st.base_pos_w[:, 1]))
    return int(fell.sum()), float(drift[~fell].max(initial=0.0))


def bench_spin(variant: dict | None = None) -> dict:
    shipped = MPCControllerConfig()
    configs = [("shipped", shipped),
               ("yaw_stance_fraction 0", replace(shipped, swing=replace(shipped.swing, yaw_stance_fraction=0.0)))]
    if variant is not None:
        configs.append(("--variant", variant_config(variant)))
    out = {}
    print(f"straight line, body yawing (world-frame twist, 3.5 s, {len(SPIN_FRICTIONS)} floors μ 0.6–1.0): "
          "falls, largest sideways drift")
    for v, w in SPIN_CASES:
        res = {label: run_spin(v, w, cfg) for label, cfg in configs}
        out[f"{v}_{w}"] = dict(speed=v, yaw_rate=w, falls={k: n for k, (n, _) in res.items()},
                               drift_m={k: d for k, (_, d) in res.items()})
        print(f"  {v:.1f} m/s, {w:.1f} rad/s (v·ω {v * w:.2f}): "
              + "; ".join(f"{label} {n} / {len(SPIN_FRICTIONS)}, {d:.2f} m" for label, (n, d) in res.items()))
    return out


def cost_per_env_second(make_ctrl, B: int, seconds: float, nthread: int):
    """Wall and CPU seconds per simulated env-second of ``B`` 60cw episodes run for ``seconds``."""
    from smoothturn.eval.runner import EpisodeBatch
    from smoothturn.task import Thresholds
    from smoothturn.tracks import paper_track

    ctrl = make_ctrl()
    batch = EpisodeBatch(ctrl, paper_track("60cw"), Thresholds(0.2, math.pi / 6, 0.5, math.pi / 3), range(B), 0,
                         seconds, SimConfig(), None, nthread)
    w0, c0 = time.perf_counter(), time.process_time()
    batch.run()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    sim = B * batch.time
    falls = sum(r["outcome"] == "fall" for r in batch.records())
    return wall / sim, cpu / sim, falls, ctrl


def bench_batch(seconds: float, sizes=(1, 16, 64, 256)) -> dict:
    import os

    from smoothturn.controllers import make

    cores = os.cpu_count() or 1
    os.environ["SMOOTHTURN_THREADS"] = "1"  # one core, as in the evaluation's worker processes
    out: dict = {"seconds": seconds, "cores": cores, "mpc": {}, "mpc_casadi": {}, "smoothturn": {}}
    casadi = MPCControllerConfig(mpc=MPCConfig(qp_builder="casadi"))
    for B in sizes:
        w, c, f, _ = cost_per_env_second(lambda: make("mpc"), B, seconds, 1)
        ws, cs, fs, _ = cost_per_env_second(lambda: make("smoothturn"), B, seconds, 1)
        out["mpc"][B] = dict(wall=w, cpu=c, falls=f)
        out["smoothturn"][B] = dict(wall=ws, cpu=cs, falls=fs)
        line = f"B = {B:3d}, one core: MPC {w:.4f} wall s / env-s ({c:.4f} CPU), SmoothTurn {ws:.4f} " \
               f"(MPC / SmoothTurn: {w / ws:4.1f}x); falls {f} / {fs}"
        if B <= 16:
            wc, cc, fc, _ = cost_per_env_second(lambda: MPCController(casadi), B, seconds, 1)
            out["mpc_casadi"][B] = dict(wall=wc, cpu=cc, falls=fc)
            line += f"; CasADi QP builder {wc:.4f} ({wc / w:4.1f}x the numpy condensing), falls {fc}"
        print(line)
    del os.environ["SMOOTHTURN_THREADS"]
    for backend in ("threads", "batchqp"):  # the two parallel QP paths, all cores in one process
        cfg = MPCControllerConfig(qp_backend=backend, qp_threads=0)
        w, c, f, ctrl = cost_per_env_second(lambda cfg=cfg: MPCController(cfg), 64, seconds, cores)
        qp = float(np.sum(ctrl.mpc.solve_times))
        ticks = len(ctrl.mpc.solve_times)
        out[f"qp_{backend}_B64"] = dict(wall=w, qp_wall_s=qp, ticks=ticks)
        print(f"QP path {backend:8s}, B = 64: {w:.4f} wall s / env-s; QP solving {1e3 * qp / ticks:.1f} ms "
              f"per MPC tick (all 64 envs)")
    return out


def variant_config(overrides: dict) -> MPCControllerConfig:
    """The shipped ``MPCControllerConfig`` with ``overrides`` (``"mpc"``/``"gait"``/``"swing"``/``"planner"``: dicts
    of fields; ``"planner"`` may hold ``"limits"``, a dict of ``PlannerLimits`` fields)."""
    shipped = MPCControllerConfig()
    ov = dict(overrides)
    nested = {name: replace(getattr(shipped, name), **ov.pop(name, {})) for name in ("mpc", "gait", "swing")}
    planner_ov = dict(ov.pop("planner", {}))
    limits = replace(shipped.planner.limits, **planner_ov.pop("limits", {}))
    return replace(shipped, **ov, **nested, planner=replace(shipped.planner, limits=limits, **planner_ov))


def bench_variant(overrides: dict, tracks, threshold: str, episodes: int, stop: bool) -> dict:
    """SR, FR, mean time per cell of an ``MPCControllerConfig`` variant (see the module docstring)."""
    from smoothturn.eval.runner import evaluate

    cfg = variant_config(overrides)
    t0 = time.time()
    res = evaluate([MPCController(cfg, stop_and_go=stop)], tracks=list(tracks), thresholds=[threshold],
                   episodes=episodes, jobs=1, progress=False, plots=False)
    rows, n, ok, fell = [], 0, 0.0, 0.0
    for r in res.runs:
        rows.append({"track": r["track"], "sr": 100 * r["success_rate"], "fr": 100 * r["fall_rate"],
                     "time": r["time_mean"]})
        t = r["time_mean"]
        print(f"{r['track']:12s} SR {100 * r['success_rate']:5.1f} %  FR {100 * r['fall_rate']:5.1f} %  "
              f"time {'—' if t is None else f'{t:.2f} s'}")
        n += r["episodes"]
        ok += r["success_rate"] * r["episodes"]
        fell += r["fall_rate"] * r["episodes"]
    print(f"all {n} episodes: SR {100 * ok / n:.1f} %  FR {100 * fell / n:.1f} %  ({time.time() - t0:.0f} s wall)")
    return {"variant": overrides, "cells": rows, "sr": 100 * ok / n, "fr": 100 * fell / n}


def bench_cross_track(episodes: int) -> dict:
    """(0.1 m, 5°) on the paper tracks with the shipped cross-track gain and with none (see the docstring)."""
    from smoothturn.eval.runner import evaluate
    from smoothturn.tracks import PAPER_TRACKS

    shipped = MPCControllerConfig()
    out = {}
    for label, cfg in ((f"cross-track gain {shipped.cross_track_gain:g} (shipped)", shipped),
                       ("cross-track gain 0", replace(shipped, cross_track_gain=0.0))):
        t0 = time.time()
        res = evaluate([MPCController(cfg)], tracks=list(PAPER_TRACKS), thresholds=["0.1,5,0.5,60"], episodes=episodes,
                       jobs=1, progress=False, plots=False)
        rows = []
        for cell in res.cells:
            r = cell.row
            missed = sum(1 for rec in cell.records if rec["events"].get("missed_goals", 0))
            rows.append({"track": r["track"], "sr": 100 * r["success_rate"], "fr": 100 * r["fall_rate"],
                         "time": r["time_mean"], "episodes_with_a_miss": missed, "episodes": r["episodes"]})
            t = r["time_mean"]
            print(f"{label:32s} {r['track']:10s} SR {100 * r['success_rate']:5.1f} %  "
                  f"FR {100 * r['fall_rate']:4.1f} %  time {'—' if t is None else f'{t:.2f} s'}  "
                  f"missed a goal in {missed} of {r['episodes']}")
        print(f"{label}: {time.time() - t0:.0f} s wall")
        out[label] = rows
    return out


#: (controller, track, episode, thresholds) of hard grid episodes for ``--falls``: sharp corners at full
#: acceleration on low-friction floors, where a lower height weight lets the base rise (``--falls``)
HARD_EPISODES = (("mpc", "60cw", 34, "0.2,30,0.5,60"), ("mpc", "150zigzag", 28, "0.1,5,0.5,60"),
                 ("mpc-stop", "120zigzag", 10, "0.1,5,0.5,60"), ("mpc-stop", "150zigzag", 15, "0.2,30,0.5,60"),
                 ("mpc-stop", "150zigzag", 39, "0.2,30,0.5,60"), ("mpc-stop", "90ccw", 59, "0.1,5,0.5,60"))


def bench_falls(variant: dict | None = None) -> dict:
    """:data:`HARD_EPISODES` with the shipped MPC, three config variants and ``variant`` (module docstring)."""
    from smoothturn.eval.runner import EpisodeBatch
    from smoothturn.task import Thresholds
    from smoothturn.tracks import load_track

    shipped = MPCControllerConfig()
    q_low = list(shipped.mpc.q_weights)
    q_low[5] = 200.0
    z200 = replace(shipped, mpc=replace(shipped.mpc, q_weights=q_low))
    configs = [("shipped", shipped), ("height weight 200", z200),
               ("no cross-track feedback", replace(shipped, cross_track_gain=0.0)),
               ("height weight 200, no cross-track", replace(z200, cross_track_gain=0.0))]
    if variant is not None:
        configs.append(("--variant", variant_config(variant)))
    rows = []
    print(f"{'episode':40s}" + "".join(f"{label:>36s}" for label, _ in configs))
    for name, track, ep, th in HARD_EPISODES:
        line = f"{name} {track} #{ep} ({th})".ljust(40)
        row: dict = {"controller": name, "track": track, "episode": ep, "thresholds": th}
        for label, cfg in configs:
            b = EpisodeBatch(MPCController(cfg, stop_and_go=name == "mpc-stop"), load_track(track),
                             Thresholds.parse(th), [ep], 0, 10.0)
            peak = [0.0]
            b.run(lambda bb, peak=peak: peak.__setitem__(0, max(peak[0], float(bb.state.base_pos_w[0, 2]))))
            r = b.records()[0]
            row[label] = {"outcome": r["outcome"], "time": r["time"], "peak_height": peak[0]}
            line += f"{r['outcome']:>16s} {r['time']:5.2f} s, peak {peak[0]:.3f} m"
        rows.append(row)
        print(line)
    for label, _ in configs:
        n = sum(r[label]["outcome"] == "fall" for r in rows)
        print(f"{label}: {n} of {len(rows)} fell; peak height {max(r[label]['peak_height'] for r in rows):.3f} m")
    return {"rows": rows}


class LimitProbe(MPCController):
    """``MPCController`` that counts, per env, how often each of its limits binds (``--limits``): per
    MPC tick, stance feet whose first-step force is at the friction pyramid (within 5 %) or at
    ``fz_max``, and envs whose reference was clipped to ``max_pos_error`` from the robot; per control
    step, joints whose command sits at the torque limit; and the robot's distance behind the reference."""

    def _resize(self, B: int) -> None:
        super()._resize(B)
        self.stats = {k: np.zeros(B) for k in ("ticks", "stance_feet", "at_cone", "at_fz_max", "ref_clipped",
                                               "steps", "torque_sat", "lag_sum")}

    def _solve_mpc(self, envs, state, kin, stance) -> None:
        super()._solve_mpc(envs, state, kin, stance)
        cfg = self.cfg.mpc
        f = self.forces[envs, 0]  # (E, 4, 3) the forces due now
        st = stance[envs] & (f[..., 2] > 1.0)
        mu = self.cfg.robust.friction_mu or cfg.mu
        tang = np.abs(f[..., 0]) + np.abs(f[..., 1]) if cfg.friction_cone == "diamond" else \
            np.maximum(np.abs(f[..., 0]), np.abs(f[..., 1]))
        s = self.stats
        s["ticks"][envs] += 1
        s["stance_feet"][envs] += st.sum(1)
        s["at_cone"][envs] += (st & (tang >= 0.95 * mu * f[..., 2])).sum(1)
        s["at_fz_max"][envs] += (st & (f[..., 2] >= 0.95 * cfg.fz_max)).sum(1)
        d = np.linalg.norm(self.ref_pos[envs, 1, :2] - kin.com_w[envs, :2], axis=1)
        s["ref_clipped"][envs] += d > self.cfg.max_pos_error

    def _joint_commands(self, t, kin, stance, prog, t_sw, joint_pos):
        out = super()._joint_commands(t, kin, stance, prog, t_sw, joint_pos)
        tau = out[0]
        s = self.stats
        s["steps"] += 1
        s["torque_sat"] += (np.abs(tau) >= 0.999 * np.asarray(go2.TORQUE_LIMIT)).sum(1)
        s["lag_sum"] += np.linalg.norm(self.ref_pos[:, 0, :2] - kin.com_w[:, :2], axis=1)
        return out


def bench_limits(variant: dict | None, tracks, threshold: str, episodes: int) -> dict:
    """What binds while the shipped MPC (and ``variant``) run ``tracks`` (module docstring)."""
    from smoothturn.eval.runner import EpisodeBatch
    from smoothturn.task import Thresholds
    from smoothturn.tracks import paper_track

    configs = [("shipped", MPCControllerConfig())] + ([("--variant", variant_config(variant))] if variant else [])
    th = Thresholds.parse(threshold)
    out: dict = {}
    print(f"{episodes} episodes per track, seed 0, {threshold}; % of stance foot-ticks at the friction pyramid / "
          "at fz_max, % of ticks with the reference clipped, % of joint-steps at the torque limit, mean distance "
          "robot–reference, SR / FR / mean time")
    for label, cfg in configs:
        for name in tracks:
            ctrl = LimitProbe(cfg)
            tr = paper_track(name)
            b = EpisodeBatch(ctrl, tr, th, range(episodes), 0, tr.effective_time_limit())
            b.run()
            recs = b.records()
            s = {k: float(v.sum()) for k, v in ctrl.stats.items()}
            ok = [r["time"] for r in recs if r["outcome"] == "success"]
            row = {"cone_pct": 100 * s["at_cone"] / max(s["stance_feet"], 1),
                   "fz_max_pct": 100 * s["at_fz_max"] / max(s["stance_feet"], 1),
                   "ref_clipped_pct": 100 * s["ref_clipped"] / max(s["ticks"], 1),
                   "torque_sat_pct": 100 * s["torque_sat"] / max(12 * s["steps"], 1),
                   "lag_m": s["lag_sum"] / max(s["steps"], 1),
                   "sr": 100 * len(ok) / len(recs), "fr": 100 * sum(r["outcome"] == "fall" for r in recs) / len(recs),
                   "time": float(np.mean(ok)) if ok else None}
            out[f"{label} {name}"] = row
            tm = "—" if row["time"] is None else f"{row['time']:.2f}"
            print(f"  {label:10s} {name:10s} cone {row['cone_pct']:5.1f} %  fz_max {row['fz_max_pct']:4.1f} %  "
                  f"ref clipped {row['ref_clipped_pct']:5.1f} %  torque {row['torque_sat_pct']:4.1f} %  "
                  f"lag {row['lag_m']:.3f} m  SR {row['sr']:.0f} FR {row['fr']:.0f} time {tm}")
    return out


#: limit sets of ``--plan-bounds``: (label, speed, acceleration, yaw rate, yaw acceleration, speed × yaw-rate
#: bound C, corner-speed scale); jerks are 6× the accelerations, as in the shipped planner
PLAN_BOUND_VARIANTS = (
    ("shipped", None),
    ("v 2.0, a 3, yaw 3 / 8, C 3, corners 2.0", (2.0, 3.0, 3.0, 8.0, 3.0, 2.0)),
    ("v 2.5, a 4, yaw 3 / 12, no C, corners 2.5", (2.5, 4.0, 3.0, 12.0, math.inf, 2.5)),
    ("v 3.0, a 5, yaw 4 / 16, no C, corners 3.0", (3.0, 5.0, 4.0, 16.0, math.inf, 3.0)),
)


def planner_variant(limits) -> PlannerConfig:
    """The shipped MPC planner with the limits of a :data:`PLAN_BOUND_VARIANTS` row (None: as shipped)."""
    pc = mpc_planner_config()
    if limits is None:
        return pc
    v, a, w, dw, c, corner = limits
    lim = PlannerLimits(v_max=v, a_max=a, j_max=6 * a, yaw_rate_max=w, yaw_acc_max=dw, yaw_jerk_max=6 * dw)
    return replace(pc, limits=lim, turn_speed_product=c, corner_speed_max=corner)


def bench_plan_bounds(bar: float = 5.5) -> dict:
    """Planned durations [s] per paper track for each of :data:`PLAN_BOUND_VARIANTS` (module docstring)."""
    from smoothturn.planners import plan_through_goals
    from smoothturn.tracks import PAPER_TRACKS, paper_track

    out = {}
    print(f"planned duration from rest [s], {' / '.join(PAPER_TRACKS)} (bar: {bar} s measured)")
    for label, limits in PLAN_BOUND_VARIANTS:
        pc = planner_variant(limits)
        times = []
        for name in PAPER_TRACKS:
            tr = paper_track(name)
            times.append(plan_through_goals(np.r_[tr.start_w, 0.0, 0.0, 0.0], tr.goals_w, pc).duration)
        out[label] = times
        print(f"  {label:44s} " + " / ".join(f"{t:.2f}" for t in times))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", action="store_true", help="cost per env-second vs batch size (and nothing else)")
    ap.add_argument("--batch-seconds", type=float, default=3.0, help="simulated seconds per --batch run")
    ap.add_argument("--speed", type=float, default=2.0, help="straight-trot reference speed [m/s]")
    ap.add_argument("--yaw-rate", type=float, default=2.5, help="turn-in-place reference [rad/s]")
    ap.add_argument("--tracks", type=int, default=0, help="episodes per paper track (0: skip)")
    ap.add_argument("--straight", type=int, default=0, help="episodes on a 20 m straight track (0: skip)")
    ap.add_argument("--json", action="store_true", help="print one JSON line at the end")
    ap.add_argument("--variant", default=None, metavar="JSON", help="MPCControllerConfig overrides to evaluate "
                    "(and nothing else); see the module docstring")
    ap.add_argument("--eval-track", action="append", default=[], help="track for --variant (repeatable)")
    ap.add_argument("--eval-threshold", default="0.2,30,0.5,60", help="thresholds for --variant")
    ap.add_argument("--eval-episodes", type=int, default=8, help="episodes per cell for --variant")
    ap.add_argument("--stop", action="store_true", help="--variant with the stop-and-go planner (mpc-stop)")
    ap.add_argument("--plan-bounds", action="store_true", help="planned paper-track durations under wider "
                    "limits (and nothing else); see the module docstring")
    ap.add_argument("--spin", action="store_true", help="trot straight while the body yaws: falls on eight floors, "
                    "shipped and config variants (and --variant, if given; nothing else); see the module docstring")
    ap.add_argument("--falls", action="store_true", help="hard grid episodes with the shipped MPC and config variants "
                    "(and --variant, if given; nothing else); see the module docstring")
    ap.add_argument("--limits", action="store_true", help="how often the friction pyramid, fz_max, the reference "
                    "clip and the torque limits bind on --eval-track (default the paper tracks), shipped and "
                    "--variant, --eval-episodes each (and nothing else); see the module docstring")
    ap.add_argument("--cross-track", type=int, default=0, metavar="N", help="(0.1 m, 5°) on the paper tracks with "
                    "and without cross-track feedback, N episodes per track (and nothing else); see the docstring")
    args = ap.parse_args(argv)
    out = {}
    if args.cross_track:
        out["cross_track"] = bench_cross_track(args.cross_track)
        if args.json:
            print(json.dumps(out))
        return 0
    if args.limits:
        from smoothturn.tracks import PAPER_TRACKS

        out["limits"] = bench_limits(json.loads(args.variant) if args.variant is not None else None,
                                     args.eval_track or PAPER_TRACKS, args.eval_threshold, args.eval_episodes)
        if args.json:
            print(json.dumps(out))
        return 0
    if args.falls:
        out["falls"] = bench_falls(json.loads(args.variant) if args.variant is not None else None)
        if args.json:
            print(json.dumps(out))
        return 0
    if args.spin:
        out["spin"] = bench_spin(json.loads(args.variant) if args.variant is not None else None)
        if args.json:
            print(json.dumps(out))
        return 0
    if args.plan_bounds:
        out["plan_bounds"] = bench_plan_bounds()
        if args.json:
            print(json.dumps(out))
        return 0
    if args.variant is not None:
        from smoothturn.tracks import PAPER_TRACKS

        out["variant"] = bench_variant(json.loads(args.variant), args.eval_track or PAPER_TRACKS,
                                       args.eval_threshold, args.eval_episodes, args.stop)
        if args.json:
            print(json.dumps(out))
        return 0
    if args.batch:
        out["batch"] = bench_batch(args.batch_seconds)
        if args.json:
            print(json.dumps(out))
        return 0

    log, c1, fell1, cpu1, wall1 = run_twist(args.speed, 0.0, 11.0)
    t, vx = log[:, 0], log[:, 1]
    win = [vx[(t >= a) & (t < a + 1.0)].mean() for a in np.arange(1.0, t[-1] - 0.999, 0.5)]
    out["straight"] = dict(ref_speed=args.speed, fell=fell1, seconds=float(t[-1]),
                           mean_speed_last10=float(vx[t >= t[-1] - 10].mean()), min_1s_window=float(min(win)))
    print(f"straight trot, ref {args.speed} m/s: {'FELL' if fell1 else 'up'} for {t[-1]:.1f} s; "
          f"mean forward speed (last 10 s) {out['straight']['mean_speed_last10']:.2f} m/s, "
          f"lowest 1-s window {out['straight']['min_1s_window']:.2f} m/s")

    log2, c2, fell2, cpu2, wall2 = run_twist(0.0, args.yaw_rate, 5.0)
    t2, wz = log2[:, 0], log2[:, 2]
    out["turn"] = dict(ref_yaw_rate=args.yaw_rate, fell=fell2, mean_yaw_rate_last3=float(wz[t2 >= t2[-1] - 3].mean()))
    print(f"turn in place, ref {args.yaw_rate} rad/s: {'FELL' if fell2 else 'up'}; "
          f"mean yaw rate (last 3 s) {out['turn']['mean_yaw_rate_last3']:.2f} rad/s")

    qp = np.array(c1.mpc.solve_times + c2.mpc.solve_times) * 1e3  # B = 1: one QP per tick, this thread
    build = np.array(c1.mpc.build_times + c2.mpc.build_times) * 1e3
    sim_s = float(t[-1] + t2[-1])
    cpu = cpu1 + cpu2
    out["qp"] = dict(n=int(qp.size), median_ms=float(np.median(qp)), p99_ms=float(np.percentile(qp, 99)),
                     build_median_ms=float(np.median(build)),
                     failures=int(c1.mpc.fail_count.sum() + c2.mpc.fail_count.sum()))
    out["cost"] = dict(cpu_s_per_sim_s=cpu / sim_s, realtime_factor_cpu=sim_s / cpu,
                       realtime_factor_wall=sim_s / (wall1 + wall2))
    print("QP (proxsuite dense, stance forces only: 3 per stance foot-step, 4 pyramid rows + 1 normal-force row "
          f"each; wall, one thread): median {out['qp']['median_ms']:.3f} ms, p99 {out['qp']['p99_ms']:.3f} ms over "
          f"{qp.size} solves; numpy condensing {out['qp']['build_median_ms']:.3f} ms; "
          f"fallbacks {out['qp']['failures']}")
    print(f"controller + simulation: {out['cost']['cpu_s_per_sim_s']:.3f} CPU s per simulated s "
          f"= {out['cost']['realtime_factor_cpu']:.2f}x real time (wall: {out['cost']['realtime_factor_wall']:.2f}x)")

    if args.tracks:
        from smoothturn.eval.runner import run_cell
        from smoothturn.task import Thresholds
        from smoothturn.tracks import paper_track
        th = Thresholds(0.2, math.pi / 6, 0.5, math.pi / 3)
        out["tracks"] = {}
        for name in ("60cw", "90ccw", "120zigzag", "150zigzag"):
            r = run_cell("mpc", paper_track(name), th, args.tracks, seed=0).row
            keys = ("success_rate", "fall_rate", "time_mean", "time_std", "mean_speed")
            out["tracks"][name] = {k: r[k] for k in keys}
            print(f"track {name} (0.2, 30°)(0.5, 60°), {args.tracks} episodes: SR {100 * r['success_rate']:.1f} %, "
                  f"FR {100 * r['fall_rate']:.1f} %, time {r['time_mean']} ± {r['time_std']} s, "
                  f"mean speed {r['mean_speed']} m/s")
    if args.straight:
        from smoothturn.eval.runner import run_cell
        from smoothturn.task import Thresholds
        from smoothturn.tracks import Track
        track = Track("straight20", np.array([[20.0, 0.0, 0.0]]))
        cell = run_cell("mpc", track, Thresholds(0.2, math.pi / 6, 0.5, math.pi / 3), args.straight, seed=0,
                        time_limit=20.0)
        stretches = []
        for tr in cell.trajectories.values():
            t, x = tr[:, 0], tr[:, 1]
            dt = float(t[1] - t[0])
            w = int(round(1.0 / dt))
            fast = np.convolve(np.gradient(x, t), np.ones(w) / w, mode="valid") >= 1.5
            best = cur = 0
            for ok in fast:
                cur = cur + 1 if ok else 0
                best = max(best, cur)
            stretches.append(best * dt + 1.0 if best else 0.0)
        out["straight_eval"] = dict(episodes=args.straight, success_rate=cell.row["success_rate"],
                                    fall_rate=cell.row["fall_rate"], min_stretch_s=min(stretches))
        print(f"straight 20 m track via the eval runner, {args.straight} episodes: SR "
              f"{100 * cell.row['success_rate']:.0f} %, FR {100 * cell.row['fall_rate']:.0f} %; 1-s mean forward "
              f"speed >= 1.5 m/s for {min(stretches):.1f} s (shortest over episodes; bar: 10 s)")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
