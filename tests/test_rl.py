"""RL side: observation layout, reward terms, training smoke run, resume, export/load round trip."""
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from smoothturn import go2
from smoothturn import obs as obs_mod
from smoothturn.controllers import Commands
from smoothturn.controllers.policy import PolicyController, PolicyLoadError
from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.rl.train import PPOConfig, train

SMALL_PPO = PPOConfig(num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1, hidden_dims=(32, 32))


def test_observation_layout_dims():
    assert obs_mod.obs_dim(2) == 53 and obs_mod.obs_dim(1) == 50
    assert sum(s for _, s in obs_mod.layout(2)) == 53
    env = NavEnv(EnvConfig.for_task("baseline", num_envs=4))
    assert env.get_observations()["policy"].shape == (4, 50)
    env = NavEnv(EnvConfig.for_task("smoothturn", num_envs=4, obs_noise=False))
    o = env.get_observations()["policy"].numpy()
    assert o.shape == (4, 53)
    st = env.state
    # Independent reconstruction of each block from the raw state.
    np.testing.assert_allclose(o[:, 4:7], st.base_ang_vel_b * 0.25, atol=1e-6)
    np.testing.assert_allclose(o[:, 7:10], st.projected_gravity_b, atol=1e-6)
    np.testing.assert_allclose(o[:, 10:22], st.joint_pos - go2.DEFAULT_JOINT_POS, atol=1e-6)
    np.testing.assert_allclose(o[:, 22:34], st.joint_vel * 0.05, atol=1e-6)
    np.testing.assert_allclose(o[:, 34:46], 0.0)
    goals = env.tracker.goals_w
    pose = st.pose_w
    for b in range(4):
        c, s = math.cos(pose[b, 2]), math.sin(pose[b, 2])
        d = goals[b, 0, :2] - pose[b, :2]
        np.testing.assert_allclose(o[b, 47:49], [c * d[0] + s * d[1], -s * d[0] + c * d[1]], atol=1e-5)


def _policy_episode_pair(track_name: str, B: int, seed: int, time_limit: float, thresholds: str):
    """The shipped smoothturn policy in an evaluation EpisodeBatch, and a training NavEnv set to the
    same episodes (start poses, goals, seeded randomization, thresholds, time limit), with a reward
    term that records what the env's rewards read at each step."""
    from smoothturn.controllers.policy import ASSETS
    from smoothturn.eval import EpisodeBatch, episode_seed
    from smoothturn.rl.rewards import SMOOTHTURN_REWARDS, RewardTerm
    from smoothturn.sim import Randomization, SimConfig
    from smoothturn.task import Thresholds
    from smoothturn.tracks import load_track

    track, th, rand = load_track(track_name), Thresholds.parse(thresholds), Randomization.evaluation()
    ctrl = PolicyController(ASSETS / "smoothturn", name="smoothturn")
    batch = EpisodeBatch(ctrl, track, th, range(B), seed, time_limit=time_limit, randomization=rand, nthread=1)
    seen: list[dict] = []

    def record(ctx):
        seen.append({"pose_w": ctx.state.pose_w.copy(), "k": ctx.tracker.k.copy(), "fallen": ctx.fallen.copy(),
                     "goal_w": ctx.goal_w.copy(), "t_left": ctx.t_left.copy()})
        return np.zeros(len(ctx.d_xy))

    cfg = EnvConfig.for_task("smoothturn", num_envs=B, num_goals=track.num_goals, n_lookahead=ctrl.n_lookahead,
                             actor_time_left=ctrl.time_left, episode_length_s=time_limit, thresholds=th,
                             obs_noise=False, randomization=rand, sim=SimConfig(nthread=1), end_on_success=True,
                             rewards={**SMOOTHTURN_REWARDS, "record": RewardTerm(record, 1.0)})
    env = NavEnv(cfg)
    env.reset_episodes(np.arange(B), np.repeat(np.asarray(track.goals_w)[None], B, axis=0),
                       np.tile(track.start_w, (B, 1)), seeds=[episode_seed(seed, i) for i in range(B)])
    return ctrl, batch, env, seen


def _run_policy_episode_pair(B: int = 6, steps: int = 200):
    """Step both sides with the policy's actions on the evaluation observation; yields per step
    ``(live, obs_ctrl, obs_env, record, done, extras, batch)`` (``live``: episodes running before the step)."""
    ctrl, batch, env, seen = _policy_episode_pair("random:3:0", B, seed=3, time_limit=steps * 0.02,
                                                  thresholds="0.2,30,0.5,60")
    for _ in range(steps):
        live = batch.active.copy()
        if not live.any():
            return
        obs_ctrl = ctrl.observation(batch.seen, batch.commands())
        obs_env = env.get_observations()["policy"].numpy()
        with torch.inference_mode():
            actions = ctrl.net(torch.from_numpy(obs_ctrl))  # what the controller's act() computes
        seen.clear()
        _, _, done, extras = env.step(actions)
        batch.step()
        yield live, obs_ctrl, obs_env, seen[0], done.numpy(), extras, batch


