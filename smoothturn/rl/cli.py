"""``smoothturn train`` and ``smoothturn export``: argument parsing only; torch and rsl-rl load when
the command runs."""
from __future__ import annotations


def add_cli(sub) -> None:
    p = sub.add_parser("train", help="train the SmoothTurn or baseline policy with PPO (rsl-rl)",
                       description="Train with rsl-rl's PPO runner. Settings come from the task's defaults, then "
                                   "--config FILE, then the flags given on the command line. --resume continues "
                                   "OUT/checkpoint.pt with the run's own configuration.")
    p.add_argument("--task", choices=["smoothturn", "baseline"], default=None,
                   help="task (default: the config file's, else smoothturn)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="TOML or JSON: top-level base (a config file this one changes), task, [env] (EnvConfig "
                        "fields, e.g. num_goals, n_lookahead, episode_length_s, thresholds, [env.rewards.NAME] "
                        "weight/params/func), [ppo] (PPOConfig fields) and [train] (num_envs, iterations, seed); "
                        "docs/training.md")
    p.add_argument("--num-envs", type=int, default=None, help="parallel envs (default 1024)")
    p.add_argument("--iterations", type=int, default=None,
                   help="PPO iterations to run (more, when resuming; default 1000)")
    p.add_argument("--seed", type=int, default=None, help="seed of the envs and the initial weights (default 0)")
    p.add_argument("--out", default=None, help="run directory (default runs/<task>)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--init", default=None, metavar="CHECKPOINT",
                   help="start a new run from another run's checkpoint (its actor, critic and curriculum level; "
                        "a fresh optimizer), e.g. assets/policies/smoothturn/checkpoint.pt; policy.json records it")
    p.add_argument("--save-every", type=int, default=None, metavar="ITERATIONS",
                   help="iterations between checkpoints (rsl-rl's save_interval; default 50)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop (and export) this sitting before its wall time passes MINUTES: when one more "
                        "iteration as long as the last would end past it")
    p.add_argument("--threads", type=int, default=0, help="physics threads (0 = all cores)")
    p.add_argument("--torch-threads", type=int, default=None)
    p.add_argument("--thresholds", default=None, metavar="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG",
                   help="reach thresholds during training (default: the paper's 0.1 m, 5° for both)")
    p.add_argument("--threshold-mix", default=None, metavar="SETTING[;SETTING...]",
                   help="extra threshold settings ('XY,YAW_DEG,XY_STOP,YAW_STOP_DEG' separated by ';'); each "
                        "episode draws its thresholds uniformly from --thresholds and these (default: none)")
    p.add_argument("--probe-minutes", type=float, default=5.0, metavar="MINUTES",
                   help="evaluate the current policy on the paper's four tracks every MINUTES of wall time "
                        "(progress.csv columns time_/fr_/sr_<track>, TensorBoard, training_curve.png; 0 = never)")
    p.add_argument("--probe-episodes", type=int, default=16, metavar="N", help="episodes per track of each probe")
    p.set_defaults(func=_cli)

    e = sub.add_parser("export", help="write POLICY_DIR/policy.onnx from its policy.pt (ONNX export)",
                       description="Export a policy directory's TorchScript policy (policy.pt + policy.json, as "
                                   "`smoothturn train` writes them) to policy.onnx beside it: same input 'obs' "
                                   "(B, obs_dim) and output 'actions' (B, 12), normalizer inside, policy.json in the "
                                   "model's metadata. The ONNX actions are checked against TorchScript on random "
                                   "observations before the file is written.")
    e.add_argument("policy_dir", metavar="POLICY_DIR", help="e.g. runs/smoothturn or assets/policies/baseline")
    e.add_argument("--checkpoint", metavar="FILE", default=None,
                   help="instead: export this checkpoint of the run POLICY_DIR (e.g. model_300.pt, also while "
                        "the run goes on) to --out: policy.pt, policy.json and policy.onnx")
    e.add_argument("--out", metavar="DIR", default=None, help="with --checkpoint: where to write the policy")
    e.set_defaults(func=_export_cli)

    c = sub.add_parser("curves", help="compare training runs by their track probes (time to target)",
                       description="Read each RUN's progress.csv (a `smoothturn train --out` folder or a shipped "
                                   "policy folder) and print, per run, when its probe first reached the target time "
                                   "on each of the paper's tracks with no fall (wall minutes and samples), and plot "
                                   "the tracks' probe times against wall minutes, one line per run.")
    c.add_argument("runs", nargs="+", metavar="RUN", help="run folders, e.g. runs/lever/ref runs/lever/epochs2")
    c.add_argument("--target", default="paper", metavar="T1,T2,T3,T4",
                   help="target times [s] on 60cw, 90ccw, 120zigzag, 150zigzag (default: the paper's SmoothTurn)")
    c.add_argument("--out", default=None, metavar="PNG", help="write the plot here (default: no plot)")
    c.set_defaults(func=_curves_cli)


def read_config(path: str, _seen: tuple = ()) -> dict:
    """A training config file (TOML by suffix ``.toml``, else JSON) as a dict with only the keys
    ``task``, ``env``, ``ppo`` and ``train``.

    A top-level ``base = "OTHER.toml"`` (relative to this file) reads that config first and lays this
    one over it, table by table: a key given here replaces the base's, a table given here is merged
    into the base's, so a candidate config holds only what it changes."""
    import json
    from pathlib import Path

    from smoothturn.errors import UserError

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"--config: cannot read {p} ({exc.strerror})") from None
    try:
        if p.suffix == ".toml":
            try:
                import tomllib
            except ModuleNotFoundError:  # Python 3.10
                raise UserError(f"--config {p}: TOML needs Python >= 3.11; write the same keys as JSON") from None
            d = tomllib.loads(text)
        else:
            d = json.loads(text)
    except ValueError as exc:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise UserError(f"--config {p}: {exc}") from None
    if not isinstance(d, dict):
        raise UserError(f"--config {p}: expected a table/object at the top level")
    bad = sorted(set(d) - {"base", "task", "env", "ppo", "train"})
    if bad:
        raise UserError(f"--config {p}: unknown section(s) {bad}; expected base, task, [env], [ppo], [train]")
    for key in ("env", "ppo", "train"):
        if key in d and not isinstance(d[key], dict):
            raise UserError(f"--config {p}: {key} must be a table")
    if "base" in d:
        base = d.pop("base")
        if not isinstance(base, str) or not base:
            raise UserError(f"--config {p}: base must be a file name (relative to {p.parent})")
        base_path = (p.parent / base).resolve()
        chain = _seen + (p.resolve(),)
        if base_path in chain:
            raise UserError(f"--config {p}: base {base} includes itself "
                            f"({' -> '.join(str(c) for c in chain + (base_path,))})")
        d = merge_config(read_config(str(base_path), chain), d)
    train_bad = sorted(set(d.get("train", {})) - {"num_envs", "iterations", "seed"})
    if train_bad:
        raise UserError(f"--config {p}: unknown [train] key(s) {train_bad}; expected num_envs, iterations, seed")
    return d


