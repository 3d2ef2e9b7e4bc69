"""Evaluation: runner, metrics, reports (see docs/eval.md).

>>> from smoothturn.eval import evaluate
>>> res = evaluate(["stand"], ["60cw"], ["0.2,30,0.5,60"], episodes=4, time_limit=2.0)  # doctest: +SKIP
>>> res.runs[0]["success_rate"]                                                          # doctest: +SKIP
"""
from .cache import CellCacheWarning, cell_key
from .cells import CellResult, merge_chunks, run_cell, thresholds_dict
from .episode import EpisodeBatch, EvalError, decimation_for, episode_seed
from .metrics import OUTCOMES, lower_bound_length, lower_bound_time, point_mass_time, summarize
from .runner import Results, default_controllers, evaluate

__all__ = ["OUTCOMES", "CellCacheWarning", "CellResult", "EpisodeBatch", "EvalError", "Results", "cell_key",
           "decimation_for", "default_controllers", "episode_seed", "evaluate", "lower_bound_length",
           "lower_bound_time", "merge_chunks", "play", "point_mass_time", "run_cell", "summarize", "thresholds_dict"]


def play(*args, **kwargs):
    """Watch or record one episode; see :func:`smoothturn.eval.render.play`."""
    from .render import play as _play
    return _play(*args, **kwargs)
