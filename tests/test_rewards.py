"""The reward terms of :mod:`smoothturn.rl.rewards`, each on hand-built contexts against hand-computed
values (what the term's docstring promises), and the env's sum of them."""
from types import SimpleNamespace

import numpy as np
import pytest

from smoothturn import go2
from smoothturn.rl import rewards

SEQ = {"lambda_theta": 0.5, "sigma_theta": 0.5, "sigma_g": 1.0}


def _ctx(**kw):
    """A hand-made reward context: a state namespace plus the fields a term reads."""
    st = SimpleNamespace(**kw.pop("state", {}))
    return SimpleNamespace(state=st, **kw)


def test_reward_terms_on_hand_made_states():
    q0 = go2.DEFAULT_JOINT_POS[None]
    assert rewards.torques(_ctx(tau=np.full((1, 12), 2.0)))[0] == pytest.approx(48.0)
    assert rewards.orientation(_ctx(state={"projected_gravity_b": np.array([[0.0, 0.0, -1.0]])}))[0] == 0.0
    assert rewards.orientation(_ctx(state={"projected_gravity_b": np.array([[0.6, 0.0, -0.8]])}))[0] == \
        pytest.approx(0.36)
    # progress: moving straight at the goal at 1.5 m/s → 1.5; away → -1.5; capped at 3; 0 when done
    v = np.array([[1.5, 0, 0], [-1.5, 0, 0], [9.0, 0, 0], [1.5, 0, 0]])
    ctx = _ctx(state={"pose_w": np.zeros((4, 3)), "base_lin_vel_w": v}, goal_w=np.array([[2.0, 0, 0]] * 4),
               tracker=SimpleNamespace(done=np.array([False, False, False, True])))
    np.testing.assert_allclose(rewards.progress(ctx, v_cap=3.0), [1.5, -1.5, 3.0, 0.0])
    # heading progress: turning toward the goal heading at 2 rad/s near the goal → 2; away → -2;
    # farther than 0.5 m → 0 (robot yaw 0.5 rad left of the goal's: turning right reduces it)
    ctx = _ctx(state={"yaw_rate": np.array([-2.0, 2.0, -2.0, 9.0])}, heading_err=np.array([0.5, 0.5, 0.5, -0.5]),
               d_xy=np.array([0.1, 0.1, 0.8, 0.1]))
    np.testing.assert_allclose(rewards.heading_progress(ctx, w_cap=3.0, radius=0.5), [2.0, -2.0, 0.0, 3.0])
    # joint limits: range ±1, soft 0.9 → ±0.9; one joint at 1.1 is 0.2 beyond
    q = np.zeros((1, 12))
    q[0, 3] = 1.1
    ctx = _ctx(state={"joint_pos": q}, joint_range=np.tile([-1.0, 1.0], (12, 1)))
    assert rewards.joint_pos_limits(ctx, soft=0.9)[0] == pytest.approx(0.2)
    contact = np.array([[False] * 4, [True, False, False, False]])
    assert rewards.no_contact(_ctx(state={"foot_contact": contact})).tolist() == [1.0, 0.0]
    ctx = _ctx(state={"planar_speed": np.array([0.05, 0.05, 1.0]), "yaw_rate": np.zeros(3)},
               d_xy=np.array([3.0, 1.0, 3.0]))
    assert rewards.stall(ctx, speed=0.1, yaw_rate=0.1, distance=2.0).tolist() == [1, 0, 0]
    near = _ctx(state={"joint_pos": q0 + 0.1}, d_xy=np.array([0.1]), heading_err=np.array([-0.1]))
    far = _ctx(state={"joint_pos": q0 + 0.1}, d_xy=np.array([1.0]), heading_err=np.array([0.1]))
    assert rewards.stand(near, radius=0.25, yaw=0.5)[0] == pytest.approx(1.2)
    assert rewards.stand(far, radius=0.25, yaw=0.5)[0] == 0.0
    # ABS's forms as parameters: stand toward default + bias in the last gate_s seconds only
    q = q0 + np.tile([0.0, 0.2, -0.3], 4)
    at_goal = dict(d_xy=np.array([0.1, 0.1]), heading_err=np.array([3.0, 3.0]))
    ctx = _ctx(state={"joint_pos": np.vstack([q, q0])}, t_left=np.array([0.5, 0.5]), **at_goal)
    np.testing.assert_allclose(rewards.stand(ctx, radius=0.5, yaw=4.0, gate_s=1.0, bias=(0.0, 0.2, -0.3)),
                               [0.0, 4 * (0.2 + 0.3)])  # at the biased pose 0; at q0 four legs × (0.2 + 0.3)
    ctx.t_left = np.array([2.0, 2.0])
    np.testing.assert_allclose(rewards.stand(ctx, radius=0.5, yaw=4.0, gate_s=1.0, bias=(0.0, 0.2, -0.3)), [0, 0])
    # stall only while facing away when facing_cos is given; termination 5x near the goal at the end
    pose = np.array([[0.0, 0, 0], [0.0, 0, np.pi]])
    ctx = _ctx(state={"planar_speed": np.zeros(2), "yaw_rate": np.zeros(2), "pose_w": pose},
               goal_w=np.array([[3.0, 0, 0]] * 2), d_xy=np.array([3.0, 3.0]))
    assert rewards.stall(ctx, speed=0.1, yaw_rate=0.1, distance=2.0, facing_cos=-0.25).tolist() == [0, 1]
    ctx = _ctx(fallen=np.array([True, True, False]), t_left=np.array([0.5, 3.0, 0.5]), d_xy=np.array([0.2, 0.2, 0.2]))
    assert rewards.termination(ctx, near_goal_extra=4.0, gate_s=1.0, radius=0.5).tolist() == [5.0, 1.0, 0.0]
    # agility: 4.5 m/s forward toward a far goal → 1; inside 0.5 m → 1; facing away → 0
    vb = np.array([[4.5, 0, 0], [0.0, 0, 0], [4.5, 0, 0]])
    pose = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.0, 0, np.pi]])
    goal = np.array([[3.0, 0, 0], [0.2, 0, 0], [3.0, 0, 0]])
    ctx = _ctx(state={"pose_w": pose, "base_lin_vel_b": vb}, goal_w=goal, d_xy=np.array([3.0, 0.2, 3.0]))
    np.testing.assert_allclose(rewards.agility(ctx, v_max=4.5, heading_tol=1.0, radius=0.5), [1, 1, 0])