def merge_config(base: dict, over: dict) -> dict:
    """``over`` laid over ``base``: tables merge key by key, any other value replaces the base's."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge_config(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _cli(args) -> int:
    from smoothturn.errors import UserError
    from smoothturn.rl.probe import ProbeConfig
    from smoothturn.rl.train import PPOConfig, train
    from smoothturn.task import Thresholds

    cfg = read_config(args.config) if args.config else {}
    task = args.task or cfg.get("task", "smoothturn")
    if task not in ("smoothturn", "baseline"):
        raise UserError(f"--config: unknown task {task!r}; expected smoothturn or baseline")
    run = {"num_envs": 1024, "iterations": 1000, "seed": 0, **cfg.get("train", {})}
    for k in run:
        if getattr(args, k) is not None:
            run[k] = getattr(args, k)
    overrides = dict(cfg.get("env", {}))
    try:
        if args.thresholds:
            overrides["thresholds"] = Thresholds.parse(args.thresholds)
        if args.threshold_mix:
            overrides["threshold_mix"] = tuple(Thresholds.parse(t) for t in args.threshold_mix.split(";")
                                               if t.strip())
    except ValueError as exc:
        raise UserError(f"--thresholds/--threshold-mix: {exc}") from None
    ppo_d = dict(cfg.get("ppo", {}))
    if args.save_every is not None:
        ppo_d["save_interval"] = args.save_every
    out = args.out or f"runs/{task}"
    try:
        ppo = PPOConfig.from_dict(ppo_d)
        probe = ProbeConfig(every_minutes=args.probe_minutes, episodes=args.probe_episodes)
        summary = train(task, out, num_envs=run["num_envs"], iterations=run["iterations"], seed=run["seed"],
                        resume=args.resume, ppo=ppo, nthread=args.threads, torch_threads=args.torch_threads,
                        max_minutes=args.max_minutes, env_overrides=overrides,
                        print_fn=lambda s: print(s, flush=True), probe=probe, init=args.init)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from None
    print(f"done: {summary['iterations']} iterations, {summary['samples'] / 1e6:.2f} M samples, "
          f"{summary['wall_time_s'] / 60:.1f} min; exported {out}/policy.pt and policy.onnx")
    return 0


def _curves_cli(args) -> int:
    from smoothturn.errors import UserError
    from smoothturn.rl.curves import compare_runs, format_table
    from smoothturn.rl.probe import PAPER_TIMES_S

    if args.target == "paper":
        targets = PAPER_TIMES_S
    else:
        try:
            targets = tuple(float(x) for x in args.target.split(","))
        except ValueError:
            raise UserError(f"--target {args.target!r}: expected 'paper' or four times in seconds, e.g. "
                            "4.0,4.3,4.6,4.7") from None
    summaries = compare_runs(args.runs, args.out, targets)
    print(format_table(summaries, targets), end="")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _export_cli(args) -> int:
    from smoothturn.errors import UserError
    from smoothturn.rl.export import PolicyExportError, export_onnx

    if args.checkpoint is not None:
        from smoothturn.rl.train import export_checkpoint

        if args.out is None:
            raise UserError("export --checkpoint needs --out DIR")
        try:
            path = export_checkpoint(args.policy_dir, args.checkpoint, args.out)
        except FileNotFoundError as exc:
            raise UserError(str(exc)) from None
        print(f"wrote {path} and policy.json, policy.onnx beside it")
        return 0
    try:
        path, err = export_onnx(args.policy_dir)
    except PolicyExportError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path} (max |ONNX - TorchScript| action difference {err:.1e} on random observations)")
    return 0
