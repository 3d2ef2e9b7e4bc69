"""Convex MPC: QP physics and constraints, batched kinematics against Pinocchio, the numpy condensing
against the CasADi definition of the QP, batched against single-env commands, per-env failure
isolation, short simulations."""
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from smoothturn import go2
from smoothturn.controllers import make
from smoothturn.controllers.base import Commands, Controller
from smoothturn.controllers.mpc import (
    BatchedConvexMPC,
    LegKinematics,
    MPCConfig,
    MPCController,
    MPCControllerConfig,
    condense_batch,
)
from smoothturn.controllers.mpc.controller import STAND_KD, STAND_KP
from smoothturn.controllers.mpc.reference import TwistReference
from smoothturn.controllers.mpc.solver import FORCE_DECIMALS
from smoothturn.controllers.mpc.srb import GRAVITY
from smoothturn.geometry import wrap_to_pi
from smoothturn.sim import Randomization, SimConfig, Simulation


@pytest.fixture(scope="module")
def ref_ctrl():
    return MPCController()


FEET = np.array([[0.17, 0.16, 0.02], [0.17, -0.16, 0.02], [-0.21, 0.16, 0.02], [-0.21, -0.16, 0.02]])


def standing_problem(N, com=(0.0, 0.0, 0.3), x0_extra=None, v_ref=(0.0, 0.0)):
    com = np.asarray(com)
    r = np.tile((FEET - com).reshape(12, 1), (1, N))
    x0 = np.zeros(13)
    x0[3:6] = com
    x0[12] = 1.0
    if x0_extra is not None:
        x0[:12] += x0_extra
    xref = np.zeros((13, N))
    xref[3:6] = com[:, None]
    xref[9, :], xref[10, :] = v_ref
    xref[12] = 1.0
    return x0, xref, r, np.zeros(N)


def random_problems(rng, B, N):
    probs = []
    for _ in range(B):
        extra = rng.normal(0, [0.2, 0.2, 0.3, 0.05, 0.05, 0.03, 1, 1, 2, 1, 1, 0.3])
        x0, xref, r, yaw = standing_problem(N, x0_extra=extra, v_ref=rng.uniform(-3, 3, 2))
        r = r + rng.normal(0, 0.03, r.shape)
        yaw = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0, 0.1, N))
        xref[2] = yaw
        contacts = rng.random((N, 4)) < 0.6
        contacts[:, 0] |= ~contacts.any(1)  # at least one foot down
        probs.append((x0, xref, r, yaw, contacts))
    return [np.array(a) for a in zip(*probs, strict=True)]


@pytest.mark.parametrize("builder", ["condensed", "casadi"])
def test_standing_qp_balances_gravity(ref_ctrl, builder):
    mpc = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, replace(ref_ctrl.cfg.mpc, qp_builder=builder))
    x0, xref, r, yaw = standing_problem(mpc.cfg.horizon)
    contacts = np.ones((mpc.cfg.horizon, 4), bool)
    forces, ok = mpc.solve(x0[None], xref[None], r[None], yaw[None], contacts[None])
    assert ok[0]
    f = forces[0, 0]
    np.testing.assert_allclose(f.sum(0), [0.0, 0.0, mpc.mass * GRAVITY], atol=0.5)
    torque = sum(np.cross(FEET[i] - x0[3:6], f[i]) for i in range(4))
    np.testing.assert_allclose(torque, 0.0, atol=0.05)


def test_friction_cone_and_swing_legs_hold(ref_ctrl):
    """Random QPs: every solved force is in the box pyramid and the normal-force bounds, and swing feet get 0."""
    cfg = replace(ref_ctrl.cfg.mpc, friction_cone="box")
    bmpc = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, cfg)
    rng = np.random.default_rng(0)
    mu, N = cfg.mu, cfg.horizon
    x0, xref, r, yaw, contacts = random_problems(rng, 20, N)
    bmpc.resize(20)
    bforces, bok = bmpc.solve(x0, xref, r, yaw, contacts)
    assert bok.all(), bmpc.last_status  # the QP is always feasible (f = 0): no fallback
    for b in range(20):
        F = bforces[b]
        assert np.isfinite(F).all()
        fz = F[..., 2]
        tol = 1e-2
        assert (np.abs(F[..., 0]) <= mu * fz + tol).all()
        assert (np.abs(F[..., 1]) <= mu * fz + tol).all()
        assert (fz >= cfg.fz_min * contacts[b] - tol).all() and (fz <= cfg.fz_max + tol).all()
        np.testing.assert_array_equal(F[~contacts[b]], 0.0)
    assert np.abs(bforces[..., :2]).max() > 1.0  # tangential forces were asked for


