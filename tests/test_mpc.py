"""Convex MPC: QP physics, constraints, Jᵀ mapping, fallback, and short simulations."""
import numpy as np
import pinocchio as pin
import pytest

from smoothturn import go2
from smoothturn.controllers import make
from smoothturn.controllers.base import Commands
from smoothturn.controllers.mpc import MPCController, MPCControllerConfig
from smoothturn.controllers.mpc.reference import TwistReference
from smoothturn.controllers.mpc.srb import GRAVITY
from smoothturn.sim import Simulation, SimConfig


@pytest.fixture(scope="module")
def ctrl():
    return MPCController()


FEET = np.array([[0.17, 0.16, 0.02], [0.17, -0.16, 0.02], [-0.21, 0.16, 0.02], [-0.21, -0.16, 0.02]])


def _problem(mpc, com=(0.0, 0.0, 0.3), x0_extra=None, v_ref=(0.0, 0.0)):
    N = mpc.cfg.horizon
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


def test_standing_qp_balances_gravity(ctrl):
    mpc = ctrl.mpc
    mpc.reset()
    x0, xref, r, yaw = _problem(mpc)
    forces, ok = mpc.solve(x0, xref, r, yaw, np.ones((mpc.cfg.horizon, 4), bool))
    assert ok
    f = forces[0]
    np.testing.assert_allclose(f.sum(0), [0.0, 0.0, mpc.mass * GRAVITY], atol=0.5)
    torque = sum(np.cross(FEET[i] - x0[3:6], f[i]) for i in range(4))
    np.testing.assert_allclose(torque, 0.0, atol=0.05)


def test_friction_cone_and_swing_legs_hold(ctrl):
    mpc = ctrl.mpc
    rng = np.random.default_rng(0)
    mu, N = mpc.cfg.mu, mpc.cfg.horizon
    for trial in range(20):
        mpc.reset()
        extra = rng.normal(0, [0.2, 0.2, 0.3, 0.05, 0.05, 0.03, 1, 1, 2, 1, 1, 0.3])
        x0, xref, r, yaw = _problem(mpc, x0_extra=extra, v_ref=rng.uniform(-3, 3, 2))
        contacts = rng.random((N, 4)) < 0.6
        contacts[:, 0] |= ~contacts.any(1)  # at least one foot down
        forces, ok = mpc.solve(x0, xref, r, yaw, contacts)
        assert ok, mpc.last_status  # the QP is always feasible (f = 0): no fallback
        assert mpc.qp.model.dim == 3 * contacts.sum()  # only stance forces are variables
        assert np.isfinite(forces).all()
        fz = forces[..., 2]
        tol = 1e-2
        assert (np.abs(forces[..., 0]) <= mu * fz + tol).all()
        assert (np.abs(forces[..., 1]) <= mu * fz + tol).all()
        assert (fz >= mpc.cfg.fz_min * contacts - tol).all() and (fz <= mpc.cfg.fz_max + tol).all()
        np.testing.assert_allclose(forces[~contacts], 0.0, atol=tol)


def test_qp_failure_falls_back_and_is_counted(ctrl):
    mpc = ctrl.mpc
    mpc.reset()
    x0, xref, r, yaw = _problem(mpc)
    contacts = np.ones((mpc.cfg.horizon, 4), bool)
    mpc.solve(x0, xref, r, yaw, contacts)
    fails = mpc.fail_count
    x0[0] = np.nan  # non-finite state → non-finite QP data
    forces, ok = mpc.solve(x0, xref, r, yaw, contacts)
    assert not ok and mpc.fail_count == fails + 1
    assert np.isfinite(forces).all() and forces[0, :, 2].sum() > 0.5 * mpc.mass * GRAVITY


def test_stance_torque_is_jacobian_transpose_of_force():
    """τ = −J_legᵀ f: the virtual work τ·δq equals −f·δp_foot with δp from finite differences."""
    model = go2.build_pinocchio_model()
    data = model.createData()
    q = go2.mj_to_pin_q(go2.standing_qpos())
    rng = np.random.default_rng(1)
    q[7:] += rng.normal(0, 0.1, 12)
    fid = model.getFrameId("RL_foot")
    pin.computeJointJacobians(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3, 12:15]
    p0 = data.oMf[fid].translation.copy()
    f = np.array([10.0, -5.0, 60.0])
    tau = -J.T @ f
    eps = 1e-6
    for j in range(3):
        dq = np.zeros(model.nv)
        dq[12 + j] = eps
        pin.framesForwardKinematics(model, data, pin.integrate(model, q, dq))
        dp = (data.oMf[fid].translation - p0) / eps
        assert tau[j] == pytest.approx(-f @ dp, rel=1e-4, abs=1e-6)


def _commands(goal):
    g = np.asarray(goal, dtype=float)[None, None]
    return Commands(np.zeros((1, 1, 3)), g, np.array([1]), np.array([0]), np.array([10.0]), np.array([10.0]))


def _simulate(ctrl, seconds, planner=None, goal=(0.0, 0.0, 0.0)):
    sim = Simulation(1, SimConfig(dt=0.005, decimation=1, nthread=1), seed=0)
    st = sim.reset()
    cm = _commands(goal)
    ctrl.reset(np.array([0]), cm, st)
    if planner is not None:
        ctrl.set_planner(planner)
    heights = []
    for _ in range(int(round(seconds / ctrl.control_dt))):
        st = sim.step(ctrl.act(st, cm))
        heights.append(st.base_pos_w[0, 2])
        assert not st.fallen[0]
    return st, np.array(heights)


def test_standing_robot_holds_height():
    ctrl = MPCController()
    st, h = _simulate(ctrl, 2.0)
    assert abs(h[-100:].mean() - ctrl.cfg.base_height) < 0.02
    assert np.ptp(h[-100:]) < 0.01
    assert st.foot_contact[0].all()
    assert ctrl.episode_events(0)["qp_failures"] == 0


def test_short_trot_stays_up_and_moves():
    ctrl = MPCController(MPCControllerConfig(always_trot=True))
    st, h = _simulate(ctrl, 2.5, planner=TwistReference(0.8, 0.0, 0.0, ramp=0.5))
    assert h.min() > 0.22
    assert st.base_pos_w[0, 0] > 1.0
    assert st.base_lin_vel_b[0, 0] > 0.5


def test_registered():
    assert make("mpc").name == "mpc" and not make("mpc").batched
    c = make("mpc-stop")
    assert c.name == "mpc-stop" and c.control_dt == 0.005
