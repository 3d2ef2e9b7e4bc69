"""The evaluation's progress bar, whose time estimate weights each episode by its controller's cost."""
from __future__ import annotations

from smoothturn.controllers import Controller


def prior_seconds_per_episode(ctrl: Controller, time_limit: float) -> float:
    """A first guess of a controller's wall seconds per episode, before one of its cells has run.

    Proportional to its control steps per episode; one-env-at-a-time controllers are not amortized
    over a batch. Replaced by the measured rate after the controller's first cell.
    """
    steps = time_limit / max(float(ctrl.control_dt), 1e-6)
    return steps * (2e-5 if ctrl.batched else 2e-3)


class CostProgress:
    """Progress bar over all cells whose time estimate weights each episode by its controller's cost.

    The bar counts estimated wall seconds of work: a cell of E episodes of controller c weighs
    ``E × rate[c]``, with ``rate[c]`` c's mean measured seconds per episode over its finished cells
    (before the first, :func:`prior_seconds_per_episode`). So an MPC episode, several times a
    policy episode's cost, moves the bar by that much more, and the remaining time shown is the
    sum over the remaining cells of their controllers' costs. The postfix counts episodes.
    """

    def __init__(self, cells: list[tuple[str, int]], priors: dict[str, float], enabled: bool):
        from tqdm.auto import tqdm

        self.rate = dict(priors)
        self.remaining: dict[str, int] = {}  # episodes of cells not finished yet, per controller
        for k, e in cells:
            self.remaining[k] = self.remaining.get(k, 0) + e
        self._wall: dict[str, float] = {}  # measured wall seconds and episodes per controller
        self._eps: dict[str, int] = {}
        self.next_cell = 0  # cells finished, in any order
        self.done_work = 0.0  # estimated seconds of the finished cells, at the rates then known
        self.cell_episodes = 0  # episodes of the running cell reported through episodes()
        self.episodes_done = 0
        self.episodes_total = sum(e for _, e in cells)
        self.bar = tqdm(total=self._total(), unit="s", disable=not enabled, dynamic_ncols=True,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]")
        self._postfix()

    def _total(self) -> float:
        rest = sum(e * self.rate[k] for k, e in self.remaining.items())
        return max(self.done_work + rest, 1e-9)

    def _postfix(self) -> None:
        self.bar.set_postfix_str(f"{self.episodes_done}/{self.episodes_total} ep", refresh=False)

    def set_description(self, text: str) -> None:
        self.bar.set_description(text, refresh=False)

    def episodes(self, key: str, n: int) -> None:
        """``n`` episodes of the running cell (controller ``key``) finished."""
        self.cell_episodes += n
        self.episodes_done += n
        self.bar.update(n * self.rate[key])
        self._postfix()

    def cell_done(self, key: str, episodes: int, wall_s: float | None, refresh: bool = True) -> None:
        """A cell of controller ``key`` finished (``wall_s`` its wall time; None when reused from disk)."""
        if wall_s is not None and episodes > 0:  # the mean over this controller's cells so far
            self._wall[key] = self._wall.get(key, 0.0) + float(wall_s)
            self._eps[key] = self._eps.get(key, 0) + episodes
            self.rate[key] = max(self._wall[key], 1e-6) / self._eps[key]
        self.episodes_done += episodes - self.cell_episodes  # those not reported through episodes()
        self.done_work += episodes * self.rate[key]
        self.remaining[key] -= episodes
        self.next_cell += 1
        self.cell_episodes = 0
        self.bar.total = self._total()
        self.bar.n = self.done_work
        self._postfix()
        if refresh:
            self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
