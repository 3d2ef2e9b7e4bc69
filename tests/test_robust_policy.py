"""The shipped ``smoothturn-robust``: trained past every stress level, and it holds one of them."""
import json

import pytest

from smoothturn.controllers import make
from smoothturn.controllers.policy import ASSETS
from smoothturn.eval import evaluate
from smoothturn.eval.stress import ROBUSTNESS_PRESET
from smoothturn.sim import Randomization

ROBUST = ASSETS / "smoothturn_robust"


def test_robust_policy_was_trained_past_every_stress_level():
    env = json.loads((ROBUST / "config.json").read_text())["env"]
    level = dict(ROBUSTNESS_PRESET)
    assert env["perturb"]["latency_ms"][1] >= level["latency"]
    assert env["perturb"]["motor_strength"][0] <= level["motor"]
    assert env["perturb"]["push_max"] >= level["push"]
    assert env["randomization"]["added_mass"][1] >= level["payload"]
    # the friction axis scales the evaluation's μ range; training reaches below its lowest μ
    assert env["randomization"]["friction"][0] <= level["friction"] * Randomization.evaluation().friction[0]
    # a fine-tune of the SmoothTurn policy shipped before today's (the 123-min run, 73.3 M samples): its
    # parent is recorded, and the observation layout is the shipped policy's
    meta = json.loads((ROBUST / "policy.json").read_text())
    shipped = json.loads((ASSETS / "smoothturn" / "policy.json").read_text())
    assert meta["init"]["checkpoint"] == "assets/policies/smoothturn/checkpoint.pt"
    assert meta["init"]["samples"] == 73334784 and meta["init"]["samples"] != shipped["samples"]
    assert meta["obs_layout"] == shipped["obs_layout"]
    assert make("smoothturn-robust").path == ROBUST


@pytest.mark.slow
def test_robust_policy_holds_a_5_kg_payload_where_the_shipped_one_falls():
    kw = dict(tracks=["90ccw"], thresholds=["0.2,30,0.5,60"], episodes=8, seed=7, perturb=["payload=5"],
              jobs=1, progress=False, plots=False)
    robust, = evaluate(["smoothturn-robust"], **kw).runs
    shipped, = evaluate(["smoothturn"], **kw).runs
    assert robust["fall_rate"] == 0.0 and robust["success_rate"] == 1.0
    assert shipped["fall_rate"] > 0.0  # the stress level is one that matters
