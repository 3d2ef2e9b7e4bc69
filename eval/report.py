"""Reports of an evaluation: ``results.json``, ``results.csv``, ``table.md`` (Table-1 layout) and plots."""
from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np

from smoothturn.fileio import write_text_atomic
from smoothturn.task import Thresholds

from .cells import threshold_key

#: Columns of results.csv, in order (thresholds flattened; extra row keys are appended).
CSV_COLUMNS = ["controller", "track", "xy", "yaw_deg", "xy_stop", "yaw_stop_deg", "episodes", "success_rate",
               "fall_rate", "timeout_rate", "error_rate", "time_mean", "time_std", "mean_speed",
               "path_length_mean", "goals_reached_mean", "successes", "lower_bound_time", "control_dt", "sim_dt",
               "seed", "time_limit", "wall_s", "cell", "cost_of_transport", "positive_work", "peak_torque_ratio",
               "foot_slip", "base_angular_jerk", "perturb_axis", "perturb_level"]


def file_slug(text: str) -> str:
    """``text`` as a file-name part (runs of other characters than ``A-Za-z0-9._-`` become ``-``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "track"


def write_reports(results, out: Path) -> None:
    """(Re)write results.json, results.csv and table.md for the cells finished so far."""
    write_text_atomic(out / "results.json", json.dumps(results.to_json(), indent=1, allow_nan=False))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in results.runs:
        flat = {**r, **r["thresholds"]}
        if r.get("perturb"):
            flat.update(perturb_axis=r["perturb"]["axis"], perturb_level=r["perturb"]["level"])
        w.writerow({k: ("" if v is None else v) for k, v in flat.items()})
    write_text_atomic(out / "results.csv", buf.getvalue())
    write_text_atomic(out / "table.md", table_markdown(results))


# --------------------------------------------------------------------------- table.md


def _pct(x) -> str:
    return f"{100 * x:.1f}"


def _time(r) -> str:
    return "—" if r.get("time_mean") is None else f"{r['time_mean']:.2f} ± {r['time_std']:.2f}"


def _limit_text(limit) -> str:
    """``10 s``, or ``per track: 60cw 10 s, random-8-0 31.5 s``."""
    if isinstance(limit, dict):
        return "per track: " + ", ".join(f"{k} {v:g} s" for k, v in limit.items())
    return f"{limit:g} s"


def _pkey(d: dict | None):
    """A row's perturbation as a key: None for none or a neutral level."""
    from .perturb import AXES
    if not d or float(d["level"]) == AXES[d["axis"]][0]:
        return None
    return d["axis"], float(d["level"])


def _rows_by_cell(runs: list[dict]) -> dict[tuple, dict]:
    """Rows by (thresholds key, controller, perturbation key, track)."""
    return {(threshold_key(r["thresholds"]), r["controller"], _pkey(r.get("perturb")), r["track"]): r for r in runs}


def _entries(cfg) -> list[tuple[str, dict | None, str]]:
    """(controller, perturbation dict or None, label) per table row, controllers first."""
    perts = cfg.get("perturb") or [None]
    return [(c, pd, f"`{c}`" + (f" {pd['axis']}={float(pd['level']):g}" if pd else ""))
            for c in cfg["controllers"] for pd in perts]


