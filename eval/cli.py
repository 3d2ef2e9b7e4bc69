"""``smoothturn eval``, ``smoothturn stress`` and ``smoothturn play``: thin layers over :func:`evaluate`,
:func:`~smoothturn.eval.stress.stress` and :func:`play`."""
from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"smoothturn: warning: {message}", file=file or sys.stderr)


def _user_errors(fn):
    """Run ``fn`` turning the core's user-fixable errors into the CLI's one-line UserError, and
    its warnings (e.g. a damaged cell that is run again) into one line each."""
    from smoothturn.controllers import UnknownControllerError
    from smoothturn.errors import UserError
    from smoothturn.tracks import TrackFileError

    from .render import RenderError
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            return fn()
    except (UnknownControllerError, TrackFileError, RenderError) as exc:
        raise UserError(str(exc)) from None
    except ValueError as exc:  # bad thresholds, EvalError
        raise UserError(str(exc)) from None


def _sim_config(args):
    from smoothturn.sim import SimConfig
    if not args.sim_dt > 0:
        raise ValueError("--sim-dt must be > 0")
    return SimConfig(dt=args.sim_dt)


def _eval_kwargs(args) -> dict:
    from .runner import default_controllers
    return dict(controllers=args.controller or default_controllers(),  # EvalError naming a default that cannot be built
                tracks=args.track or None, thresholds=args.threshold or None, episodes=args.episodes,
                seed=args.seed, jobs=args.jobs, time_limit=args.time_limit, sim_config=_sim_config(args),
                progress=not args.no_progress, backend=args.backend, address=args.address, metrics=args.metrics,
                fresh=args.fresh)


def _cmd_eval(args) -> int:
    from .perturb import Perturbation
    from .runner import evaluate

    def run():
        perturb = Perturbation.parse(args.perturb) if args.perturb else None
        t0 = time.perf_counter()
        res = evaluate(**_eval_kwargs(args), out_dir=args.out, plots=not args.no_plots, perturb=perturb)
        print(res.table())
        print(f"wrote {args.out}/results.json, results.csv, table.md, plots/ and cells/ "
              f"({len(res.cells)} cells, {time.perf_counter() - t0:.1f} s)")
        return 0
    return _user_errors(run)


def _cmd_stress(args) -> int:
    from .perturb import parse_levels
    from .stress import robustness, stress

    def run():
        t0 = time.perf_counter()
        if args.axis == "all":
            if args.levels:
                raise ValueError("--axis all takes no --levels (it runs the preset)")
            doc, res = robustness(args.out, plots=not args.no_plots, **_eval_kwargs(args))
            print((Path(args.out) / "robustness.md").read_text(encoding="utf-8"))
            print(f"wrote {args.out}/robustness.json, robustness.md and what eval writes ({len(res.cells)} cells, "
                  f"{time.perf_counter() - t0:.1f} s)")
            return 0
        if not args.levels:
            raise ValueError(f"--axis {args.axis} needs --levels")
        levels = parse_levels(args.axis, args.levels)
        doc, res = stress(args.axis, levels, args.out, plots=not args.no_plots, **_eval_kwargs(args))
        print((Path(args.out) / "stress.md").read_text(encoding="utf-8"))
        print(f"wrote {args.out}/stress.json, stress.md, plots/stress_{args.axis}_*.png, results.json, table.md "
              f"and cells/ ({len(res.cells)} cells, {time.perf_counter() - t0:.1f} s)")
        return 0
    return _user_errors(run)


