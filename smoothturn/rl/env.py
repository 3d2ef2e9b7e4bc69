"""Training environment: the batched simulation plus the task, as an rsl-rl ``VecEnv``.

One control step, top to bottom (:meth:`NavEnv.step`): action → joint targets → ``MotorCommand``
→ ``Simulation.step`` (decimation 4 at dt 0.005: 50 Hz) → goal tracker update (reach conditions)
→ reward terms (one function each below, weight and parameters in ``EnvConfig.rewards``) → terminations
(falls) and timeouts → resets with fresh goals from the sampler at the curriculum's level →
observations (:mod:`smoothturn.rl.obs`).
"""
from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, astuple, dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from smoothturn import go2
from smoothturn.rl import obs as obs_mod
from smoothturn.sim import MotorCommand, Randomization, RobotState, SimConfig, Simulation
from smoothturn.task import (
    TRAIN_THRESHOLDS,
    Curriculum,
    CurriculumConfig,
    GoalSampler,
    GoalTracker,
    SamplerConfig,
    SeqRewardConfig,
    Thresholds,
    pose_error,
    sequential_reward,
    single_goal_tracking,
    wrap_to_pi,
)


# ----------------------------------------------------------------------------- reward terms
@dataclass
class RewardContext:
    """What a reward term may read at one control step, after the physics and the goal update.

    Arrays are batch-first over the ``B`` envs; ``pose_w`` is (x, y, yaw) [m, rad] and
    ``heading_err`` is robot yaw − current goal yaw, wrapped to (−π, π].
    """

    state: RobotState
    tau: np.ndarray  #: (B, 12) PD torque of this step's command at the new state [N·m]
    fallen: np.ndarray  #: (B,) bool
    actions: np.ndarray  #: (B, 12) this step's (clipped) actions
    last_actions: np.ndarray  #: (B, 12)
    last_dq: np.ndarray  #: (B, 12) joint velocities one control step earlier [rad/s]
    dt: float  #: control step [s]
    tracker: GoalTracker
    goal_w: np.ndarray  #: (B, 3) current goal
    d_xy: np.ndarray  #: (B,) distance to the current goal [m]
    heading_err: np.ndarray  #: (B,) [rad]
    t_left: np.ndarray  #: (B,) remaining episode time [s]
    t_elapsed: np.ndarray  #: (B,) time since the episode started [s]
    joint_range: np.ndarray  #: (12, 2) hard joint limits [rad]


# Each term maps a RewardContext (and its parameters) to (B,) per-second values; the env adds
# weight × value × dt. Task terms first, then regularization (legged_gym / ABS forms).

def seq(ctx, lambda_theta: float, sigma_theta: float, sigma_g: float):
    """SmoothTurn's sequential goal-reaching reward (paper Eqs. 4-6), in (0, 1]."""
    e = pose_error(ctx.d_xy, np.abs(ctx.heading_err), lambda_theta, sigma_theta)
    return sequential_reward(ctx.tracker.k, ctx.tracker.num_goals, e, sigma_g)


def progress(ctx, v_cap: float):
    """Planar velocity toward the current goal [m/s], clipped to ±``v_cap``; 0 once all goals are reached."""
    pose, goal = ctx.state.pose_w, ctx.goal_w
    d = goal[:, :2] - pose[:, :2]
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
    rate = np.clip(np.sum(ctx.state.base_lin_vel_w[:, :2] * u, axis=1), -v_cap, v_cap)
    return np.where(ctx.tracker.done, 0.0, rate)


def heading_progress(ctx, w_cap: float, radius: float):
    """Rate at which ``|heading_err|`` shrinks [rad/s], clipped to ±``w_cap``, within ``radius`` m
    of the goal; 0 farther away."""
    rate = np.clip(-np.sign(ctx.heading_err) * ctx.state.yaw_rate, -w_cap, w_cap)
    return np.where(ctx.d_xy < radius, rate, 0.0)


def goal_position(ctx, sigma: float, gate_s: float):
    """ABS position tracking ``ρ_σ(d_xy)`` in the last ``gate_s`` seconds, ÷ ``gate_s`` (paper Eq. 1)."""
    return single_goal_tracking(ctx.d_xy, sigma, ctx.t_left, gate_s)