def table_markdown(results) -> str:
    """Markdown laid out like the paper's Table 1: FR %, SR %, time mean ± std per track; best in bold.
    With ``results.metrics`` a second table has the effort/quality metrics."""
    cfg = results.config
    tracks = [t["name"] for t in cfg["tracks"]]
    ctrls = _entries(cfg)
    by = _rows_by_cell(results.runs)
    lines = ["# Fall rate (FR), success rate (SR) and completion time of successful episodes", "",
             f"{episodes_text(cfg['episodes'])} episodes per cell, seed {cfg['seed']}, "
             f"time limit {_limit_text(cfg['time_limit'])}, "
             f"sim dt {cfg['sim']['dt']:g} s. Time is mean ± std over successful episodes (— when none). "
             "Best per threshold setting and track in bold (when two or more controllers ran).", ""]
    head = ["(ε_xy, ε_θ)(ε⁺_xy, ε⁺_θ)", "Controller"]
    for t in tracks:
        head += [f"{t} FR (%)", f"{t} SR (%)", f"{t} Time (s)"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join([":--", ":--"] + ["--:"] * (3 * len(tracks))) + "|")
    notes = []
    for thd in cfg["thresholds"]:
        tk = threshold_key(thd)
        th = Thresholds.from_json(thd)
        best = {}
        for t in tracks:
            rows = [by[(tk, c, _pkey(pd), t)] for c, pd, _ in ctrls if (tk, c, _pkey(pd), t) in by]
            if len(rows) < 2:
                continue
            frs = {_pct(r["fall_rate"]) for r in rows}
            srs = {_pct(r["success_rate"]) for r in rows}
            best[t, "fr"] = min(frs, key=float) if len(frs) > 1 else None
            best[t, "sr"] = max(srs, key=float) if len(srs) > 1 else None
            times = [r["time_mean"] for r in rows if r.get("time_mean") is not None]
            best[t, "time"] = f"{min(times):.2f}" if times else None
        for i, (c, pd, name) in enumerate(ctrls):
            cells = [th.label() if i == 0 else "", name]
            for t in tracks:
                r = by.get((tk, c, _pkey(pd), t))
                if r is None:
                    cells += ["…", "…", "…"]
                    continue
                fr, sr, tm = _pct(r["fall_rate"]), _pct(r["success_rate"]), _time(r)
                cells += [f"**{fr}**" if best.get((t, "fr")) == fr else fr,
                          f"**{sr}**" if best.get((t, "sr")) == sr else sr,
                          f"**{tm}**" if tm != "—" and best.get((t, "time")) == f"{r['time_mean']:.2f}" else tm]
                other = [f"{k} {_pct(r[k + '_rate'])} %" for k in ("timeout", "error") if r[k + "_rate"] > 0]
                if r["error_rate"] > 0:
                    notes.append(f"{name} on {t} at {th.label()}: " + ", ".join(other))
            lines.append("| " + " | ".join(cells) + " |")
        lb = ["" if ctrls else th.label(), "*point-mass lower bound*"]
        for t in tracks:
            r = next((by[(tk, c, _pkey(pd), t)] for c, pd, _ in ctrls if (tk, c, _pkey(pd), t) in by), None)
            lb += ["", "", f"≥ {r['lower_bound_time']:.2f}" if r is not None else "…"]
        lines.append("| " + " | ".join(lb) + " |")
    lb_cfg = cfg.get("lower_bound", {})
    lines += ["", "*Point-mass lower bound*: no controller can finish faster. The path must come within "
              "max(ε_xy, ε⁺_xy) of each goal in order, so it is at least the start → goals polyline minus that "
              "slack per leg end (and the start-position noise); a point mass covering it with speed ≤ "
              f"{lb_cfg.get('v_max', 3.5):g} m/s (Go2 top speed) and |a| ≤ μg (μ = {lb_cfg.get('friction', 1.0):g}, "
              "the largest friction drawn), starting at the largest initial-speed noise, needs at least this "
              "time. Turns and heading conditions are ignored, so the bound is loose on sharp tracks "
              "(docs/eval.md)."]
    if notes:
        lines += ["", "Cells with controller errors (see `cells/*/episodes.jsonl` for reasons):", ""]
        lines += [f"- {n}" for n in notes]
    if getattr(results, "metrics", False):
        lines += ["", *metrics_markdown(results)]
    return "\n".join(lines) + "\n"


#: (row key, column title, format) of the effort/quality table.
METRIC_COLUMNS = (("cost_of_transport", "CoT", "{:.3f}"), ("peak_torque_ratio", "peak τ/τmax", "{:.2f}"),
                  ("foot_slip", "slip (m/s)", "{:.3f}"), ("base_angular_jerk", "ang. jerk (rad/s³)", "{:.0f}"))


def _fmt(v, f: str) -> str:
    return "—" if v is None else f.format(v)


def metrics_markdown(results) -> list[str]:
    """Lines of the effort/quality table: per threshold setting, row and track, the means over all
    episodes of cost of transport, peak torque ratio, foot slip and base angular jerk (eval/effort.py)."""
    cfg = results.config
    tracks = [t["name"] for t in cfg["tracks"]]
    by = _rows_by_cell(results.runs)
    lines = ["# Effort and motion quality (means over all episodes, each up to its end)", "",
             "CoT: positive joint work ÷ (m g × path length); peak τ/τmax: largest joint torque over its limit; "
             "slip: mean horizontal speed of feet in contact; angular jerk: RMS of d²ω/dt² at 50 Hz "
             "(docs/eval.md).", ""]
    head = ["(ε_xy, ε_θ)(ε⁺_xy, ε⁺_θ)", "Controller"]
    head += [f"{t} {title}" for t in tracks for _, title, _ in METRIC_COLUMNS]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join([":--", ":--"] + ["--:"] * (len(METRIC_COLUMNS) * len(tracks))) + "|")
    for thd in cfg["thresholds"]:
        tk = threshold_key(thd)
        for i, (c, pd, name) in enumerate(_entries(cfg)):
            cells = [Thresholds.from_json(thd).label() if i == 0 else "", name]
            for t in tracks:
                r = by.get((tk, c, _pkey(pd), t))
                cells += ["…"] * len(METRIC_COLUMNS) if r is None else [_fmt(r.get(k), f) for k, _, f in METRIC_COLUMNS]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


