"""The MPC's robustness switches (controllers/mpc/robust.py): delay prediction, the disturbance observer
in the QP's dynamics and its estimate of an added mass, torque-aware force bounds, the friction-aware cone."""
from dataclasses import replace

import numpy as np
import pytest
from test_mpc import goal_commands, random_problems, standing_problem

from smoothturn import go2
from smoothturn.controllers.mpc import BatchedConvexMPC, MPCController, MPCControllerConfig, condense_batch
from smoothturn.controllers.mpc.robust import (
    DisturbanceObserver,
    LatencyEstimator,
    MassEstimator,
    RobustConfig,
    SlipDetector,
    StrengthEstimator,
    predict_state,
    torque_rows,
)
from smoothturn.controllers.mpc.srb import GRAVITY
from smoothturn.sim import Randomization, SimConfig, Simulation


@pytest.fixture(scope="module")
def ctrl():
    return MPCController()


def _state(seed=0):
    sim = Simulation(1, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=seed)
    return sim, sim.reset()


def test_delay_prediction_moves_the_clock_and_the_joints_on():
    """20 ms ahead: the clock + L, the joints + q̇ L (hand-integrated), the trunk as measured."""
    _, st = _state()
    st = replace(st, base_lin_vel_w=np.array([[1.5, -0.4, 0.1]]), base_ang_vel_b=np.array([[0.5, -1.0, 3.0]]),
                 joint_vel=np.linspace(-8, 8, 12)[None])
    L = 0.02
    p = predict_state(st, L)
    np.testing.assert_allclose(p.joint_pos, st.joint_pos + st.joint_vel * L, atol=1e-12)
    np.testing.assert_allclose(p.time, st.time + L)
    for name in ("base_pos_w", "base_quat_w", "base_lin_vel_w", "base_ang_vel_b", "joint_vel", "foot_contact"):
        np.testing.assert_array_equal(getattr(p, name), getattr(st, name))


def test_delay_compensation_advances_the_schedule():
    """With ``latency_s`` the gait clock and the MPC's solve time run ``latency_s`` ahead of the state read."""
    _, st = _state()
    c = MPCController(MPCControllerConfig(robust=RobustConfig(latency_s=0.02)))
    c.reset(None, goal_commands((0.0, 0.0, 0.0)), st)
    c.act(st, goal_commands((0.0, 0.0, 0.0)))
    np.testing.assert_allclose(c.gait.t_last, st.time + 0.02)
    np.testing.assert_allclose(c.t_solve, st.time + 0.02)


def test_disturbance_enters_the_dynamics_as_a_constant_acceleration(ctrl):
    """``disturbance`` changes g, not H, equally in the numpy condensing and the CasADi definition, and a
    standing QP told of a downward 2 m/s² pushes that much harder: Σ f_z = m (g + 2)."""
    mpc = ctrl.mpc
    rng = np.random.default_rng(5)
    x0, xref, r, yaw, _ = random_problems(rng, 3, mpc.cfg.horizon)
    d = rng.normal(0, 2.0, (3, 6))
    H0, g0 = condense_batch(mpc.mass, mpc.inertia_b, mpc.cfg, x0, xref, r, yaw, mpc.q, mpc.cfg.alpha)
    H, g = condense_batch(mpc.mass, mpc.inertia_b, mpc.cfg, x0, xref, r, yaw, mpc.q, mpc.cfg.alpha, d)
    np.testing.assert_array_equal(H, H0)
    assert np.abs(g - g0).max() > 1.0
    casadi = BatchedConvexMPC(mpc.mass, mpc.inertia_b, replace(mpc.cfg, qp_builder="casadi"))
    _, _, gc = casadi.matrices(x0, xref, r, yaw, d)
    np.testing.assert_allclose(g, gc, rtol=1e-10, atol=1e-12 * np.abs(gc).max())
    solver = BatchedConvexMPC(mpc.mass, mpc.inertia_b, mpc.cfg)
    x0, xref, r, yaw = standing_problem(mpc.cfg.horizon)
    contacts = np.ones((1, mpc.cfg.horizon, 4), bool)
    dist = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, -2.0]])
    forces, ok = solver.solve(x0[None], xref[None], r[None], yaw[None], contacts, disturbance=dist)
    assert ok[0]
    np.testing.assert_allclose(forces[0, 0, :, 2].sum(), mpc.mass * (GRAVITY + 2.0), rtol=0.01)


