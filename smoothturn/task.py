"""Sequential local navigation task: reach conditions, goal tracking, lookahead, rewards, sampler, curriculum.

Everything is numpy, batched over environments first (``B``), SI units and radians. Poses are planar
``(x, y, yaw)`` in metres and radians; ``_w`` is the world frame, ``_b`` the robot's yaw frame.
Equation references are to the SmoothTurn paper ("SmoothTurn: Learning to Turn Smoothly for Agile
Navigation with Quadrupedal Robots").
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from smoothturn.fileio import json_number
from smoothturn.geometry import wrap_to_pi

__all__ = [
    "wrap_to_pi", "Thresholds", "PAPER_THRESHOLDS", "TRAIN_THRESHOLDS", "goal_reached",
    "base_frame_goals", "GoalTracker", "kernel", "pose_error", "sequential_reward",
    "sequential_reward_switch_jump", "SeqRewardConfig", "sequential_goal_reward",
    "single_goal_tracking", "SamplerConfig", "GoalSampler", "CurriculumConfig", "Curriculum",
]


# --------------------------------------------------------------------------- reach conditions


@dataclass(frozen=True)
class Thresholds:
    """Reach thresholds ``(eps_xy, eps_theta)(eps+_xy, eps+_theta)`` of Eqs. (2)-(3) [m, rad, m/s, rad/s].

    Any field may be ``math.inf``. Fields may also be ``(B,)`` arrays for per-environment thresholds
    (they broadcast in :func:`goal_reached`).
    """

    xy: float
    yaw: float
    xy_stop: float
    yaw_stop: float
    v_stop: float = 0.1
    w_stop: float = 0.1

    @classmethod
    def from_deg(cls, xy: float, yaw_deg: float, xy_stop: float, yaw_stop_deg: float) -> Thresholds:
        """Thresholds from metres and degrees (the file/CLI convention)."""
        return cls(float(xy), math.radians(yaw_deg), float(xy_stop), math.radians(yaw_stop_deg))

    @classmethod
    def parse(cls, text: str) -> Thresholds:
        """Parse ``"XY,YAW_DEG,XY_STOP,YAW_STOP_DEG"`` (``inf`` allowed), e.g. ``"0.2,30,0.5,60"``."""
        parts = [p.strip() for p in str(text).split(",")]
        usage = "expected 'XY,YAW_DEG,XY_STOP,YAW_STOP_DEG', e.g. '0.2,30,0.5,60' (inf allowed)"
        if len(parts) != 4:
            raise ValueError(f"bad thresholds {text!r}: got {len(parts)} values, {usage}")
        values = []
        for p in parts:
            try:
                v = float(p)
            except ValueError:
                raise ValueError(f"bad thresholds {text!r}: {p!r} is not a number; {usage}") from None
            if math.isnan(v) or v < 0:
                raise ValueError(f"bad thresholds {text!r}: {p!r} must be >= 0 or inf; {usage}")
            values.append(v)
        return cls.from_deg(*values)

    #: The keys of :meth:`to_json`, in file order [m, deg, m, deg].
    JSON_KEYS: ClassVar[tuple[str, str, str, str]] = ("xy", "yaw_deg", "xy_stop", "yaw_stop_deg")

    def to_json(self) -> dict:
        """``{"xy", "yaw_deg", "xy_stop", "yaw_stop_deg"}`` (:data:`JSON_KEYS`) [m, deg] for files:
        infinity as the string ``"inf"`` (JSON has no Infinity), values rounded to 9 decimals."""
        values = (self.xy, math.degrees(self.yaw), self.xy_stop, math.degrees(self.yaw_stop))
        return {k: json_number(v) for k, v in zip(self.JSON_KEYS, values, strict=True)}

    @classmethod
    def from_json(cls, d: dict) -> Thresholds:
        """Inverse of :meth:`to_json`."""
        try:
            return cls.from_deg(*(float(d[k]) for k in cls.JSON_KEYS))
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"bad thresholds {d!r}: expected keys {list(cls.JSON_KEYS)} with numbers or 'inf'") \
                from None

    @classmethod
    def from_any(cls, v) -> Thresholds:
        """A :class:`Thresholds`, a ``"XY,YAW_DEG,XY_STOP,YAW_STOP_DEG"`` string or a :meth:`to_json` dict."""
        if isinstance(v, cls):
            return v
        if isinstance(v, str):
            return cls.parse(v)
        if isinstance(v, dict):
            return cls.from_json(v)
        raise ValueError(f"bad thresholds {v!r}: expected 'XY,YAW_DEG,XY_STOP,YAW_STOP_DEG' or a dict")

    def label(self) -> str:
        """Human label in the paper's notation, e.g. ``"(0.2, 30°)(0.5, 60°)"``."""
        def pair(xy, yaw):
            return f"({float(xy):g}, {math.degrees(float(yaw)):g}°)"
        return pair(self.xy, self.yaw) + pair(self.xy_stop, self.yaw_stop)