@pytest.mark.slow
def test_training_and_evaluation_take_the_same_episode_step():
    """NavEnv.step (training) and EpisodeBatch.step (evaluation), driven from the same seeded episodes
    with the shipped policy acting in both, see the same observations (but the contact filter: next
    test), feed the rewards the same poses, goal counters and falls, and end the same episodes at the
    same step for the same reason."""
    contact = slice(0, 4)  # the foot_contact block
    outcomes, batch = set(), None
    for live, obs_ctrl, obs_env, r, done, extras, batch in _run_policy_episode_pair():
        np.testing.assert_array_equal(obs_ctrl[live, contact.stop:], obs_env[live, contact.stop:])
        assert (obs_ctrl[live, contact] >= obs_env[live, contact]).all()  # the controller's filter ORs one more step
        np.testing.assert_array_equal(r["pose_w"][live], batch.state.pose_w[live])
        np.testing.assert_array_equal(r["k"][live], batch.tracker.k[live])
        np.testing.assert_array_equal(r["goal_w"][live], batch.tracker.current_goal_w()[live])
        np.testing.assert_array_equal(r["fallen"][live], batch.state.fallen[live])
        np.testing.assert_allclose(r["t_left"][live], batch.time_limit - batch.time, atol=1e-9)
        ended = live & ~batch.active
        np.testing.assert_array_equal(done[live], ended[live])
        for j in np.flatnonzero(ended):
            want = "fall" if r["fallen"][j] else "timeout" if extras["time_outs"][j] else "success"
            assert batch.outcome[j] == want
            outcomes.add(want)
    assert batch is not None and not batch.active.any() and "success" in outcomes


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known difference: NavEnv.step stores last_contact before it builds the "
                   "observation, so training's foot_contact is this step's contact only, while the controller ORs "
                   "the previous step's (obs.filtered_contact); aligning either side moves shipped numbers")
def test_training_and_evaluation_filter_contacts_alike():
    for live, obs_ctrl, obs_env, *_ in _run_policy_episode_pair(B=4, steps=20):
        np.testing.assert_array_equal(obs_ctrl[live, :4], obs_env[live, :4])


@pytest.mark.slow
def test_paper_ablation_config_n3_trains(tmp_path):
    """(N, n) variants are configuration: N = n = 3 builds, observes 3 goals and trains."""
    cfg = EnvConfig.for_task("smoothturn", num_goals=3, n_lookahead=3, num_envs=4)
    assert (cfg.num_goals, cfg.n_lookahead, cfg.task) == (3, 3, "smoothturn")
    assert NavEnv(cfg).get_observations()["policy"].shape == (4, obs_mod.obs_dim(3)) == (4, 56)
    s = train("smoothturn", tmp_path / "n3", num_envs=8, iterations=1, ppo=SMALL_PPO, nthread=1,
              env_overrides={"num_goals": 3, "n_lookahead": 3}, print_fn=lambda s: None)
    meta = json.loads((tmp_path / "n3" / "policy.json").read_text())
    assert s["iterations"] == 1 and meta["n_lookahead"] == 3 and meta["num_goals"] == 3 and meta["obs_dim"] == 56


def upright_bonus(ctx, height: float):
    """A user's new term for the test below: 1 while the base is above ``height``."""
    return (ctx.state.base_pos_w[:, 2] > height).astype(float)


def test_new_reward_term_is_one_function_and_one_config_entry():
    base = EnvConfig.for_task("smoothturn", num_envs=4, obs_noise=False)
    cfg = EnvConfig.from_dict({"rewards": {"upright": {"func": f"{__name__}:upright_bonus", "weight": 2.0,
                                                       "params": {"height": 0.1}}}}, base=base)
    assert list(cfg.rewards)[-1] == "upright" and list(cfg.rewards)[:-1] == list(base.rewards)
    a, b = NavEnv(base), NavEnv(cfg)
    _, ra, _, _ = a.step(torch.zeros(4, 12))
    _, rb, _, _ = b.step(torch.zeros(4, 12))
    # standing robots: the new term adds exactly weight × 1 × dt per step, everything else equal
    np.testing.assert_allclose(rb.numpy() - ra.numpy(), 2.0 * b.dt, rtol=1e-5)
    np.testing.assert_allclose(b._episode_sums["upright"], 2.0 * b.dt)
    # weights and parameters of existing terms are configuration too; 0 switches a term off
    off = EnvConfig.from_dict({"rewards": {"progress": 0.0, "seq": {"params": {"sigma_g": 2.0}}}}, base=base)
    assert "progress" not in NavEnv(off).term_names and off.rewards["seq"].params["sigma_g"] == 2.0
    with pytest.raises(ValueError, match="needs 'func'"):
        EnvConfig.from_dict({"rewards": {"nope": 1.0}}, base=base)
    with pytest.raises(ValueError, match="not found"):
        EnvConfig.from_dict({"rewards": {"x": {"func": f"{__name__}:missing"}}}, base=base)