def goal_heading(ctx, sigma: float, gate_s: float, within: float):
    """ABS heading tracking ``ρ_σ(|Δθ|)`` in the last ``gate_s`` seconds, only within ``within`` m."""
    return single_goal_tracking(np.abs(ctx.heading_err), sigma, ctx.t_left, gate_s) * (ctx.d_xy < within)


def agility(ctx, v_max: float, heading_tol: float, radius: float):
    """ABS: forward speed / ``v_max`` while the goal's bearing is within ``heading_tol`` rad and
    d > ``radius``; 1 inside ``radius``."""
    far = np.clip(ctx.state.base_lin_vel_b[:, 0], 0, None) / v_max * (np.abs(_goal_bearing(ctx)) < heading_tol)
    return np.where(ctx.d_xy > radius, far, 1.0)


def _goal_bearing(ctx):
    """(B,) direction to the goal relative to the robot's heading, wrapped to (−π, π] [rad]."""
    pose, goal = ctx.state.pose_w, ctx.goal_w
    return wrap_to_pi(np.arctan2(goal[:, 1] - pose[:, 1], goal[:, 0] - pose[:, 0]) - pose[:, 2])


def stall(ctx, speed: float, yaw_rate: float, distance: float, facing_cos: float | None = None):
    """ABS ``nomove``: 1 when slower than ``speed`` and ``yaw_rate`` while farther than ``distance``
    from the goal; with ``facing_cos``, only while the goal's bearing has a cosine below it (facing away)."""
    st = ctx.state
    still = (st.planar_speed < speed) & (np.abs(st.yaw_rate) < yaw_rate) & (ctx.d_xy > distance)
    if facing_cos is not None:
        still &= np.cos(_goal_bearing(ctx)) < facing_cos
    return still.astype(float)


def stand(ctx, radius: float, yaw: float, gate_s: float | None = None, bias: tuple | None = None):
    """ABS ``stand_still_pos``: joint pose error from the default pose (+ ``bias`` per (hip, thigh,
    calf), ABS: (0, 0.2, −0.3)) when at the goal (d < ``radius``, |Δθ| < ``yaw``); with ``gate_s``,
    only in the episode's last ``gate_s`` seconds and ÷ ``gate_s`` (ABS's duration mask)."""
    near = (ctx.d_xy < radius) & (np.abs(ctx.heading_err) < yaw)
    target = go2.DEFAULT_JOINT_POS if bias is None else go2.DEFAULT_JOINT_POS + np.tile(bias, 4)
    r = np.sum(np.abs(ctx.state.joint_pos - target), axis=1) * near
    if gate_s is not None:
        r = r * (ctx.t_left < gate_s) / gate_s
    return r


def torques(ctx):
    """Sum of squared joint torques [N²m²]."""
    return np.sum(ctx.tau ** 2, axis=1)


def joint_vel(ctx):
    """Sum of squared joint velocities."""
    return np.sum(ctx.state.joint_vel ** 2, axis=1)


def joint_acc(ctx):
    """Sum of squared joint accelerations (finite difference over one control step)."""
    return np.sum(((ctx.state.joint_vel - ctx.last_dq) / ctx.dt) ** 2, axis=1)


def action_rate(ctx):
    """Sum of squared action changes."""
    return np.sum((ctx.actions - ctx.last_actions) ** 2, axis=1)


def lin_vel_z(ctx):
    """Squared vertical base velocity."""
    return ctx.state.base_lin_vel_b[:, 2] ** 2


def ang_vel_xy(ctx):
    """Squared roll and pitch rates."""
    return np.sum(ctx.state.base_ang_vel_b[:, :2] ** 2, axis=1)


def orientation(ctx):
    """Squared horizontal components of projected gravity (tilt)."""
    return np.sum(ctx.state.projected_gravity_b[:, :2] ** 2, axis=1)


def joint_pos_limits(ctx, soft: float):
    """Radians beyond the soft joint limits (the middle ``soft`` fraction of each joint's range)."""
    lo, hi = ctx.joint_range[:, 0], ctx.joint_range[:, 1]
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    q = ctx.state.joint_pos
    return np.sum(np.clip(mid - soft * half - q, 0, None) + np.clip(q - (mid + soft * half), 0, None), axis=1)


def joint_vel_limits(ctx, soft: float):
    """rad/s beyond ``soft`` × the joint speed limits."""
    return np.sum(np.clip(np.abs(ctx.state.joint_vel) - soft * go2.VELOCITY_LIMIT, 0, None), axis=1)


