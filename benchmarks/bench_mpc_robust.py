"""The MPC's robustness switches (controllers/mpc/robust.py), each alone and combined, under the stress axes.

    python benchmarks/bench_mpc_robust.py                       # the table (64 episodes per cell, seed 7)
    python benchmarks/bench_mpc_robust.py --episodes 8 --method off --method delay --axis latency=20

Rows: the shipped MPC (``off``), each switch alone (``delay``: ``latency_s`` 0.02, the reference × 0.83 and the
MPC solved every 10 ms; ``latency-estimate``: the latency measured at the feet's lift-offs, nothing told, a
cautious start (limits × 0.8) until measured, the MPC every 10 ms; ``observer``; ``mass``: the mass estimate from
the foot forces; ``strength``: the motor-strength estimate from the foot forces; ``friction-estimate``: the
pyramid's μ lowered while the stance feet slide; ``every-10ms``: the MPC solved every 10 ms; ``torque``: torque-aware
bounds and commands ÷ s with the motor strength s told: the cell's ``motor`` level, else 1; ``friction``: the
cone's μ 0.22, 0.55 × the worst floor at 0.4 × friction, and the planner's limits with it; ``joint-swing``: swing
legs tracked by the motors' joint PD, 20 N·m/rad (``joint-swing-40``: 40), with ``--method`` only, alone or with
``delay``), and combined
(``all-but-friction``: all but the friction cone; ``all``: the five, only with ``--method all``; ``mpc-robust``:
the shipped controller of that name: the mass, motor-strength, friction and latency estimates, the torque
bounds, nothing told, the MPC every 10 ms).
Columns: the
unperturbed evaluation and each stress level of issue #37 (latency 20 ms, motors 0.8 ×, payload 5 kg,
push 1.5 m/s, friction 0.4 ×), on 90ccw and 150zigzag at (0.2 m, 30°)(0.5 m, 60°), seed 7: FR / SR [%] and
the mean time [s]. Every cell runs in this process (``evaluate`` with ``MPCController`` instances);
``--full`` runs every method on every column, else each switch alone runs on the unperturbed column and
on the axes it is for (:data:`TARGETS`), ``off`` and the combinations on all. ``--jobs 2`` splits the cells
over two worker processes. ``--json PATH`` writes the rows.
"""
from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

from smoothturn.controllers import make
from smoothturn.controllers.mpc import MPCController, MPCControllerConfig, RobustConfig

TRACKS = ("90ccw", "150zigzag")
THRESHOLD = "0.2,30,0.5,60"
AXES = ("none", "latency=20", "motor=0.8", "payload=5", "push=1.5", "friction=0.4")


def _motor(axis: str) -> float:
    """The motor strength the torque switch is told: the cell's ``motor`` level, else 1."""
    return float(axis.split("=")[1]) if axis.startswith("motor=") else 1.0


#: the delay switch's reference scale (3 → 2.5 m/s, 5 → 4.2 m/s²) and MPC rate (every 2nd 5-ms step: 100 Hz)
DELAY = {"latency_s": 0.02, "reference_scale": 0.83}
DELAY_MPC_EVERY = 2
#: the friction switch's conservative μ: 0.55 / 0.6 × the lowest floor μ at 0.4 × friction (0.24)
FRICTION_MU = 0.22


#: the joint-swing switch's stiffness [N·m/rad]: about diag(Jᵀ K J) of the Cartesian 500 N/m at the Go2's
#: ~0.2-m lever arms
SWING_JOINT_KP = 20.0


def _config(delay=False, observer=False, mass=False, torque=False, friction=False, axis="none",
            joint_swing=0.0, strength=False, told=True, slip=False, mpc_every=None,
            latency_estimate=False, latency_reference_scale=1.0) -> MPCControllerConfig:
    """The shipped ``MPCControllerConfig`` with the named switches on, for a cell of ``axis`` (the torque
    switch is told the motor strength: the cell's ``motor`` level, else 1)."""
    rc = RobustConfig(**(DELAY if delay else {}), observer=observer, mass_estimate=mass, torque_bounds=torque,
                      motor_strength=_motor(axis) if torque and told else 1.0, strength_estimate=strength,
                      friction_mu=FRICTION_MU if friction else 0.0, friction_estimate=slip,
                      swing_joint_kp=joint_swing, latency_estimate=latency_estimate,
                      latency_reference_scale=latency_reference_scale)
    every = mpc_every or (DELAY_MPC_EVERY if delay else MPCControllerConfig.mpc_every)
    return MPCControllerConfig(robust=rc, mpc_every=every)