def test_torque_bounds_hold_in_the_qp(ctrl):
    """Random demanding QPs with the stand pose's leg Jacobians and half-strength motors: every stance force
    maps to joint torques |J_legᵀ f| ≤ 0.5 τ_max, the fallback's too (without the rows they go past it)."""
    N = ctrl.cfg.mpc.horizon
    _, st = _state()
    kin = ctrl.kin.compute(st.base_pos_w, st.base_quat_w, st.base_lin_vel_b, st.base_ang_vel_b, st.joint_pos,
                           st.joint_vel)
    rng = np.random.default_rng(1)
    x0, xref, r, yaw, contacts = random_problems(rng, 12, N)
    xref[:, 9:11] *= 3.0  # hard accelerations: large forces
    J = np.repeat(kin.jac_w, 12, axis=0)  # (12, 4, 3, 3)
    solver = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, ctrl.cfg.mpc)
    solver.resize(12)
    free, _ = solver.solve(x0, xref, r, yaw, contacts)
    solver.reset()
    forces, ok = solver.solve(x0, xref, r, yaw, contacts, torque=torque_rows(J, 0.5))
    limit = 0.5 * go2.TORQUE_LIMIT.reshape(4, 3)

    def tau(f):  # |J_legᵀ f| per env, step, leg, joint
        return np.abs((np.swapaxes(J, -1, -2)[:, None] @ f[..., None])[..., 0])

    assert (tau(free) > limit * 1.05).any()  # the bound binds
    assert ok.mean() >= 0.75, solver.last_status
    assert (tau(forces) <= limit + 0.05).all()
    assert (np.abs(forces[..., :2]).sum(-1) <= ctrl.cfg.mpc.mu * forces[..., 2] + 1e-2).all()  # the cone still holds


def test_per_env_mu_holds_in_the_qp_and_the_fallback(ctrl):
    """Random demanding QPs solved with a μ per env: every env's forces are within its own diamond (and the
    low-μ envs' tangential forces shrink), a failed QP's fallback too; μ = MPCConfig.mu for all gives the
    forces of no μ given."""
    N = ctrl.cfg.mpc.horizon
    rng = np.random.default_rng(2)
    x0, xref, r, yaw, contacts = random_problems(rng, 8, N)
    xref[:, 9:11] *= 3.0
    mu = np.array([0.55, 0.22] * 4)
    solver = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, ctrl.cfg.mpc)
    solver.resize(8)
    nominal, _ = solver.solve(x0, xref, r, yaw, contacts)
    solver.reset()
    same, _ = solver.solve(x0, xref, r, yaw, contacts, mu=np.full(8, ctrl.cfg.mpc.mu))
    np.testing.assert_array_equal(same, nominal)
    solver.reset()
    forces, ok = solver.solve(x0, xref, r, yaw, contacts, mu=mu)
    assert ok.mean() >= 0.75, solver.last_status
    l1 = np.abs(forces[..., :2]).sum(-1)
    assert (l1 <= mu[:, None, None] * forces[..., 2] + 1e-2).all()
    assert (np.abs(nominal[..., :2]).sum(-1) > 0.22 * nominal[..., 2] + 1.0)[1::2].any()  # the low μ binds
    x0[0, 3] = np.nan  # a failed QP: its fallback is projected into its own cone
    solver.reset()
    forces, ok = solver.solve(x0[:2], xref[:2], r[:2], yaw[:2], contacts[:2], np.arange(2), mu=[0.22, 0.55])
    assert not ok[0]
    assert (np.abs(forces[0, ..., :2]).sum(-1) <= 0.22 * forces[0, ..., 2] + 1e-9).all()


