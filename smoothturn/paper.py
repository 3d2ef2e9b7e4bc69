"""The paper's reported numbers (``smoothturn.tex``), as data the reports put beside ours.

Every entry is per track of :data:`smoothturn.tracks.PAPER_TRACKS` (60cw, 90ccw, 120zigzag,
150zigzag): ``(FR %, SR %, time mean s, time std s)``; ``None`` where the paper omits the figure
(Table 2 omits FR and SR: "FR is near zero and SR is near perfect").
"""
from __future__ import annotations

import math

from smoothturn.task import PAPER_THRESHOLDS, Thresholds

Cell = tuple[float | None, float | None, float, float]

#: Table 1: the four threshold settings (:data:`PAPER_THRESHOLDS`, same order) × {"SmoothTurn", "Baseline"}.
TABLE1: dict[str, tuple[tuple[Cell, ...], ...]] = {
    "SmoothTurn": (
        ((0.4, 99.6, 3.74, 0.08), (0.2, 99.8, 4.03, 0.08), (6.8, 93.2, 4.50, 0.12), (10.7, 89.3, 4.43, 0.15)),
        ((0.0, 100.0, 4.18, 0.09), (0.2, 99.8, 4.44, 0.08), (0.6, 99.4, 4.65, 0.08), (0.2, 99.8, 4.80, 0.09)),
        ((0.0, 100.0, 4.04, 0.09), (0.2, 99.8, 4.31, 0.08), (0.4, 99.6, 4.63, 0.09), (0.4, 99.6, 4.69, 0.10)),
        ((0.0, 100.0, 4.04, 0.09), (0.2, 99.8, 4.31, 0.08), (0.4, 99.6, 4.63, 0.10), (0.4, 99.6, 4.70, 0.10)),
    ),
    "Baseline": (
        ((18.0, 82.0, 4.16, 0.13), (42.6, 57.4, 4.57, 0.10), (83.2, 16.8, 4.91, 0.23), (93.9, 6.1, 5.06, 0.29)),
        ((0.2, 99.8, 5.69, 0.37), (5.3, 94.7, 5.82, 0.33), (2.3, 97.7, 5.74, 0.28), (13.9, 86.1, 5.87, 0.28)),
        ((1.0, 30.1, 4.60, 0.15), (0.4, 84.2, 4.90, 0.29), (8.2, 42.6, 5.17, 0.52), (61.1, 22.5, 5.22, 0.21)),
        ((1.0, 99.0, 4.85, 0.23), (1.6, 98.4, 4.96, 0.23), (7.4, 92.6, 5.33, 0.29), (62.3, 37.5, 5.29, 0.24)),
    ),
}

#: The headline setting (0.2 m, π/6)(0.5 m, π/3): Table 1's last row, Table 3's setting.
HEADLINE: Thresholds = PAPER_THRESHOLDS[3]

#: Table 2: each relaxed policy at its own setting (the paper's column headers).
TABLE2: dict[str, tuple[Thresholds, tuple[Cell, ...]]] = {
    "base": (HEADLINE, TABLE1["SmoothTurn"][3]),
    "eps_theta_inf": (Thresholds(0.2, math.inf, 0.5, math.inf),
                      ((None, None, 3.72, 0.07), (None, None, 3.93, 0.10), (None, None, 4.24, 0.10),
                       (None, None, 4.49, 0.13))),
    "eps_xy_05": (Thresholds(0.5, math.inf, 0.5, math.inf),
                  ((None, None, 3.40, 0.08), (None, None, 3.67, 0.09), (None, None, 3.93, 0.09),
                   (None, None, 4.08, 0.11))),
}

#: Table 3 at the headline setting: (N, n) → per track (FR %, None, time mean, std). SR is omitted
#: in the paper ("approximately 100 % − FR").
TABLE3: dict[str, tuple[tuple[int, int], tuple[Cell, ...]]] = {
    "n1": ((2, 1), (
        (0.0, None, 6.05, 0.25), (0.0, None, 6.73, 0.21), (0.4, None, 6.38, 0.23), (0.2, None, 6.48, 0.23))),
    "base": ((2, 2), (
        (0.0, None, 4.04, 0.09), (0.2, None, 4.31, 0.08), (0.4, None, 4.63, 0.10), (0.4, None, 4.70, 0.10))),
    "n3": ((3, 3), (
        (0.0, None, 3.96, 0.09), (1.4, None, 4.20, 0.10), (4.1, None, 4.56, 0.10), (0.2, None, 4.68, 0.11))),
}

#: The goal-curriculum ablation (Sec. V-D) gives no numbers, only the claim.
CURRICULUM_CLAIM = ("without the curriculum, training from the hardest goal range collapses: the robot falls or gets "
                    "stuck, with near-zero success rates on every sequence")

#: The six paper-protocol policies under ``assets/policies/paper/``, in table order.
VARIANTS: tuple[str, ...] = ("base", "eps_theta_inf", "eps_xy_05", "n1", "n3", "no_curriculum")


def headline_times() -> tuple[float, ...]:
    """The paper's SmoothTurn times at the headline setting, per paper track [s]."""
    return tuple(c[2] for c in TABLE1["SmoothTurn"][3])