def torque_limits(ctx, soft: float):
    """N·m beyond ``soft`` × the torque limits."""
    return np.sum(np.clip(np.abs(ctx.tau) - soft * go2.TORQUE_LIMIT, 0, None), axis=1)


def no_contact(ctx, after_s: float = 0.0):
    """1 when no foot touches the ground (after the episode's first ``after_s`` seconds; ABS 0.5)."""
    r = (~ctx.state.foot_contact.any(axis=1)).astype(float)
    return r * (ctx.t_elapsed > after_s) if after_s > 0 else r


def termination(ctx, near_goal_extra: float = 0.0, gate_s: float = 1.0, radius: float = 0.5):
    """1 on a fall; ABS adds ``near_goal_extra`` (4: a 5× penalty) for a fall within ``radius`` of
    the goal in the episode's last ``gate_s`` seconds (× 1/``gate_s``, its duration mask)."""
    r = ctx.fallen.astype(float)
    if near_goal_extra:
        r = r * (1.0 + near_goal_extra * (ctx.t_left < gate_s) / gate_s * (ctx.d_xy < radius))
    return r


@dataclass(frozen=True)
class RewardTerm:
    """One reward term: ``weight × func(ctx, **params) × dt`` per control step.

    ``func`` is a callable or its ``"module:name"`` (imported at once); weights are per second (legged_gym/ABS
    convention); a weight of 0 switches the term off. ``clip=False`` keeps the term out of
    ``only_positive_rewards``' clip at 0 (the fall penalty must stay negative).
    """

    func: Callable
    weight: float
    params: Mapping[str, Any] = field(default_factory=dict)
    clip: bool = True

    def __post_init__(self):
        if isinstance(self.func, str):  # "module:name" from a config file
            module, _, name = self.func.partition(":")
            try:
                func = getattr(importlib.import_module(module), name)
            except (ImportError, AttributeError, ValueError) as exc:
                raise ValueError(f"reward function {self.func!r} not found ({exc}); expected 'module:function'") \
                    from None
            object.__setattr__(self, "func", func)
        if not callable(self.func):
            raise ValueError(f"reward function {self.func!r} is not callable")

    def to_dict(self) -> dict:
        return {"func": f"{self.func.__module__}:{self.func.__qualname__}", "weight": self.weight,
                "params": dict(self.params), "clip": self.clip}


