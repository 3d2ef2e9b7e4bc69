"""`smoothturn curves`: time to target from training runs' probe columns."""
import csv
import math

import pytest

from smoothturn.cli import main
from smoothturn.errors import UserError
from smoothturn.rl.curves import compare_runs, read_progress, summarize
from smoothturn.rl.train import PROGRESS_FIELDS
from smoothturn.tracks import PAPER_TRACKS

TARGETS = (4.0, 4.3, 4.6, 4.7)


def _write_run(path, probes):
    """A progress.csv with one iteration per minute at 10 k samples/s; ``probes`` maps a minute to
    (times, fall rates), one per paper track (time None: no success)."""
    path.mkdir(parents=True)
    with (path / "progress.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=PROGRESS_FIELDS, restval="")
        w.writeheader()
        for minute in range(1, 11):
            row = {"iteration": minute, "samples": minute * 600_000, "wall_time": minute * 60.0,
                   "samples_per_s": 10_000}
            if minute in probes:
                times, falls = probes[minute]
                for t, time_s, fr in zip(PAPER_TRACKS, times, falls, strict=True):
                    row.update({f"time_{t}": "" if time_s is None else time_s, f"fr_{t}": fr, f"sr_{t}": 1 - fr})
            w.writerow(row)


def test_first_probe_under_target_without_a_fall_counts(tmp_path):
    _write_run(tmp_path / "a", {
        3: ((4.5, None, 5.0, 5.2), (0, 0, 0, 0)),
        6: ((3.9, 4.2, 4.5, 4.6), (0, 0.0625, 0, 0)),   # 90ccw under target but with a fall: not yet
        9: ((3.95, 4.25, 4.55, 4.65), (0, 0, 0, 0)),
    })
    s = summarize("a", read_progress(tmp_path / "a"), TARGETS)
    assert s.reached == ((6.0, 3_600_000), (9.0, 5_400_000), (6.0, 3_600_000), (6.0, 3_600_000))
    assert s.reached_all == (9.0, 5_400_000)
    assert s.last_times == (3.95, 4.25, 4.55, 4.65) and s.last_falls == (0, 0, 0, 0)
    assert s.minutes == 10.0 and s.samples == 6_000_000 and s.samples_per_s == 10_000


def test_a_run_that_never_reaches_the_target(tmp_path):
    _write_run(tmp_path / "b", {5: ((4.5, 4.8, None, 5.5), (0, 0, 1.0, 0))})
    s = summarize("b", read_progress(tmp_path / "b"), TARGETS)
    assert s.reached == (None, None, None, None) and s.reached_all is None
    assert math.isnan(s.last_times[2]) and s.last_falls[2] == 1.0


def test_cli_prints_one_row_per_run_and_writes_the_plot(tmp_path, capsys):
    _write_run(tmp_path / "a", {5: ((3.9, 4.2, 4.5, 4.6), (0, 0, 0, 0))})
    _write_run(tmp_path / "b", {5: ((4.5, 4.8, 4.9, 5.5), (0, 0, 0, 0))})
    png = tmp_path / "out" / "curves.png"
    assert main(["curves", str(tmp_path / "a"), str(tmp_path / "b"), "--target", "4,4.3,4.6,4.7",
                 "--out", str(png)]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(f"| {tmp_path}")]
    assert len(rows) == 2
    assert rows[0].endswith("| 5 min (3.0 M) |") and rows[1].endswith("| — |")
    assert png.stat().st_size > 10_000


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(UserError, match="no progress.csv"):
        compare_runs([tmp_path / "missing"])
    _write_run(tmp_path / "a", {})
    assert main(["curves", str(tmp_path / "a"), "--target", "4,4.3"]) == 2
    assert "need 4 target times" in capsys.readouterr().err
    assert main(["curves", str(tmp_path / "a"), "--target", "fast"]) == 2
