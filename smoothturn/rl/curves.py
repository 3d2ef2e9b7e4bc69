"""Training curves: one run's ``training_curve.png``, and several runs compared by their track probes.

A run's ``progress.csv`` holds, every few wall minutes, the probe's mean time and fall rate on each of
the paper's four tracks at (0.2 m, π/6)(0.5 m, π/3) (:mod:`smoothturn.rl.probe`). :func:`compare_runs`
reads several runs and reports, per run, when its probe first reached a target time on each track (by
default the paper's SmoothTurn) without a fall, in wall minutes and in samples, and plots the four
tracks' times against wall minutes, one line per run (``smoothturn curves RUN ...``).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smoothturn.errors import UserError
from smoothturn.rl.probe import PAPER_TIMES_S
from smoothturn.tracks import PAPER_TRACKS


def read_progress(run_dir: str | Path) -> list[dict[str, str]]:
    """The rows of ``RUN/progress.csv`` (a :class:`UserError` if there is none)."""
    path = Path(run_dir) / "progress.csv"
    if not path.is_file():
        raise UserError(f"{run_dir}: no progress.csv (a `smoothturn train --out` folder or a shipped policy folder)")
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _col(rows: list[dict[str, str]], key: str) -> np.ndarray:
    return np.array([float(r[key]) if r.get(key) not in (None, "", "nan") else np.nan for r in rows])


@dataclass(frozen=True)
class RunSummary:
    """One run's probe record against per-track target times."""

    name: str
    minutes: float  #: wall minutes of the last row
    samples: int  #: samples of the last row
    samples_per_s: float  #: median samples/s over the run's iterations
    last_times: tuple[float, ...]  #: the last probe's mean time per track [s] (nan: no success, or no probe)
    last_falls: tuple[float, ...]  #: the last probe's fall rate per track
    #: per track: (wall minutes, samples) of the first probe at or under the target with no fall; None: never
    reached: tuple[tuple[float, int] | None, ...]
    #: (wall minutes, samples) of the first probe at or under the target on every track at once, no fall
    reached_all: tuple[float, int] | None


def summarize(name: str, rows: list[dict[str, str]], targets: tuple[float, ...] = PAPER_TIMES_S) -> RunSummary:
    """:class:`RunSummary` of ``rows`` (``progress.csv``) against ``targets`` (one per paper track)."""
    if len(targets) != len(PAPER_TRACKS):
        raise UserError(f"need {len(PAPER_TRACKS)} target times ({', '.join(PAPER_TRACKS)}), got {len(targets)}")
    if not rows:
        raise UserError(f"{name}: progress.csv has no rows")
    minutes, samples = _col(rows, "wall_time") / 60.0, _col(rows, "samples")
    probed = np.isfinite(_col(rows, f"fr_{PAPER_TRACKS[0]}"))
    ok = np.zeros((len(PAPER_TRACKS), len(rows)), dtype=bool)
    idx = np.flatnonzero(probed)
    last_t, last_f = [], []
    for k, track in enumerate(PAPER_TRACKS):
        t, fr = _col(rows, f"time_{track}"), _col(rows, f"fr_{track}")
        ok[k] = probed & np.isfinite(t) & (t <= targets[k]) & (fr == 0)
        last_t.append(float(t[idx[-1]]) if idx.size else math.nan)
        last_f.append(float(fr[idx[-1]]) if idx.size else math.nan)

    def first(mask: np.ndarray) -> tuple[float, int] | None:
        hits = np.flatnonzero(mask)
        return (round(float(minutes[hits[0]]), 1), int(samples[hits[0]])) if hits.size else None

    rate = _col(rows, "samples_per_s")
    return RunSummary(name, round(float(minutes[-1]), 1), int(samples[-1]),
                      float(np.nanmedian(rate)) if np.isfinite(rate).any() else math.nan,
                      tuple(last_t), tuple(last_f), tuple(first(m) for m in ok), first(np.asarray(ok.all(axis=0))))