#: Regularization shared by both policies (ABS's values), in this order after the task terms.
REGULARIZATION = {
    "torques": RewardTerm(torques, -5e-4),
    "joint_vel": RewardTerm(joint_vel, -5e-4),
    "joint_acc": RewardTerm(joint_acc, -2e-7),
    "action_rate": RewardTerm(action_rate, -0.01),
    "lin_vel_z": RewardTerm(lin_vel_z, -2.0),
    "ang_vel_xy": RewardTerm(ang_vel_xy, -0.05),
    "orientation": RewardTerm(orientation, -20.0),
    "joint_pos_limits": RewardTerm(joint_pos_limits, -20.0, {"soft": 0.95}),
    "joint_vel_limits": RewardTerm(joint_vel_limits, -20.0, {"soft": 0.9}),
    "torque_limits": RewardTerm(torque_limits, -20.0, {"soft": 0.85}),
    "no_contact": RewardTerm(no_contact, -20.0),
    "termination": RewardTerm(termination, -100.0, clip=False),
}
#: SmoothTurn: the paper's sequential reward (weight ours) plus our ``progress`` shaping term
#: (docs/training.md gives the reasons and the measurements behind every weight that is not ABS's).
SMOOTHTURN_REWARDS = {
    "seq": RewardTerm(seq, 10.0, asdict(SeqRewardConfig())),
    "progress": RewardTerm(progress, 2.0, {"v_cap": 3.0}),
    **REGULARIZATION,
}
#: The single-goal baseline: ABS's terms (``goal_position`` twice: soft and tight; heading,
#: agility, stall, stand) plus ``progress`` and ``heading_progress`` (ours; docs/training.md).
BASELINE_REWARDS = {
    "progress": RewardTerm(progress, 5.0, {"v_cap": 3.0}),
    "heading_progress": RewardTerm(heading_progress, 5.0, {"w_cap": 3.0, "radius": 0.5}),
    "pos_soft": RewardTerm(goal_position, 60.0, {"sigma": 2.0, "gate_s": 2.0}),
    "pos_tight": RewardTerm(goal_position, 60.0, {"sigma": 0.5, "gate_s": 1.0}),
    "heading": RewardTerm(goal_heading, 30.0, {"sigma": 1.0, "gate_s": 2.0, "within": 2.0}),
    "agility": RewardTerm(agility, 10.0, {"v_max": 4.5, "heading_tol": 1.0, "radius": 0.5}),
    "stall": RewardTerm(stall, -20.0, {"speed": 0.1, "yaw_rate": 0.1, "distance": 2.0}),
    "stand": RewardTerm(stand, -1.0, {"radius": 0.25, "yaw": 0.5}),
    **REGULARIZATION,
}


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a training task. Variants are configuration: build them with
    :meth:`for_task` overrides, ``dataclasses.replace`` or :meth:`from_dict` (a config file)."""

    task: str = "smoothturn"  #: "smoothturn" (sequential reward) or "baseline" (ABS single goal)
    num_envs: int = 1024
    num_goals: int = 2  #: N goals per episode
    n_lookahead: int = 2  #: n goals in the observation
    episode_length_s: float = 8.0
    thresholds: Thresholds = TRAIN_THRESHOLDS
    #: Optional extra threshold settings: when non-empty, each episode draws its reach thresholds
    #: uniformly from ``(thresholds,) + threshold_mix`` (ours, not the paper's; docs/training.md).
    threshold_mix: tuple = ()
    #: Reward terms by name, summed in this order (see :class:`RewardTerm`).
    rewards: Mapping[str, RewardTerm] = field(default_factory=lambda: dict(SMOOTHTURN_REWARDS))
    sampler: SamplerConfig = SamplerConfig()
    curriculum: CurriculumConfig = CurriculumConfig()
    curriculum_every: int = 24  #: control steps between curriculum updates
    sim: SimConfig = SimConfig(nthread=0)
    randomization: Randomization = field(default_factory=Randomization.training)
    obs_noise: bool = True  #: ABS/legged_gym uniform noise on the actor observation (smoothturn.rl.obs)
    #: The remaining-time input in the actor's observation (the paper's). False: only the critic
    #: sees it (as a privileged input), so the policy's actions cannot depend on the time limit.
    actor_time_left: bool = True
    action_clip: float = 5.0
    #: legged_gym's ``only_positive_rewards``: clip the step reward (all terms with ``clip=True``)
    #: at 0 from below, so that ending an episode early never pays (on for the baseline, whose ABS
    #: task terms are time-gated; docs/training.md).
    only_positive_rewards: bool = False
    #: Ours, off by default (the paper's episode runs its full length): end an episode when its last
    #: goal is reached. The reward the rest of the episode would have paid (the sequential reward's 1
    #: per step, ``w_seq · dt · Σ_{i=1..m} γ^i`` over the m steps left) is paid at that step as a
    #: terminal bonus, so the return's expectation is unchanged up to the regularization terms, and
    #: the steps after the last goal (~70 % of a paper-length episode at c = 1) are not simulated.
    end_on_success: bool = False
    seed: int = 0

    @classmethod
    def for_task(cls, task: str, **overrides) -> EnvConfig:
        """The task's defaults (the paper's N, n and reward), then ``overrides`` (any field)."""
        if task == "smoothturn":
            base = cls(task="smoothturn", num_goals=2, n_lookahead=2, rewards=dict(SMOOTHTURN_REWARDS))
        elif task == "baseline":
            base = cls(task="baseline", num_goals=1, n_lookahead=1, rewards=dict(BASELINE_REWARDS),
                       only_positive_rewards=True)
        else:
            raise ValueError(f"unknown task {task!r}: expected 'smoothturn' or 'baseline'")
        return replace(base, **overrides)

    def to_dict(self) -> dict:
        """JSON-ready: thresholds as :meth:`Thresholds.to_json`, reward functions as "module:name"."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        for k in ("sampler", "curriculum", "sim", "randomization"):
            d[k] = asdict(d[k])
        d["thresholds"] = self.thresholds.to_json()
        d["threshold_mix"] = [t.to_json() for t in self.threshold_mix]
        d["rewards"] = {name: term.to_dict() for name, term in self.rewards.items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], base: EnvConfig | None = None) -> EnvConfig:
        """``base`` (default: ``for_task(d["task"])``) with the fields in ``d`` replaced. Nested
        configs take partial dicts; thresholds take "XY,YAW_DEG,XY_STOP,YAW_STOP_DEG" or
        :meth:`Thresholds.to_json` dicts; ``rewards`` maps a term name to a weight or to
        ``{"weight", "params", "func", "clip"}`` (merged onto the base's term; a new name needs
        ``func``). Unknown keys are an error."""
        d = dict(d)
        base = base or cls.for_task(d.get("task", "smoothturn"))
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown EnvConfig field(s) {unknown}; known: {sorted(names)}")
        out = {}
        for k, v in d.items():
            cur = getattr(base, k)
            if k == "thresholds":
                out[k] = Thresholds.from_any(v)
            elif k == "threshold_mix":
                out[k] = tuple(Thresholds.from_any(t) for t in v)
            elif k == "rewards":
                out[k] = _merge_rewards(cur, v)
            elif k in ("sampler", "curriculum", "sim", "randomization"):
                out[k] = _replace_nested(cur, v, k)
            else:
                out[k] = v
        return replace(base, **out)


