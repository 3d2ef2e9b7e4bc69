"""The paper-protocol recipe (configs/paper/*.toml), the paper's numbers and ``smoothturn paper``."""
from __future__ import annotations

import json
import math
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest

from smoothturn import paper
from smoothturn.errors import UserError
from smoothturn.eval import paper as paper_eval
from smoothturn.rl.cli import read_config
from smoothturn.rl.env import EnvConfig
from smoothturn.rl.train import PPOConfig
from smoothturn.task import TRAIN_THRESHOLDS

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs" / "paper"
SHIPPED = ROOT / "assets" / "policies" / "smoothturn"


def _resolved(name: str) -> dict:
    """The config as `smoothturn train` resolves it (env, ppo, train), flattened to dotted keys."""
    c = read_config(str(CONFIGS / f"{name}.toml"))
    env = EnvConfig.from_dict(c.get("env", {}), base=EnvConfig.for_task(c.get("task", "smoothturn")))
    ppo = asdict(PPOConfig.from_dict(c.get("ppo", {})))
    d = {"task": c.get("task", "smoothturn"), "env": env.to_dict(), "ppo": ppo, "train": c.get("train", {})}

    def flat(x, pre=""):
        out = {}
        for k, v in x.items():
            out.update(flat(v, f"{pre}{k}.") if isinstance(v, dict) else {pre + k: v})
        return out
    return flat(d)


def test_paper_base_is_the_paper_protocol():
    base = _resolved("base")
    env = EnvConfig.from_dict(read_config(str(CONFIGS / "base.toml"))["env"])
    assert env.thresholds == TRAIN_THRESHOLDS  # both switches at (0.1 m, π/36)
    assert env.threshold_mix == ()
    assert env.sampler.reversal_prob == 0.0 and env.sampler.free_yaw_prob == 0.0
    assert (env.num_goals, env.n_lookahead) == (2, 2)
    assert env.actor_time_left  # the paper's observation has the remaining time
    assert env.obs_noise and env.randomization.friction[0] < 1.0 and env.randomization.added_mass[1] > 0
    assert env.randomization.joint_offset > 0 and env.randomization.init_yaw > 0 and env.randomization.init_lin_vel > 0
    assert base["env.sampler.hard_turn"] == (-math.pi, math.pi) and base["env.sampler.hard_length"] == (0.0, 4.5)


@pytest.mark.parametrize("variant, keys", [
    ("eps_theta_inf", {"env.thresholds.yaw_deg", "env.thresholds.yaw_stop_deg", "env.rewards.seq.params.lambda_theta"}),
    ("eps_xy_05", {"env.thresholds.xy", "env.thresholds.xy_stop", "env.thresholds.yaw_deg",
                   "env.thresholds.yaw_stop_deg", "env.rewards.seq.params.lambda_theta"}),
    ("n1", {"env.n_lookahead"}),
    ("n3", {"env.n_lookahead", "env.num_goals"}),
    ("no_curriculum", {"env.sampler.easy_turn", "env.sampler.easy_length"}),
])
def test_each_variant_changes_only_its_ablation(variant, keys):
    base, var = _resolved("base"), _resolved(variant)
    changed = {k for k in set(base) | set(var) if base.get(k) != var.get(k)}
    assert changed == keys
    if variant.startswith("eps_"):
        assert var["env.thresholds.yaw_deg"] == "inf" and var["env.rewards.seq.params.lambda_theta"] == 0.0
    if variant == "no_curriculum":
        assert var["env.sampler.easy_turn"] == var["env.sampler.hard_turn"]
        assert var["env.sampler.easy_length"] == var["env.sampler.hard_length"]


def test_paper_numbers_are_transcribed_consistently():
    # The paper's (N, n) = (2, 2) column of Table 3 and the SmoothTurn column of Table 2 are its Table 1 headline row.
    headline = paper.TABLE1["SmoothTurn"][3]
    assert paper.TABLE2["base"][1] == headline
    assert [c[2:] for c in paper.TABLE3["base"][1]] == [c[2:] for c in headline]
    assert paper.headline_times() == (4.04, 4.31, 4.63, 4.70)
    for cells in (*paper.TABLE1["SmoothTurn"], *paper.TABLE1["Baseline"]):
        for fr, sr, _, _ in cells:  # the paper's FR + SR never exceed 100 %
            assert fr + sr <= 100.0 + 1e-9
    assert set(paper.VARIANTS) >= set(paper.TABLE2) | set(paper.TABLE3)


def test_missing_policies_leave_empty_cells_and_their_training_command(tmp_path):
    result = paper_eval.run_table("3", episodes=1, root=tmp_path, out=tmp_path / "out", progress=False)
    assert sorted(result["missing"]) == ["base", "n1", "n3"]
    assert "configs/paper/n1.toml" in result["missing"]["n1"] and str(tmp_path / "n1") in result["missing"]["n1"]
    assert len(result["rows"]) == 12 and all(r["ours"] is None for r in result["rows"])
    md = (tmp_path / "out" / "table.md").read_text()
    assert "| 90ccw | not trained / 0.0 | not trained / 6.73 ± 0.21 |" in md
    assert "smoothturn train --config configs/paper/n3.toml" in md
    with pytest.raises(UserError, match="unknown table"):
        paper_eval.columns("4", tmp_path)


def test_table_markdown_puts_the_paper_beside_ours():
    rows = [{"key": "paper/base", "spec": "x", "thresholds": paper.HEADLINE.to_json(), "track": t,
             "ours": {"fr": 1.5, "sr": 98.5, "time_mean": 4.0 + i, "time_std": 0.1},
             "paper": {"fr": None, "sr": None, "time_mean": 9.0, "time_std": 0.2}}
            for i, t in enumerate(paper_eval.PAPER_TRACKS)]
    md = paper_eval.table_markdown({"table": "2", "episodes": 8, "seed": 0, "rows": rows})
    assert "| 60cw | 1.5 / — | 4.00 ± 0.10 / 9.00 ± 0.20 |" in md
    assert "| 150zigzag | 1.5 / — | 7.00 ± 0.10 / 9.00 ± 0.20 |" in md


@pytest.mark.slow
def test_paper_command_writes_the_table_from_the_evaluation(tmp_path):
    root = tmp_path / "policies"
    for v in ("base", "no_curriculum"):
        (root / v).mkdir(parents=True)
        for f in ("policy.pt", "policy.json"):
            shutil.copy(SHIPPED / f, root / v / f)
    from smoothturn.cli import main
    assert main(["paper", "--table", "curriculum", "--episodes", "2", "--policies", str(root),
                 "--out", str(tmp_path / "out"), "--jobs", "1", "--no-progress"]) == 0
    result = json.loads((tmp_path / "out" / "paper.json").read_text())
    assert len(result["rows"]) == 8 and {r["key"] for r in result["rows"]} == {"paper/base", "paper/no_curriculum"}
    # Each cell is what `smoothturn eval` gives for that policy and setting.
    from smoothturn.eval import evaluate
    ref = evaluate(controllers=[f"smoothturn:{root / 'base'}"], tracks=["90ccw"], thresholds=[paper.HEADLINE],
                   episodes=2, seed=0, jobs=1, progress=False, plots=False).runs[0]
    row = next(r for r in result["rows"] if r["key"] == "paper/base" and r["track"] == "90ccw")
    assert row["ours"]["time_mean"] == ref["time_mean"] and row["ours"]["sr"] == 100 * ref["success_rate"]
    md = (tmp_path / "out" / "table.md").read_text()
    assert "collapses" in md and "| 90ccw |" in md