def format_table(summaries: list[RunSummary], targets: tuple[float, ...]) -> str:
    """A markdown table of :func:`summarize` results, one row per run."""
    def when(hit: tuple[float, int] | None) -> str:
        return "—" if hit is None else f"{hit[0]:.0f} min ({hit[1] / 1e6:.1f} M)"

    head = ["run", "minutes", "samples", "median samples/s", "last probe (s)",
            *(f"{t} ≤ {x:.2f} s" for t, x in zip(PAPER_TRACKS, targets, strict=True)), "all four"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summaries:
        last = " / ".join("—" if math.isnan(t) else f"{t:.2f}" + ("*" if f > 0 else "")
                          for t, f in zip(s.last_times, s.last_falls, strict=True))
        cells = [s.name, f"{s.minutes:.1f}", f"{s.samples / 1e6:.1f} M", f"{s.samples_per_s:.0f}", last,
                 *(when(h) for h in s.reached), when(s.reached_all)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n(* the last probe had a fall on that track; a target counts only without one)\n"


def compare_runs(run_dirs: list[str | Path], out_png: str | Path | None = None,
                 targets: tuple[float, ...] = PAPER_TIMES_S, names: list[str] | None = None) -> list[RunSummary]:
    """Summaries of the runs in ``run_dirs``; with ``out_png``, their probe times against wall minutes."""
    names = names or [str(d) for d in run_dirs]
    data = [(n, read_progress(d)) for n, d in zip(names, run_dirs, strict=True)]
    summaries = [summarize(n, rows, targets) for n, rows in data]
    if out_png is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(PAPER_TRACKS), figsize=(4 * len(PAPER_TRACKS), 3.6), sharex=True, sharey=True)
        for k, (ax, track) in enumerate(zip(axes, PAPER_TRACKS, strict=True)):
            for name, rows in data:
                has = np.isfinite(_col(rows, f"fr_{track}"))
                ax.plot(_col(rows, "wall_time")[has] / 60, _col(rows, f"time_{track}")[has], "o-", ms=3, label=name)
            ax.axhline(targets[k], color="k", ls="--", lw=0.8)
            ax.set_title(f"{track} (dashed: target {targets[k]:.2f} s)")
            ax.set_xlabel("wall time [min]")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("probe: mean time of successes [s]")
        axes[-1].legend(fontsize=7)
        fig.tight_layout()
        Path(out_png).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_png, dpi=100)
        plt.close(fig)
    return summaries


def plot_curve(out_dir: Path) -> Path | None:
    """``training_curve.png``: reward, goal success, curriculum and falls against samples, and the track
    probe's times and fall rates (:mod:`smoothturn.rl.probe`) against wall minutes, beside the paper's times."""
    path = out_dir / "progress.csv"
    if not path.exists():
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(path.open()))
    if not rows:
        return None
    x = _col(rows, "samples") / 1e6
    fig, axes = plt.subplots(2, 3, figsize=(14, 6))
    for ax, key, label in zip(axes.flat[[0, 1, 3, 4]], ("mean_reward", "goal_success", "curriculum_c", "fall_rate"),
                              ("mean episode reward", "goal success rate", "curriculum c", "fall rate"), strict=True):
        ax.plot(x, _col(rows, key))
        ax.set_title(label)
        ax.set_xlabel("samples [M]")
        ax.grid(alpha=0.3)
    minutes = _col(rows, "wall_time") / 60
    ax_t, ax_f = axes[0, 2], axes[1, 2]
    for k, track in enumerate(PAPER_TRACKS):
        t = _col(rows, f"time_{track}")
        has = np.isfinite(_col(rows, f"fr_{track}"))
        line, = ax_t.plot(minutes[has], t[has], "o-", ms=3, label=track)
        ax_t.axhline(PAPER_TIMES_S[k], color=line.get_color(), ls="--", lw=0.8)
        ax_f.plot(minutes[has], _col(rows, f"fr_{track}")[has] * 100, "o-", ms=3, label=track)
    ax_t.set_title("probe: track time (dashed: the paper's policy)")
    ax_t.set_ylabel("mean time of successes [s]")
    ax_f.set_title("probe: fall rate [%]")
    for ax in (ax_t, ax_f):
        ax.set_xlabel("wall time [min]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out = out_dir / "training_curve.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