def test_seq_is_the_papers_sequential_reward():
    # (k + ρ(e)) / N with e = d + λ ρ_σθ(d) |Δθ|, ρ_σ(x) = 1 / (1 + (x/σ)²); 1 once every goal is reached
    tracker = SimpleNamespace(k=np.array([0, 0, 1, 2]), num_goals=np.array([2, 2, 2, 2]))
    ctx = _ctx(tracker=tracker, d_xy=np.array([1.0, 0.0, 0.0, 5.0]), heading_err=np.array([0.0, -1.0, 0.0, 2.0]))
    # e = 1 → ρ = 0.5 → 0.25; e = 0.5 · 1 · 1 = 0.5 → ρ = 0.8 → 0.4; k = 1 at the goal → 1; done → 1
    np.testing.assert_allclose(rewards.seq(ctx, **SEQ), [0.25, 0.4, 1.0, 1.0])
    # closer is better, and so is a smaller heading error near the goal
    d = np.linspace(0.0, 3.0, 7)
    r = rewards.seq(_ctx(tracker=SimpleNamespace(k=np.zeros(7, int), num_goals=np.full(7, 2)), d_xy=d,
                         heading_err=np.full(7, 0.5)), **SEQ)
    assert (np.diff(r) < 0).all()


def test_goal_position_and_heading_are_abs_time_gated_kernels():
    # ρ_σ(d) / gate_s in the episode's last gate_s seconds, 0 before
    ctx = _ctx(d_xy=np.array([2.0, 2.0, 0.0]), t_left=np.array([1.0, 3.0, 1.9]))
    np.testing.assert_allclose(rewards.goal_position(ctx, sigma=2.0, gate_s=2.0), [0.25, 0.0, 0.5])
    # heading: ρ_σ(|Δθ|) / gate_s, only within `within` metres of the goal
    ctx = _ctx(heading_err=np.array([-1.0, -1.0, 1.0, 0.0]), d_xy=np.array([1.0, 3.0, 1.0, 1.0]),
               t_left=np.array([1.0, 1.0, 5.0, 1.0]))
    np.testing.assert_allclose(rewards.goal_heading(ctx, sigma=1.0, gate_s=2.0, within=2.0), [0.25, 0.0, 0.0, 0.5])


