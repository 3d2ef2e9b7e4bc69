"""The cell cache of ``--out`` (eval/cache.py): labels and keys per controller identity, package
versions and plug-in sources in the key, damaged cells, ``--fresh``; and the CLI's argument checks."""
import json
import re
import textwrap
import warnings
from dataclasses import dataclass, replace

import numpy as np
import pytest

from smoothturn import go2
from smoothturn.controllers import Stand
from smoothturn.controllers.base import config_fingerprint
from smoothturn.eval import CellCacheWarning, evaluate
from smoothturn.sim import MotorCommand

TH = "0.2,30,0.5,60"
FAST = dict(progress=False, plots=False, jobs=1)


@dataclass(frozen=True)
class HoldConfig:
    kp: float = 60.0  #: PD stiffness [N·m/rad]


class HeldStand(Stand):
    """Stand at a configurable stiffness: two configs, one name."""

    name = "held"

    def __init__(self, cfg: HoldConfig = HoldConfig()):
        self.cfg = cfg

    def fingerprint(self) -> str:
        return config_fingerprint(self.cfg)

    def act(self, state, commands):
        return MotorCommand.pd(np.tile(go2.DEFAULT_JOINT_POS, (state.num_envs, 1)), self.cfg.kp, 2.0)


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


# --------------------------------------------------------------------------- labels and identity


def test_two_configs_of_one_controller_get_two_labelled_rows_in_the_first_run_and_the_rerun(tmp_path):
    kw = dict(tracks=["60cw"], thresholds=[TH], episodes=2, time_limit=1.0, out_dir=tmp_path, **FAST)
    stiff, soft = HeldStand(HoldConfig(60.0)), HeldStand(HoldConfig(8.0))
    first = evaluate([stiff, soft], **kw)
    labels = [r["controller"] for r in first.runs]
    assert len(set(labels)) == 2 and all(re.fullmatch(r"held#[0-9a-f]{6}", x) for x in labels)
    assert first.config["controllers"] == labels and set(first.config["episodes"]) == set(labels)
    work = [r["positive_work"] for r in first.runs]
    assert work[0] != work[1]  # each row holds its own controller's numbers
    table = first.table()
    assert all(f"`{x}`" in table for x in labels) and "…" not in table
    again = evaluate([stiff, soft], **kw)
    assert all(c.resumed for c in again.cells)
    assert again.runs == first.runs  # each config got its own cell back
    assert len(list((tmp_path / "cells").iterdir())) == 2
    only_soft = evaluate([soft], **kw)  # alone it has no suffix but the same cell (same identity)
    assert only_soft.runs[0]["controller"] == "held" and only_soft.cells[0].resumed
    assert _strip(only_soft.runs)[0] == {**_strip(first.runs)[1], "controller": "held"}


def test_a_label_names_the_row_and_the_same_controller_twice_is_refused(tmp_path):
    soft = HeldStand(HoldConfig(8.0))
    soft.label = "soft"
    res = evaluate([soft, HeldStand()], ["60cw"], [TH], episodes=1, time_limit=0.2, **FAST)
    assert [r["controller"] for r in res.runs] == ["soft", "held"]
    from smoothturn.eval import EvalError
    with pytest.raises(EvalError, match="'held' is given twice"):
        evaluate([HeldStand(), HeldStand()], ["60cw"], [TH], episodes=1, time_limit=0.2, **FAST)


def _with_v_max(cfg, v_max: float):
    """``cfg`` (an MPCControllerConfig) with the planner's speed limit ``v_max``, wherever it keeps it."""
    if hasattr(cfg, "v_max"):
        return replace(cfg, v_max=v_max)
    planner = cfg.planner
    if hasattr(planner, "v_max"):
        return replace(cfg, planner=replace(planner, v_max=v_max))
    return replace(cfg, planner=replace(planner, limits=replace(planner.limits, v_max=v_max)))


@pytest.mark.slow
def test_two_mpc_configs_get_two_rows_with_their_own_numbers_in_the_first_run_and_the_rerun(tmp_path):
    from smoothturn.controllers.mpc import MPCController, MPCControllerConfig
    kw = dict(tracks=["60cw"], thresholds=["0.5,60,0.5,60"], episodes=2, time_limit=3.0, out_dir=tmp_path, **FAST)
    slow = _with_v_max(MPCControllerConfig(), 0.5)
    ctrls = [MPCController(), MPCController(slow)]
    first = evaluate(ctrls, **kw)
    labels = [r["controller"] for r in first.runs]
    assert len(set(labels)) == 2 and all(x.startswith("mpc#") for x in labels)
    fast_row, slow_row = first.runs
    assert fast_row["goals_reached_mean"] > slow_row["goals_reached_mean"]  # 3 m in 3 s needs more than 0.5 m/s
    again = evaluate(ctrls, **kw)
    assert all(c.resumed for c in again.cells) and again.runs == first.runs


# --------------------------------------------------------------------------- what the key holds


def test_the_key_holds_the_package_versions(tmp_path):
    res = evaluate(["stand"], ["60cw"], [TH], episodes=1, time_limit=0.2, out_dir=tmp_path, **FAST)
    (cell,) = (tmp_path / "cells").iterdir()
    key = json.loads((cell / "cell.json").read_text())["key"]
    versions = key["versions"]
    assert {"smoothturn", "mujoco", "torch", "proxsuite"} <= set(versions)
    assert versions["mujoco"] == res.config["packages"]["mujoco"] and versions["mujoco"] is not None
    assert "source" not in key  # a shipped controller: its code is the package's version