#: method → its config in a cell of the given axis
METHODS = {
    "off": lambda axis: _config(),
    "delay": lambda axis: _config(delay=True),
    "observer": lambda axis: _config(observer=True),
    "mass": lambda axis: _config(mass=True),
    "torque": lambda axis: _config(torque=True, axis=axis),
    "friction": lambda axis: _config(friction=True),
    "joint-swing": lambda axis: _config(joint_swing=SWING_JOINT_KP),
    "joint-swing-40": lambda axis: _config(joint_swing=2 * SWING_JOINT_KP),
    "joint-swing+delay": lambda axis: _config(joint_swing=SWING_JOINT_KP, delay=True),
    "all-but-friction": lambda axis: _config(delay=True, observer=True, mass=True, torque=True, axis=axis),
    "all": lambda axis: _config(True, True, True, True, True, axis),
    "strength": lambda axis: _config(strength=True),
    "friction-estimate": lambda axis: _config(slip=True),
    "every-10ms": lambda axis: _config(mpc_every=2),
    #: the latency measured at the lift-offs (nothing told), the cautious start's limits × 0.8 as in
    #: ``mpc-robust``, the MPC every 10 ms
    "latency-estimate": lambda axis: _config(latency_estimate=True, latency_reference_scale=0.8, mpc_every=2),
    #: ``mpc-robust`` as registered (controllers/mpc/__init__.py): the estimates and bounds that need nothing
    #: told, MPC every 10 ms
    "mpc-robust": lambda axis: make("mpc-robust").cfg,
}
#: the axes each switch alone is measured on (besides the unperturbed column) without ``--full``
TARGETS = {"delay": ("latency=20",), "observer": ("payload=5", "motor=0.8", "push=1.5"), "mass": ("payload=5",),
           "torque": ("motor=0.8",), "strength": ("motor=0.8",), "friction-estimate": ("friction=0.4", "push=1.5"),
           "every-10ms": ("push=1.5", "latency=20"), "friction": ("friction=0.4",), "joint-swing": ("latency=20",),
           "joint-swing-40": ("latency=20",), "joint-swing+delay": ("latency=20",),
           "latency-estimate": ("latency=20",)}
#: the rows of the default table (``all``, the friction cone everywhere, only with ``--method all``)
DEFAULT_METHODS = ("off", "delay", "latency-estimate", "observer", "mass", "strength", "torque", "friction",
                   "friction-estimate", "all-but-friction", "mpc-robust")


def run_cell(method: str, axis: str, episodes: int, seed: int) -> list[dict]:
    """One method under one axis on both tracks: rows of FR, SR, time per track."""
    from smoothturn.eval.runner import evaluate

    ctrl = MPCController(METHODS[method](axis))
    t0 = time.time()
    res = evaluate([ctrl], tracks=list(TRACKS), thresholds=[THRESHOLD], episodes=episodes, seed=seed,
                   perturb=None if axis == "none" else axis, jobs=1, progress=False, plots=False)
    wall = time.time() - t0
    return [{"method": method, "axis": axis, "track": r["track"], "fr": 100 * r["fall_rate"],
             "sr": 100 * r["success_rate"], "time": r["time_mean"], "wall_s": wall / len(res.runs)}
            for r in res.runs]


def cells(methods, axes, full: bool) -> list[tuple[str, str]]:
    out = []
    for m in methods:
        for a in axes:
            if full or m not in TARGETS or a == "none" or a in TARGETS[m]:
                out.append((m, a))
    return out


def table(rows: list[dict], methods, axes) -> str:
    """Markdown: a row per method, a column per axis; each cell ``FR/SR time`` for 90ccw | 150zigzag."""
    by = {(r["method"], r["axis"], r["track"]): r for r in rows}

    def cell(m, a):
        parts = []
        for t in TRACKS:
            r = by.get((m, a, t))
            if r is None:
                return "—"
            tm = "—" if r["time"] is None else f"{r['time']:.2f}"
            parts.append(f"{r['fr']:.0f}/{r['sr']:.0f} {tm}")
        return " · ".join(parts)

    head = "| method | " + " | ".join(axes) + " |"
    lines = [head, "|" + "---|" * (len(axes) + 1)]
    lines += ["| " + m + " | " + " | ".join(cell(m, a) for a in axes) + " |" for m in methods]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--method", action="append", choices=list(METHODS), help="rows (repeatable; default all)")
    ap.add_argument("--axis", action="append", choices=list(AXES), help="columns (repeatable; default all)")
    ap.add_argument("--full", action="store_true", help="every method on every column")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args()
    methods = args.method or list(DEFAULT_METHODS)
    axes = args.axis or list(AXES)
    todo = cells(methods, axes, args.full)
    t0 = time.time()
    rows: list[dict] = []
    with ProcessPoolExecutor(max(1, args.jobs)) as pool:
        futures = [pool.submit(run_cell, m, a, args.episodes, args.seed) for m, a in todo]
        for (m, a), fut in zip(todo, futures, strict=True):
            part = fut.result()
            rows += part
            print(f"{m:18s} {a:12s} " + "  ".join(f"{r['track']} FR {r['fr']:.0f} SR {r['sr']:.0f} "
                                                  f"t {r['time'] if r['time'] is None else round(r['time'], 2)}"
                                                  for r in part), flush=True)
    print(f"\n{args.episodes} episodes per cell, seed {args.seed}, {THRESHOLD}; each cell FR/SR [%] and mean time [s], "
          f"90ccw · 150zigzag ({time.time() - t0:.0f} s wall)\n")
    print(table(rows, methods, axes))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
