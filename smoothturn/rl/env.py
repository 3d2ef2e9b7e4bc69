"""Training environment: the batched simulation plus the task, as an rsl-rl ``VecEnv``.

One control step, top to bottom (:meth:`NavEnv.step`): action → joint targets → ``MotorCommand``
→ ``Simulation.step`` (decimation 4 at dt 0.005: 50 Hz) → goal tracker update (reach conditions)
→ reward terms (each a small function below, weights in :class:`RewardWeights`) → terminations
(falls) and timeouts → resets with fresh goals from the sampler at the curriculum's level →
observations (:mod:`smoothturn.rl.obs`).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, astuple, dataclass, field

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


@dataclass(frozen=True)
class RewardWeights:
    """Reward weights per second (each term is multiplied by the control dt, as legged_gym/ABS).

    Task terms: ``seq`` is SmoothTurn's sequential goal-reaching reward (paper Eq. 3; weight ours).
    ``progress`` (ours, not in the paper) rewards velocity toward the current goal: a shaping term
    that makes the tiny CPU budget (≈ 1/10 of the paper's samples) enough; set 0 for the paper's
    reward. Both policies get it (the baseline with ABS's terms alone stood still 2 m short of the
    goal, its stall penalty's edge, for 4 M samples). ``stand`` is ABS's −10 cut to −1: the Go2 at
    kp 25 cannot hold the default pose still (it tips backwards), so any stable stance at the goal
    deviates from it; at −10 the SmoothTurn policy run in the baseline env paid −266 per episode in
    ``stand`` against +219 from the goal terms, so reaching the goal early lost reward.
    The baseline's ``progress`` is 5, not 2: ABS's only ungated drive (agility, 10 × v/4.5) plus
    progress 2 paid ≈ 4 /s per m/s toward the goal, about what walking cost in regularization, so
    with ``only_positive_rewards`` the policy stood still for 3 M samples (the gated goal terms
    6 s later are discounted by 0.99^300 ≈ 0.05); 5 gives ≈ 7 /s per m/s, the drive SmoothTurn
    gets from its sequential reward plus progress.
    ``heading_progress`` (ours, baseline only): the rate at which the heading error shrinks within
    0.5 m of the goal, the heading counterpart of ``progress``. With ABS's heading term alone
    (ρ_1(Δψ), gated to the last 2 s; flat at large errors) the baseline stopped on the goal
    position facing 135° away (median, 11 M samples), and its curriculum never left c = 0.
    Baseline terms follow ABS's legged_gym config (DESIGN.md): ``pos_soft``, ``pos_tight``,
    ``heading``, ``agility``, ``stall``, ``stand``. Regularization (both policies, ABS values):
    torques, joint vel/acc, action rate, base z velocity, roll/pitch rates, orientation, joint
    position/velocity/torque soft limits, no-foot-in-contact, and ``termination`` on a fall.
    """

    seq: float = 0.0
    progress: float = 0.0
    heading_progress: float = 0.0
    pos_soft: float = 0.0
    pos_tight: float = 0.0
    heading: float = 0.0
    agility: float = 0.0
    stall: float = 0.0
    stand: float = 0.0
    torques: float = -5e-4
    joint_vel: float = -5e-4
    joint_acc: float = -2e-7
    action_rate: float = -0.01
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    orientation: float = -20.0
    joint_pos_limits: float = -20.0
    joint_vel_limits: float = -20.0
    torque_limits: float = -20.0
    no_contact: float = -20.0
    termination: float = -100.0

    @classmethod
    def smoothturn(cls) -> "RewardWeights":
        return cls(seq=10.0, progress=2.0)

    @classmethod
    def baseline(cls) -> "RewardWeights":
        return cls(pos_soft=60.0, pos_tight=60.0, heading=30.0, agility=10.0, stall=-20.0, stand=-1.0, progress=5.0,
                   heading_progress=5.0)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a training task; variants (n, N, thresholds, λ_θ) need no code."""

    task: str = "smoothturn"  #: "smoothturn" (sequential reward) or "baseline" (ABS single goal)
    num_envs: int = 1024
    num_goals: int = 2  #: N goals per episode
    n_lookahead: int = 2  #: n goals in the observation
    episode_length_s: float = 8.0
    thresholds: Thresholds = TRAIN_THRESHOLDS
    #: Optional extra threshold settings: when non-empty, each episode draws its reach thresholds
    #: uniformly from ``(thresholds,) + threshold_mix`` (ours, not the paper's: the paper trains at
    #: ``thresholds`` alone and evaluates at relaxed settings, where the goal switches while the
    #: robot is still 0.2-0.5 m away and turning; see docs/training.md).
    threshold_mix: tuple = ()
    seq_reward: SeqRewardConfig = SeqRewardConfig()
    rewards: RewardWeights = field(default_factory=RewardWeights.smoothturn)
    sampler: SamplerConfig = SamplerConfig()
    curriculum: CurriculumConfig = CurriculumConfig()
    curriculum_every: int = 24  #: control steps between curriculum updates
    sim: SimConfig = SimConfig(nthread=0)
    randomization: Randomization = field(default_factory=Randomization.training)
    obs_noise: bool = True  #: ABS/legged_gym uniform noise on the actor observation
    action_clip: float = 5.0
    #: legged_gym's ``only_positive_rewards``: clip the step reward (all terms but termination) at 0
    #: from below, so that ending an episode early never pays. On for the baseline, whose ABS task
    #: terms are time-gated and leave early episodes with only penalties (without it the policy
    #: learned to fall at once).
    only_positive_rewards: bool = False
    soft_joint_pos_limit: float = 0.95
    soft_joint_vel_limit: float = 0.9
    soft_torque_limit: float = 0.85
    seed: int = 0

    @classmethod
    def for_task(cls, task: str, **overrides) -> "EnvConfig":
        if task == "smoothturn":
            return cls(task="smoothturn", num_goals=2, n_lookahead=2, rewards=RewardWeights.smoothturn(), **overrides)
        if task == "baseline":
            overrides.setdefault("only_positive_rewards", True)
            return cls(task="baseline", num_goals=1, n_lookahead=1, rewards=RewardWeights.baseline(), **overrides)
        raise ValueError(f"unknown task {task!r}: expected 'smoothturn' or 'baseline'")

    def to_dict(self) -> dict:
        d = asdict(self)
        def enc(th):
            return {k: (v if math.isfinite(v) else "inf") for k, v in th.items()}
        d["thresholds"] = enc(d["thresholds"])
        d["threshold_mix"] = [enc(asdict(t)) for t in self.threshold_mix]
        return d


# ----------------------------------------------------------------------------- reward terms
# Each term returns (B,) per-second values; the env multiplies by weight × dt.

def r_torques(tau):
    """Sum of squared joint torques [N²m²]."""
    return np.sum(tau ** 2, axis=1)


def r_joint_vel(dq):
    """Sum of squared joint velocities."""
    return np.sum(dq ** 2, axis=1)


def r_joint_acc(dq, dq_prev, dt):
    """Sum of squared joint accelerations (finite difference over one control step)."""
    return np.sum(((dq - dq_prev) / dt) ** 2, axis=1)


def r_action_rate(a, a_prev):
    """Sum of squared action changes."""
    return np.sum((a - a_prev) ** 2, axis=1)


def r_lin_vel_z(v_b):
    """Squared vertical base velocity."""
    return v_b[:, 2] ** 2


def r_ang_vel_xy(w_b):
    """Squared roll and pitch rates."""
    return np.sum(w_b[:, :2] ** 2, axis=1)


def r_orientation(g_b):
    """Squared horizontal components of projected gravity (tilt)."""
    return np.sum(g_b[:, :2] ** 2, axis=1)


def r_joint_pos_limits(q, lo, hi):
    """Radians beyond the soft joint position limits."""
    return np.sum(np.clip(lo - q, 0, None) + np.clip(q - hi, 0, None), axis=1)


def r_joint_vel_limits(dq, limit):
    """rad/s beyond the soft joint speed limits."""
    return np.sum(np.clip(np.abs(dq) - limit, 0, None), axis=1)


def r_torque_limits(tau, limit):
    """N·m beyond the soft torque limits."""
    return np.sum(np.clip(np.abs(tau) - limit, 0, None), axis=1)


def r_no_contact(contact):
    """1 when no foot touches the ground."""
    return (~contact.any(axis=1)).astype(float)


def r_progress(vel_w, pose_w, goal_w, v_cap=3.0):
    """Planar velocity toward the current goal [m/s], clipped to [-v_cap, v_cap]."""
    d = goal_w[:, :2] - pose_w[:, :2]
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
    return np.clip(np.sum(vel_w[:, :2] * u, axis=1), -v_cap, v_cap)


def r_heading_progress(yaw_rate, heading_err, d_xy, w_cap=3.0, radius=0.5):
    """Rate at which ``|heading_err|`` (robot yaw − goal yaw, wrapped) shrinks [rad/s], clipped to
    ±``w_cap``, within ``radius`` m of the goal; 0 farther away."""
    rate = np.clip(-np.sign(heading_err) * yaw_rate, -w_cap, w_cap)
    return np.where(d_xy < radius, rate, 0.0)


def r_agility(v_b, heading_err, d_xy):
    """ABS: forward speed / 4.5 while heading roughly to the goal and d > 0.5 m; 1 inside 0.5 m."""
    far = np.clip(v_b[:, 0], 0, None) / 4.5 * (np.abs(heading_err) < 1.0)
    return np.where(d_xy > 0.5, far, 1.0)


def r_stall(speed, yaw_rate, d_xy):
    """ABS: 1 when nearly still while more than 2 m from the goal."""
    return ((speed < 0.1) & (np.abs(yaw_rate) < 0.1) & (d_xy > 2.0)).astype(float)


def r_stand(q, d_xy, d_theta):
    """ABS: joint pose error from the standing pose when at the goal (d < 0.25 m, |Δθ| < 0.5)."""
    near = (d_xy < 0.25) & (d_theta < 0.5)
    return np.sum(np.abs(q - go2.DEFAULT_JOINT_POS), axis=1) * near


class NavEnv:
    """rsl-rl ``VecEnv`` for SmoothTurn and the single-goal baseline (see module docstring)."""

    def __init__(self, cfg: EnvConfig, device: str = "cpu"):
        self.cfg = cfg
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
        lo, hi = self.sim.model.jnt_range[1:, 0], self.sim.model.jnt_range[1:, 1]
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        self.soft_lo = mid - cfg.soft_joint_pos_limit * half
        self.soft_hi = mid + cfg.soft_joint_pos_limit * half
        self.term_names = [k for k, w in asdict(cfg.rewards).items() if w != 0.0]
        self._episode_sums = {k: np.zeros(B) for k in self.term_names}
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
        q_target = obs_mod.action_to_targets(a)
        cmd = MotorCommand.pd(q_target, obs_mod.KP, obs_mod.KD)
        prev = self.state
        t_phys = time.perf_counter()
        st = self.sim.step(cmd)
        self.last_physics_time = time.perf_counter() - t_phys
        self.state = st
        self.episode_length_buf += 1
        self.step_count += 1
        pose = st.pose_w
        self.tracker.update(pose, st.planar_speed, st.yaw_rate)
        tau = np.clip(obs_mod.KP * (q_target - st.joint_pos) - obs_mod.KD * st.joint_vel,
                      -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)
        fallen = st.fallen
        time_out = self.episode_length_buf.numpy() >= self.max_episode_length
        rew = self._rewards(st, prev, tau, fallen)
        done = fallen | time_out
        extras = {"time_outs": torch.from_numpy(time_out & ~fallen), "log": {}}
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

    def _rewards(self, st: RobotState, prev: RobotState, tau, fallen) -> np.ndarray:
        cfg, w = self.cfg, self.cfg.rewards
        pose = st.pose_w
        goal = self.tracker.current_goal_w()
        d_xy = np.linalg.norm(goal[:, :2] - pose[:, :2], axis=1)
        heading_err = wrap_to_pi(pose[:, 2] - goal[:, 2])
        d_th = np.abs(heading_err)
        t_left = (self.max_episode_length - self.episode_length_buf.numpy()) * self.dt
        terms = {}
        if w.seq:
            s = cfg.seq_reward
            e = pose_error(d_xy, d_th, s.lambda_theta, s.sigma_theta)
            terms["seq"] = sequential_reward(self.tracker.k, self.tracker.num_goals, e, s.sigma_g)
        if w.progress:
            terms["progress"] = np.where(self.tracker.done, 0.0, r_progress(st.base_lin_vel_w, pose, goal))
        if w.heading_progress:
            terms["heading_progress"] = r_heading_progress(st.yaw_rate, heading_err, d_xy)
        if w.pos_soft:
            terms["pos_soft"] = single_goal_tracking(d_xy, 2.0, t_left, 2.0)
        if w.pos_tight:
            terms["pos_tight"] = single_goal_tracking(d_xy, 0.5, t_left, 1.0)
        if w.heading:
            terms["heading"] = single_goal_tracking(d_th, 1.0, t_left, 2.0) * (d_xy < 2.0)
        if w.agility or w.stall:
            bearing = np.arctan2(goal[:, 1] - pose[:, 1], goal[:, 0] - pose[:, 0])
            terms["agility"] = r_agility(st.base_lin_vel_b, wrap_to_pi(bearing - pose[:, 2]), d_xy)
            terms["stall"] = r_stall(st.planar_speed, st.yaw_rate, d_xy)
        if w.stand:
            terms["stand"] = r_stand(st.joint_pos, d_xy, d_th)
        terms["torques"] = r_torques(tau)
        terms["joint_vel"] = r_joint_vel(st.joint_vel)
        terms["joint_acc"] = r_joint_acc(st.joint_vel, self.last_dq, self.dt)
        terms["action_rate"] = r_action_rate(self.actions, self.last_actions)
        terms["lin_vel_z"] = r_lin_vel_z(st.base_lin_vel_b)
        terms["ang_vel_xy"] = r_ang_vel_xy(st.base_ang_vel_b)
        terms["orientation"] = r_orientation(st.projected_gravity_b)
        terms["joint_pos_limits"] = r_joint_pos_limits(st.joint_pos, self.soft_lo, self.soft_hi)
        terms["joint_vel_limits"] = r_joint_vel_limits(st.joint_vel, cfg.soft_joint_vel_limit * go2.VELOCITY_LIMIT)
        terms["torque_limits"] = r_torque_limits(tau, cfg.soft_torque_limit * go2.TORQUE_LIMIT)
        terms["no_contact"] = r_no_contact(st.foot_contact)
        terms["termination"] = fallen.astype(float)
        total = np.zeros(self.num_envs)
        term = np.zeros(self.num_envs)
        for name in self.term_names:
            r = getattr(w, name) * terms[name] * self.dt
            self._episode_sums[name] += r
            if name == "termination":
                term += r
            else:
                total += r
        if cfg.only_positive_rewards:
            total = np.clip(total, 0.0, None)
        return np.nan_to_num(total + term, nan=0.0, posinf=0.0, neginf=0.0)

    def _compute_obs(self, st: RobotState) -> TensorDict:
        B = self.num_envs
        contact_filt = st.foot_contact | self.last_contact
        t_left = 1.0 - self.episode_length_buf.numpy() / self.max_episode_length
        look = self.tracker.lookahead(st.pose_w)
        clean = obs_mod.policy_observation(contact_filt, st.base_ang_vel_b, st.projected_gravity_b, st.joint_pos,
                                           st.joint_vel, self.actions, t_left, look)
        noisy = clean
        if self.cfg.obs_noise:
            noisy = clean + self._noise_scale * self.rng.uniform(-1, 1, clean.shape).astype(np.float32)
        priv = np.concatenate([st.base_lin_vel_b, st.base_pos_w[:, 2:3], self.sim.friction[:, None],
                               self.sim.added_mass[:, None]], axis=1).astype(np.float32)
        return TensorDict({"policy": torch.from_numpy(noisy), "critic": torch.from_numpy(clean),
                           "privileged": torch.from_numpy(priv)}, batch_size=[B])

    @property
    def _noise_scale(self) -> np.ndarray:
        if not hasattr(self, "_noise_vec"):
            n = self.cfg.n_lookahead
            self._noise_vec = np.concatenate([
                np.zeros(4), np.full(3, 0.2 * obs_mod.ANG_VEL_SCALE), np.full(3, 0.05), np.full(12, 0.01),
                np.full(12, 1.5 * obs_mod.JOINT_VEL_SCALE), np.zeros(12), np.zeros(1), np.tile([0.05, 0.05, 0.02], n),
            ]).astype(np.float32)
        return self._noise_vec
