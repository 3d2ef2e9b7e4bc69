"""``smoothturn stress``: one perturbation axis swept over levels, every controller on every track.

:func:`stress` runs one :func:`~smoothturn.eval.runner.evaluate` whose cells are controllers ×
tracks × thresholds × levels (so the worker processes or Ray tasks share all of them, and an
interrupted sweep resumes from its finished cells), then writes to ``out``:

``stress.json``   ``{"axis", "levels", "unit", "config", "runs": [eval row + "level", ...]}``
``stress.md``     per track and threshold setting: FR, SR, time and cost of transport per controller and level
``plots/stress_<axis>_<track>.png``   SR and FR against the level, one line per controller
plus what ``smoothturn eval`` writes (results.json, results.csv, table.md, cells/).
"""
from __future__ import annotations

import json
from pathlib import Path

from smoothturn.fileio import write_text_atomic
from smoothturn.task import Thresholds

from .cells import threshold_key
from .perturb import AXES, Perturbation
from .report import episodes_text, file_slug, save_figure
from .runner import evaluate


def stress(axis: str, levels, out_dir, plots: bool = True, **eval_kwargs):
    """Sweep ``axis`` over ``levels``; returns ``(stress dict, Results)``. ``eval_kwargs`` go to evaluate."""
    perts = [Perturbation(axis, lv) for lv in levels]
    out = Path(out_dir)
    res = evaluate(perturb=perts, out_dir=out, plots=False, **eval_kwargs)
    doc = stress_json(axis, [p.level for p in perts], res)
    write_text_atomic(out / "stress.json", json.dumps(doc, indent=1, allow_nan=False))
    write_text_atomic(out / "stress.md", stress_markdown(doc))
    if plots:
        write_stress_plots(doc, out)
    return doc, res


def stress_json(axis: str, levels: list[float], res) -> dict:
    runs = []
    for cell in res.cells:
        p = cell.perturbation
        runs.append({**cell.row, "level": p.level if p is not None else AXES[axis][0]})
    return {"axis": axis, "levels": levels, "unit": AXES[axis][1], "meaning": AXES[axis][2],
            "config": res.config, "runs": runs}


def _rows(doc) -> dict:
    return {(threshold_key(r["thresholds"]), r["controller"], r["track"], r["level"]): r for r in doc["runs"]}