#: The paper's Table-1 threshold settings, in table order.
PAPER_THRESHOLDS: tuple[Thresholds, ...] = (
    Thresholds(0.5, math.pi / 3, 0.5, math.pi / 3),
    Thresholds(0.1, math.pi / 36, 0.5, math.pi / 3),
    Thresholds(0.2, math.pi / 6, 0.2, math.pi / 6),
    Thresholds(0.2, math.pi / 6, 0.5, math.pi / 3),
)
#: Thresholds used during SmoothTurn training (both switches at 0.1 m, pi/36).
TRAIN_THRESHOLDS = Thresholds(0.1, math.pi / 36, 0.1, math.pi / 36)


def _planar_errors(pose_w: np.ndarray, goal_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance ``d_xy`` [m] and absolute wrapped heading error ``d_theta`` [rad], shape ``(...)``."""
    pose_w = np.asarray(pose_w, dtype=float)
    goal_w = np.asarray(goal_w, dtype=float)
    d_xy = np.hypot(pose_w[..., 0] - goal_w[..., 0], pose_w[..., 1] - goal_w[..., 1])
    d_theta = np.abs(wrap_to_pi(pose_w[..., 2] - goal_w[..., 2]))
    return d_xy, d_theta


def goal_reached(pose_w, goal_w, lin_speed, yaw_rate, th: Thresholds) -> np.ndarray:
    """Reach condition: direct switch (Eq. 2) OR stop switch (Eq. 3), strict inequalities.

    Args:
        pose_w: ``(B, 3)`` robot ``(x, y, yaw)`` [m, m, rad].
        goal_w: ``(B, 3)`` goal ``(x, y, yaw)`` [m, m, rad].
        lin_speed: ``(B,)`` planar base speed [m/s].
        yaw_rate: ``(B,)`` base yaw rate [rad/s] (its absolute value is gated).
        th: thresholds (scalars or ``(B,)`` arrays).
    Returns:
        ``(B,)`` bool.
    """
    d_xy, d_theta = _planar_errors(pose_w, goal_w)
    direct = (d_xy < th.xy) & (d_theta < th.yaw)
    still = (np.asarray(lin_speed, dtype=float) < th.v_stop) & (np.abs(np.asarray(yaw_rate, dtype=float)) < th.w_stop)
    stop = (d_xy < th.xy_stop) & (d_theta < th.yaw_stop) & still
    return np.asarray(direct | stop, dtype=bool)


def base_frame_goals(pose_w, goals_w) -> np.ndarray:
    """Goals expressed in the robot's yaw frame as ``(dx, dy, dtheta)``.

    Args:
        pose_w: ``(B, 3)`` robot ``(x, y, yaw)`` [m, m, rad].
        goals_w: ``(B, n, 3)`` goals ``(x, y, yaw)`` [m, m, rad].
    Returns:
        ``(B, n, 3)``: position [m] rotated into the robot's yaw frame, heading offset [rad] in ``(-pi, pi]``.
    """
    pose_w = np.asarray(pose_w, dtype=float)
    goals_w = np.asarray(goals_w, dtype=float)
    yaw = pose_w[:, None, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    dx_w = goals_w[..., 0] - pose_w[:, None, 0]
    dy_w = goals_w[..., 1] - pose_w[:, None, 1]
    out = np.empty(goals_w.shape, dtype=float)
    out[..., 0] = c * dx_w + s * dy_w
    out[..., 1] = -s * dx_w + c * dy_w
    out[..., 2] = wrap_to_pi(goals_w[..., 2] - yaw)
    return out


# --------------------------------------------------------------------------- goal tracker


class GoalTracker:
    """Per-environment goal sequence ``g_1..g_N`` and counter ``k`` of goals reached (Sec. III-B).

    ``goals_w`` is ``(B, max_goals, 3)``, padded past ``num_goals`` with the last goal; ``k`` is in
    ``[0, num_goals]``; the current goal is ``g_{k+1}`` (1-based), or ``g_N`` once done.
    An environment that was never reset has ``num_goals == 0`` and counts as done.
    """

    def __init__(self, num_envs: int, max_goals: int, thresholds: Thresholds, n_lookahead: int = 1):
        if num_envs < 1 or max_goals < 1 or n_lookahead < 1:
            raise ValueError("num_envs, max_goals and n_lookahead must all be >= 1")
        self.num_envs = int(num_envs)
        self.max_goals = int(max_goals)
        self.thresholds = thresholds
        self.n_lookahead = int(n_lookahead)
        self.goals_w = np.zeros((self.num_envs, self.max_goals, 3))
        self.num_goals = np.zeros(self.num_envs, dtype=np.int64)
        self.k = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, env_ids, goals_w) -> None:
        """Load new sequences for ``env_ids`` (``(E,)``) and zero their counters.

        ``goals_w`` is an ``(E, N, 3)`` array or a length-``E`` list of ``(N_e, 3)`` arrays [m, m, rad],
        with ``1 <= N_e <= max_goals``.
        """
        env_ids = np.atleast_1d(np.asarray(env_ids, dtype=np.int64))
        seqs = list(goals_w)
        if len(seqs) != len(env_ids):
            raise ValueError(f"got {len(seqs)} goal sequences for {len(env_ids)} environments")
        for env, seq in zip(env_ids, seqs, strict=True):
            seq = np.asarray(seq, dtype=float).reshape(-1, 3)
            n = seq.shape[0]
            if not 1 <= n <= self.max_goals:
                raise ValueError(f"sequence of {n} goals for env {env}; need 1..{self.max_goals}")
            self.goals_w[env, :n] = seq
            self.goals_w[env, n:] = seq[-1]
            self.num_goals[env] = n
            self.k[env] = 0

    @property
    def done(self) -> np.ndarray:
        """``(B,)`` bool: all goals reached (``k >= num_goals``)."""
        return self.k >= self.num_goals

    def _index(self, offset: int = 0) -> np.ndarray:
        """0-based index of ``g_{min(k+offset+1, N)}``, shape ``(B,)``."""
        return np.clip(np.minimum(self.k + offset, self.num_goals - 1), 0, self.max_goals - 1)

    def current_goal_w(self) -> np.ndarray:
        """``(B, 3)`` current goal ``g_{k+1}`` in world frame (``g_N`` when done) [m, m, rad]."""
        return self.goals_w[np.arange(self.num_envs), self._index()]

    def update(self, pose_w, lin_speed, yaw_rate) -> np.ndarray:
        """Advance ``k`` by one where the current goal is reached; ``(B,)`` bool of newly reached goals.

        Inputs as in :func:`goal_reached`: ``(B, 3)`` pose, ``(B,)`` speed [m/s], ``(B,)`` yaw rate [rad/s].
        Done environments are left unchanged.
        """
        reached = goal_reached(pose_w, self.current_goal_w(), lin_speed, yaw_rate, self.thresholds) & ~self.done
        self.k += reached
        return reached

    def lookahead(self, pose_w) -> np.ndarray:
        """``(B, n, 3)`` lookahead window ``g_{min(k+i+1, N)}``, i=0..n-1 (Eq. 8), in the robot's yaw frame."""
        idx = np.stack([self._index(i) for i in range(self.n_lookahead)], axis=1)
        window_w = np.take_along_axis(self.goals_w, idx[..., None], axis=1)
        return base_frame_goals(pose_w, window_w)


# --------------------------------------------------------------------------- rewards


def kernel(e, sigma):
    """Smooth kernel ``rho_sigma(e) = 1 / (1 + (e/sigma)^2)`` (Eq. 5), in ``(0, 1]``."""
    e = np.asarray(e, dtype=float)
    return 1.0 / (1.0 + (e / sigma) ** 2)


def pose_error(d_xy, d_theta, lambda_theta: float, sigma_theta: float):
    """Multi-objective error ``e = d_xy + lambda_theta * rho_{sigma_theta}(d_xy) * d_theta`` (Eq. 6) [m]."""
    return np.asarray(d_xy, dtype=float) + lambda_theta * kernel(d_xy, sigma_theta) * np.asarray(d_theta, dtype=float)


def sequential_reward(k, num_goals, e, sigma_g: float):
    """Sequential goal-reaching reward ``(k + rho(e))/N`` if ``k < N`` else 1 (Eq. 4), in ``(0, 1]``.

    Across a goal switch (``k -> k+1`` while ``k+1 < N``) the reward changes by exactly

        dr = (k+1 + rho(e_new))/N - (k + rho(e_old))/N = ((1 - rho(e_old)) + rho(e_new)) / N,

    with ``e_old`` the error to the goal just reached and ``e_new`` the error to the next one.
    Both terms are >= 0, so the reward never drops at a switch, and since ``rho`` is in ``(0, 1]``,
    ``0 <= dr < 2/N``. At a reached goal ``e_old < eps_e = eps_xy + lambda_theta * eps_theta`` so
    ``1 - rho(e_old) < eps_e^2 / (sigma_g^2 + eps_e^2)``; and ``e_new >= d_new >= L - eps_xy`` for goals
    ``L`` apart, so ``rho(e_new) <= rho(max(L - eps_xy, 0))``. Hence

        dr <= (eps_e^2 / (sigma_g^2 + eps_e^2) + rho_{sigma_g}(max(L - eps_xy, 0))) / N.

    The switch is near-continuous (dr ~ 0) only when the next goal is far compared with ``sigma_g``;
    for close goals the reward steps *up* by up to ~1/N, a bonus for reaching, never a penalty.
    Reaching the final goal (``k+1 = N``) gives ``dr = (1 - rho(e_old))/N`` (the reward becomes 1).

    Args:
        k: ``(B,)`` goals reached; num_goals: ``(B,)`` or scalar N; e: ``(B,)`` error [m]; sigma_g [m].
    """
    k = np.asarray(k, dtype=float)
    n = np.asarray(num_goals, dtype=float)
    safe_n = np.maximum(n, 1.0)
    return np.where(k < n, (k + kernel(e, sigma_g)) / safe_n, 1.0)


def sequential_reward_switch_jump(e_old, e_new, num_goals, sigma_g: float):
    """Exact change ``((1 - rho(e_old)) + rho(e_new)) / N`` of Eq. 4 at an intermediate goal switch."""
    return ((1.0 - kernel(e_old, sigma_g)) + kernel(e_new, sigma_g)) / np.asarray(num_goals, dtype=float)


@dataclass(frozen=True)
class SeqRewardConfig:
    """Widths/weights of Eqs. 4-6. The paper does not give values; these are our choice.

    ``sigma_g = 1.0 m`` keeps a gradient over the 1.5-4.5 m goal spacings; ``sigma_theta = 0.5 m`` turns the
    heading term on within about half a metre of the goal; ``lambda_theta = 0.5 m/rad`` makes a 1 rad heading
    error cost as much as 0.5 m of distance.
    """

    sigma_g: float = 1.0
    sigma_theta: float = 0.5
    lambda_theta: float = 0.5


def sequential_goal_reward(tracker: GoalTracker, pose_w, cfg: SeqRewardConfig = SeqRewardConfig()) -> np.ndarray:
    """``(B,)`` sequential reward (Eq. 4) of ``(B, 3)`` poses against each env's current goal; 1 when done."""
    d_xy, d_theta = _planar_errors(pose_w, tracker.current_goal_w())
    e = pose_error(d_xy, d_theta, cfg.lambda_theta, cfg.sigma_theta)
    return sequential_reward(tracker.k, tracker.num_goals, e, cfg.sigma_g)


def single_goal_tracking(err, sigma: float, t_left, T_r: float):
    """Baseline time-gated tracking term ``rho_sigma(err) * 1[t > T - T_r] / T_r`` (Eq. 1) [1/s].

    ``t_left = T - t`` is the remaining episode time [s]; the paper's strict ``t > T - T_r`` is ``t_left < T_r``.
    """
    gate = np.asarray(t_left, dtype=float) < T_r
    return kernel(err, sigma) * gate / T_r


# --------------------------------------------------------------------------- goal sampler


@dataclass(frozen=True)
class SamplerConfig:
    """Goal sampler ranges (Sec. IV-B): pre-step [m], turn ranges [rad], length ranges [m]; easy at c=0, hard at c=1."""

    pre_step: float = 0.5
    easy_turn: tuple[float, float] = (0.0, 0.0)
    easy_length: tuple[float, float] = (1.5, 2.0)
    hard_turn: tuple[float, float] = (-math.pi, math.pi)
    hard_length: tuple[float, float] = (0.0, 4.5)
    #: Ours, off by default (the paper's sampler): the probability, times c, that a goal is a sharp
    #: reversal, its turn |Δθ| ~ U[reversal_turn_min, π] (either side) and its leg ~ U[0, reversal_length_max];
    #: U(0, 4.5 m) legs and U[−π, π] turns make a turn on the spot (|Δθ| > 170°, leg < 0.5 m) ~0.6 % of goals.
    reversal_prob: float = 0.0
    reversal_turn_min: float = 5.0 * math.pi / 6.0  #: [rad]
    reversal_length_max: float = 1.0  #: [m]
    #: Ours, off by default: the probability, times c, that a goal's heading is drawn from U[−π, π] instead
    #: of along its leg (the goal is placed as usual; the next goal's pre-step follows the drawn heading).
    free_yaw_prob: float = 0.0

    def __post_init__(self):
        for name in ("reversal_prob", "free_yaw_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SamplerConfig.{name} must be a probability in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 <= self.reversal_turn_min <= math.pi:
            raise ValueError(f"SamplerConfig.reversal_turn_min must be in [0, pi] rad, got {self.reversal_turn_min!r}")
        if not self.reversal_length_max >= 0.0:
            raise ValueError(f"SamplerConfig.reversal_length_max must be >= 0 m, got {self.reversal_length_max!r}")


class GoalSampler:
    """Samples goal sequences, each goal relative to the previous one (the first relative to the start pose)."""

    def __init__(self, cfg: SamplerConfig = SamplerConfig()):
        self.cfg = cfg

    def ranges(self, c):
        """``(turn_lo, turn_hi, len_lo, len_hi)`` [rad, rad, m, m] linearly interpolated at progress ``c`` in [0, 1]."""
        c = np.clip(np.asarray(c, dtype=float), 0.0, 1.0)
        cfg = self.cfg

        def lerp(a, b):
            return a + c * (b - a)
        return (lerp(cfg.easy_turn[0], cfg.hard_turn[0]), lerp(cfg.easy_turn[1], cfg.hard_turn[1]),
                lerp(cfg.easy_length[0], cfg.hard_length[0]), lerp(cfg.easy_length[1], cfg.hard_length[1]))

    def sample(self, rng: np.random.Generator, start_pose_w, num_goals: int, c=0.0) -> np.ndarray:
        """``(B, num_goals, 3)`` goals [m, m, rad] from ``(B, 3)`` start poses at progress ``c`` (scalar or ``(B,)``).

        ``theta_g = wrap(theta_ref + dtheta)``, ``p_g = p_ref + pre_step h(theta_ref) + l h(theta_g)``,
        with ``dtheta ~ U[turn_lo, turn_hi]``, ``l ~ U[len_lo, len_hi]``, ``h(a) = (cos a, sin a)``.
        """
        start = np.asarray(start_pose_w, dtype=float).reshape(-1, 3)
        b = start.shape[0]
        t_lo, t_hi, l_lo, l_hi = (np.broadcast_to(r, (b,))[:, None] for r in self.ranges(c))
        turns = rng.uniform(t_lo, t_hi, size=(b, num_goals))
        lengths = rng.uniform(l_lo, l_hi, size=(b, num_goals))
        cfg = self.cfg
        # the options draw from rng only when on, so the paper's sampler keeps its exact random stream
        if cfg.reversal_prob > 0.0 or cfg.free_yaw_prob > 0.0:
            c_b = np.broadcast_to(np.clip(np.asarray(c, dtype=float), 0.0, 1.0), (b,))[:, None]
        if cfg.reversal_prob > 0.0:
            rev = rng.random((b, num_goals)) < cfg.reversal_prob * c_b
            side = np.where(rng.random((b, num_goals)) < 0.5, -1.0, 1.0)
            turns = np.where(rev, side * rng.uniform(cfg.reversal_turn_min, math.pi, (b, num_goals)), turns)
            lengths = np.where(rev, rng.uniform(0.0, cfg.reversal_length_max, (b, num_goals)), lengths)
        free = None
        if cfg.free_yaw_prob > 0.0:
            free = rng.random((b, num_goals)) < cfg.free_yaw_prob * c_b
            free_yaw = rng.uniform(-math.pi, math.pi, (b, num_goals))
        goals = np.empty((b, num_goals, 3))
        ref = start.copy()
        for i in range(num_goals):
            yaw = wrap_to_pi(ref[:, 2] + turns[:, i])
            goals[:, i, 0] = ref[:, 0] + cfg.pre_step * np.cos(ref[:, 2]) + lengths[:, i] * np.cos(yaw)
            goals[:, i, 1] = ref[:, 1] + cfg.pre_step * np.sin(ref[:, 2]) + lengths[:, i] * np.sin(yaw)
            goals[:, i, 2] = yaw if free is None else np.where(free[:, i], free_yaw[:, i], yaw)
            ref = goals[:, i]
        return goals


# --------------------------------------------------------------------------- curriculum


@dataclass(frozen=True)
class CurriculumConfig:
    """Goal curriculum (Sec. IV-B): rolling window of goal outcomes and the rate thresholds that move ``c``.

    ``window`` and ``min_samples`` are our choice (the paper gives neither); ``up``/``down`` are the paper's 80%/20%.
    """

    window: int = 2000
    up: float = 0.8
    down: float = 0.2
    step: float = 0.05
    min_samples: int = 200


class Curriculum:
    """Scalar curriculum progress ``c`` in [0, 1] driven by the goal success rate over a ring buffer of outcomes.

    :meth:`update` moves ``c`` by ``step`` when the rate is above ``up`` or below ``down`` and then clears the
    window, so the next decision uses only goals sampled at the new ``c``; otherwise the window is kept. It does
    nothing until at least ``min_samples`` outcomes are recorded.
    """

    def __init__(self, cfg: CurriculumConfig = CurriculumConfig(), c0: float = 0.0):
        if cfg.window < 1 or not 0 <= cfg.down <= cfg.up <= 1:
            raise ValueError(f"bad curriculum config {cfg}")
        self.cfg = cfg
        self._c = float(np.clip(c0, 0.0, 1.0))
        self._buf = np.zeros(cfg.window, dtype=bool)
        self._pos = 0      # next write index
        self._count = 0    # valid entries, <= window

    @property
    def c(self) -> float:
        """Curriculum progress in [0, 1]."""
        return self._c

    @property
    def num_samples(self) -> int:
        """Goal outcomes currently in the window."""
        return self._count

    @property
    def success_rate(self) -> float:
        """Fraction of reached goals in the window (nan when empty)."""
        if self._count == 0:
            return float("nan")
        return float(self._buf[: self._count].mean()) if self._count < self.cfg.window else float(self._buf.mean())

    def _push(self, value: bool, n: int) -> None:
        """Write ``n`` copies of ``value`` into the ring buffer."""
        w = self.cfg.window
        n = min(int(n), w)  # older entries would be overwritten anyway
        idx = (self._pos + np.arange(n)) % w
        self._buf[idx] = value
        self._pos = (self._pos + n) % w
        self._count = min(self._count + n, w)

    def record(self, successes: int, failures: int) -> None:
        """Add goal outcomes: ``successes`` reached goals, ``failures`` goals left unreached at termination."""
        if successes < 0 or failures < 0:
            raise ValueError("successes and failures must be >= 0")
        self._push(False, failures)
        self._push(True, successes)

    def clear(self) -> None:
        """Empty the outcome window."""
        self._pos = 0
        self._count = 0

    def update(self) -> float:
        """Move ``c`` by ``step`` per the success rate (see class doc); returns the new ``c``."""
        if self._count < self.cfg.min_samples:
            return self._c
        rate = self.success_rate
        if rate > self.cfg.up:
            new_c = min(self._c + self.cfg.step, 1.0)
        elif rate < self.cfg.down:
            new_c = max(self._c - self.cfg.step, 0.0)
        else:
            return self._c
        self._c = new_c
        self.clear()
        return self._c

    def state_dict(self) -> dict:
        """Plain-data snapshot for checkpoints."""
        return {"c": self._c, "buffer": self._buf.copy(), "pos": self._pos, "count": self._count}

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` snapshot (window size must match)."""
        buf = np.asarray(state["buffer"], dtype=bool)
        if buf.shape != self._buf.shape:
            raise ValueError(f"curriculum window {buf.shape[0]} != configured {self.cfg.window}")
        self._c = float(state["c"])
        self._buf = buf.copy()
        self._pos = int(state["pos"])
        self._count = int(state["count"])