def test_env_config_round_trips_through_its_dict():
    from smoothturn.task import PAPER_THRESHOLDS
    for task in ("smoothturn", "baseline"):
        cfg = EnvConfig.for_task(task, num_goals=3, n_lookahead=2, episode_length_s=12.0,
                                 threshold_mix=PAPER_THRESHOLDS[:2])
        d = json.loads(json.dumps(cfg.to_dict(), allow_nan=False))  # through a JSON file
        assert EnvConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown EnvConfig field"):
        EnvConfig.from_dict({"num_goal": 3})
    with pytest.raises(ValueError, match="unknown sampler field"):
        EnvConfig.from_dict({"sampler": {"hard_len": 1}})


def test_training_noise_follows_the_observation_table():
    noise = obs_mod.noise_scale(2)
    assert noise.shape == (obs_mod.obs_dim(2),)
    sl = {}
    start = 0
    for name, size in obs_mod.layout(2):
        sl[name] = noise[start:start + size]
        start += size
    np.testing.assert_allclose(sl["base_ang_vel_b"], 0.2 * 0.25)  # 0.2 rad/s, scaled like the gyro term
    np.testing.assert_allclose(sl["joint_vel"], 1.5 * 0.05)
    np.testing.assert_allclose(sl["goal_1"], [0.05, 0.05, 0.02], rtol=1e-6)
    assert not sl["foot_contact"].any() and not sl["last_action"].any() and not sl["time_left"].any()


def _recording_config(task: str, num_envs: int, **overrides):
    """The task's EnvConfig plus a zero-valued reward term that records each step's ``ctx.fallen``."""
    from smoothturn.rl.rewards import RewardTerm

    falls: list[np.ndarray] = []

    def record(ctx):
        falls.append(ctx.fallen.copy())
        return np.zeros(len(ctx.fallen))

    base = EnvConfig.for_task(task, num_envs=num_envs, **overrides)
    return replace(base, rewards={**base.rewards, "record": RewardTerm(record, 1.0)}), falls


def test_env_rewards_finite_and_falls_terminate():
    """Under violent random actions every step reward is finite as the terms computed it (the env
    does not sanitize it) and every env that falls ends its episode at that step."""
    torch.manual_seed(0)
    cfg, falls = _recording_config("smoothturn", 8)
    env = NavEnv(cfg)
    n_falls = 0
    for _ in range(60):
        _, r, d, ex = env.step(torch.randn(8, 12) * 3)
        assert torch.isfinite(r).all()
        fallen = falls[-1]
        assert d.numpy()[fallen].all() and not ex["time_outs"].numpy()[fallen].any()
        n_falls += int(fallen.sum())
    assert n_falls > 0 and not env.state.fallen.all()


def nan_for_env_1(ctx):
    """A broken term for the test below: NaN in env 1."""
    return np.where(np.arange(len(ctx.d_xy)) == 1, np.nan, 0.0)


def test_a_non_finite_reward_term_is_reported_not_zeroed():
    base = EnvConfig.for_task("smoothturn", num_envs=3)
    cfg = EnvConfig.from_dict({"rewards": {"broken": {"func": f"{__name__}:nan_for_env_1"}}}, base=base)
    env = NavEnv(cfg)
    with pytest.raises(FloatingPointError, match=r"broken \(envs \[1\]\)"):
        env.step(torch.zeros(3, 12))


def test_threshold_mix_draws_per_episode_thresholds():
    from smoothturn.task import PAPER_THRESHOLDS, TRAIN_THRESHOLDS
    cfg = EnvConfig.for_task("smoothturn", num_envs=64, threshold_mix=PAPER_THRESHOLDS[:2])
    env = NavEnv(cfg)
    th = env.tracker.thresholds
    settings = {(t.xy, t.yaw, t.xy_stop, t.yaw_stop) for t in (TRAIN_THRESHOLDS, *PAPER_THRESHOLDS[:2])}
    assert len(settings) == 3 and np.shape(th.xy) == (64,)
    # each env's thresholds are one whole setting (not a mix of fields), and all three are drawn
    drawn = set(zip(th.xy, th.yaw, th.xy_stop, th.yaw_stop, strict=True))
    assert drawn == settings
    # the direct switch uses each env's own thresholds: 0.3 m from the goal, heading exact, moving
    goal = env.tracker.current_goal_w()
    pose = goal + np.array([0.3, 0.0, 0.0])
    reached = env.tracker.update(pose, np.ones(64), np.zeros(64))
    np.testing.assert_array_equal(reached, np.asarray(th.xy) > 0.3)
    json.dumps(cfg.to_dict())  # config.json stays serializable
    assert len(cfg.to_dict()["threshold_mix"]) == 2


