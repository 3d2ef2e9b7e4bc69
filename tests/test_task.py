"""Tests for smoothturn.task: reach conditions, tracker, lookahead, rewards, sampler, curriculum."""
import math

import numpy as np
import pytest

from smoothturn.task import (
    PAPER_THRESHOLDS,
    TRAIN_THRESHOLDS,
    Curriculum,
    CurriculumConfig,
    GoalSampler,
    GoalTracker,
    SamplerConfig,
    SeqRewardConfig,
    Thresholds,
    base_frame_goals,
    goal_reached,
    kernel,
    pose_error,
    sequential_goal_reward,
    sequential_reward,
    sequential_reward_switch_jump,
    single_goal_tracking,
    wrap_to_pi,
)

TH = Thresholds.from_deg(0.2, 30, 0.5, 60)


def _reach(pose, goal, v=0.0, w=0.0, th=TH):
    return bool(goal_reached(np.array([pose], float), np.array([goal], float), np.array([v]), np.array([w]), th)[0])


# ----------------------------------------------------------------------------- wrap / thresholds

def test_wrap_to_pi_range_and_pi_maps_to_plus_pi():
    a = np.linspace(-10, 10, 101)
    w = wrap_to_pi(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert wrap_to_pi(np.pi) == pytest.approx(np.pi)
    assert wrap_to_pi(-np.pi) == pytest.approx(np.pi)
    assert wrap_to_pi(3 * np.pi) == pytest.approx(np.pi)


def test_thresholds_parse_label_and_errors():
    th = Thresholds.parse("0.2, 30, 0.5, 60")
    assert th.yaw == pytest.approx(math.pi / 6) and th.yaw_stop == pytest.approx(math.pi / 3)
    assert th.label() == "(0.2, 30°)(0.5, 60°)"
    inf = Thresholds.parse("inf,inf,0.5,inf")
    assert inf.xy == math.inf and inf.yaw == math.inf and inf.yaw_stop == math.inf
    for bad in ("0.2,30,0.5", "a,30,0.5,60", "0.2,30,0.5,60,1", "-1,30,0.5,60", ""):
        with pytest.raises(ValueError, match="XY,YAW_DEG,XY_STOP,YAW_STOP_DEG"):
            Thresholds.parse(bad)


def test_paper_thresholds_in_table_order():
    labels = [t.label() for t in PAPER_THRESHOLDS]
    assert labels == ["(0.5, 60°)(0.5, 60°)", "(0.1, 5°)(0.5, 60°)",
                      "(0.2, 30°)(0.2, 30°)", "(0.2, 30°)(0.5, 60°)"]
    assert TRAIN_THRESHOLDS.label() == "(0.1, 5°)(0.1, 5°)"
    assert all(t.v_stop == 0.1 and t.w_stop == 0.1 for t in PAPER_THRESHOLDS)


# ----------------------------------------------------------------------------- reach conditions

def test_direct_switch_boundaries_are_strict():
    eps = 1e-9
    fast = dict(v=2.0, w=2.0)  # stop switch disabled by speed
    assert _reach([0.2 - eps, 0, 0], [0, 0, 0], **fast)
    assert not _reach([0.2, 0, 0], [0, 0, 0], **fast)          # d == eps_xy is not reached
    yaw = math.pi / 6
    assert _reach([0, 0, yaw - eps], [0, 0, 0], **fast)
    assert not _reach([0, 0, yaw + eps], [0, 0, 0], **fast)


def test_stop_switch_needs_both_speeds_below_limits():
    pose, goal = [0.45, 0, math.radians(55)], [0, 0, 0]      # outside direct, inside stop thresholds
    assert _reach(pose, goal, v=0.099, w=0.099)
    assert _reach(pose, goal, v=0.05, w=-0.099)              # |yaw rate| is gated
    assert not _reach(pose, goal, v=0.1, w=0.0)              # strict v < 0.1
    assert not _reach(pose, goal, v=0.0, w=0.1)
    assert not _reach(pose, goal, v=0.0, w=-0.2)
    assert not _reach([0.5, 0, 0], goal)                      # d == eps+_xy
    assert not _reach([0, 0, math.radians(60) + 1e-9], goal)


def test_heading_error_wraps_at_pi():
    pose, goal = [0, 0, math.radians(179)], [0, 0, math.radians(-179)]   # 2 degrees apart
    th = Thresholds.from_deg(0.1, 3, 0.1, 3)
    assert _reach(pose, goal, v=1.0, w=1.0, th=th)
    assert not _reach(pose, goal, v=1.0, w=1.0, th=Thresholds.from_deg(0.1, 1.9, 0.1, 1.9))


def test_infinite_thresholds():
    far = [100.0, -50.0, 3.0]
    assert _reach(far, [0, 0, 0], v=9, w=9, th=Thresholds(math.inf, math.inf, 0.0, 0.0))
    # position-only reaching: infinite yaw threshold
    th = Thresholds(0.2, math.inf, 0.2, math.inf)
    assert _reach([0.1, 0, math.pi], [0, 0, 0], v=9, w=9, th=th)
    assert not _reach([0.3, 0, 0], [0, 0, 0], v=9, w=9, th=th)


def test_goal_reached_is_batched():
    pose = np.array([[0, 0, 0], [1, 0, 0], [0.3, 0, 0]], float)
    goal = np.zeros((3, 3))
    out = goal_reached(pose, goal, np.array([1.0, 0.0, 0.0]), np.zeros(3), TH)
    assert out.dtype == bool and out.tolist() == [True, False, True]


# ----------------------------------------------------------------------------- base frame / lookahead

def test_base_frame_matches_rotation_matrix():
    rng = np.random.default_rng(0)
    pose = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi], size=(6, 3))
    goals = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi], size=(6, 4, 3))
    out = base_frame_goals(pose, goals)
    for b in range(6):
        c, s = math.cos(pose[b, 2]), math.sin(pose[b, 2])
        r_wb = np.array([[c, -s], [s, c]])                   # base -> world
        for j in range(4):
            d_b = r_wb.T @ (goals[b, j, :2] - pose[b, :2])
            np.testing.assert_allclose(out[b, j, :2], d_b, atol=1e-12)
            dth = (goals[b, j, 2] - pose[b, 2] + math.pi) % (2 * math.pi) - math.pi
            assert math.cos(out[b, j, 2] - dth) == pytest.approx(1.0)
            assert -math.pi < out[b, j, 2] <= math.pi


