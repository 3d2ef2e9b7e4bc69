"""``smoothturn paper``: the paper's Tables 1-3 and its curriculum ablation, from the shipped
paper-protocol policies (``assets/policies/paper/<variant>/``, trained by ``configs/paper/*.toml``),
with the paper's number beside ours in every cell. It evaluates; it does not train.

Each table is one or more :func:`~smoothturn.eval.evaluate` calls (one per threshold setting) into
``OUT/eval/<setting>/``, so an interrupted run keeps its finished cells and a rerun resumes them.
``OUT/table.md`` and ``OUT/paper.json`` hold the table.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from smoothturn import paper
from smoothturn.errors import UserError
from smoothturn.fileio import write_text_atomic
from smoothturn.task import PAPER_THRESHOLDS, Thresholds
from smoothturn.tracks import PAPER_TRACKS

from .cells import thresholds_slug

TABLES = ("1", "2", "3", "curriculum")
#: Episodes per cell by default: the paper's count.
DEFAULT_EPISODES = 512


def default_root() -> Path:
    """Where the six paper-protocol policies are shipped (beside ``smoothturn`` and ``baseline``)."""
    from smoothturn.controllers.policy import ASSETS
    return ASSETS / "paper"


@dataclass(frozen=True)
class Column:
    """One policy at one threshold setting, with the paper's cells for it (``None``: the paper has none)."""

    key: str  #: the row/column name in the table
    spec: str  #: the controller spec evaluated
    thresholds: Thresholds
    paper: tuple[paper.Cell, ...] | None


def columns(table: str, root: Path) -> list[Column]:
    """The policies and settings that make up ``table``."""
    def variant(name: str, th: Thresholds, cells) -> Column:
        return Column(f"paper/{name}", f"smoothturn:{root / name}", th, cells)

    if table == "1":
        out = []
        for i, th in enumerate(PAPER_THRESHOLDS):
            out += [variant("base", th, paper.TABLE1["SmoothTurn"][i]),
                    Column("smoothturn", "smoothturn", th, paper.TABLE1["SmoothTurn"][i]),
                    Column("baseline", "baseline", th, paper.TABLE1["Baseline"][i])]
        return out
    if table == "2":
        return [variant(name, th, cells) for name, (th, cells) in paper.TABLE2.items()]
    if table == "3":
        return [variant(name, paper.HEADLINE, cells) for name, (_, cells) in paper.TABLE3.items()]
    if table == "curriculum":
        return [variant("base", paper.HEADLINE, None), variant("no_curriculum", paper.HEADLINE, None)]
    raise UserError(f"unknown table {table!r}; expected one of {', '.join(TABLES)}")


def missing_policies(cols: list[Column], root: Path) -> list[str]:
    """The paper-protocol variants of ``cols`` whose folder under ``root`` has no policy.json."""
    return sorted({c.key.split("/", 1)[1] for c in cols if c.key.startswith("paper/")
                   and not (root / c.key.split("/", 1)[1] / "policy.json").is_file()})


def train_command(variant: str, root: Path) -> str:
    """The command that trains ``variant`` into its folder under ``root`` (relative to the working
    directory when it lies below it)."""
    out = root / variant
    try:
        out = out.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        pass
    return (f"smoothturn train --config configs/paper/{variant}.toml --threads 2 --torch-threads 2 --max-minutes 59 "
            f"--out {out}")


def run_table(table: str, episodes: int = DEFAULT_EPISODES, seed: int = 0, out: str | Path | None = None,
              root: str | Path | None = None, jobs: int | None = None, progress: bool = True) -> dict:
    """Evaluate ``table``'s policies and return (and, with ``out``, write) the table as a dict:
    ``{"table", "episodes", "seed", "rows": [{"key", "spec", "thresholds", "track", "ours", "paper"}]}``
    where ``ours`` and ``paper`` are ``{"fr", "sr", "time_mean", "time_std"}`` (FR and SR in %). A policy
    whose folder is missing is not evaluated: its rows have ``ours = None`` and ``result["missing"]``
    maps it to the command that trains it."""
    from .runner import evaluate

    root = Path(root) if root is not None else default_root()
    cols = columns(table, root)
    missing = missing_policies(cols, root)
    out = Path(out) if out is not None else None
    rows: list[dict] = []
    for th in _unique(c.thresholds for c in cols):
        group = [c for c in cols if c.thresholds == th]
        specs = _unique(c.spec for c in group if c.key.removeprefix("paper/") not in missing)
        res = evaluate(controllers=specs, tracks=list(PAPER_TRACKS), thresholds=[th], episodes=episodes, seed=seed,
                       out_dir=None if out is None else out / "eval" / thresholds_slug(th), jobs=jobs,
                       progress=progress, plots=False) if specs else None
        by = {(r["controller"], r["track"]): r for r in res.runs} if res is not None else {}
        for c in group:
            for i, track in enumerate(PAPER_TRACKS):
                r = by.get((c.spec, track))
                ours = None if r is None else {"fr": 100 * r["fall_rate"], "sr": 100 * r["success_rate"],
                                               "time_mean": r["time_mean"], "time_std": r["time_std"]}
                rows.append({"key": c.key, "spec": c.spec, "thresholds": th.to_json(), "track": track, "ours": ours,
                             "paper": None if c.paper is None else dict(zip(("fr", "sr", "time_mean", "time_std"),
                                                                            c.paper[i], strict=True))})
    result = {"table": table, "episodes": episodes, "seed": seed, "rows": rows,
              "missing": {m: train_command(m, root) for m in missing}}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "paper.json", json.dumps(result, indent=1, allow_nan=False))
        write_text_atomic(out / "table.md", table_markdown(result))
    return result


