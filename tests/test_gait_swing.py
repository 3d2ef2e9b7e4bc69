"""The trot scheduler (phases, duty, contact schedule, standing), the swing trajectory and the
friction pyramid of the MPC."""
import copy

import numpy as np
import pytest

from smoothturn.controllers.mpc import GaitConfig, GaitScheduler, SwingConfig, friction_pyramid, raibert_foothold
from smoothturn.controllers.mpc.srb import friction_rows, project_to_cone
from smoothturn.controllers.mpc.swing import swing_point

DT = 0.005


def _trotting(cfg=None, B=1):
    """A trotting scheduler one period after its reset (a leg whose phase is mid-swing at the reset
    stays down until its next swing starts)."""
    cfg = GaitConfig() if cfg is None else cfg
    gait = GaitScheduler(cfg, B)
    gait.reset(0.0, standing=False)
    steps = int(round(cfg.period / DT))
    for n in range(1, steps + 1):
        gait.advance(n * DT)
    return gait


def test_phases_follow_the_clock_and_the_offsets():
    cfg = GaitConfig()
    gait = _trotting(cfg)
    t0 = gait.t_last[0]
    for n in range(1, 200):
        t = t0 + n * DT
        gait.advance(t)
        expected = np.mod(t / cfg.period + np.asarray(cfg.offsets), 1.0)
        np.testing.assert_allclose(np.mod(gait.phase()[0] - expected + 0.5, 1.0) - 0.5, 0.0, atol=1e-9)
        stance = gait.stance()[0]
        clear = np.minimum(np.abs(expected - cfg.duty), np.minimum(expected, 1.0 - expected)) > 1e-6
        np.testing.assert_array_equal(stance[clear], (expected < cfg.duty)[clear])  # stance while φ < duty
        assert stance[0] == stance[3] and stance[1] == stance[2] and stance[0] != stance[1]  # trot pairs


@pytest.mark.parametrize("duty", [0.5, 0.6])
def test_each_leg_stands_for_the_duty_fraction_and_swings_for_the_rest(duty):
    cfg = GaitConfig(period=0.3, duty=duty, offsets=(0.0, 0.5, 0.5, 0.0))
    gait = _trotting(cfg)
    steps = int(round(10 * cfg.period / DT))  # ten cycles
    stance = np.zeros(4)
    t0 = gait.t_last[0]
    for n in range(1, steps + 1):
        gait.advance(t0 + n * DT)
        stance += gait.stance()[0]
    np.testing.assert_allclose(stance / steps, duty, atol=2 * DT / (10 * cfg.period))
    assert gait.swing_duration()[0] == pytest.approx(cfg.swing_time)
    assert gait.stance_duration()[0] == pytest.approx(cfg.stance_time)


def test_horizon_is_the_contact_schedule_the_clock_will_give():
    """``horizon(dt, steps)[k]`` is what ``stance()`` says after advancing the clock by (k + 1) dt, for a
    trot, a stand, and the switch from trot to stand with a swing under way."""
    for standing in (False, True):
        gait = _trotting()
        t0 = gait.t_last[0]
        for n in range(1, 12):  # mid-swing of the first pair, off the grid of phase boundaries
            gait.advance(t0 + n * DT)
        gait.standing[:] = standing
        sched = gait.horizon(0.025, 12)
        t0 = gait.t_last[0]
        ahead = copy.deepcopy(gait)
        for k in range(12):
            for m in range(5 * k + 1, 5 * k + 6):  # the controller's 5-ms steps
                ahead.advance(t0 + DT * m)
            np.testing.assert_array_equal(sched[0, k], ahead.stance()[0], err_msg=f"standing {standing}, k {k}")
    # standing: the swing under way finishes, then every foot stays down
    assert sched[0, -1].all() and not sched[0, 0].all()


def test_a_standing_gait_keeps_every_foot_down_and_the_period_follows_the_speed():
    cfg = GaitConfig()
    gait = GaitScheduler(cfg, 2)
    gait.reset(0.0, standing=True)
    for n in range(1, 200):
        gait.advance(n * DT)
        assert gait.stance().all()
        assert (gait.swing_progress() == 0).all()
    gait.set_speed(np.array([0.0, 5.0]))
    np.testing.assert_allclose(gait.period, [cfg.period, cfg.fast_period])
    gait.set_speed(np.array([cfg.fast_speed / 2]), env_ids=[0])
    assert gait.period[0] == pytest.approx(0.5 * (cfg.period + cfg.fast_period))