def test_diamond_cone_is_mujocos_pyramid_and_holds_in_the_qp(ref_ctrl):
    """``friction_cone="diamond"``: |f_x| + |f_y| ≤ μ f_z in world axes. That is MuJoCo's pyramidal cone
    on the floor (its edges n ± μ t₁, n ± μ t₂, with the contact frame's tangents on the world axes,
    read here from a simulated stance); the QP keeps its forces in it."""
    import mujoco

    from smoothturn.controllers.mpc.srb import project_to_cone
    from smoothturn.sim import MotorCommand

    sim = Simulation(1, SimConfig(cone="pyramidal"), seed=0)
    assert sim.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    for _ in range(20):
        sim.step(MotorCommand.pd(go2.DEFAULT_JOINT_POS[None], STAND_KP, STAND_KD))
    d = mujoco.MjData(sim.model)
    mujoco.mj_setState(sim.model, d, sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(sim.model, d)
    assert d.ncon == 4  # the four feet stand on the floor
    for c in d.contact[:d.ncon]:
        frame = c.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2
        np.testing.assert_allclose(np.abs(frame[0]), [0, 0, 1], atol=1e-9)
        np.testing.assert_allclose(np.sort(np.abs(frame[1:, :2]).ravel()), [0, 0, 1, 1], atol=1e-9)

    cfg = replace(MPCConfig(), friction_cone="diamond", mu=0.55)
    bmpc = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, cfg)
    rng = np.random.default_rng(1)
    x0, xref, r, yaw, contacts = random_problems(rng, 12, cfg.horizon)
    x0[:, 9:11] += rng.uniform(-2, 2, (12, 2))  # hard pushes ask for large diagonal forces
    bmpc.resize(12)
    bforces, bok = bmpc.solve(x0, xref, r, yaw, contacts)
    assert bok.all()
    diagonal = 0.0
    for F in bforces:
        l1 = np.abs(F[..., 0]) + np.abs(F[..., 1])
        assert (l1 <= cfg.mu * F[..., 2] + 1e-2).all()
        diagonal = max(diagonal, float(np.max(np.minimum(np.abs(F[..., 0]), np.abs(F[..., 1])))))
    assert diagonal > 1.0  # the test exercised diagonal forces, where box and diamond differ
    f = project_to_cone(np.array([[30.0, -30.0, 100.0], [10.0, 0.0, 100.0]]), 0.5, "diamond")
    np.testing.assert_allclose(f, [[25.0, -25.0, 100.0], [10.0, 0.0, 100.0]])
    with pytest.raises(ValueError, match="friction_cone"):
        MPCConfig(friction_cone="circle")


def test_batched_condensing_equals_casadi(ref_ctrl):
    """The structured numpy condensing (the default builder) gives the (H, g) of the QP's CasADi
    definition (``qp_builder="casadi"``: dense Suᵀ Q Su) for every env, to 1e-10 relative."""
    mpc = ref_ctrl.mpc
    casadi = BatchedConvexMPC(mpc.mass, mpc.inertia_b, replace(mpc.cfg, qp_builder="casadi"))
    rng = np.random.default_rng(3)
    x0, xref, r, yaw, _ = random_problems(rng, 5, mpc.cfg.horizon)
    H, g = condense_batch(mpc.mass, mpc.inertia_b, mpc.cfg, x0, xref, r, yaw, mpc.q, mpc.cfg.alpha)
    Hs, Hc, gc = casadi.matrices(x0, xref, r, yaw)
    assert not Hc.any()  # the CasADi builder gives each env's whole H
    assert np.abs(H).max() > 0.1 and np.abs(g).max() > 0.1  # non-trivial matrices
    for b in range(5):
        np.testing.assert_allclose(H[b], Hs[b], rtol=1e-10, atol=1e-12 * np.abs(Hs[b]).max())
        np.testing.assert_allclose(g[b], gc[b], rtol=1e-10, atol=1e-12 * np.abs(gc[b]).max())
    with pytest.raises(ValueError, match="qp_builder"):
        MPCConfig(qp_builder="dense")