def test_smoothness_terms_are_sums_of_squares():
    ones = np.ones((1, 12))
    assert rewards.joint_vel(_ctx(state={"joint_vel": 2 * ones}))[0] == pytest.approx(12 * 4.0)
    # finite-difference acceleration over one control step: (1 rad/s / 0.02 s)² per joint
    ctx = _ctx(state={"joint_vel": ones}, last_dq=np.zeros((1, 12)), dt=0.02)
    assert rewards.joint_acc(ctx)[0] == pytest.approx(12 * 50.0 ** 2)
    ctx = _ctx(actions=0.5 * ones, last_actions=np.zeros((1, 12)))
    assert rewards.action_rate(ctx)[0] == pytest.approx(12 * 0.25)
    assert rewards.action_rate(_ctx(actions=ones, last_actions=ones))[0] == 0.0
    assert rewards.lin_vel_z(_ctx(state={"base_lin_vel_b": np.array([[5.0, 5.0, 0.3]])}))[0] == pytest.approx(0.09)
    assert rewards.ang_vel_xy(_ctx(state={"base_ang_vel_b": np.array([[1.0, 2.0, 5.0]])}))[0] == pytest.approx(5.0)


def test_velocity_and_torque_limit_terms_count_what_is_beyond_the_soft_limit():
    at_limit = go2.VELOCITY_LIMIT[None]
    # at the hard limit each joint is (1 − soft) × limit beyond the soft one, either sign
    want = 0.1 * go2.VELOCITY_LIMIT.sum()
    for dq in (at_limit, -at_limit):
        assert rewards.joint_vel_limits(_ctx(state={"joint_vel": dq}), soft=0.9)[0] == pytest.approx(want)
    assert rewards.joint_vel_limits(_ctx(state={"joint_vel": 0.89 * at_limit}), soft=0.9)[0] == 0.0
    tau = -go2.TORQUE_LIMIT[None]
    assert rewards.torque_limits(_ctx(tau=tau), soft=0.85)[0] == pytest.approx(0.15 * go2.TORQUE_LIMIT.sum())
    assert rewards.torque_limits(_ctx(tau=0.8 * tau), soft=0.85)[0] == 0.0


def test_no_contact_waits_after_s_and_termination_without_extra_is_the_fall():
    air = np.zeros((3, 4), dtype=bool)
    ctx = _ctx(state={"foot_contact": air}, t_elapsed=np.array([0.3, 0.6, 2.0]))
    assert rewards.no_contact(ctx, after_s=0.5).tolist() == [0.0, 1.0, 1.0]
    ctx = _ctx(fallen=np.array([True, False]), t_left=np.array([0.5, 0.5]), d_xy=np.array([0.1, 0.1]))
    assert rewards.termination(ctx).tolist() == [1.0, 0.0]


def test_every_shipped_term_is_a_documented_function_of_the_context():
    """Each term of both reward sets is a function with a docstring that maps a context to (B,) values."""
    for terms in (rewards.SMOOTHTURN_REWARDS, rewards.BASELINE_REWARDS):
        for name, term in terms.items():
            assert callable(term.func) and term.func.__doc__, name
            assert rewards.RewardTerm(term.to_dict()["func"], term.weight).func is term.func
    # a config naming a term in the env module (the shipped runs' config.json) gets the same function
    assert rewards.RewardTerm("smoothturn.rl.env:seq", 1.0).func is rewards.seq