def test_base_frame_simple_case():
    out = base_frame_goals(np.array([[1.0, 1.0, math.pi / 2]]), np.array([[[1.0, 3.0, math.pi]]]))
    np.testing.assert_allclose(out[0, 0], [2.0, 0.0, math.pi / 2], atol=1e-12)


def _tracker(n_look=3):
    tr = GoalTracker(2, 4, TH, n_lookahead=n_look)
    g0 = np.array([[1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    g1 = np.array([[0, 1, 0], [0, 2, 0]], float)
    tr.reset([0, 1], [g0, g1])
    return tr, g0, g1


def test_tracker_advances_once_per_call_and_stops_when_done():
    tr, g0, g1 = _tracker()
    assert tr.num_goals.tolist() == [3, 2] and tr.k.tolist() == [0, 0]
    # standing on g1 of env 0 and far from env 1's goal
    pose = np.array([[1, 0, 0], [5, 5, 0]], float)
    zero = np.zeros(2)
    assert tr.update(pose, zero, zero).tolist() == [True, False]
    assert tr.update(pose, zero, zero).tolist() == [False, False]     # g2 is 1 m away
    np.testing.assert_allclose(tr.current_goal_w()[0], g0[1])
    # sit on env 1's goals one by one
    for goal in g1:
        tr.update(np.array([[9, 9, 0], goal]), zero, zero)
    assert tr.done.tolist() == [False, True]
    np.testing.assert_allclose(tr.current_goal_w()[1], g1[-1])          # last goal once done
    assert not tr.update(np.array([[9, 9, 0], g1[-1]]), zero, zero)[1]   # no-op when done
    assert tr.k[1] == 2


def test_lookahead_repeats_last_goal():
    tr, g0, g1 = _tracker(n_look=3)
    ident = np.zeros((2, 3))                                           # robot at origin, yaw 0
    la = tr.lookahead(ident)
    assert la.shape == (2, 3, 3)
    np.testing.assert_allclose(la[0], g0)                              # g1, g2, g3
    np.testing.assert_allclose(la[1], [g1[0], g1[1], g1[1]])           # g1, g2, g2
    tr.k[:] = [2, 1]
    la = tr.lookahead(ident)
    np.testing.assert_allclose(la[0], [g0[2]] * 3)
    np.testing.assert_allclose(la[1], [g1[1]] * 3)
    tr.k[:] = [3, 2]                                                   # done: still the last goal
    np.testing.assert_allclose(tr.lookahead(ident)[0], [g0[2]] * 3)


def test_lookahead_in_rotated_frame():
    tr, g0, _ = _tracker(n_look=2)
    pose = np.array([[1.0, 0.0, math.pi / 2], [0, 0, 0]])
    la = tr.lookahead(pose)
    # goals (1,0), (2,0) seen from (1,0) facing +y: dead ahead is +y, so +x world is -y base
    np.testing.assert_allclose(la[0, :, :2], [[0, 0], [0, -1]], atol=1e-12)
    np.testing.assert_allclose(la[0, :, 2], [-math.pi / 2] * 2)


def test_reset_validates_lengths():
    tr = GoalTracker(1, 2, TH)
    with pytest.raises(ValueError):
        tr.reset([0], [np.zeros((3, 3))])
    with pytest.raises(ValueError):
        tr.reset([0], [np.zeros((0, 3))])


# ----------------------------------------------------------------------------- rewards

def test_kernel_and_pose_error():
    assert kernel(0.0, 0.5) == 1.0 and kernel(0.5, 0.5) == pytest.approx(0.5)
    # heading term is down-weighted far from the goal
    near = pose_error(0.0, 1.0, 0.5, 0.5)
    far = pose_error(10.0, 1.0, 0.5, 0.5) - 10.0
    assert near == pytest.approx(0.5) and 0 < far < 0.01


def test_sequential_reward_bounded_and_one_after_last_goal():
    rng = np.random.default_rng(1)
    n = rng.integers(1, 6, size=500)
    k = rng.integers(0, 7, size=500)
    k = np.minimum(k, n)
    e = rng.exponential(2.0, size=500)
    r = sequential_reward(k, n, e, 1.0)
    assert np.all(r > 0) and np.all(r <= 1)
    assert np.all(r[k == n] == 1.0)
    assert np.all(r[k < n] < 1.0)
    # monotone in k: reaching one more goal always pays more than any progress on the current one
    m = k < n
    more = sequential_reward(k[m] + 1, n[m], 1e6, 1.0)
    assert np.all(more > sequential_reward(k[m], n[m], e[m], 1.0) - 1e-12)


def test_sequential_reward_jump_at_switch_exact_and_bounded():
    sigma, lam, n = 1.0, 0.5, 3
    th = TRAIN_THRESHOLDS
    eps_e = th.xy + lam * th.yaw
    rng = np.random.default_rng(2)
    for spacing in (0.5, 1.5, 3.0, 4.5):
        # goal just reached (inside thresholds) and the next goal `spacing` metres further
        d_old = rng.uniform(0, th.xy, 200)
        e_old = pose_error(d_old, rng.uniform(0, th.yaw, 200), lam, 0.5)
        ang = rng.uniform(-np.pi, np.pi, 200)
        d_new = np.hypot(spacing - d_old * np.cos(ang), d_old * np.sin(ang))
        e_new = pose_error(d_new, rng.uniform(0, np.pi, 200), lam, 0.5)
        k = rng.integers(0, n - 1, 200)                         # intermediate switches
        jump = sequential_reward(k + 1, n, e_new, sigma) - sequential_reward(k, n, e_old, sigma)
        np.testing.assert_allclose(jump, sequential_reward_switch_jump(e_old, e_new, n, sigma), atol=1e-12)
        bound = (eps_e**2 / (sigma**2 + eps_e**2) + kernel(max(spacing - th.xy, 0.0), sigma)) / n
        assert np.all(jump >= 0) and np.all(jump <= bound + 1e-12) and np.all(jump < 2 / n)
    # far next goal: near-continuous
    assert sequential_reward_switch_jump(0.01, 20.0, n, sigma) < 1e-2 / n
    # final switch reaches exactly 1
    assert sequential_reward(n, n, 5.0, sigma) == 1.0


def test_sequential_goal_reward_uses_current_goal():
    tr, g0, g1 = _tracker()
    cfg = SeqRewardConfig()
    pose = np.array([[1, 0, 0], [0, 0, 0]], float)
    r = sequential_goal_reward(tr, pose, cfg)
    assert r[0] == pytest.approx(1 / 3)                           # on g1, k=0: (0 + 1)/3
    assert r[1] == pytest.approx(kernel(1.0, cfg.sigma_g) / 2)
    tr.k[:] = [3, 2]
    np.testing.assert_array_equal(sequential_goal_reward(tr, pose, cfg), [1.0, 1.0])


def test_single_goal_tracking_time_gate():
    r = single_goal_tracking(np.array([0.0, 0.0, 1.0]), 1.0, np.array([3.0, 0.5, 0.5]), 1.0)
    np.testing.assert_allclose(r, [0.0, 1.0, 0.5])
    assert single_goal_tracking(0.0, 1.0, 1.0, 1.0) == 0.0          # paper: strictly t > T - T_r


# ----------------------------------------------------------------------------- sampler

def test_sampler_ranges_at_extremes():
    s = GoalSampler(SamplerConfig())
    np.testing.assert_allclose(s.ranges(0.0), (0.0, 0.0, 1.5, 2.0))
    np.testing.assert_allclose(s.ranges(1.0), (-np.pi, np.pi, 0.0, 4.5))
    np.testing.assert_allclose(s.ranges(0.5), (-np.pi / 2, np.pi / 2, 0.75, 3.25))


def _relative(goals, start):
    """Recover (dtheta, l) of each goal from its reference pose."""
    refs = np.concatenate([start[:, None], goals[:, :-1]], axis=1)
    dth = wrap_to_pi(goals[..., 2] - refs[..., 2])
    off = goals[..., :2] - refs[..., :2] - 0.5 * np.stack([np.cos(refs[..., 2]), np.sin(refs[..., 2])], -1)
    ell = np.einsum("bnk,bnk->bn", off, np.stack([np.cos(goals[..., 2]), np.sin(goals[..., 2])], -1))
    np.testing.assert_allclose(np.linalg.norm(off, axis=-1), np.abs(ell), atol=1e-9)  # off is along h(theta_g)
    return dth, ell


@pytest.mark.parametrize("c", [0.0, 1.0, 0.3])
def test_sampler_within_ranges_and_relative_geometry(c):
    s = GoalSampler()
    rng = np.random.default_rng(3)
    start = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi], size=(64, 3))
    goals = s.sample(rng, start, 4, c)
    assert goals.shape == (64, 4, 3)
    t_lo, t_hi, l_lo, l_hi = s.ranges(c)
    dth, ell = _relative(goals, start)
    assert np.all(dth >= t_lo - 1e-9) and np.all(dth <= t_hi + 1e-9)
    assert np.all(ell >= l_lo - 1e-9) and np.all(ell <= l_hi + 1e-9)
    if c == 0.0:
        np.testing.assert_allclose(dth, 0.0, atol=1e-12)
        np.testing.assert_allclose(goals[..., 2], np.broadcast_to(start[:, None, 2], (64, 4)), atol=1e-12)


def test_sampler_per_env_progress():
    s = GoalSampler()
    rng = np.random.default_rng(4)
    c = np.array([0.0, 1.0] * 16)
    goals = s.sample(rng, np.zeros((32, 3)), 3, c)
    dth, ell = _relative(goals, np.zeros((32, 3)))
    np.testing.assert_allclose(dth[c == 0], 0.0, atol=1e-12)
    assert np.all((ell[c == 0] >= 1.5 - 1e-9) & (ell[c == 0] <= 2.0 + 1e-9))
    assert np.abs(dth[c == 1]).max() > 0.5


def test_sampler_options_off_keep_the_papers_stream():
    """With the options at their defaults the sampler draws exactly what it drew before they existed:
    turns then lengths, one uniform each per goal (the reference below builds that by hand)."""
    rng = np.random.default_rng(7)
    start = np.zeros((8, 3))
    goals = GoalSampler().sample(rng, start, 3, c=1.0)
    ref_rng = np.random.default_rng(7)
    turns = ref_rng.uniform(-np.pi, np.pi, size=(8, 3))
    lengths = ref_rng.uniform(0.0, 4.5, size=(8, 3))
    dth, ell = _relative(goals, start)
    np.testing.assert_allclose(dth, wrap_to_pi(turns), atol=1e-9)
    np.testing.assert_allclose(ell, lengths, atol=1e-9)


def test_sampler_reversal_option():
    cfg = SamplerConfig(reversal_prob=1.0)
    rng = np.random.default_rng(8)
    goals = GoalSampler(cfg).sample(rng, np.zeros((256, 3)), 3, c=1.0)
    dth, ell = _relative(goals, np.zeros((256, 3)))
    assert np.all(np.abs(dth) >= cfg.reversal_turn_min - 1e-9)
    assert np.all((ell >= -1e-9) & (ell <= cfg.reversal_length_max + 1e-9))
    assert (dth > 0).mean() > 0.3 and (dth < 0).mean() > 0.3          # both sides
    # scaled by the curriculum: none at c = 0 (the easy ranges: straight on, 1.5-2 m)
    dth0, ell0 = _relative(GoalSampler(cfg).sample(rng, np.zeros((64, 3)), 2, c=0.0), np.zeros((64, 3)))
    np.testing.assert_allclose(dth0, 0.0, atol=1e-12)
    assert np.all(ell0 >= 1.5 - 1e-9)
    # a fraction: about reversal_prob of the goals at c = 1
    half = GoalSampler(SamplerConfig(reversal_prob=0.5)).sample(rng, np.zeros((2000, 3)), 1, c=1.0)
    d_half, l_half = _relative(half, np.zeros((2000, 3)))
    share = ((np.abs(d_half) >= 5 * np.pi / 6) & (l_half <= 1.0)).mean()
    expected = 0.5 + 0.5 * (1 / 6) * (1.0 / 4.5)                       # the paper's draws land there too
    assert abs(share - expected) < 0.04


@pytest.mark.parametrize("bad", [{"reversal_prob": 1.5}, {"free_yaw_prob": -0.1}, {"reversal_turn_min": 4.0},
                                 {"reversal_length_max": -1.0}])
def test_sampler_options_reject_bad_values(bad):
    with pytest.raises(ValueError, match="SamplerConfig"):
        SamplerConfig(**bad)


def test_sampler_free_yaw_option():
    """Goals are placed along their legs as usual; their headings are drawn freely; the next goal is
    placed from the drawn heading."""
    rng = np.random.default_rng(9)
    start = np.zeros((512, 3))
    goals = GoalSampler(SamplerConfig(free_yaw_prob=1.0)).sample(rng, start, 2, c=1.0)
    ref_rng = np.random.default_rng(9)
    turns = ref_rng.uniform(-np.pi, np.pi, size=(512, 2))
    lengths = ref_rng.uniform(0.0, 4.5, size=(512, 2))
    leg0 = wrap_to_pi(turns[:, 0])
    p0 = np.stack([0.5 + lengths[:, 0] * np.cos(leg0), lengths[:, 0] * np.sin(leg0)], -1)
    np.testing.assert_allclose(goals[:, 0, :2], p0, atol=1e-9)
    off = wrap_to_pi(goals[:, 0, 2] - leg0)
    assert np.abs(off).max() > 2.5 and np.abs(off).mean() > 1.0       # headings no longer along the leg
    leg1 = goals[:, 0, 2] + turns[:, 1]
    h0 = np.stack([np.cos(goals[:, 0, 2]), np.sin(goals[:, 0, 2])], -1)
    p1 = goals[:, 0, :2] + 0.5 * h0 + lengths[:, 1, None] * np.stack([np.cos(leg1), np.sin(leg1)], -1)
    np.testing.assert_allclose(goals[:, 1, :2], p1, atol=1e-9)


# ----------------------------------------------------------------------------- curriculum

def test_curriculum_rises_falls_and_clamps():
    cur = Curriculum(CurriculumConfig(window=100, step=0.25, min_samples=10))
    assert cur.c == 0.0
    cur.record(5, 0)
    assert cur.update() == 0.0                                   # too few samples
    for expected in (0.25, 0.5, 0.75, 1.0, 1.0):
        cur.record(45, 5)                                        # 90% success
        assert cur.update() == pytest.approx(expected)
        assert cur.num_samples == 0 or expected == 1.0           # cleared after a move
    cur.record(50, 50)                                           # 50%: stays
    assert cur.update() == 1.0 and cur.num_samples == 100
    for expected in (0.75, 0.5, 0.25, 0.0, 0.0):
        cur.record(1, 99)                                        # rate < 20% (window holds the last 100)
        assert cur.update() == pytest.approx(expected)
    assert 0.0 <= cur.c <= 1.0


def test_curriculum_ring_buffer_keeps_most_recent():
    cur = Curriculum(CurriculumConfig(window=10, min_samples=1))
    cur.record(0, 10)
    cur.record(7, 0)
    assert cur.num_samples == 10 and cur.success_rate == pytest.approx(0.7)
    cur.record(100, 0)
    assert cur.success_rate == 1.0


def test_curriculum_state_roundtrip():
    cfg = CurriculumConfig(window=20, min_samples=5)
    a = Curriculum(cfg, c0=0.4)
    a.record(3, 4)
    b = Curriculum(cfg)
    b.load_state_dict(a.state_dict())
    assert b.c == 0.4 and b.success_rate == a.success_rate and b.num_samples == 7
    a.record(9, 0), b.record(9, 0)
    assert a.update() == b.update()
    with pytest.raises(ValueError):
        Curriculum(CurriculumConfig(window=5)).load_state_dict(a.state_dict())


def test_thresholds_file_form_round_trips_with_infinity():
    th = Thresholds(0.2, math.pi / 6, math.inf, math.pi / 3)
    d = th.to_json()
    assert d == {"xy": 0.2, "yaw_deg": 30.0, "xy_stop": "inf", "yaw_stop_deg": 60.0}
    back = Thresholds.from_json(d)
    assert back.xy == 0.2 and math.isinf(back.xy_stop) and back.yaw == pytest.approx(math.pi / 6)
    assert Thresholds.from_any("0.2,30,inf,60") == back == Thresholds.from_any(back)
    with pytest.raises(ValueError, match="expected keys"):
        Thresholds.from_json({"xy": 0.2})