def test_editing_a_plug_in_between_runs_reruns_its_cells(tmp_path, monkeypatch):
    mod = tmp_path / "plug" / "my_plugin.py"
    mod.parent.mkdir()
    mod.write_text(textwrap.dedent("""
        from smoothturn.controllers import Stand

        class Mine(Stand):
            name = "mine"
    """))
    monkeypatch.syspath_prepend(str(mod.parent))
    kw = dict(episodes=1, time_limit=0.2, out_dir=tmp_path / "out", **FAST)
    assert not evaluate(["my_plugin:Mine"], ["60cw"], [TH], **kw).cells[0].resumed
    assert evaluate(["my_plugin:Mine"], ["60cw"], [TH], **kw).cells[0].resumed
    mod.write_text(mod.read_text() + "    # a changed gain would go here\n")
    assert not evaluate(["my_plugin:Mine"], ["60cw"], [TH], **kw).cells[0].resumed
    assert len(list((tmp_path / "out" / "cells").iterdir())) == 2


# --------------------------------------------------------------------------- damaged cells, resume, --fresh


def _truncate(p):
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])


def _drop_last_line(p):
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:-1]))


def _other_seed(p):
    saved = json.loads(p.read_text())
    saved["key"]["seed"] += 1
    p.write_text(json.dumps(saved))


DAMAGE = {
    "truncated cell.json": ("cell.json", _truncate, "unreadable cell.json"),
    "cell.json of other settings": ("cell.json", _other_seed, "other settings"),
    "missing traj.npz": ("traj.npz", lambda p: p.unlink(), "unreadable traj.npz"),
    "corrupt traj.npz": ("traj.npz", lambda p: p.write_bytes(b"PK\x03\x04 not a zip"), "unreadable traj.npz"),
    "missing episodes.jsonl": ("episodes.jsonl", lambda p: p.unlink(), "unreadable episodes.jsonl"),
    "truncated episodes.jsonl": ("episodes.jsonl", _truncate, "episodes.jsonl"),
    "episodes.jsonl short of a record": ("episodes.jsonl", _drop_last_line, "has 2 of its 3 episode records"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_cell_is_rerun_with_a_warning(tmp_path, damage):
    name, spoil, why = DAMAGE[damage]
    kw = dict(episodes=3, time_limit=0.3, out_dir=tmp_path, **FAST)
    first = evaluate(["stand"], ["60cw"], [TH], **kw)
    (cell,) = (tmp_path / "cells").iterdir()
    spoil(cell / name)
    with pytest.warns(CellCacheWarning, match=re.escape(why)):
        again = evaluate(["stand"], ["60cw"], [TH], **kw)
    assert not again.cells[0].resumed and _strip(again.runs) == _strip(first.runs)
    assert again.cells[0].records == first.cells[0].records
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rewritten cell is whole again
        assert evaluate(["stand"], ["60cw"], [TH], **kw).cells[0].resumed


def test_cli_reruns_a_truncated_cell_with_one_warning_line(tmp_path, capsys, eval_cli):
    args = ["eval", "--controller", "stand", "--track", "60cw", "--threshold", TH, "--episodes", "2",
            "--time-limit", "0.2", "--out", str(tmp_path), "--jobs", "1", "--no-progress", "--no-plots"]
    assert eval_cli(args) == 0
    (cell,) = (tmp_path / "cells").iterdir()
    _truncate(cell / "cell.json")
    capsys.readouterr()
    assert eval_cli(args) == 0
    err = capsys.readouterr().err
    warn = [line for line in err.splitlines() if "warning" in line]
    assert len(warn) == 1 and "unreadable cell.json" in warn[0] and "running it again" in warn[0]
    assert "Traceback" not in err and "warnings.warn" not in err


def test_resumed_rows_and_records_equal_fresh_ones(tmp_path):
    kw = dict(tracks=["60cw"], thresholds=[TH, "0.5,60,0.5,60"], episodes=3, time_limit=0.5, **FAST)
    fresh = evaluate(["smoothturn", "limp"], out_dir=tmp_path, **kw)
    resumed = evaluate(["smoothturn", "limp"], out_dir=tmp_path, **kw)
    assert all(c.resumed for c in resumed.cells) and not any(c.resumed for c in fresh.cells)
    assert resumed.runs == fresh.runs
    assert [c.records for c in resumed.cells] == [json.loads(json.dumps(c.records)) for c in fresh.cells]
    assert all(sorted(a.trajectories) == sorted(b.trajectories) for a, b in zip(resumed.cells, fresh.cells,
                                                                                 strict=True))
    assert resumed.table() == fresh.table()
    forced = evaluate(["smoothturn", "limp"], out_dir=tmp_path, fresh=True, **kw)
    assert not any(c.resumed for c in forced.cells) and _strip(forced.runs) == _strip(fresh.runs)


# --------------------------------------------------------------------------- arguments


@pytest.mark.parametrize("argv, message", [
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--jobs", "-1"], "--jobs must be >= 1"),
    (["--controller", "mpc:foo"], "controller 'mpc' takes no argument"),
    (["--controller", "stand:x"], "controller 'stand' takes no argument"),
])
def test_cli_refuses_bad_arguments_in_one_line(tmp_path, capsys, eval_cli, argv, message):
    base = ["eval", "--track", "60cw", "--episodes", "1", "--time-limit", "0.1", "--out", str(tmp_path / "o")]
    if "--controller" not in argv:
        base += ["--controller", "stand"]
    assert eval_cli(base + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "o" / "cells").exists()


@pytest.mark.parametrize("command", ["eval", "stress", "play"])
def test_help_names_each_default_once(command, capsys, eval_cli):
    with pytest.raises(SystemExit):
        eval_cli([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: None)" not in text
    assert not re.search(r"\(default:[^()]*\)\s*\(default:", text), text
    assert "--fresh" in text or command == "play"