def test_slip_detector_lowers_mu_while_feet_slide():
    """Settled stance feet gripping (0.3 m/s), then sliding (2 m/s) for 0.3 s, then gripping again. Env 0 slides
    at a force ratio of 0.25 (a slippery floor): μ climbs from the cautious start to the nominal while no slide
    was seen, falls to the floor's bound (μ_min here) within 0.1 s of the slide, and recovers at the slow
    rate after it. Env 1 slides at the ratio 0.5 (a push's recovery): μ falls only to 0.8 × 0.5. Env 2's
    feet are never settled: no slide is seen and μ climbs to the nominal."""
    cfg = RobustConfig(friction_estimate=True)
    det = SlipDetector(0.55, cfg)
    det.resize(3)
    det.reset([0, 1, 2])
    ratio = np.array([0.25, 0.5, 0.5])[:, None] * np.ones((3, 4))
    settled = np.array([[True, False, False, True]] * 2 + [[False] * 4])
    mu = []
    for k in range(600):  # 3 s at 200 Hz
        t = k * 0.005
        speed = np.full((3, 4), 2.0 if 1.0 <= t < 1.3 else 0.3)
        det.update(np.full(3, t), speed, settled, ratio)
        mu.append(det.mu.copy())
    mu = np.array(mu)
    assert mu[0, 0] == pytest.approx(cfg.friction_mu_start)
    assert mu[199, 0] == pytest.approx(0.55)  # climbed at the probe rate: 0.25 in 0.625 s
    assert mu[200 + 20, 0] == pytest.approx(cfg.friction_mu_min)  # within 0.1 s of the slide
    assert mu[200:300, 1].min() == pytest.approx(cfg.friction_slip_margin * 0.5)
    after = mu[259:, 0]
    assert after[-1] == pytest.approx(cfg.friction_mu_min + cfg.friction_recover_rate * (len(after) - 1) * 0.005,
                                      abs=0.01)
    assert mu[-1, 2] == pytest.approx(0.55) and not det.slid[2] and det.slid[:2].all()


def test_fallback_forces_are_scaled_into_the_torque_bounds(ctrl):
    """A failed QP's fallback (previous solution or static stance) keeps each foot's force direction and is
    shrunk until |J_legᵀ f| ≤ s τ_max: here the static stance at 0.1 × motors."""
    _, st = _state()
    kin = ctrl.kin.compute(st.base_pos_w, st.base_quat_w, st.base_lin_vel_b, st.base_ang_vel_b, st.joint_pos,
                           st.joint_vel)
    N = ctrl.cfg.mpc.horizon
    solver = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, ctrl.cfg.mpc)
    x0, xref, r, yaw = standing_problem(N)
    x0[3] = np.nan  # non-finite data: the fallback
    forces, ok = solver.solve(x0[None], xref[None], r[None], yaw[None], np.ones((1, N, 4), bool),
                              torque=torque_rows(kin.jac_w, 0.1))
    assert not ok[0] and solver.fallback_static_count[0] == 1
    tau = np.abs((np.swapaxes(kin.jac_w, -1, -2)[:, None] @ forces[..., None])[..., 0])
    assert (tau <= 0.1 * go2.TORQUE_LIMIT.reshape(4, 3) + 1e-9).all()
    assert (forces[..., 2] > 1.0).all()  # shrunk, not dropped


def test_reference_scale_slows_the_planner():
    """``reference_scale`` 0.8: speed, acceleration, jerk and corner-speed limits × 0.8, yaw limits kept."""
    base = MPCControllerConfig()
    c = MPCController(MPCControllerConfig(robust=RobustConfig(reference_scale=0.8)))
    lim, lim0 = c.planner_cfg.limits, base.planner.limits
    for name in ("v_max", "a_max", "j_max"):
        assert getattr(lim, name) == pytest.approx(0.8 * getattr(lim0, name))
    assert c.planner_cfg.corner_speed_max == pytest.approx(0.8 * base.planner.corner_speed_max)
    assert lim.yaw_rate_max == lim0.yaw_rate_max
    assert c._make_planner().config.limits == lim