def _replace_nested(cur, v: Mapping, where: str):
    known = {f.name for f in fields(cur)}
    bad = sorted(set(v) - known)
    if bad:
        raise ValueError(f"unknown {where} field(s) {bad}; known: {sorted(known)}")
    return replace(cur, **{k: (tuple(x) if isinstance(x, list) else x) for k, x in v.items()})


def _merge_rewards(cur: Mapping[str, RewardTerm], new: Mapping[str, Any]) -> dict:
    out = dict(cur)
    for name, spec in new.items():
        if not isinstance(spec, Mapping):
            spec = {"weight": spec}
        bad = sorted(set(spec) - {"func", "weight", "params", "clip"})
        if bad:
            raise ValueError(f"reward {name!r}: unknown key(s) {bad}; expected func, weight, params, clip")
        if name not in out and "func" not in spec:
            raise ValueError(f"reward {name!r}: a new term needs 'func' ('module:function'); "
                             f"known terms: {sorted(out)}")
        old = out.get(name) or RewardTerm(spec["func"], 1.0)  # a new term: weight 1, no parameters, clipped
        out[name] = RewardTerm(spec.get("func", old.func), float(spec.get("weight", old.weight)),
                               {**old.params, **spec.get("params", {})}, bool(spec.get("clip", old.clip)))
    return out