#: One step of the grid the MPC rounds its forces to [N] (+ float slack): solutions may sit one step apart.
GRID = 10.0 ** -FORCE_DECIMALS + 1e-9


def _offset_copy(a, offset=1):
    """``a``'s values in fresh memory ``offset`` float64s past a fresh allocation's start."""
    buf = np.empty(a.size + offset, dtype=a.dtype)
    out = buf[offset:].reshape(a.shape)
    out[...] = a
    return out


def test_qp_forces_do_not_depend_on_where_the_data_sit_in_memory(ref_ctrl):
    """The same QPs, solved from copies at other addresses and after other allocations, give
    bit-identical forces on the FORCE_DECIMALS grid (proxsuite's raw solutions differ by up to
    ~1e-9 N with the memory layout: docs/eval.md), so a Ray worker and a local one agree."""
    cfg = ref_ctrl.cfg.mpc
    B = 8
    probs = random_problems(np.random.default_rng(7), B, cfg.horizon)
    first = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, cfg)
    first.resize(B)
    Fa, oka = first.solve(*probs)
    junk = [np.empty(k) for k in range(1, 400, 7)]
    second = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, cfg)
    second.resize(B)
    Fb, okb = second.solve(*[_offset_copy(p) for p in probs])
    assert np.array_equal(oka, okb) and oka.sum() >= B // 2 and len(junk)
    assert np.array_equal(Fa, Fb)
    np.testing.assert_array_equal(Fa[oka], np.round(Fa[oka], FORCE_DECIMALS))  # failed envs: fallback forces
    assert np.abs(Fa[oka]).max() > 1.0  # real forces, not zeros


def test_batched_qp_matches_single_qp_and_is_independent_per_env(ref_ctrl):
    """Same QPs solved in one batch and one by one agree to the force grid; a non-finite env falls back alone."""
    cfg = replace(ref_ctrl.cfg.mpc, eps_abs=1e-8)
    rng = np.random.default_rng(4)
    B = 6
    x0, xref, r, yaw, contacts = random_problems(rng, B, cfg.horizon)
    batch = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, cfg)
    batch.resize(B)
    F, ok = batch.solve(x0, xref, r, yaw, contacts)
    assert ok.all()
    single = BatchedConvexMPC(ref_ctrl.mass, ref_ctrl.inertia_b, cfg)
    for b in range(B):
        f1, ok1 = single.solve(x0[b:b + 1], xref[b:b + 1], r[b:b + 1], yaw[b:b + 1], contacts[b:b + 1])
        single.reset()
        assert ok1[0]
        np.testing.assert_allclose(F[b], f1[0], atol=GRID)
    # env 2 gets non-finite data: it alone falls back, the others keep their solutions
    x0_bad = x0.copy()
    x0_bad[2, 0] = np.nan
    batch.reset()
    F2, ok2 = batch.solve(x0_bad, xref, r, yaw, contacts)
    assert not ok2[2] and ok2[np.arange(B) != 2].all()
    assert batch.fail_count[2] == 1 and batch.fail_count.sum() == 1 and batch.fallback_static_count[2] == 1
    np.testing.assert_allclose(np.delete(F2, 2, 0), np.delete(F, 2, 0), atol=GRID)
    assert np.isfinite(F2[2]).all() and F2[2, 0, :, 2].sum() > 0.5 * batch.mass * GRAVITY