@pytest.mark.slow
def test_train_resume_export_roundtrip(tmp_path):
    out = tmp_path / "run"
    s1 = train("smoothturn", out, num_envs=16, iterations=2, ppo=SMALL_PPO, nthread=1, print_fn=lambda s: None)
    assert s1["iterations"] == 2 and (out / "checkpoint.pt").exists()
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    ck["curriculum"]["c"] = 0.35  # pretend the curriculum had advanced: resume must restore it
    torch.save(ck, out / "checkpoint.pt")
    s2 = train("smoothturn", out, num_envs=16, iterations=1, ppo=SMALL_PPO, nthread=1, resume=True,
               print_fn=lambda s: None)
    assert s2["iterations"] == 3 and s2["samples"] == 3 * 4 * 16
    assert 0.3 <= s2["curriculum_c"] <= 0.4
    rows = (out / "progress.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3 and [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3"]
    # a resumed run keeps its configuration
    with pytest.raises(ValueError, match="configuration differs"):
        train("smoothturn", out, num_envs=16, iterations=1, ppo=SMALL_PPO, nthread=1, resume=True,
              env_overrides={"num_goals": 3}, print_fn=lambda s: None)
    meta = json.loads((out / "policy.json").read_text())
    assert meta["obs_dim"] == 53 and meta["n_lookahead"] == 2 and meta["kp"] == 25.0
    assert (out / "training_curve.png").exists() and (out / "policy.onnx").exists()  # ONNX beside TorchScript

    # Export/load round trip: the controller's actions equal the checkpoint's actor (deterministic).
    from rsl_rl.runners import OnPolicyRunner
    env = NavEnv(EnvConfig.for_task("smoothturn", num_envs=5, obs_noise=False))
    runner = OnPolicyRunner(env, SMALL_PPO.to_rsl_rl(), log_dir=None, device="cpu")
    runner.alg.load(torch.load(out / "checkpoint.pt", weights_only=False), None, True)
    actor = runner.alg.get_policy().eval()
    obs = env.get_observations()
    with torch.inference_mode():
        a_ckpt = actor(obs).numpy()
    ctrl = PolicyController(out)
    with torch.inference_mode():
        a_exp = ctrl.net(obs["policy"]).numpy()
    np.testing.assert_allclose(a_exp, a_ckpt, atol=1e-5)

    # A policy for another observation version or layout is refused with a clear error.
    (out / "policy.json").write_text(json.dumps({**meta, "obs_version": obs_mod.OBS_VERSION + 1}))
    with pytest.raises(PolicyLoadError, match="observation version"):
        PolicyController(out)
    meta["n_lookahead"] = 1
    (out / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="observation layout"):
        PolicyController(out)


@pytest.mark.slow
def test_init_starts_a_new_run_from_another_runs_weights(tmp_path):
    """``train(init=...)``: the new run's first actor is the parent's, with a fresh optimizer and its
    own counters; it may change the randomization; policy.json records the parent; a checkpoint of
    another observation layout is refused with a clear error."""
    parent = tmp_path / "parent"
    train("smoothturn", parent, num_envs=16, iterations=2, ppo=SMALL_PPO, nthread=1, print_fn=lambda s: None)
    ck = torch.load(parent / "checkpoint.pt", weights_only=False)
    ck["curriculum"]["c"] = 0.35
    torch.save(ck, parent / "checkpoint.pt")
    child = tmp_path / "child"
    s = train("smoothturn", child, num_envs=16, iterations=1, ppo=SMALL_PPO, nthread=1, print_fn=lambda s: None,
              init=parent / "checkpoint.pt", env_overrides={"randomization": {"added_mass": [-1.0, 5.0]}})
    assert s["iterations"] == 1 and s["samples"] == 4 * 16  # this run's own counters
    assert 0.3 <= s["curriculum_c"] <= 0.4  # the parent's curriculum level, moved by at most one update
    meta = json.loads((child / "policy.json").read_text())
    assert meta["init"]["iterations"] == 2 and meta["init"]["samples"] == 2 * 4 * 16
    assert json.loads((child / "config.json").read_text())["init"] == meta["init"]
    # one PPO update moves the weights away from the parent's, but not far: the run started from them
    a, b = (torch.load(p / "checkpoint.pt", weights_only=False)["actor_state_dict"] for p in (parent, child))
    w = next(k for k in a if k.endswith("weight"))
    assert not torch.equal(a[w], b[w])
    scratch = tmp_path / "scratch"  # another seed: other initial weights
    train("smoothturn", scratch, num_envs=16, iterations=1, seed=5, ppo=SMALL_PPO, nthread=1,
          print_fn=lambda s: None)
    c = torch.load(scratch / "checkpoint.pt", weights_only=False)["actor_state_dict"]
    assert (b[w] - a[w]).norm() < (c[w] - a[w]).norm()
    # resuming the child keeps the record
    train("smoothturn", child, num_envs=16, iterations=1, ppo=SMALL_PPO, nthread=1, resume=True,
          env_overrides={"randomization": {"added_mass": [-1.0, 5.0]}}, print_fn=lambda s: None)
    assert json.loads((child / "policy.json").read_text())["init"] == meta["init"]
    with pytest.raises(ValueError, match="give one of them"):
        train("smoothturn", child, num_envs=16, iterations=1, ppo=SMALL_PPO, resume=True,
              init=parent / "checkpoint.pt", print_fn=lambda s: None)
    with pytest.raises(ValueError, match="observation layout"):
        train("smoothturn", tmp_path / "n3", num_envs=16, iterations=1, ppo=SMALL_PPO, nthread=1,
              init=parent / "checkpoint.pt", env_overrides={"num_goals": 3, "n_lookahead": 3},
              print_fn=lambda s: None)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train("smoothturn", tmp_path / "x", num_envs=4, iterations=1, ppo=SMALL_PPO, init=tmp_path / "none.pt")