def stress_markdown(doc) -> str:
    cfg = doc["config"]
    axis, unit = doc["axis"], doc["unit"]
    by = _rows(doc)
    lines = [f"# Robustness: {axis} ({doc['meaning']})", "",
             f"Seed {cfg['seed']}, episodes per cell: {cfg['episodes']}. FR/SR in %, time over successful "
             "episodes (— when none), CoT = cost of transport (mean over all episodes).", ""]
    for tr in cfg["tracks"]:
        t = tr["name"]
        for thd in cfg["thresholds"]:
            tk = threshold_key(thd)
            lines += [f"## {t}, {Thresholds.from_json(thd).label()}", ""]
            head = ["Controller"] + [f"{axis} {lv:g} {unit}" for lv in doc["levels"]]
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|" + "|".join([":--"] + ["--:"] * len(doc["levels"])) + "|")
            for c in cfg["controllers"]:
                cells = [f"`{c}`"]
                for lv in doc["levels"]:
                    r = by.get((tk, c, t, lv))
                    if r is None:
                        cells.append("…")
                        continue
                    tm = "—" if r.get("time_mean") is None else f"{r['time_mean']:.2f}"
                    cot = "—" if r.get("cost_of_transport") is None else f"{r['cost_of_transport']:.2f}"
                    cells.append(f"FR {100 * r['fall_rate']:.1f} / SR {100 * r['success_rate']:.1f} / {tm} s / "
                                 f"CoT {cot}")
                lines.append("| " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def write_stress_plots(doc, out: Path) -> list[Path]:
    """Per track: SR and FR (%) against the level, one line per controller, one row per threshold setting."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    cfg = doc["config"]
    by = _rows(doc)
    levels = doc["levels"]
    plot_dir = out / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for tr in cfg["tracks"]:
        t = tr["name"]
        ths = cfg["thresholds"]
        fig, axes = plt.subplots(len(ths), 2, figsize=(9.0, 2.6 * len(ths) + 0.6), squeeze=False, sharex=True,
                                 constrained_layout=True)
        for i, thd in enumerate(ths):
            tk = threshold_key(thd)
            for j, (key, title) in enumerate((("success_rate", "SR (%)"), ("fall_rate", "FR (%)"))):
                ax = axes[i, j]
                for c in cfg["controllers"]:
                    pts = [(lv, 100 * by[(tk, c, t, lv)][key]) for lv in levels if (tk, c, t, lv) in by]
                    if pts:
                        ax.plot(*zip(*pts, strict=True), marker="o", label=c)
                ax.set_ylim(-3, 103)
                ax.set_ylabel(title)
                ax.set_title(f"{t} {Thresholds.from_json(thd).label()}", fontsize=9)
                ax.grid(alpha=0.3)
                if i == len(ths) - 1:
                    ax.set_xlabel(f"{doc['axis']} ({doc['unit']})")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"{t}: success and fall rate against {doc['axis']}")
        written.append(save_figure(fig, plot_dir / f"stress_{doc['axis']}_{file_slug(t)}.png"))
    return written


# --------------------------------------------------------------------------- the robustness preset

#: ``smoothturn stress --axis all``: one level per axis, what a real Go2 meets (docs/results.md).
ROBUSTNESS_PRESET: tuple[tuple[str, float], ...] = (
    ("latency", 20.0), ("motor", 0.8), ("payload", 5.0), ("push", 1.5), ("friction", 0.4))


def robustness(out_dir, levels: tuple[tuple[str, float], ...] = ROBUSTNESS_PRESET, plots: bool = True,
               **eval_kwargs):
    """Every controller on every track, unperturbed and under each ``(axis, level)``, in one
    :func:`evaluate` (resumable); writes ``robustness.json`` (``{"levels", "config", "runs": [eval row +
    "axis", "level"]}``) and ``robustness.md`` (one table: FR / SR / time per controller × track, a row
    per perturbation). Returns ``(doc, Results)``."""
    perts = [Perturbation(levels[0][0], AXES[levels[0][0]][0])] + [Perturbation(a, lv) for a, lv in levels]
    out = Path(out_dir)
    res = evaluate(perturb=perts, out_dir=out, plots=plots, **eval_kwargs)
    runs = []
    for cell in res.cells:
        p = cell.perturbation
        axis, level = ("none", None) if p is None or p.level == AXES[p.axis][0] else (p.axis, p.level)
        runs.append({**cell.row, "axis": axis, "level": level})
    doc = {"levels": [list(x) for x in levels], "config": res.config, "runs": runs}
    write_text_atomic(out / "robustness.json", json.dumps(doc, indent=1, allow_nan=False))
    write_text_atomic(out / "robustness.md", robustness_markdown(doc))
    return doc, res


def robustness_markdown(doc) -> str:
    cfg = doc["config"]
    tracks = [t["name"] for t in cfg["tracks"]]
    by = {(r["controller"], r["track"], r["axis"], r["level"], threshold_key(r["thresholds"])): r for r in doc["runs"]}
    rows = [("none", None)] + [(a, float(lv)) for a, lv in doc["levels"]]
    lines = ["# Robustness: FR % / SR % / mean time (s) of the successful episodes", "",
             f"Seed {cfg['seed']}, episodes per cell: {episodes_text(cfg['episodes'])}; one row per perturbation "
             "(docs/eval.md for each axis).", ""]
    for thd in cfg["thresholds"]:
        tk = threshold_key(thd)
        lines += [f"## {Thresholds.from_json(thd).label()}", "",
                  "| Controller | perturbation | " + " | ".join(tracks) + " |",
                  "|:--|:--|" + "--:|" * len(tracks)]
        for c in cfg["controllers"]:
            for axis, lv in rows:
                name = "none" if lv is None else f"{axis} {lv:g} {AXES[axis][1]}"
                cells = []
                for t in tracks:
                    r = by.get((c, t, axis, lv, tk))
                    if r is None:
                        cells.append("…")
                        continue
                    tm = "—" if r.get("time_mean") is None else f"{r['time_mean']:.2f}"
                    cells.append(f"{100 * r['fall_rate']:.1f} / {100 * r['success_rate']:.1f} / {tm}")
                lines.append(f"| `{c}` | {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