def _add_eval_options(p, out_default: str) -> None:
    """Options shared by ``eval`` and ``stress``."""
    p.add_argument("--controller", action="append", metavar="NAME", default=[],
                   help="controller NAME, NAME:ARG or module:Class (repeatable; default: the shipped comparison)")
    p.add_argument("--track", action="append", metavar="NAME|FILE", default=[],
                   help="built-in track or track file (repeatable; default: the four paper tracks)")
    p.add_argument("--threshold", action="append", metavar="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG", default=[],
                   help="reach thresholds, inf allowed (repeatable; default: the paper's four settings)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per cell (default: each controller's default_episodes: 256 for the policies, "
                        "64 for the MPCs)")
    p.add_argument("--seed", type=int, default=0,
                   help="episode i is randomized from (seed, i) alone (default: %(default)s)")
    p.add_argument("--out", default=out_default, metavar="DIR", help="output directory (default: %(default)s)")
    p.add_argument("--fresh", action="store_true",
                   help="run every cell again, ignoring (and overwriting) the finished cells in --out")
    p.add_argument("--jobs", type=int, default=None,
                   help="cores to use (default: all; with --backend ray, the cluster's CPUs)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="episode time limit for every track (default: each track's own: its file's time_limit, "
                        "else 10 s for the paper's tracks and max(10, length/1 m/s + turning/2 rad/s))")
    p.add_argument("--sim-dt", type=float, default=0.005, metavar="SECONDS",
                   help="physics step for every controller (sim-to-sim robustness checks; default: %(default)s)")
    p.add_argument("--metrics", action="store_true",
                   help="add the effort/quality table (cost of transport, peak torque, foot slip, jerk) to table.md")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where cells run: worker processes here, or Ray tasks (pip install 'smoothturn[ray]'; "
                        "default: %(default)s)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster address for --backend ray (default: start a local Ray instance)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd_play(args) -> int:
    from smoothturn.task import PAPER_THRESHOLDS, Thresholds
    from smoothturn.tracks import load_track

    from .render import play

    def run():
        th = Thresholds.parse(args.threshold) if args.threshold else PAPER_THRESHOLDS[-1]
        rec = play(args.controller, load_track(args.track), th, seed=args.seed, episode=args.episode,
                   time_limit=args.time_limit, sim_config=_sim_config(args), video=args.video,
                   width=args.width, height=args.height, fps=args.fps)
        msg = f"{rec['outcome']} at t = {rec['time']:.2f} s, {rec['goals_reached']}/{rec['num_goals']} goals"
        if rec.get("reason") and rec["outcome"] != "timeout":
            msg += f" ({rec['reason']})"
        if rec.get("video"):
            msg += f"; video written to {rec['video']}"
        print(msg)
        return 0
    return _user_errors(run)


#: ``help`` (one line in ``smoothturn -h``) and ``description`` (``smoothturn CMD -h``) of each subcommand.
COMMAND_TEXT = {
    "eval": dict(
        help="compare controllers on tracks (the paper's Table 1)",
        description="Evaluate controllers on goal tracks under reach-threshold settings; writes results.json, "
                    "results.csv, table.md, plots/ and per-episode records (cells/*/episodes.jsonl) to --out. "
                    "Rerunning with the same --out reuses finished cells. See docs/eval.md."),
    "stress": dict(
        help="sweep one perturbation (push, friction, payload, motor, latency, noise) over levels",
        description="Evaluate controllers under one perturbation axis at each of --levels; writes stress.json "
                    "({axis, levels, runs: [eval row + level]}), stress.md, plots/stress_<axis>_<track>.png (SR and FR "
                    "against the level) and everything eval writes to --out; rerunning resumes. See docs/eval.md."),
    "play": dict(
        help="watch one episode (viewer) or record it (--video)",
        description="Run one evaluation episode and show it in MuJoCo's passive viewer, or render it offscreen "
                    "to --video out.mp4|out.gif (headless, the OpenGL backend is EGL, else OSMesa, unless "
                    "MUJOCO_GL names one)."),
}


def add_cli(subparsers) -> None:
    """Register ``smoothturn eval``, ``smoothturn stress`` and ``smoothturn play``."""
    p = subparsers.add_parser("eval", **COMMAND_TEXT["eval"])
    _add_eval_options(p, "eval_out")
    p.add_argument("--perturb", default=None, metavar="AXIS=LEVEL",
                   help="one perturbation for every episode: push=M/S, friction=SCALE, payload=KG, motor=SCALE, "
                        "latency=MS or noise=SCALE (docs/eval.md); a neutral level is the plain evaluation")
    p.set_defaults(func=_cmd_eval)

    st = subparsers.add_parser("stress", **COMMAND_TEXT["stress"])
    st.add_argument("--axis", required=True,
                    choices=("push", "friction", "payload", "motor", "latency", "noise", "all"),
                    help="the axis to sweep over --levels; 'all': the robustness preset, unperturbed and latency "
                         "20 ms, motors 0.8x, payload 5 kg, push 1.5 m/s, friction 0.4x (robustness.md)")
    st.add_argument("--levels", default=None, metavar="L1,L2,...",
                    help="levels (needed unless --axis all): push m/s, friction scale, payload kg, motor scale, "
                         "latency ms, noise scale")
    _add_eval_options(st, "stress_out")
    st.set_defaults(func=_cmd_stress)

    q = subparsers.add_parser("play", **COMMAND_TEXT["play"])
    q.add_argument("--controller", required=True, metavar="NAME", help="NAME, NAME:ARG or module:Class")
    q.add_argument("--track", required=True, metavar="NAME|FILE")
    q.add_argument("--threshold", metavar="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG", default=None,
                   help="reach thresholds (default: 0.2,30,0.5,60)")
    q.add_argument("--seed", type=int, default=0, help="as in eval (default: %(default)s)")
    q.add_argument("--episode", type=int, default=0,
                   help="which episode of the seed, as in eval (default: %(default)s)")
    q.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="episode time limit (default: the track's own, as in eval)")
    q.add_argument("--sim-dt", type=float, default=0.005, metavar="SECONDS", help="physics step (default: %(default)s)")
    q.add_argument("--video", default=None, metavar="OUT.mp4|OUT.gif", help="render offscreen to this file")
    q.add_argument("--width", type=int, default=480, help="video width [px] (default: %(default)s)")
    q.add_argument("--height", type=int, default=360, help="video height [px] (default: %(default)s)")
    q.add_argument("--fps", type=float, default=25.0, help="video frames per second (default: %(default)s)")
    q.set_defaults(func=_cmd_play)