def _unique(items) -> list:
    return list(dict.fromkeys(items))


# --------------------------------------------------------------------------- table.md

TITLES = {
    "1": "Table 1: FR (%), SR (%) and time (s) of the successful episodes, ours / the paper's",
    "2": "Table 2: each policy at its own relaxed setting, ours / the paper's (the paper omits FR and SR)",
    "3": "Table 3: FR (%) and time (s) per (N, n) at (0.2, 30°)(0.5, 60°), ours / the paper's",
    "curriculum": "The goal-curriculum ablation at (0.2, 30°)(0.5, 60°): SR and FR (%) per track",
}
#: The metrics each table shows per policy column (Table 1 has its own layout).
METRICS = {"2": ("fr", "time"), "3": ("fr", "time"), "curriculum": ("sr", "fr")}
HEAD = {"fr": "FR (%)", "sr": "SR (%)", "time": "Time (s)"}


def _num(cell: dict | None, metric: str) -> str:
    if cell is None:
        return "—"
    if metric == "time":
        m, s = cell.get("time_mean"), cell.get("time_std")
        return "—" if m is None else f"{m:.2f} ± {s:.2f}"
    v = cell.get(metric)
    return "—" if v is None else f"{v:.1f}"


def _pair(row: dict, metric: str) -> str:
    ours = "not trained" if row["ours"] is None else _num(row["ours"], metric)
    return f"{ours} / {_num(row['paper'], metric)}"


def _label(th: dict) -> str:
    return Thresholds.from_json(th).label().replace("inf°", "+∞")


def table_markdown(result: dict) -> str:
    """``table.md``: the table laid out as in the paper, each cell ``ours / paper``."""
    t, rows = result["table"], result["rows"]
    lines = [f"# {TITLES[t]}", "",
             f"{result['episodes']} episodes per cell, seed {result['seed']}; `paper/<variant>` is "
             "`assets/policies/paper/<variant>` (docs/paper.md). — where the paper gives no number.", ""]
    keys = _unique(r["key"] for r in rows)
    if t == "1":
        head = ["(ε_xy, ε_θ)(ε⁺_xy, ε⁺_θ)", "Policy"] + [f"{tr} {HEAD[m]}" for tr in PAPER_TRACKS
                                                         for m in ("fr", "sr", "time")]
        lines += ["| " + " | ".join(head) + " |", "|" + "|".join([":--", ":--"] + ["--:"] * 12) + "|"]
        for th in _unique(json.dumps(r["thresholds"]) for r in rows):
            for j, k in enumerate(keys):
                cells = {r["track"]: r for r in rows if r["key"] == k and json.dumps(r["thresholds"]) == th}
                lines.append("| " + " | ".join([_label(json.loads(th)) if j == 0 else "", f"`{k}`"] +
                                               [_pair(cells[tr], m) for tr in PAPER_TRACKS
                                                for m in ("fr", "sr", "time")]) + " |")
    else:
        head = ["Track"] + [f"`{k}` {_label(next(r['thresholds'] for r in rows if r['key'] == k))} {HEAD[m]}"
                            for k in keys for m in METRICS[t]]
        lines += ["| " + " | ".join(head) + " |", "|:--|" + "--:|" * (len(head) - 1)]
        for tr in PAPER_TRACKS:
            cells = {r["key"]: r for r in rows if r["track"] == tr}
            lines.append("| " + " | ".join([tr] + [_pair(cells[k], m) for k in keys for m in METRICS[t]]) + " |")
    if t == "curriculum":
        lines += ["", f"The paper reports no numbers here, only the claim: {paper.CURRICULUM_CLAIM}."]
    if result.get("missing"):
        lines += ["", "Not trained yet (no policy folder); train with:", ""]
        lines += [f"    {cmd}" for cmd in result["missing"].values()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- CLI

def add_cli(subparsers) -> None:
    p = subparsers.add_parser(
        "paper", help="the paper's Tables 1-3 and curriculum ablation from the shipped paper-protocol policies",
        description="Evaluate the shipped paper-protocol policies (assets/policies/paper/<variant>/, trained by "
                    "configs/paper/*.toml; nothing is trained here) in the layout of one of the paper's tables, "
                    "with the paper's numbers beside ours in every cell. Writes OUT/table.md and OUT/paper.json; "
                    "finished cells under OUT/eval/ are reused by a rerun. See docs/paper.md.")
    p.add_argument("--table", required=True, choices=TABLES, help="which table")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per cell (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: paper_table_<TABLE>)")
    p.add_argument("--policies", default=None, metavar="DIR",
                   help="folder holding the six policy folders (default: the shipped assets/policies/paper)")
    p.add_argument("--jobs", type=int, default=None, help="cores (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_paper)


def _cmd_paper(args) -> int:
    if args.episodes < 1:
        raise UserError("--episodes must be >= 1")
    out = Path(args.out or f"paper_table_{args.table}")
    try:
        result = run_table(args.table, episodes=args.episodes, seed=args.seed, out=out, root=args.policies,
                           jobs=args.jobs, progress=not args.no_progress)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(table_markdown(result))
    for variant in result["missing"]:
        print(f"smoothturn: warning: paper/{variant} is not trained; its cells are empty", file=sys.stderr)
    print(f"wrote {out}/table.md and {out}/paper.json ({len(result['rows'])} cells)")
    return 0