def test_friction_cone_is_the_conservative_mu_and_the_planner_follows():
    """``friction_mu`` 0.2: the QP's forces keep |f_x| + |f_y| ≤ 0.2 f_z (a sideways push asked for more),
    and the reference's acceleration shrinks with μ, its speed × yaw-rate bounded by it."""
    base = MPCControllerConfig()
    c = MPCController(MPCControllerConfig(robust=RobustConfig(friction_mu=0.2)))
    assert c.mpc.cfg.mu == 0.2
    k = 0.2 / base.mpc.mu
    assert c.planner_cfg.limits.a_max == pytest.approx(base.planner.limits.a_max * k)
    assert c.planner_cfg.turn_speed_product == pytest.approx(base.planner.limits.a_max * k)
    N = base.mpc.horizon
    x0, xref, r, yaw = standing_problem(N, v_ref=(2.0, 1.5))
    contacts = np.ones((1, N, 4), bool)
    forces, ok = c.mpc.solve(x0[None], xref[None], r[None], yaw[None], contacts)
    f = forces[0]
    assert ok[0]
    assert (np.abs(f[..., :2]).sum(-1) <= 0.2 * f[..., 2] + 1e-2).all()
    assert np.abs(f[..., :2]).sum(-1).max() > 0.15 * f[..., 2].max()  # the cone is what bounds them


