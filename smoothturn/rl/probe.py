"""Time-to-target during training: the current policy on the paper's four tracks at fixed wall intervals.

Every ``every_minutes`` of wall time a run exports its current actor (``policy.pt`` + ``policy.json``
into ``OUT/probe/``) and evaluates it with :func:`smoothturn.eval.evaluate` on the paper's tracks at
the headline setting (0.2 m, π/6)(0.5 m, π/3): ``episodes`` episodes per track on a seed of its own
(not the reported seed 0), one thread, no cache. The mean time of the successful episodes and the
fall rate per track go into ``progress.csv`` (columns ``time_<track>``, ``fr_<track>``, ``sr_<track>``),
into TensorBoard (``Track/…``) and into ``training_curve.png`` against wall minutes, so two recipes
compare by a curve rather than by one final number.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from smoothturn.paper import headline_times
from smoothturn.tracks import PAPER_TRACKS

#: The paper's headline threshold setting (ε_xy, ε_θ)(ε⁺_xy, ε⁺_θ) [m, deg].
PROBE_THRESHOLDS = "0.2,30,0.5,60"
#: The paper's SmoothTurn at that setting, per track of PAPER_TRACKS (its Table 1) [s].
PAPER_TIMES_S = headline_times()
#: ``progress.csv`` columns of one probe, per paper track: mean time [s] of successful episodes, fall and
#: success rates [0, 1]; empty on iterations without a probe.
PROBE_FIELDS = [f"{k}_{t}" for t in PAPER_TRACKS for k in ("time", "fr", "sr")] + ["probe_s"]


@dataclass(frozen=True)
class ProbeConfig:
    """When and how a training run evaluates its current policy on the paper's tracks."""

    every_minutes: float = 5.0  #: wall minutes between probes; 0 = none
    episodes: int = 16  #: episodes per track
    seed: int = 1  #: the probe's own episode seed (the reported evaluations use seed 0)

    def __post_init__(self):
        if self.every_minutes < 0 or self.episodes < 1 or self.seed < 0:
            raise ValueError(f"probe settings must have every_minutes >= 0, episodes >= 1, seed >= 0: {self}")

    @property
    def enabled(self) -> bool:
        return self.every_minutes > 0


def run_probe(policy_dir: Path, cfg: ProbeConfig) -> dict[str, float | None]:
    """Evaluate the policy in ``policy_dir`` as the module docstring says; returns the ``PROBE_FIELDS`` values."""
    from smoothturn.controllers.policy import PolicyController
    from smoothturn.eval import evaluate

    t0 = time.perf_counter()
    ctrl = PolicyController(policy_dir, name="probe")
    res = evaluate([ctrl], tracks=list(PAPER_TRACKS), thresholds=[PROBE_THRESHOLDS], episodes=cfg.episodes,
                   seed=cfg.seed, jobs=1, progress=False, plots=False)
    out: dict[str, float | None] = {}
    for row in res.runs:
        t = row["track"]
        out[f"time_{t}"] = None if row["time_mean"] is None else round(float(row["time_mean"]), 3)
        out[f"fr_{t}"] = round(float(row["fall_rate"]), 4)
        out[f"sr_{t}"] = round(float(row["success_rate"]), 4)
    out["probe_s"] = round(time.perf_counter() - t0, 1)
    return out
