"""What the shipped controllers score, and that the records do not depend on where they ran.

Golden cells pin each shipped controller's success rate and a band around its completion time on a
small cell (the first episodes of the main job's 60cw cell at (0.5, 60°)): a regression in a
policy, the MPC or the task moves them. The reproducibility tests are the contract of docs/eval.md:
on one machine the episode records are bit-identical for any ``jobs`` (in-process threads, worker
processes, episode chunks).
"""
import pytest

from smoothturn.eval import evaluate

FAST = dict(progress=False, plots=False)
#: controller → completion-time band [s] of episodes 0–2 on 60cw at (0.5, 60°)(0.5, 60°); all succeed.
#: The main job's episodes 0–2 of that cell: smoothturn 3.40–3.48, baseline 3.84–3.96, mpc
#: 3.945–4.10, mpc-stop 4.30–4.35 s.
GOLDEN = {"smoothturn": (3.30, 3.60), "baseline": (3.75, 4.05), "mpc": (3.85, 4.20), "mpc-stop": (4.20, 4.45)}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(GOLDEN))
def test_golden_cell_of_each_shipped_controller(name):
    (row,) = evaluate([name], ["60cw"], ["0.5,60,0.5,60"], episodes=3, time_limit=5.0, jobs=1, **FAST).runs
    assert row["success_rate"] == 1.0 and row["fall_rate"] == 0.0 and row["error_rate"] == 0.0
    lo, hi = GOLDEN[name]
    assert lo <= row["time_mean"] <= hi, row["time_mean"]


def _records(res):
    return [c.records for c in res.cells]


@pytest.mark.slow
def test_records_are_bit_identical_for_any_jobs():
    """One process with one thread, worker processes (one cell each), and one process with two
    physics and QP threads (controllers given as instances): the same records, to the bit."""
    from smoothturn.controllers import make
    kw = dict(tracks=["90ccw"], thresholds=["0.5,60,0.5,60"], episodes=3, time_limit=2.5, **FAST)
    one = evaluate(["smoothturn", "mpc"], jobs=1, **kw)
    workers = evaluate(["smoothturn", "mpc"], jobs=2, **kw)
    threads = evaluate([make("smoothturn"), make("mpc")], jobs=2, **kw)
    assert _records(workers) == _records(one)
    assert _records(threads) == _records(one)
    assert any(r["goals_reached"] > 0 for c in one.cells for r in c.records)  # they walked


@pytest.mark.slow
def test_records_are_bit_identical_when_a_cell_is_split_into_chunks():
    """``jobs=2`` on one cell runs its episodes as two chunks (two batches of 16 in two processes):
    the batch an episode runs in changes none of its numbers, for the policy and the MPC."""
    kw = dict(tracks=["90ccw"], thresholds=["0.5,60,0.5,60"], episodes=32, time_limit=1.5, **FAST)
    for name in ("smoothturn", "mpc"):
        whole = evaluate([name], jobs=1, **kw)
        split = evaluate([name], jobs=2, **kw)
        assert _records(split) == _records(whole), name