def test_observer_estimates_a_constant_acceleration():
    """Measurements that accelerate 1.5 m/s² less than the model says: the estimate converges to −1.5
    (first order, time constant τ), and stays within the bounds."""
    obs = DisturbanceObserver(0.1, (3.0, 30.0))
    obs.resize(1)
    v = 0.0
    for k in range(40):
        obs.record(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
        obs.update(np.array([0]), np.array([k * 0.025]), np.zeros((1, 3)), np.array([[0.0, 0.0, v]]))
        v += (1.0 - 1.5) * 0.025
    np.testing.assert_allclose(obs.estimate[0], [0, 0, 0, 0, 0, -1.5], atol=0.02)
    obs.update(np.array([0]), np.array([1.1]), np.zeros((1, 3)), np.array([[50.0, 0.0, v]]))  # a push
    assert obs.estimate[0, 3] <= 3.0 + 1e-12


def test_mass_estimator_weighs_a_bouncing_robot():
    """Foot forces of 1.3 × the model's weight while the trunk bobs (zero mean vertical acceleration): the
    scale converges to 1.3; a heavier reading is clipped to the range."""
    est = MassEstimator(15.0, 0.2)
    est.resize(2)
    for k in range(400):
        t = k * 0.005
        vz = 0.1 * np.sin(2 * np.pi * 4 * t)
        az = 0.1 * 2 * np.pi * 4 * np.cos(2 * np.pi * 4 * t)
        f = np.array([1.3, 3.0])[:, None] * 15.0 * (GRAVITY + az) / 4 * np.ones((2, 4))
        est.update(np.full(2, t), f, np.full(2, vz))
    np.testing.assert_allclose(est.scale, [1.3, MassEstimator.SCALE_RANGE[1]], rtol=0.02)


def test_strength_estimator_reads_the_delivered_fraction():
    """Feet that push with 0.8 × (and 1.5 ×, past the range) the sent force while the sent force swings over a
    trot: the estimate converges to 0.8 (and the range's top); steps where a foot touches with no force sent
    are left out, and an env with nothing read keeps its estimate."""
    est = StrengthEstimator(0.1)
    est.resize(3)
    for k in range(300):
        t = k * 0.005
        pair = (k // 20) % 2 == 0  # diagonal pairs in turn
        sent = np.where(np.array([pair, not pair, not pair, pair]), 75.0 + 20 * np.sin(40 * t), 0.0)
        sent = np.tile(sent, (3, 1))
        sent[2] = 0.0  # nothing sent: nothing read
        measured = np.array([0.8, 1.5, 1.0])[:, None] * sent
        if k % 20 < 5:  # the touch-down: a foot in contact that was sent no force, a step that is not read
            measured[0, ~(sent[0] > 0)] = 30.0
            measured[0, sent[0] > 0] = 500.0
        est.update(np.full(3, t), sent, measured)
    np.testing.assert_allclose(est.scale[:2], [0.8, StrengthEstimator.SCALE_RANGE[1]], rtol=1e-3)
    assert est.scale[2] == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("strength", [0.8, 1.0])
def test_strength_estimate_finds_weak_motors_in_a_stand(strength):
    """Motors delivering ``strength`` × the command (the evaluation's ``motor`` axis), standing 1 s: the
    online estimate (read while the robot trots in place) is within 5 % of it, and the base stands as high
    as with nominal motors (2 mm)."""
    heights = {}
    for s, est in ((1.0, False), (strength, True)):
        sim = Simulation(1, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=0)
        sim.set_motor_strength(0, s)
        st = sim.reset()
        c = MPCController(MPCControllerConfig(robust=RobustConfig(strength_estimate=est)))
        cm = goal_commands((0.0, 0.0, 0.0))
        c.reset(None, cm, st)
        h = []
        for _ in range(200):
            cmd = c.act(st, cm)
            st = sim.step(replace(cmd, kp=cmd.kp * s, kd=cmd.kd * s, tau=cmd.tau * s))
            h.append(st.base_pos_w[0, 2])
        heights[est] = float(np.mean(h[-40:]))
    assert c.strength.scale[0] == pytest.approx(strength, rel=0.05)
    assert heights[True] == pytest.approx(heights[False], abs=0.002)


def _stand(added: float, observer: bool, mass: bool = False):
    """A 1.5-s stand with ``added`` kg on the trunk: the controller and the mean height of the last 0.3 s."""
    sim = Simulation(1, SimConfig(dt=0.005, decimation=1, nthread=1),
                     replace(Randomization.evaluation(), added_mass=(added, added)), seed=0)
    st = sim.reset()
    c = MPCController(MPCControllerConfig(robust=RobustConfig(observer=observer, mass_estimate=mass)))
    cm = goal_commands((0.0, 0.0, 0.0))
    c.reset(None, cm, st)
    h = []
    for _ in range(300):
        st = sim.step(c.act(st, cm))
        h.append(st.base_pos_w[0, 2])
    return c, float(np.mean(h[-60:]))


@pytest.mark.slow
def test_observer_finds_an_added_mass_in_a_stand():
    """4 kg on the trunk, standing 1.5 s: the observer's vertical estimate moves by the payload's −Δm g / m
    (±15 %) from the unloaded stand's (the legs' own weight, which the stance torques leave out, is
    there in both), and the base sags under the load less than half as much as without the observer."""
    added = 4.0
    unloaded, h0 = _stand(0.0, True)
    loaded, h_on = _stand(added, True)
    _, h_off = _stand(added, False)
    shift = loaded.observer.estimate[0, 5] - unloaded.observer.estimate[0, 5]
    assert shift == pytest.approx(-added * GRAVITY / loaded.mass, rel=0.15)
    assert abs(h_on - h0) < 0.5 * abs(h_off - h0)


@pytest.mark.slow
def test_mass_estimate_weighs_a_payload_in_a_stand():
    """4 kg on the trunk, standing 1.5 s: the mass estimate is (m + 4 kg) / m within 3 %, and the base sags
    less than half as much as without it."""
    _, h0 = _stand(0.0, False)
    c, h_on = _stand(4.0, False, mass=True)
    _, h_off = _stand(4.0, False)
    assert c.weigher.scale[0] == pytest.approx((c.mass + 4.0) / c.mass, rel=0.03)
    assert abs(h_on - h0) < 0.5 * abs(h_off - h0)


def test_switches_change_the_fingerprint_and_off_keeps_it(ctrl):
    """Each switch is part of the controller's identity (cached cells differ); all off is the shipped MPC's."""
    prints = {MPCController(MPCControllerConfig(robust=rc)).fingerprint()
              for rc in (RobustConfig(latency_s=0.02), RobustConfig(observer=True),
                         RobustConfig(torque_bounds=True), RobustConfig(friction_mu=0.3),
                         RobustConfig(strength_estimate=True), RobustConfig(friction_estimate=True),
                         RobustConfig(latency_estimate=True))}
    assert len(prints) == 7 and ctrl.fingerprint() not in prints
    assert MPCController(MPCControllerConfig(robust=RobustConfig())).fingerprint() == ctrl.fingerprint()
    with pytest.raises(ValueError, match="latency_s"):
        RobustConfig(latency_s=-0.01)
    with pytest.raises(ValueError, match="slip_time_constant"):
        RobustConfig(slip_time_constant=0.0)
    with pytest.raises(ValueError, match="friction_slip_margin"):
        RobustConfig(friction_slip_margin=1.5)
    with pytest.raises(ValueError, match="latency_turn_speed_product"):
        RobustConfig(latency_estimate=True, latency_turn_speed_product=0.0)
    with pytest.raises(ValueError, match="latency_turn_from"):
        RobustConfig(latency_turn_from=float("nan"))
    with pytest.raises(ValueError, match="latency_reference_scale"):
        RobustConfig(latency_estimate=True, latency_reference_scale=0.0)


def test_known_motor_strength_divides_the_commands():
    """Motors told to be at 0.8 ×: the same state gives the shipped torques ÷ 0.8 (clipped to the limits)."""
    _, st = _state()
    cm = goal_commands((0.0, 0.0, 0.0))
    out = []
    for s in (1.0, 0.8):
        c = MPCController(MPCControllerConfig(robust=RobustConfig(motor_strength=s)))
        c.reset(None, cm, st)
        out.append(c.act(st, cm))
    np.testing.assert_allclose(out[1].tau, np.clip(out[0].tau / 0.8, -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT))
    assert np.abs(out[0].tau).max() > 1.0


@pytest.mark.slow
def test_joint_swing_puts_the_swing_feedback_in_the_motors_pd():
    """``swing_joint_kp``: while trotting, swing legs get the motors' joint PD (kp as set, target q with
    J (q_target − q) = p_d − p for the swing point p_d) and only the legs' nonlinear effects as torque;
    stance legs stay pure torque (kp 0); the robot trots 2 s toward a goal 1.5 m ahead without falling."""
    from smoothturn.controllers.mpc.swing import swing_point

    kp_j = 20.0
    c = MPCController(MPCControllerConfig(robust=RobustConfig(swing_joint_kp=kp_j)))
    sim, st = _state()
    cm = goal_commands((1.5, 0.0, 0.0))
    c.reset(None, cm, st)
    checked = 0
    for _ in range(400):
        cmd = c.act(st, cm)
        stance = c.gait.stance()[0]
        kp = cmd.kp.reshape(4, 3)
        assert np.all(kp[stance] == 0.0) and np.all(kp[~stance] == kp_j)
        if (~stance).any():
            kin = c.kin.compute(st.base_pos_w, st.base_quat_w, st.base_lin_vel_b, st.base_ang_vel_b, st.joint_pos,
                                st.joint_vel)
            p_d, _ = swing_point(c.swing_start, c.footholds, c.gait.swing_progress(),
                                 c.gait.swing_duration()[:, None], c.cfg.swing.apex)
            dq = (cmd.q - st.joint_pos).reshape(4, 3)
            for leg in np.flatnonzero(~stance):
                np.testing.assert_allclose(kin.jac_w[0, leg] @ dq[leg], p_d[0, leg] - kin.feet_w[0, leg], atol=1e-9)
                np.testing.assert_allclose(cmd.tau.reshape(4, 3)[leg], kin.nle.reshape(1, 4, 3)[0, leg], atol=1e-9)
            checked += 1
        st = sim.step(cmd)
        assert not st.fallen.any()
    assert checked > 100 and st.base_pos_w[0, 0] > 1.0


def test_mpc_robust_runs_the_switches_that_need_nothing_told():
    """``mpc-robust``: the mass, motor-strength, friction and latency estimates and the torque bounds at nominal
    strength, the MPC every 10 ms; no latency, strength or μ told; its own identity (cache key) apart from
    ``mpc``'s."""
    from smoothturn.controllers.base import make

    c = make("mpc-robust")
    rc = c.cfg.robust
    assert rc.mass_estimate and rc.strength_estimate and rc.friction_estimate and rc.torque_bounds
    assert (rc.latency_s, rc.motor_strength, rc.friction_mu, rc.reference_scale) == (0.0, 1.0, 0.0, 1.0)
    assert c.cfg.mpc_every == 2 and c.fingerprint() != make("mpc").fingerprint()
    assert c.strength is not None and c.slip is not None and c.weigher is not None and c.latency is not None
    assert rc.latency_estimate and 0 < rc.latency_reference_scale < 1


def test_latency_estimator_times_lift_offs():
    """Synthetic lift-offs of two robots whose feet unload 25 ms and 5 ms (one control step) after the
    command: 20 ms and 0 once ``min_count`` are timed, 0 before; a foot already unloaded at its
    lift-off's command is not timed."""
    est = LatencyEstimator(window=8, min_count=4)
    est.resize(2)
    dt, lag_steps = 0.005, np.array([5, 1])
    force = np.full((2, 4), 100.0)
    force[:, 3] = 0.0  # leg 3 is in the air: its lift-offs are not timed
    pending = np.full((2, 4), -1)
    for n in range(200):
        lifted = np.zeros((2, 4), dtype=bool)
        if n % 20 == 0:  # every 0.1 s all four legs are sent into swing
            lifted[:] = True
        f = force.copy()
        f[(pending >= 0) & (n - pending >= lag_steps[:, None])] = 0.0
        est.update(np.full(2, n * dt), lifted, f)
        pending = np.where(lifted, n, np.where(f == 0.0, -1, pending))
        if n == 20:  # 3 legs × 1 lift-off timed: not yet min_count
            np.testing.assert_array_equal(est.estimate, 0.0)
    np.testing.assert_allclose(est.estimate, [0.020, 0.0], atol=1e-9)
    assert est.count.tolist() == [30, 30]  # 10 lift-offs × the 3 loaded legs


@pytest.mark.parametrize("latency_ms", [0, 20])
def test_latency_estimate_reads_the_evaluations_latency(latency_ms):
    """On 90ccw under the evaluation's ``latency`` layer (half on the state read, half on the command),
    1.5 s, 4 episodes: every env starts on the cautious reference (limits × ``latency_reference_scale``,
    the latency turn bound), its estimate is the layer's latency within two control steps, and an env
    measured at 0 replans on the nominal reference while one measured at 20 ms keeps the cautious one."""
    from smoothturn.eval.episode import EpisodeBatch
    from smoothturn.eval.perturb import Perturbation
    from smoothturn.task import Thresholds
    from smoothturn.tracks import paper_track

    rob = RobustConfig(latency_estimate=True, latency_reference_scale=0.8)
    c = MPCController(MPCControllerConfig(mpc_every=2, robust=rob))
    lim, cautious = c.planner_cfg.limits, c.latency_planner_cfg
    assert cautious.limits.v_max == pytest.approx(0.8 * lim.v_max)
    assert cautious.limits.a_max == pytest.approx(0.8 * lim.a_max)
    assert cautious.turn_speed_product == rob.latency_turn_speed_product
    before = []
    settle = c._settle_latency

    def record(envs, t):
        if not before:
            before.extend(pl.config for pl in c.planners)
        settle(envs, t)

    c._settle_latency = record
    p = Perturbation.parse(f"latency={latency_ms}") if latency_ms else None
    EpisodeBatch(c, paper_track("90ccw"), Thresholds.parse("0.2,30,0.5,60"), range(4), 7, 1.5,
                 perturbation=p).run()
    assert before == [cautious] * 4
    np.testing.assert_allclose(c.latency.estimate, latency_ms / 1000, atol=0.010 + 1e-9)
    assert c.latency_settled.all()
    assert (c.latency_adapted == (latency_ms > 0)).all()
    assert all(pl.config == (cautious if latency_ms else c.planner_cfg) for pl in c.planners)
