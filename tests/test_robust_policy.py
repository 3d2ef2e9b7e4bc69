"""The shipped ``smoothturn-robust``: a fine-tune of ``smoothturn`` under weak motors and pushes, and it holds
a payload the shipped policy falls under."""
import json
from pathlib import Path

import pytest

from smoothturn.controllers import make
from smoothturn.controllers.policy import ASSETS
from smoothturn.eval import evaluate
from smoothturn.eval.stress import ROBUSTNESS_PRESET
from smoothturn.rl.cli import read_config

ROBUST = ASSETS / "smoothturn_robust"


def test_robust_policy_was_trained_past_the_motor_and_push_levels_from_the_shipped_policy():
    env = json.loads((ROBUST / "config.json").read_text())["env"]
    level = dict(ROBUSTNESS_PRESET)
    assert env["perturb"]["motor_strength"][0] <= level["motor"] < env["perturb"]["motor_strength"][1]
    assert env["perturb"]["push_max"] > level["push"]
    # what it was not trained under: the shipped recipe's payload and friction ranges, no latency
    shipped_env = json.loads((ASSETS / "smoothturn" / "config.json").read_text())["env"]
    assert env["perturb"]["latency_ms"] == [0.0, 0.0]
    assert env["randomization"] == shipped_env["randomization"] == {**env["randomization"],
                                                                    "friction": [0.4, 1.25], "added_mass": [-1.0, 1.5]}
    # a fine-tune of today's shipped SmoothTurn policy: its parent is recorded, the observation layout is its
    meta = json.loads((ROBUST / "policy.json").read_text())
    shipped = json.loads((ASSETS / "smoothturn" / "policy.json").read_text())
    assert meta["init"]["checkpoint"] == "assets/policies/smoothturn/checkpoint.pt"
    assert (meta["init"]["samples"], meta["init"]["iterations"]) == (shipped["samples"], shipped["iterations"])
    assert meta["obs_layout"] == shipped["obs_layout"]
    assert make("smoothturn-robust").path == ROBUST
    # its recipe file gives the ranges it was trained with
    recipe = read_config(str(Path(__file__).resolve().parents[1] / "configs" / "smoothturn_robust.toml"))
    assert recipe["env"]["perturb"] and all(env["perturb"][k] == v for k, v in recipe["env"]["perturb"].items())
    assert env["rewards"]["progress"]["weight"] == recipe["env"]["rewards"]["progress"]


@pytest.mark.slow
def test_robust_policy_holds_a_5_kg_payload_where_the_shipped_one_falls():
    kw = dict(tracks=["90ccw"], thresholds=["0.2,30,0.5,60"], episodes=8, seed=7, perturb=["payload=5"],
              jobs=1, progress=False, plots=False)
    robust, = evaluate(["smoothturn-robust"], **kw).runs
    shipped, = evaluate(["smoothturn"], **kw).runs
    assert robust["fall_rate"] == 0.0 and robust["success_rate"] == 1.0
    assert shipped["fall_rate"] > 0.0  # the stress level is one that matters