def test_resume_accepts_settings_added_later_at_their_defaults():
    """A checkpoint saved before a nested setting existed resumes while the setting is at its default."""
    from smoothturn.rl.train import _check_same_config
    now = EnvConfig.for_task("smoothturn").to_dict()
    saved = dict(now, sampler={k: v for k, v in now["sampler"].items() if k not in ("reversal_prob", "free_yaw_prob")})
    _check_same_config(saved, now, Path("ckpt"))
    changed = EnvConfig.from_dict({"sampler": {"reversal_prob": 0.1}}).to_dict()
    with pytest.raises(ValueError, match="sampler"):
        _check_same_config(saved, changed, Path("ckpt"))


def test_resume_without_checkpoint_is_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train("baseline", tmp_path / "none", num_envs=4, iterations=1, ppo=SMALL_PPO, resume=True)


def test_baseline_only_positive_rewards_keeps_termination_penalty():
    """Baseline step rewards are ≥ 0 except the fall penalty (−100 · dt), so falling early never pays."""
    torch.manual_seed(0)
    env = NavEnv(EnvConfig.for_task("baseline", num_envs=8))
    assert env.cfg.only_positive_rewards
    seen_fall = False
    for _ in range(40):
        _, r, d, _ = env.step(torch.randn(8, 12) * 3)
        r = r.numpy()
        assert (r >= -100 * env.dt - 1e-6).all()
        assert (r[r < 0] == pytest.approx(-100 * env.dt)) if (r < 0).any() else True
        seen_fall |= bool((r < 0).any())
    assert seen_fall


def test_actor_without_time_input_leaves_it_to_the_critic():
    """actor_time_left=False: the actor's observation has no remaining time; the critic's privileged
    input has it."""
    env = NavEnv(EnvConfig.for_task("smoothturn", num_envs=4, obs_noise=False, actor_time_left=False))
    o = env.get_observations()
    assert o["policy"].shape == (4, obs_mod.obs_dim(2, time_left=False)) == (4, 52)
    t_frac = 1.0 - env.episode_length_buf.numpy() / env.max_episode_length
    np.testing.assert_allclose(o["privileged"][:, -1].numpy(), t_frac, rtol=1e-6)


@pytest.mark.slow
def test_policy_without_time_input_ignores_the_time_limit(tmp_path):
    """A policy trained with actor_time_left=False says so in its export, and the deployed policy's
    actions do not depend on the time limit."""
    env = NavEnv(EnvConfig.for_task("smoothturn", num_envs=4, obs_noise=False, actor_time_left=False))
    out = tmp_path / "nt"
    train("smoothturn", out, num_envs=8, iterations=1, ppo=SMALL_PPO, nthread=1,
          env_overrides={"actor_time_left": False}, print_fn=lambda s: None)
    meta = json.loads((out / "policy.json").read_text())
    assert ["time_left", 1] not in meta["obs_layout"] and meta["obs_dim"] == 52
    ctrl = PolicyController(out)
    assert not ctrl.time_left
    st = env.state
    acts = []
    for time_left in (0.5, 30.0):
        cmd = Commands(lookahead_b=env.tracker.lookahead(st.pose_w), goals_w=env.tracker.goals_w,
                       num_goals=env.tracker.num_goals, k=env.tracker.k, time_left=np.full(4, time_left),
                       episode_length=np.full(4, 30.0))
        ctrl.reset(np.arange(4), cmd, st)
        acts.append(ctrl.act(st, cmd).q)
    np.testing.assert_array_equal(acts[0], acts[1])


