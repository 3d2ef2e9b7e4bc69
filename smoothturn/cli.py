"""``smoothturn`` command line: each subcommand lives in its own module and registers itself."""
from __future__ import annotations

import argparse
import importlib
import sys

from smoothturn.errors import UserError

#: (module, function) pairs; each function takes the subparsers object and adds its commands,
#: setting ``func`` on its parser to a callable taking the parsed args and returning an exit code.
SUBCOMMAND_MODULES = (
    "smoothturn.tracks",
    "smoothturn.eval.cli",
    "smoothturn.eval.paper",
    "smoothturn.rl.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="smoothturn", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).add_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from smoothturn.gl import RenderError, import_mujoco
    try:
        import_mujoco()  # first: a MUJOCO_GL backend without its library breaks `import mujoco` itself
    except RenderError as exc:
        print(f"smoothturn: error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"smoothturn: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smoothturn: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