def test_swing_trajectory_starts_and_ends_at_the_footholds_at_rest_and_peaks_at_the_apex():
    rng = np.random.default_rng(0)
    p0 = rng.normal(0, 0.2, (5, 3))
    pf = p0 + rng.normal(0, 0.1, (5, 3))
    dur, apex = 0.15, 0.06
    s = np.linspace(0.0, 1.0, 2001)
    pos, vel = swing_point(p0[:, None], pf[:, None], s[None], dur, apex)  # (5, S, 3)
    np.testing.assert_allclose(pos[:, 0], p0, atol=1e-12)
    np.testing.assert_allclose(pos[:, -1], pf, atol=1e-12)
    np.testing.assert_allclose(vel[:, [0, -1]], 0.0, atol=1e-12)
    top = np.maximum(p0[:, 2], pf[:, 2]) + apex
    np.testing.assert_allclose(pos[:, :, 2].max(1), top, atol=1e-9)
    np.testing.assert_allclose(pos[:, 1000, 2], top, atol=1e-12)  # the apex at mid-swing
    np.testing.assert_allclose(pos[:, 1000, :2], 0.5 * (p0 + pf)[:, :2], atol=1e-12)
    # continuous, and the velocity is the time derivative of the position (t = s · duration)
    dt = dur * (s[1] - s[0])
    assert np.abs(np.diff(pos, axis=1)).max() < 2.0 * np.abs(vel).max() * dt
    np.testing.assert_allclose(np.diff(pos, axis=1) / dt, 0.5 * (vel[:, 1:] + vel[:, :-1]), atol=1e-4)
    # clipped outside [0, 1]
    before, _ = swing_point(p0, pf, -0.3, dur, apex)
    np.testing.assert_allclose(before, p0)


def test_foothold_is_under_the_hip_at_rest_and_within_reach():
    cfg = SwingConfig()
    nominal = np.array([0.19, 0.14])
    p = raibert_foothold(nominal, np.array([1.0, 2.0, 0.3]), np.pi / 2, np.zeros(2), np.zeros(2), 0.0, 0.1, 0.15,
                         0.3, cfg, ground_z=0.02)
    np.testing.assert_allclose(p, [1.0 - 0.14, 2.0 + 0.19, 0.02], atol=1e-12)  # the hip point turned by the yaw
    far = raibert_foothold(nominal, np.zeros(3), 0.0, np.array([30.0, 0.0]), np.zeros(2), 0.0, 0.0, 0.15, 0.3, cfg)
    assert np.linalg.norm(far[:2] - nominal) == pytest.approx(cfg.max_reach)


@pytest.mark.parametrize("cone", ["box", "diamond"])
def test_friction_pyramid_rows_accept_the_forces_inside_the_cone_and_reject_those_outside(cone):
    mu, N = 0.55, 3
    C = friction_pyramid(mu, N, cone)
    assert C.shape == (16 * N, 12 * N)
    rng = np.random.default_rng(1)
    f = rng.uniform([-60, -60, -20], [60, 60, 150], (20000, 3))
    tangential = np.abs(f[:, 0]) + np.abs(f[:, 1]) if cone == "diamond" else np.abs(f[:, :2]).max(1)
    inside = tangential <= mu * f[:, 2]
    assert 0.1 < inside.mean() < 0.9
    rows = f @ friction_rows(mu, cone).T  # (n, 4)
    np.testing.assert_array_equal((rows <= 0).all(1), inside)
    # the whole-horizon matrix applies the same rows to every foot and step
    U = f[: 600 * 4 * N].reshape(600, 4 * N * 3)
    per_force = (U @ C.T <= 0).reshape(600, 4 * N, 4).all(-1)
    np.testing.assert_array_equal(per_force, inside[: 600 * 4 * N].reshape(600, 4 * N))
    if cone == "diamond":  # inside MuJoCo's pyramid and inside the circular cone it approximates
        assert (np.hypot(f[inside, 0], f[inside, 1]) <= mu * f[inside, 2] + 1e-12).all()
    projected = project_to_cone(f[f[:, 2] > 0], mu, cone)
    assert (projected @ friction_rows(mu, cone).T <= 1e-9).all()
    np.testing.assert_array_equal(projected[:, 2], f[f[:, 2] > 0, 2])