def test_mirror_maps_match_a_physically_mirrored_robot():
    """The observation table's mirror of a state's observation equals the observation of the
    mirrored state built in MuJoCo (y → −y: position, quaternion, velocities, joints)."""
    from smoothturn.sim import Randomization, SimConfig, Simulation

    assert np.allclose(go2.DEFAULT_JOINT_POS[obs_mod.ACTION_MIRROR[0]] * obs_mod.ACTION_MIRROR[1],
                       go2.DEFAULT_JOINT_POS)  # the stand pose is mirror-symmetric
    sim = Simulation(2, SimConfig(nthread=1), Randomization(init_lin_vel=0.5, init_ang_vel=0.5, init_yaw=0.5), seed=3)
    sim.reset(np.arange(2), np.array([[0.3, 0.2, 0.4], [0.0, 0.0, 0.0]]))
    rng = np.random.default_rng(0)
    for _ in range(5):
        sim.step(_pd_command(go2.DEFAULT_JOINT_POS + 0.2 * rng.standard_normal((2, 12))))
    nq = sim.model.nq
    qpos, qvel = sim.state[0, 1:1 + nq].copy(), sim.state[0, 1 + nq:1 + nq + sim.model.nv].copy()
    jp, js = obs_mod.ACTION_MIRROR
    mq, mv = qpos.copy(), qvel.copy()
    mq[1] = -qpos[1]
    mq[3:7] = qpos[3:7] * [1, -1, 1, -1]
    mq[7:] = qpos[7:][jp] * js
    mv[0:3] = qvel[0:3] * [1, -1, 1]
    mv[3:6] = qvel[3:6] * [-1, 1, -1]
    mv[6:] = qvel[6:][jp] * js
    sim.state[1] = sim._make_state(mq, mv)
    sim.joint_offset[:] = 0.0
    st = sim.get_state()
    contact = np.array([[True, False, False, True]] * 2)
    contact[1] = contact[0][list(obs_mod._LEG_SWAP)]
    last = rng.standard_normal((2, 12))
    last[1] = last[0][jp] * js
    look = rng.standard_normal((2, 2, 3))
    look[1] = look[0] * [1, -1, -1]
    o = obs_mod.policy_observation(contact, st.base_ang_vel_b, st.projected_gravity_b, st.joint_pos, st.joint_vel,
                                   last, np.array([0.3, 0.3]), look)
    perm, sign = obs_mod.mirror_map(obs_mod.terms(2))
    np.testing.assert_allclose(o[0][perm] * sign, o[1], atol=1e-5)
    pperm, psign = obs_mod.mirror_map(obs_mod.privileged_terms(False))
    priv = np.concatenate([st.base_lin_vel_b, st.base_pos_w[:, 2:3], np.ones((2, 2)), np.full((2, 1), 0.3)], 1)
    np.testing.assert_allclose(priv[0][pperm] * psign, priv[1], atol=1e-9)


def _pd_command(q):
    from smoothturn.sim import MotorCommand
    return MotorCommand.pd(q, obs_mod.KP, obs_mod.KD)


def test_mirror_augmentation_doubles_batches_and_is_an_involution():
    from smoothturn.rl.symmetry import mirror_augmentation

    env = NavEnv(EnvConfig.for_task("smoothturn", num_envs=4, actor_time_left=False))
    obs = env.get_observations()
    acts = torch.randn(4, 12)
    o2, a2 = mirror_augmentation(env, obs, acts)
    assert o2.batch_size[0] == 8 and a2.shape == (8, 12)
    torch.testing.assert_close(o2["policy"][:4], obs["policy"])
    o4, a4 = mirror_augmentation(env, o2[4:], a2[4:])
    for k in ("policy", "critic", "privileged"):
        torch.testing.assert_close(o4[k][4:], obs[k])  # mirrored twice = the original
    torch.testing.assert_close(a4[4:], acts)


def test_mirror_loss_needs_symmetry_and_a_non_negative_weight():
    with pytest.raises(ValueError, match="needs symmetry"):
        PPOConfig(mirror_loss_coeff=1.0)
    with pytest.raises(ValueError, match=">= 0"):
        PPOConfig(symmetry=True, mirror_loss_coeff=-1.0)
    cfg = PPOConfig(symmetry=True, mirror_loss_coeff=0.5).to_rsl_rl()["algorithm"]["symmetry_cfg"]
    assert cfg["use_mirror_loss"] and not cfg["use_data_augmentation"] and cfg["mirror_loss_coeff"] == 0.5


@pytest.mark.slow
def test_mirror_augmentation_trains_the_same_weights_without_the_logged_mirror_loss(tmp_path, monkeypatch):
    """Skipping rsl-rl's logging-only mirror-loss forward pass leaves the trained weights bit-identical;
    the mirror-loss mode (``mirror_loss_coeff``) trains on the un-augmented batch, so its weights differ."""
    from smoothturn.rl import train as train_mod

    ppo = PPOConfig(num_steps_per_env=4, num_learning_epochs=2, num_mini_batches=2, hidden_dims=(32, 32),
                    symmetry=True)

    def weights(name, cfg):
        s = train("smoothturn", tmp_path / name, num_envs=8, iterations=2, nthread=1, torch_threads=1,
                  print_fn=lambda s: None, ppo=cfg)
        assert s["iterations"] == 2
        return torch.load(tmp_path / name / "checkpoint.pt", weights_only=False)["actor_state_dict"]

    skipped = weights("skip", ppo)
    monkeypatch.setattr(train_mod, "_skip_logged_mirror_loss", lambda alg: None)
    logged = weights("log", ppo)
    assert skipped.keys() == logged.keys()
    for k in skipped:
        assert torch.equal(skipped[k], logged[k]), k
    mirror = weights("loss", replace(ppo, mirror_loss_coeff=1.0))
    assert any(not torch.equal(skipped[k], mirror[k]) for k in skipped)


