"""Training environment: the batched simulation plus the task, as an rsl-rl ``VecEnv``.

One control step, top to bottom (:meth:`NavEnv.step`): action → joint targets → ``MotorCommand``
→ ``Simulation.step`` (decimation 4 at dt 0.005: 50 Hz) → goal tracker update (reach conditions)
→ reward terms (:mod:`smoothturn.rl.rewards`, weights and parameters in ``EnvConfig.rewards``) → terminations
(falls) and timeouts → resets with fresh goals from the sampler at the curriculum's level →
observations (:mod:`smoothturn.obs`).
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import asdict, astuple, dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from smoothturn import go2
from smoothturn import obs as obs_mod
from smoothturn import task as task_mod
from smoothturn.geometry import wrap_to_pi
from smoothturn.rl.perturb import Perturber, TrainingPerturbation
from smoothturn.rl.rewards import BASELINE_REWARDS, SMOOTHTURN_REWARDS, RewardContext, RewardTerm, seq
from smoothturn.sim import Randomization, RobotState, SimConfig, Simulation
from smoothturn.task import TRAIN_THRESHOLDS, Thresholds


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
    sampler: task_mod.SamplerConfig = task_mod.SamplerConfig()
    curriculum: task_mod.CurriculumConfig = task_mod.CurriculumConfig()
    curriculum_every: int = 24  #: control steps between curriculum updates
    sim: SimConfig = SimConfig(nthread=0)
    randomization: Randomization = field(default_factory=Randomization.training)
    #: latency, weak motors and pushes drawn per episode (:mod:`smoothturn.rl.perturb`; off by default)
    perturb: TrainingPerturbation = TrainingPerturbation()
    obs_noise: bool = True  #: ABS/legged_gym uniform noise on the actor observation (smoothturn.obs)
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
        for k in ("sampler", "curriculum", "sim", "randomization", "perturb"):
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
        out: dict[str, Any] = {}
        for k, v in d.items():
            cur = getattr(base, k)
            if k == "thresholds":
                out[k] = Thresholds.from_any(v)
            elif k == "threshold_mix":
                out[k] = tuple(Thresholds.from_any(t) for t in v)
            elif k == "rewards":
                out[k] = _merge_rewards(cur, v)
            elif k in ("sampler", "curriculum", "sim", "randomization", "perturb"):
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
        self.perturber = Perturber(cfg.perturb, self.sim, cfg.seed, self.dt) if cfg.perturb.active else None
        self._threshold_choices = (cfg.thresholds,) + tuple(cfg.threshold_mix)
        self._threshold_table = np.array([astuple(t) for t in self._threshold_choices])  # (choices, fields)
        self._threshold_idx = np.zeros(cfg.num_envs, dtype=np.int64)
        self.tracker = task_mod.GoalTracker(cfg.num_envs, cfg.num_goals, cfg.thresholds, cfg.n_lookahead)
        self.sampler = task_mod.GoalSampler(cfg.sampler)
        self.curriculum = task_mod.Curriculum(cfg.curriculum)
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
        self._finished: dict[str, list[np.ndarray]] = {"goal_success": [], "fall": [], "episode_len": []}
        self.state = self._reset_envs(np.arange(B))
        # Spread resets over the episode so that the batch does not reset in lockstep.
        self.episode_length_buf[:] = torch.from_numpy(self.rng.integers(0, self.max_episode_length, B))
        self._obs = self._compute_obs(self._observed())

    # ----------------------------------------------------------------- VecEnv API
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        cfg = self.cfg
        a = np.clip(actions.detach().cpu().numpy().astype(np.float64), -cfg.action_clip, cfg.action_clip)
        self.last_actions = self.actions
        self.actions = a
        cmd = obs_mod.action_command(a)
        t_phys = time.perf_counter()
        st = self.sim.step(cmd) if self.perturber is None else self.perturber.step(cmd)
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
        extras: dict[str, Any] = {"time_outs": torch.from_numpy(time_out & ~fallen & ~success), "log": {}}
        ids = np.flatnonzero(done)
        if ids.size:
            self._record_episode_end(ids, fallen)
            extras["log"] = self._pop_log()
            self.state = self._reset_envs(ids)
        if self.step_count % cfg.curriculum_every == 0:
            self.curriculum.update()
        self.last_dq = self.state.joint_vel.copy()
        seen = self._observed()
        self.last_contact = seen.foot_contact.copy()
        self._obs = self._compute_obs(seen)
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

    def reset_episodes(self, ids, goals_w: np.ndarray, start_poses_w: np.ndarray | None = None,
                       seeds=None) -> TensorDict:
        """Start new episodes in envs ``ids`` (E,) at given goals ``(E, N, 3)`` and start poses
        ``(E, 3)`` [m, m, rad] (default the origin), their randomization drawn from ``seeds`` (E,) as
        :meth:`Simulation.reset` does (default the env's own generator): replays and tests. Returns
        the observations."""
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        self.state = self._reset_envs(ids, goals_w, start_poses_w, seeds)
        self._obs = self._compute_obs(self._observed())
        return self._obs

    # ----------------------------------------------------------------- internals
    def _observed(self) -> RobotState:
        """The state the actor reads: the true one, or the delayed one under training latency."""
        return self.state if self.perturber is None else self.perturber.observed()

    def _reset_envs(self, ids: np.ndarray, goals_w=None, start_poses_w=None, seeds=None) -> RobotState:
        starts = np.zeros((ids.size, 3)) if start_poses_w is None else start_poses_w
        st = self.sim.reset(ids, starts, seeds=seeds)
        if self.perturber is not None:
            self.perturber.reset(ids)
        if goals_w is None:
            goals_w = self.sampler.sample(self.rng, st.pose_w[ids], self.cfg.num_goals, self.curriculum.c)
        self.tracker.reset(ids, goals_w)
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
        """Sum of ``weight × term × dt`` over the active terms (per-term sums kept for the log).

        A term that gives a non-finite value raises FloatingPointError naming it and the envs: a
        reward is never silently replaced (rsl-rl's ``check_for_nan`` would stop the run anyway)."""
        pose = st.pose_w
        goal = self.tracker.current_goal_w()
        steps = self.episode_length_buf.numpy()
        ctx = RewardContext(
            state=st, tau=tau, fallen=fallen, actions=self.actions, last_actions=self.last_actions,
            last_dq=self.last_dq, dt=self.dt, tracker=self.tracker, goal_w=goal,
            d_xy=np.linalg.norm(goal[:, :2] - pose[:, :2], axis=1), heading_err=wrap_to_pi(pose[:, 2] - goal[:, 2]),
            t_left=(self.max_episode_length - steps) * self.dt, t_elapsed=steps * self.dt,
            joint_range=self.joint_range)
        total = np.zeros(self.num_envs)
        unclipped = np.zeros(self.num_envs)
        bad = []
        for name, weight, func, params, clip in self.reward_terms:
            r = weight * func(ctx, **params) * self.dt
            if not np.isfinite(r).all():
                bad.append(f"{name} (envs {np.flatnonzero(~np.isfinite(r)).tolist()[:8]})")
            self._episode_sums[name] += r
            if clip:
                total += r
            else:
                unclipped += r
        if bad:
            raise FloatingPointError(f"non-finite reward term(s): {', '.join(bad)}")
        if self.cfg.only_positive_rewards:
            total = np.clip(total, 0.0, None)
        return total + unclipped

    def _compute_obs(self, st: RobotState) -> TensorDict:
        B = self.num_envs
        contact_filt = obs_mod.filtered_contact(st.foot_contact, self.last_contact)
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