class NavEnv:
    """rsl-rl ``VecEnv`` for SmoothTurn and the single-goal baseline (see module docstring)."""

    def __init__(self, cfg: EnvConfig, device: str = "cpu", gamma: float = 0.99):
        """``gamma``: the discount of the PPO that trains on this env (only ``end_on_success``'s
        terminal bonus uses it)."""
        self.cfg = cfg
        self.gamma = float(gamma)
        self._seq_weight = cfg.rewards["seq"].weight if "seq" in cfg.rewards else 0.0
        if cfg.end_on_success and (self._seq_weight == 0.0 or cfg.rewards["seq"].func is not seq):
            raise ValueError("EnvConfig.end_on_success pays the sequential reward ('seq' term) of the steps "
                             "it does not simulate; this config has no non-zero 'seq' term")
        self.device = device
        self.num_envs = cfg.num_envs
        self.num_actions = go2.NUM_JOINTS
        self.dt = cfg.sim.control_dt
        self.max_episode_length = int(round(cfg.episode_length_s / self.dt))
        self.rng = np.random.default_rng(cfg.seed)
        self.sim = Simulation(cfg.num_envs, cfg.sim, cfg.randomization, seed=cfg.seed)
        self._threshold_choices = (cfg.thresholds,) + tuple(cfg.threshold_mix)
        self._threshold_table = np.array([astuple(t) for t in self._threshold_choices])  # (choices, fields)
        self._threshold_idx = np.zeros(cfg.num_envs, dtype=np.int64)
        self.tracker = GoalTracker(cfg.num_envs, cfg.num_goals, cfg.thresholds, cfg.n_lookahead)
        self.sampler = GoalSampler(cfg.sampler)
        self.curriculum = Curriculum(cfg.curriculum)
        B = cfg.num_envs
        self.episode_length_buf = torch.zeros(B, dtype=torch.long)
        self.actions = np.zeros((B, 12))
        self.last_actions = np.zeros((B, 12))
        self.last_dq = np.zeros((B, 12))
        self.last_contact = np.zeros((B, 4), dtype=bool)
        self.step_count = 0
        self._physics_time = 0.0
        self.joint_range = self.sim.model.jnt_range[1:].copy()
        #: (name, weight, function, params, clip) of the active (non-zero weight) reward terms
        self.reward_terms = [(k, t.weight, t.func, dict(t.params), t.clip) for k, t in cfg.rewards.items()
                             if t.weight != 0.0]
        self.term_names = [k for k, *_ in self.reward_terms]
        self._episode_sums = {k: np.zeros(B) for k in self.term_names}
        if cfg.end_on_success:
            self._episode_sums["end_bonus"] = np.zeros(B)
        self._noise_scale = obs_mod.noise_scale(cfg.n_lookahead, cfg.actor_time_left)
        actor = obs_mod.terms(cfg.n_lookahead, cfg.actor_time_left)
        #: (perm, sign) left-right mirror of each observation group (smoothturn.rl.symmetry)
        self.mirror_maps = {"policy": obs_mod.mirror_map(actor), "critic": obs_mod.mirror_map(actor),
                            "privileged": obs_mod.mirror_map(obs_mod.privileged_terms(cfg.actor_time_left))}
        self._finished = {"goal_success": [], "fall": [], "episode_len": []}
        self.state = self._reset_envs(np.arange(B))
        # Spread resets over the episode so that the batch does not reset in lockstep.
        self.episode_length_buf[:] = torch.from_numpy(self.rng.integers(0, self.max_episode_length, B))
        self._obs = self._compute_obs(self.state)

    # ----------------------------------------------------------------- VecEnv API
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        cfg = self.cfg
        a = np.clip(actions.detach().cpu().numpy().astype(np.float64), -cfg.action_clip, cfg.action_clip)
        self.last_actions = self.actions
        self.actions = a
        cmd = MotorCommand.pd(obs_mod.action_to_targets(a), obs_mod.KP, obs_mod.KD)
        t_phys = time.perf_counter()
        st = self.sim.step(cmd)
        self.last_physics_time = time.perf_counter() - t_phys
        self._physics_time += self.last_physics_time
        self.state = st
        self.episode_length_buf += 1
        self.step_count += 1
        pose = st.pose_w
        self.tracker.update(pose, st.planar_speed, st.yaw_rate)
        fallen = st.fallen
        time_out = self.episode_length_buf.numpy() >= self.max_episode_length
        rew = self._rewards(st, cmd.torque(st.joint_pos, st.joint_vel), fallen)
        success = np.zeros_like(fallen)
        if cfg.end_on_success:
            success = self.tracker.done & ~fallen
            bonus = self._end_bonus(self.max_episode_length - self.episode_length_buf.numpy()) * success
            self._episode_sums["end_bonus"] += bonus
            rew = rew + bonus
        done = fallen | time_out | success
        extras = {"time_outs": torch.from_numpy(time_out & ~fallen & ~success), "log": {}}
        ids = np.flatnonzero(done)
        if ids.size:
            self._record_episode_end(ids, fallen)
            extras["log"] = self._pop_log()
            self.state = self._reset_envs(ids)
        if self.step_count % cfg.curriculum_every == 0:
            self.curriculum.update()
        self.last_dq = self.state.joint_vel.copy()
        self.last_contact = self.state.foot_contact.copy()
        self._obs = self._compute_obs(self.state)
        extras["log"]["/curriculum_c"] = self.curriculum.c
        return self._obs, torch.from_numpy(rew.astype(np.float32)), torch.from_numpy(done), extras

    def _end_bonus(self, steps_left: np.ndarray) -> np.ndarray:
        """``(B,)`` discounted sequential reward of ``steps_left`` steps at 1 (``end_on_success``)."""
        m = np.maximum(steps_left, 0).astype(float)
        g = self.gamma
        return self._seq_weight * self.dt * g * (1.0 - g ** m) / (1.0 - g)

    def pop_physics_time(self) -> float:
        """Seconds spent in ``Simulation.step`` since the last call (the training's time breakdown)."""
        t, self._physics_time = self._physics_time, 0.0
        return t

    # ----------------------------------------------------------------- internals
    def _reset_envs(self, ids: np.ndarray) -> RobotState:
        starts = np.zeros((ids.size, 3))
        st = self.sim.reset(ids, starts)
        goals = self.sampler.sample(self.rng, st.pose_w[ids], self.cfg.num_goals, self.curriculum.c)
        self.tracker.reset(ids, goals)
        if len(self._threshold_choices) > 1:
            self._threshold_idx[ids] = self.rng.integers(0, len(self._threshold_choices), ids.size)
            cols = self._threshold_table[self._threshold_idx].T
            self.tracker.thresholds = Thresholds(*cols)
        self.episode_length_buf[torch.from_numpy(ids)] = 0
        self.actions[ids] = 0.0
        self.last_actions[ids] = 0.0
        self.last_dq[ids] = st.joint_vel[ids]
        self.last_contact[ids] = st.foot_contact[ids]
        for k in self._episode_sums:
            self._episode_sums[k][ids] = 0.0
        return st

    def _record_episode_end(self, ids, fallen) -> None:
        k = self.tracker.k[ids]
        n = self.tracker.num_goals[ids]
        self.curriculum.record(int(k.sum()), int((n - k).sum()))
        self._finished["goal_success"].append(k / n)
        self._finished["fall"].append(fallen[ids].astype(float))
        self._finished["episode_len"].append(self.episode_length_buf.numpy()[ids] * self.dt)
        for name, s in self._episode_sums.items():
            self._finished.setdefault("rew_" + name, []).append(s[ids])

    def _pop_log(self) -> dict:
        out = {}
        for key, vals in self._finished.items():
            if vals:
                out["Episode/" + key] = float(np.concatenate(vals).mean())
        self._finished = {k: [] for k in self._finished}
        return out

    def _rewards(self, st: RobotState, tau, fallen) -> np.ndarray:
        """Sum of ``weight × term × dt`` over the active terms (per-term sums kept for the log)."""
        pose = st.pose_w
        goal = self.tracker.current_goal_w()
        ctx = RewardContext(
            state=st, tau=tau, fallen=fallen, actions=self.actions, last_actions=self.last_actions,
            last_dq=self.last_dq, dt=self.dt, tracker=self.tracker, goal_w=goal,
            d_xy=np.linalg.norm(goal[:, :2] - pose[:, :2], axis=1), heading_err=wrap_to_pi(pose[:, 2] - goal[:, 2]),
            t_left=(self.max_episode_length - self.episode_length_buf.numpy()) * self.dt,
            t_elapsed=self.episode_length_buf.numpy() * self.dt, joint_range=self.joint_range)
        total = np.zeros(self.num_envs)
        unclipped = np.zeros(self.num_envs)
        for name, weight, func, params, clip in self.reward_terms:
            r = weight * func(ctx, **params) * self.dt
            self._episode_sums[name] += r
            if clip:
                total += r
            else:
                unclipped += r
        if self.cfg.only_positive_rewards:
            total = np.clip(total, 0.0, None)
        return np.nan_to_num(total + unclipped, nan=0.0, posinf=0.0, neginf=0.0)

    def _compute_obs(self, st: RobotState) -> TensorDict:
        B = self.num_envs
        contact_filt = st.foot_contact | self.last_contact
        t_left = 1.0 - self.episode_length_buf.numpy() / self.max_episode_length
        look = self.tracker.lookahead(st.pose_w)
        clean = obs_mod.policy_observation(contact_filt, st.base_ang_vel_b, st.projected_gravity_b, st.joint_pos,
                                           st.joint_vel, self.actions, t_left if self.cfg.actor_time_left else None,
                                           look)
        noisy = clean
        if self.cfg.obs_noise:
            noisy = clean + self._noise_scale * self.rng.uniform(-1, 1, clean.shape).astype(np.float32)
        values = {"base_lin_vel_b": st.base_lin_vel_b, "base_height": st.base_pos_w[:, 2:3],
                  "friction": self.sim.friction[:, None], "added_mass": self.sim.added_mass[:, None],
                  "time_left": t_left[:, None]}
        priv = np.concatenate([values[t.name] for t in obs_mod.privileged_terms(self.cfg.actor_time_left)],
                              axis=1).astype(np.float32)
        return TensorDict({"policy": torch.from_numpy(noisy), "critic": torch.from_numpy(clean),
                           "privileged": torch.from_numpy(priv)}, batch_size=[B])