def test_max_minutes_stops_before_the_budget_would_be_passed():
    """--max-minutes stops a sitting when one more iteration as long as the last would end past it,
    so a run with a 60-min budget records at most 60 min."""
    from smoothturn.rl.train import budget_spent

    assert not budget_spent(57.0, 2.5 / 60, 60.0)
    assert not budget_spent(57.5, 2.5, 60.0)  # the next iteration ends on the budget
    assert budget_spent(59.97, 2.5 / 60, 60.0)  # it would end at 60.01 min
    assert budget_spent(60.5, 0.0, 60.0)


@pytest.mark.slow
def test_sigterm_stops_training_after_the_iteration_and_keeps_it(tmp_path):
    """`kill` (SIGTERM) ends a run like --max-minutes: it saves, exports, exits 0 and resumes."""
    import signal
    import subprocess
    import sys
    import time

    cfg = tmp_path / "small.toml"
    cfg.write_text('task = "smoothturn"\n[ppo]\nnum_steps_per_env = 4\nnum_learning_epochs = 1\n'
                   'num_mini_batches = 1\nhidden_dims = [32, 32]\n[train]\nnum_envs = 8\niterations = 100000\n')
    out = tmp_path / "run"
    cmd = [sys.executable, "-c", "import sys; from smoothturn.cli import main; sys.exit(main(sys.argv[1:]))",
           "train", "--config", str(cfg), "--threads", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.time()
    while not ((out / "progress.csv").exists() and len((out / "progress.csv").read_text().splitlines()) >= 3):
        assert proc.poll() is None and time.time() - t0 < 120, "training did not start"
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    log, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, log
    assert "SIGTERM received" in log
    it = torch.load(out / "checkpoint.pt", weights_only=False)["iter"]
    rows = (out / "progress.csv").read_text().strip().splitlines()[1:]
    assert int(rows[-1].split(",")[0]) == it + 1 >= 2  # every logged iteration is in the checkpoint
    assert (out / "policy.json").exists() and (out / "policy.pt").exists()
    cmd[cmd.index("--threads") + 1] = "2"  # the thread count may change on resume
    res = subprocess.run(cmd + ["--resume", "--iterations", "1"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert torch.load(out / "checkpoint.pt", weights_only=False)["iter"] == it + 1


@pytest.mark.slow
def test_export_checkpoint_matches_the_runs_own_export(tmp_path):
    """`smoothturn export RUN --checkpoint model_K.pt --out DIR` gives the policy the run's end exported."""
    from smoothturn.rl.train import export_checkpoint

    out = tmp_path / "run"
    train("baseline", out, num_envs=8, iterations=2, ppo=SMALL_PPO, nthread=1, print_fn=lambda s: None)
    last = max(out.glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    exp = export_checkpoint(out, last.name, tmp_path / "exp").parent
    a, b = json.loads((out / "policy.json").read_text()), json.loads((exp / "policy.json").read_text())
    assert b["checkpoint"] == last.name and b["obs_layout"] == a["obs_layout"] and b["samples"] == a["samples"]
    obs = torch.randn(7, a["obs_dim"])
    with torch.inference_mode():
        np.testing.assert_array_equal(PolicyController(exp).net(obs).numpy(), PolicyController(out).net(obs).numpy())
    with pytest.raises(FileNotFoundError, match="model_999.pt"):
        export_checkpoint(out, "model_999.pt", tmp_path / "none")


@pytest.mark.parametrize("key, value, message", [
    ("default_joint_pos", "srdf", "another stand pose"),
    ("obs_dim", 53, "obs_dim=53 but its observation layout has 52 floats"),
    ("kp", 30.0, "kp=30 but this controller uses kp=25"),
    ("kd", 1.0, "kd=1 but this controller uses kd=0.6"),
    ("action_scale", 0.5, "action_scale=0.5 but this controller uses action_scale=0.25"),
    ("obs_version", obs_mod.OBS_VERSION + 1, "observation version"),
    ("kp", "25", "bad 'kp' entry"),
    ("action_clip", None, "no 'action_clip' entry"),
])
def test_a_policy_file_for_another_contract_is_refused(tmp_path, key, value, message):
    """A policy.json whose observation size, PD gains, action scale or stand pose differ from this
    code's (or that is malformed) is refused with one message naming the entry, never misread."""
    import shutil

    from smoothturn.controllers.policy import ASSETS

    for f in ("policy.json", "policy.pt"):
        shutil.copy(ASSETS / "smoothturn" / f, tmp_path / f)
    PolicyController(tmp_path)  # the shipped one loads
    meta = json.loads((tmp_path / "policy.json").read_text())
    if value is None:
        del meta[key]
    else:
        meta[key] = go2.srdf_standing_joint_pos().tolist() if value == "srdf" else value
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match=message) as err:
        PolicyController(tmp_path)
    assert str(tmp_path / "policy.json") in str(err.value)


def test_policy_meta_round_trips_the_shipped_files_unchanged():
    from smoothturn.controllers.policy import ASSETS
    from smoothturn.policy_meta import PolicyMeta

    for name in ("smoothturn", "baseline"):
        text = (ASSETS / name / "policy.json").read_text()
        meta = PolicyMeta.from_json(json.loads(text))
        meta.check_compatible()
        assert json.dumps(meta.to_json(), indent=2, allow_nan=False) == text


def test_config_base_lays_a_candidate_over_the_shipped_config(tmp_path):
    """A config with ``base = FILE`` is that file with its own keys laid over, table by table; a base
    that includes itself, a missing base and a non-table section are clear errors."""
    from smoothturn.errors import UserError
    from smoothturn.rl.cli import read_config

    configs = Path(__file__).resolve().parents[1] / "configs"
    shipped = read_config(str(configs / "smoothturn.toml"))
    cand = tmp_path / "cand.toml"
    cand.write_text(f'base = "{configs / "smoothturn.toml"}"\n'
                    '[env.rewards]\nprogress = 15.0\n[ppo]\nnum_learning_epochs = 2\n[train]\nseed = 3\n')
    d = read_config(str(cand))
    assert d["env"]["rewards"] == {**shipped["env"]["rewards"], "progress": 15.0}
    assert d["ppo"] == {**shipped["ppo"], "num_learning_epochs": 2}
    assert d["train"] == {**shipped["train"], "seed": 3}
    assert d["env"]["sampler"] == shipped["env"]["sampler"] and d["task"] == shipped["task"]
    # the shipped candidates are one change each from the config they ran beside (the recipe before the
    # KL target was raised, configs/candidates/smoothturn_kl01.toml, before episodes ended at the last goal)
    kl01 = read_config(str(configs / "candidates" / "smoothturn_kl01.toml"))
    assert kl01 == {**shipped, "ppo": {**shipped["ppo"], "desired_kl": 0.01}}
    before = {**kl01, "env": {**kl01["env"], "end_on_success": False}}
    for name, section, key, value in [("epochs2", "ppo", "num_learning_epochs", 2),
                                      ("minibatch8", "ppo", "num_mini_batches", 8)]:
        c = read_config(str(configs / "candidates" / f"smoothturn_{name}.toml"))
        assert c == {**before, section: {**before[section], key: value}}
    # a relative base is relative to the file, not to the working directory
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "child.toml").write_text('base = "../cand.toml"\n[train]\nnum_envs = 8\n')
    assert read_config(str(tmp_path / "sub" / "child.toml"))["train"] == {**d["train"], "num_envs": 8}
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(UserError, match="includes itself"):
        read_config(str(tmp_path / "a.toml"))
    (tmp_path / "c.toml").write_text('base = "missing.toml"\n')
    with pytest.raises(UserError, match="cannot read"):
        read_config(str(tmp_path / "c.toml"))
    (tmp_path / "d.toml").write_text('ppo = 3\n')
    with pytest.raises(UserError, match="ppo must be a table"):
        read_config(str(tmp_path / "d.toml"))


def test_end_on_success_pays_the_rest_of_the_episode_at_once():
    """With ``end_on_success`` an episode ends at its last goal (a termination, not a time-out) and
    its reward at that step is the plain env's, plus the discounted 'seq' reward the plain env goes
    on paying over the steps that are left."""
    gamma, left = 0.99, 20
    envs = [NavEnv(EnvConfig.for_task("smoothturn", num_envs=4, end_on_success=e, obs_noise=False), gamma=gamma)
            for e in (False, True)]
    for env in envs:  # envs 0 and 1 stand on their last goal with `left` steps to go after this one
        goals = np.repeat(env.state.pose_w[:, None, :], 2, axis=1)
        goals[2:, :, 0] += 3.0  # envs 2 and 3: 3 m away
        env.tracker.reset(np.arange(4), goals)
        env.tracker.k[:] = 1
        env.episode_length_buf[:] = env.max_episode_length - left - 1
    (_, r_plain, d_plain, _), (_, r_end, d_end, ex) = (env.step(torch.zeros(4, 12)) for env in envs)
    assert d_end.tolist() == [True, True, False, False] and not d_plain.any()
    assert not ex["time_outs"].any()
    assert envs[1].tracker.k[:2].tolist() == [0, 0]  # reset with fresh goals
    plain = envs[0]
    plain.episode_length_buf -= 100  # its time-out (which zeroes the episode sums) after the loop
    paid = []
    for _ in range(left):
        before = plain._episode_sums["seq"][:2].copy()
        plain.step(torch.zeros(4, 12))
        paid.append(plain._episode_sums["seq"][:2] - before)
    rest = sum(gamma ** (i + 1) * p for i, p in enumerate(paid))
    np.testing.assert_allclose((r_end - r_plain).numpy()[:2], rest, rtol=1e-5)
    np.testing.assert_allclose((r_end - r_plain).numpy()[2:], 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="seq"):
        NavEnv(EnvConfig.for_task("baseline", num_envs=2, end_on_success=True))