def test_batched_kinematics_match_pinocchio():
    model = go2.build_pinocchio_model()
    data = model.createData()
    kin = LegKinematics(model)
    rng = np.random.default_rng(2)
    B = 4
    pos = rng.normal(size=(B, 3))
    quat = rng.normal(size=(B, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    v_b, w_b = rng.normal(size=(B, 3)), rng.normal(size=(B, 3))
    qj = go2.DEFAULT_JOINT_POS + rng.normal(0, 0.4, (B, 12))
    dqj = rng.normal(0, 3, (B, 12))
    out = kin.compute(pos, quat, v_b, w_b, qj, dqj)
    for b in range(B):
        q = np.concatenate([pos[b], quat[b][[1, 2, 3, 0]], qj[b]])
        v = np.concatenate([v_b[b], w_b[b], dqj[b]])
        pin.forwardKinematics(model, data, q, v)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        np.testing.assert_allclose(out.com_w[b], pin.centerOfMass(model, data, q, v), atol=1e-12)
        np.testing.assert_allclose(out.nle[b], pin.nonLinearEffects(model, data, q, v)[6:], atol=1e-10)
        np.testing.assert_allclose(out.R[b], data.oMi[1].rotation, atol=1e-12)
        for i, name in enumerate(go2.FOOT_NAMES):
            fid = model.getFrameId(name)
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            np.testing.assert_allclose(out.feet_w[b, i], data.oMf[fid].translation, atol=1e-12)
            np.testing.assert_allclose(out.jac_w[b, i], J[:, 6 + 3 * i:9 + 3 * i], atol=1e-12)
            np.testing.assert_allclose(out.foot_vel_w[b, i], J @ v, atol=1e-10)
            np.testing.assert_allclose(out.foot_vel_base_w[b, i], J[:, :6] @ v[:6], atol=1e-10)


def test_stance_torque_is_jacobian_transpose_of_force():
    """The MPC's stance torque τ = −J_legᵀ f does virtual work −f·δp_foot (δp by finite differences)."""
    ctrl = MPCController()
    st = Simulation(1, SimConfig(dt=0.005, decimation=1, nthread=1), seed=0).reset()
    rng = np.random.default_rng(1)
    st.joint_pos[0] += rng.normal(0, 0.1, 12)
    ctrl.reset(np.array([0]), goal_commands((0.0, 0.0, 0.0)), st)
    cmd = ctrl.act(st, goal_commands((0.0, 0.0, 0.0)))
    assert ctrl.counters["mpc_solves"][0] == 1 and ctrl.gait.stance()[0].all()
    f = ctrl.forces[0, 0]  # (4, 3) the forces the stance legs apply now
    model = go2.build_pinocchio_model()
    data = model.createData()
    q = np.concatenate([st.base_pos_w[0], st.base_quat_w[0][[1, 2, 3, 0]], st.joint_pos[0]])
    eps = 1e-6
    for i, name in enumerate(go2.FOOT_NAMES):
        fid = model.getFrameId(name)
        pin.framesForwardKinematics(model, data, q)
        p0 = data.oMf[fid].translation.copy()
        for j in range(3):
            dq = np.zeros(model.nv)
            dq[6 + 3 * i + j] = eps
            pin.framesForwardKinematics(model, data, pin.integrate(model, q, dq))
            dp = (data.oMf[fid].translation - p0) / eps
            assert cmd.tau[0, 3 * i + j] == pytest.approx(-f[i] @ dp, rel=1e-4, abs=1e-5)


def goal_commands(goal, B=1):
    g = np.tile(np.asarray(goal, dtype=float)[None, None], (B, 1, 1))
    return Commands(np.zeros((B, 1, 3)), g, np.ones(B, int), np.zeros(B, int), np.full(B, 10.0), np.full(B, 10.0))


def _simulate(ctrl, seconds, planner=None, goal=(0.0, 0.0, 0.0), B=1):
    sim = Simulation(B, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=0)
    st = sim.reset()
    cm = goal_commands(goal, B)
    ctrl.reset(np.arange(B), cm, st)
    if planner is not None:
        ctrl.set_planner(planner)
    heights, cmds = [], []
    for _ in range(int(round(seconds / ctrl.control_dt))):
        cmd = ctrl.act(st, cm)
        cmds.append(cmd)
        st = sim.step(cmd)
        heights.append(st.base_pos_w[:, 2].copy())
        assert not st.fallen.any()
    return st, np.array(heights), cmds


def test_standing_robot_holds_height_with_mpc_forces():
    """A working MPC (not its PD-stand fallback: kp = 0, QPs solved, no errors) holds the height."""
    ctrl = MPCController()
    st, h, cmds = _simulate(ctrl, 2.0)
    assert abs(h[-100:, 0].mean() - ctrl.cfg.base_height) < 0.02
    assert np.ptp(h[-100:, 0]) < 0.01
    assert st.foot_contact[0].all()
    ev = ctrl.episode_events(0)
    assert ev["qp_failures"] == 0 and ev["controller_errors"] == 0 and ev["mpc_solves"] >= 60
    assert all(np.all(c.kp == 0.0) for c in cmds)  # torque control throughout, never the stand fallback


@pytest.mark.slow
def test_batched_trots_and_turns():
    """Two envs in one batch trot an arc at 0.8 m/s and 1 rad/s: after 2.5 s each is within 0.1 m of
    the reference, its heading within 0.1 rad of the previewed one, and from 1 s on its mean forward
    speed and yaw rate are within 10 % of the reference's (measured: 0.03 m, 0.77 m/s, 1.00 rad/s)."""
    ctrl = MPCController(MPCControllerConfig(always_trot=True))
    ref = TwistReference(0.8, 0.0, 1.0, ramp=0.5)
    sim = Simulation(2, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=0)
    st = sim.reset()
    cm = goal_commands((0.0, 0.0, 0.0), 2)
    ctrl.reset(np.arange(2), cm, st)
    ctrl.set_planner(ref)
    vx, wz = [], []
    for _ in range(500):
        st = sim.step(ctrl.act(st, cm))
        assert not st.fallen.any() and st.base_pos_w[:, 2].min() > 0.22
        if st.time[0] > 1.0:
            vx.append(st.base_lin_vel_b[:, 0].copy())
            wz.append(st.yaw_rate.copy())
    goal = ref.sample_horizon(float(st.time[0]), 0.01, 1).pos[0]
    assert (np.linalg.norm(st.base_pos_w[:, :2] - goal[:2], axis=1) < 0.1).all()
    assert (np.abs(wrap_to_pi(st.yaw - goal[2] - ctrl.cfg.yaw_preview * 1.0)) < 0.1).all()
    np.testing.assert_allclose(np.mean(vx, 0), 0.8, rtol=0.1)
    np.testing.assert_allclose(np.mean(wz, 0), 1.0, rtol=0.1)


@pytest.mark.slow
def test_trots_straight_while_the_body_spins():
    """An omnidirectional base: 1.5 m/s along world +x while the heading turns at 1.5 rad/s. No
    centripetal force is needed, so the feet must not be thrown sideways (a foothold turning term
    √(g/h) too large makes the robot fall within 0.5 s of the spin's start)."""
    ctrl = MPCController(MPCControllerConfig(always_trot=True))
    ref = TwistReference(1.5, 0.0, 1.5, ramp=0.75, frame="world")
    st, h, _ = _simulate(ctrl, 3.0, planner=ref)
    assert h.min() > 0.2
    assert st.base_pos_w[0, 0] > 2.5 and abs(st.base_pos_w[0, 1]) < 0.4  # went straight along +x
    # the heading follows the reference (which leads by the yaw preview) through more than a half turn
    yaw_ref = ref.sample_horizon(3.0 + ctrl.cfg.yaw_preview, 0.01, 1).pos[0, 2]
    assert yaw_ref > 4.0 and abs(wrap_to_pi(st.yaw[0] - yaw_ref)) < 0.3


@pytest.mark.slow
def test_base_stays_low_when_accelerating_hard():
    """60cw episode 34 of the eval (floor μ 0.86) accelerates to ~2.7 m/s at 5 m/s². The diamond cone
    then needs f_z near m g for the push; a height weight of 200 lets the base rise to 0.39–0.41 m (legs
    near straight; it falls without the cross-track feedback), the shipped 500 keeps it below 0.375 m."""
    from smoothturn.eval.runner import EpisodeBatch
    from smoothturn.task import Thresholds
    from smoothturn.tracks import load_track

    ctrl = MPCController()
    b = EpisodeBatch(ctrl, load_track("60cw"), Thresholds.parse("0.2,30,0.5,60"), [34], 0, 10.0)
    peak, speed = [0.0], [0.0]

    def watch(bb):
        peak[0] = max(peak[0], float(bb.state.base_pos_w[0, 2]))
        speed[0] = max(speed[0], float(bb.state.planar_speed[0]))
    b.run(watch)
    assert b.records()[0]["outcome"] == "success"
    assert speed[0] > 2.3  # it did go fast
    assert peak[0] < ctrl.cfg.base_height + 0.075


def test_cross_track_feedback_acts_across_the_path_only():
    """The velocity reference gains ``gain`` × the offset across the reference velocity: nothing for an
    offset along the path, nothing at rest, all of it for an offset at right angles."""
    from smoothturn.controllers.mpc.horizon import add_cross_track_feedback

    def fed(v_ref, offset, gain=2.0):
        vel = np.tile([*v_ref, 0.3], (4, 1)).astype(float)
        add_cross_track_feedback(vel, np.asarray(offset, dtype=float), gain)
        return vel
    np.testing.assert_allclose(fed([2.0, 0.0], [0.0, 0.1])[:, :2], np.tile([2.0, 0.2], (4, 1)))
    np.testing.assert_allclose(fed([2.0, 0.0], [0.3, 0.0])[:, :2], np.tile([2.0, 0.0], (4, 1)))
    np.testing.assert_allclose(fed([0.1, 0.0], [0.0, 0.1])[:, :2], np.tile([0.1, 0.0], (4, 1)))  # below 0.3 m/s
    diag = fed([1.0, 1.0], [0.1, 0.0])[0, :2] - [1.0, 1.0]  # across a 45° path: the offset's normal part
    np.testing.assert_allclose(diag, 2.0 * np.array([0.05, -0.05]))
    assert np.all(fed([2.0, 0.0], [0.0, 0.1])[:, 2] == 0.3)  # the yaw rate is untouched


@pytest.mark.slow
def test_trot_closes_a_sideways_offset():
    """Trotting at 1.5 m/s along a line the robot starts 0.15 m beside: with the shipped cross-track
    feedback the sideways offset after 2 s is under half of what the MPC leaves without it."""
    from smoothturn.planners import Reference

    class Line:  # along y = 0.15 m (the robot starts near y = 0), speed ramped to 1.5 m/s over 0.75 s
        def sample_horizon(self, t0, dt, steps):
            t = t0 + dt * np.arange(steps)
            v = 1.5 * np.clip(t / 0.75, 0.0, 1.0)
            x = np.where(t < 0.75, t ** 2, 0.5625 + 1.5 * (t - 0.75))
            pos = np.stack([x, np.full_like(t, 0.15), np.zeros_like(t)], -1)
            vel = np.stack([v, np.zeros_like(t), np.zeros_like(t)], -1)
            return Reference(pos, vel, np.zeros_like(vel))

    def offset(gain):
        ctrl = MPCController(replace(MPCControllerConfig(always_trot=True), cross_track_gain=gain))
        st, _, _ = _simulate(ctrl, 2.0, planner=Line())
        return abs(0.15 - st.base_pos_w[0, 1])
    with_fb, without = offset(MPCControllerConfig().cross_track_gain), offset(0.0)
    assert with_fb < 0.5 * without, (with_fb, without)


def test_foothold_turning_term_is_the_pendulum_offset():
    """The turning term of the Raibert foothold is a length, ½ (h/g) |v| ω (MIT's Cheetah controller),
    outside the turn, and proportional to the height h (not √h)."""
    from smoothturn.controllers.mpc.swing import SwingConfig, raibert_foothold

    cfg = SwingConfig(k_v=0.0, max_reach=10.0)
    v, w = 1.5, 1.2

    def lateral(h, omega):
        p = raibert_foothold(np.zeros(2), np.zeros(3), 0.0, [v, 0.0], [v, 0.0], omega, 0.0, 0.0, h, cfg)
        return p[1]
    assert lateral(0.3, w) == pytest.approx(-0.5 * 0.3 / GRAVITY * v * w)  # left turn: foot to the right
    assert lateral(0.3, -w) == pytest.approx(0.5 * 0.3 / GRAVITY * v * w)
    assert lateral(0.6, w) == pytest.approx(2 * lateral(0.3, w))


def test_configs_from_lists_hash_and_run():
    """Lists (as JSON or TOML give them) for the weights and gains become tuples: the controller caches
    matrices by config, and an unhashable config would make every act() fall back to the PD stand."""
    from smoothturn.controllers.mpc import GaitConfig
    from smoothturn.controllers.mpc.swing import SwingConfig

    d = MPCControllerConfig()
    cfg = MPCControllerConfig(mpc=MPCConfig(q_weights=list(d.mpc.q_weights)),
                              gait=GaitConfig(offsets=list(d.gait.offsets)),
                              swing=SwingConfig(kp=list(d.swing.kp), kd=list(d.swing.kd)))
    hash(cfg)
    assert cfg == d
    ctrl = MPCController(cfg)
    _simulate(ctrl, 0.3)
    assert ctrl.episode_events(0)["controller_errors"] == 0
    with pytest.raises(ValueError, match="12 weights"):
        MPCConfig(q_weights=[1.0] * 11)


@pytest.mark.slow
def test_batched_commands_equal_single_env_commands():
    """Driving the same states, a 3-env batch and three 1-env controllers give the same motor commands
    (to the force grid)."""
    cfg = MPCControllerConfig(always_trot=True)
    B = 3
    batch = MPCController(cfg)
    singles = [MPCController(cfg) for _ in range(B)]
    sim = Simulation(B, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=0)
    st = sim.reset(None, None, seeds=[np.random.SeedSequence([0, e]) for e in range(B)])
    cm = goal_commands((0.0, 0.0, 0.0), B)
    twist = TwistReference(0.6, 0.1, 0.5, ramp=0.3)
    batch.reset(np.arange(B), cm, st)
    batch.set_planner(twist)
    for e in range(B):
        singles[e].reset(np.array([0]), cm.select([e]), st.select([e]))
        singles[e].set_planner(twist)
    for n in range(120):  # 0.6 s: stand-up, first trot steps, several MPC solves
        cmd = batch.act(st, cm)
        for e in range(B):
            ce = singles[e].act(st.select([e]), cm.select([e]))
            np.testing.assert_allclose(ce.tau[0], cmd.tau[e], atol=2e-3, err_msg=f"env {e} step {n}")
            np.testing.assert_allclose(ce.dq[0], cmd.dq[e], atol=2e-3)
            np.testing.assert_array_equal(ce.kd[0], cmd.kd[e])
        st = sim.step(cmd)
    assert batch.counters["mpc_solves"].min() >= 20 and not batch.gait.stance().all()


class _Twin(Controller):
    """Runs the default MPC and one with ``qp_builder="casadi"`` on the same states, records the
    largest difference of their commands, and returns the default's."""

    name, control_dt, batched, n_lookahead = "twin", 0.005, True, 1

    def __init__(self):
        self.condensed = MPCController()
        self.casadi = MPCController(replace(MPCControllerConfig(), mpc=replace(MPCConfig(), qp_builder="casadi")))
        self.steps, self.worst = 0, 0.0

    def reset(self, env_ids, commands, state):
        self.condensed.reset(env_ids, commands, state)
        self.casadi.reset(env_ids, commands, state)

    def act(self, state, commands):
        a, b = self.condensed.act(state, commands), self.casadi.act(state, commands)
        for f in ("q", "dq", "kp", "kd", "tau"):
            self.worst = max(self.worst, float(np.abs(getattr(a, f) - getattr(b, f)).max()))
        self.steps += 1
        return a


@pytest.mark.slow
def test_casadi_builder_gives_the_commands_of_the_default_over_an_episode():
    """Two 90ccw evaluation episodes (planner, goal switches, trot, replans) with both QP builders fed
    the same states: every command agrees to 1e-3 (N·m, rad/s) at every one of the ~900 control steps
    (both solve QPs whose (H, g) agree to ~1e-12 and round the forces to 1 mN)."""
    from smoothturn.eval.runner import EpisodeBatch
    from smoothturn.task import Thresholds
    from smoothturn.tracks import load_track

    twin = _Twin()
    batch = EpisodeBatch(twin, load_track("90ccw"), Thresholds.parse("0.2,30,0.5,60"), [0, 1], 0, 6.0)
    batch.run()
    assert [r["outcome"] for r in batch.records()] == ["success", "success"]
    assert twin.steps > 800 and twin.casadi.counters["mpc_solves"].min() > 150
    assert twin.casadi.mpc.qp_function is not None and twin.condensed.mpc.qp_function is None
    assert twin.worst < 1e-3, twin.worst


def test_bad_env_leaves_the_others_unchanged():
    """A non-finite state in one env: that env gets a PD stand (counted), the others' commands are
    those of a batch without it (to rounding: numpy's kernels may order sums by batch size)."""
    B = 3
    sim = Simulation(B, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=0)
    st = sim.reset(None, None, seeds=[np.random.SeedSequence([0, e]) for e in range(B)])
    cm = goal_commands((1.0, 0.0, 0.0), B)
    a, b = MPCController(), MPCController()
    a.reset(np.arange(B), cm, st)
    keep = [0, 2]
    b.reset(np.arange(2), cm.select(keep), st.select(keep))
    for n in range(30):
        bad = st.select(np.arange(B))
        if n >= 10:
            bad.base_lin_vel_b[1] = np.nan
        ca, cb = a.act(bad, cm), b.act(st.select(keep), cm.select(keep))
        for f in ("q", "dq", "kp", "kd", "tau"):
            np.testing.assert_allclose(getattr(ca, f)[keep], getattr(cb, f), rtol=0, atol=1e-9)
        if n >= 10:
            assert ca.kp[1].min() > 0 and np.isfinite(ca.tau[1]).all()  # PD stand for the bad env
        st = sim.step(ca)
    assert a.episode_events(1)["controller_errors"] == 20
    assert a.episode_events(0)["controller_errors"] == 0 and a.episode_events(2)["controller_errors"] == 0


def test_registered():
    c = make("mpc")
    assert c.name == "mpc" and c.batched and c.default_episodes >= 64
    c = make("mpc-stop")
    assert c.name == "mpc-stop" and c.control_dt == 0.005 and c.batched


def _episodes(ctrl, track, thresholds, n=2):
    from smoothturn.eval.runner import EpisodeBatch

    batch = EpisodeBatch(ctrl, track, thresholds, range(n), 0, track.effective_time_limit())
    while batch.step():
        pass
    return batch.records()


@pytest.mark.slow
def test_stop_and_go_stands_still_so_the_stop_switch_fires():
    """With the direct switch off (ε = 0), only |v| < 0.1 m/s, |ω| < 0.1 rad/s within
    (0.5 m, 60°) reaches a goal: mpc-stop must hold the goal, stand and settle, twice."""
    from smoothturn.task import Thresholds
    from smoothturn.tracks import Track

    track = Track("two-stops", np.array([[1.0, 0.0, 0.0], [1.0, 0.8, np.pi / 2]]), time_limit=8.0)
    recs = _episodes(MPCController(stop_and_go=True), track, Thresholds(0.0, 0.0, 0.5, np.pi / 3))
    assert [r["outcome"] for r in recs] == ["success", "success"]
    assert all(r["events"]["qp_failures"] == 0 for r in recs)


@pytest.mark.slow
def test_u_turn_with_a_lateral_step_and_short_legs():
    """A 180° heading change with a 0.6 m lateral step, then a 0.5 m leg turning back by 150°: no fall,
    all goals reached."""
    from smoothturn.task import Thresholds
    from smoothturn.tracks import Track

    goals = np.array([[1.5, 0.0, 0.0], [1.5, 0.6, np.pi], [1.0, 0.6, np.radians(30.0)]])
    track = Track("u-turn", goals, time_limit=12.0)
    recs = _episodes(MPCController(), track, Thresholds(0.2, np.pi / 6, 0.5, np.pi / 3))
    assert [r["outcome"] for r in recs] == ["success", "success"]
