"""``smoothturn train`` and ``smoothturn export``: argument parsing only; torch and rsl-rl load when
the command runs."""
from __future__ import annotations


def add_cli(sub) -> None:
    p = sub.add_parser("train", help="train the SmoothTurn or baseline policy with PPO (rsl-rl)")
    p.add_argument("--task", choices=["smoothturn", "baseline"], default="smoothturn")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--iterations", type=int, default=1000, help="PPO iterations to run (more, when resuming)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="run directory (default runs/<task>)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--save-every", type=float, default=180.0, help="checkpoint interval [s]")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and export) after this wall time")
    p.add_argument("--threads", type=int, default=0, help="physics threads (0 = all cores)")
    p.add_argument("--torch-threads", type=int, default=None)
    p.add_argument("--thresholds", default=None, metavar="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG",
                   help="reach thresholds during training (default: the paper's 0.1 m, 5° for both)")
    p.add_argument("--threshold-mix", default=None, metavar="SETTING[;SETTING...]",
                   help="extra threshold settings ('XY,YAW_DEG,XY_STOP,YAW_STOP_DEG' separated by ';'); each "
                        "episode draws its thresholds uniformly from --thresholds and these (default: none)")
    p.set_defaults(func=_cli)

    e = sub.add_parser("export", help="write POLICY_DIR/policy.onnx from its policy.pt (ONNX export)",
                       description="Export a policy directory's TorchScript policy (policy.pt + policy.json, as "
                                   "`smoothturn train` writes them) to policy.onnx beside it: same input 'obs' "
                                   "(B, obs_dim) and output 'actions' (B, 12), normalizer inside, policy.json in the "
                                   "model's metadata. The ONNX actions are checked against TorchScript on random "
                                   "observations before the file is written.")
    e.add_argument("policy_dir", metavar="POLICY_DIR", help="e.g. runs/smoothturn or assets/policies/baseline")
    e.set_defaults(func=_export_cli)


def _cli(args) -> int:
    from smoothturn.cli import UserError
    from smoothturn.rl.train import train

    out = args.out or f"runs/{args.task}"
    from smoothturn.task import Thresholds

    overrides = {}
    if args.thresholds:
        try:
            overrides["thresholds"] = Thresholds.parse(args.thresholds)
        except ValueError as exc:
            raise UserError(f"--thresholds: {exc}") from None
    if args.threshold_mix:
        try:
            overrides["threshold_mix"] = tuple(Thresholds.parse(t) for t in args.threshold_mix.split(";") if t.strip())
        except ValueError as exc:
            raise UserError(f"--threshold-mix: {exc}") from None
    try:
        summary = train(args.task, out, num_envs=args.num_envs, iterations=args.iterations, seed=args.seed,
                        resume=args.resume, save_every_s=args.save_every, nthread=args.threads,
                        torch_threads=args.torch_threads, max_minutes=args.max_minutes, env_overrides=overrides,
                        print_fn=lambda s: print(s, flush=True))
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    print(f"done: {summary['iterations']} iterations, {summary['samples'] / 1e6:.2f} M samples, "
          f"{summary['wall_time_s'] / 60:.1f} min; exported {out}/policy.pt and policy.onnx")
    return 0


def _export_cli(args) -> int:
    from smoothturn.cli import UserError
    from smoothturn.rl.export import PolicyExportError, export_onnx

    try:
        path, err = export_onnx(args.policy_dir)
    except PolicyExportError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path} (max |ONNX - TorchScript| action difference {err:.1e} on random observations)")
    return 0