# --------------------------------------------------------------------------- plots


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (PNG, 110 dpi), close it, and return ``path``."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_plots(results, out: Path) -> list[Path]:
    """Per track: trajectories coloured by speed with goals as arrows, and speed over time (PNG)."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    cfg = results.config
    ctrls = cfg["controllers"]
    ths = cfg["thresholds"]
    plot_dir = out / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    cells = {(threshold_key(c.row["thresholds"]), c.row["controller"], c.row["track"]): c for c in results.cells}
    vmax = max([float(np.nanmax(a[:, 3])) for c in results.cells for a in c.trajectories.values() if len(a)]
               + [0.5])
    norm = matplotlib.colors.Normalize(0.0, vmax)
    written = []
    for tr in cfg["tracks"]:
        name = tr["name"]
        goals = np.array(tr["goals"], dtype=float)
        start = np.array(tr["start"], dtype=float)
        nr, nc = len(ths), len(ctrls)
        fig, axes = plt.subplots(nr, nc, figsize=(3.2 * nc + 1.0, 3.0 * nr), squeeze=False,
                                 sharex=True, sharey=True, constrained_layout=True)
        for i, thd in enumerate(ths):
            for j, c in enumerate(ctrls):
                ax = axes[i, j]
                cell = cells.get((threshold_key(thd), c, name))
                for a in (cell.trajectories.values() if cell else []):
                    if len(a) < 2:
                        continue
                    pts = a[:, 1:3]
                    seg = np.stack([pts[:-1], pts[1:]], axis=1)
                    ax.add_collection(LineCollection(list(seg), array=a[1:, 3], cmap="viridis", norm=norm, lw=1.5))
                _draw_goals(ax, start, goals)
                ax.set_title(f"{c}  {Thresholds.from_json(thd).label()}", fontsize=8)
                if j == 0:
                    ax.set_ylabel("y (m)")
                if i == nr - 1:
                    ax.set_xlabel("x (m)")
                ax.set_aspect("equal", adjustable="box")
                ax.grid(alpha=0.3)
        sm = matplotlib.cm.ScalarMappable(norm=norm, cmap="viridis")
        fig.colorbar(sm, ax=axes, label="base speed (m/s)", shrink=0.6)
        fig.suptitle(f"{name}: trajectories coloured by speed (first episodes), goals as blue arrows")
        written.append(save_figure(fig, plot_dir / f"{file_slug(name)}_trajectories.png"))

        fig, axes = plt.subplots(nr, 1, figsize=(7.0, 2.2 * nr + 0.6), squeeze=False, sharex=True,
                                 constrained_layout=True)
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for i, thd in enumerate(ths):
            ax = axes[i, 0]
            for j, c in enumerate(ctrls):
                cell = cells.get((threshold_key(thd), c, name))
                for k, a in enumerate(cell.trajectories.values() if cell else []):
                    ax.plot(a[:, 0], a[:, 3], color=colors[j % len(colors)], lw=1.0, alpha=0.7,
                            label=c if k == 0 else None)
            ax.set_ylabel("speed (m/s)")
            ax.set_title(Thresholds.from_json(thd).label(), fontsize=9)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.legend(fontsize=8, loc="upper right")
        axes[-1, 0].set_xlabel("time (s)")
        fig.suptitle(f"{name}: planar base speed over time (until each episode ends)")
        written.append(save_figure(fig, plot_dir / f"{file_slug(name)}_speed.png"))
    return written


def _draw_goals(ax, start, goals) -> None:
    """Start as a black dot, goals as numbered blue arrows along their heading (yaw in degrees)."""
    yaw = np.radians(goals[:, 2])
    ax.plot(start[0], start[1], "ko", ms=4)
    ax.quiver(goals[:, 0], goals[:, 1], np.cos(yaw), np.sin(yaw), color="tab:blue", angles="xy",
              scale_units="xy", scale=1.6, width=0.012, zorder=3)
    for n, g in enumerate(goals, start=1):
        ax.annotate(str(n), g[:2], textcoords="offset points", xytext=(4, 4), fontsize=7, color="tab:blue")
    lo = np.minimum(start[:2], goals[:, :2].min(0)) - 1.0
    hi = np.maximum(start[:2], goals[:, :2].max(0)) + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    if not math.isfinite(float(lo.sum() + hi.sum())):  # pragma: no cover - goals are validated finite
        ax.autoscale()


def episodes_text(episodes) -> str:
    """``512`` or, per controller, ``smoothturn 512, mpc 32``."""
    if isinstance(episodes, dict):
        values = set(episodes.values())
        if len(values) == 1:
            return str(values.pop())
        return ", ".join(f"{k} {v}" for k, v in episodes.items())
    return str(episodes)
