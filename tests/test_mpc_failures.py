"""The MPC's failure paths on finite data: a QP that is not solved gets one cold retry, then the
fallback (the previous solution shifted by one step, else the static stance); a planner error makes
its env hold its pose. Each is counted in the controller's episode events."""
from dataclasses import replace

import numpy as np
import proxsuite
import pytest

from smoothturn.controllers.base import Commands
from smoothturn.controllers.mpc import BatchedConvexMPC, MPCConfig, MPCController, MPCControllerConfig
from smoothturn.controllers.mpc.srb import GRAVITY, project_to_cone
from smoothturn.planners import LookaheadPlanner, PlannerError
from smoothturn.sim import Randomization, SimConfig, Simulation

FEET = np.array([[0.17, 0.16, 0.02], [0.17, -0.16, 0.02], [-0.21, 0.16, 0.02], [-0.21, -0.16, 0.02]])
SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
MAX_ITER = proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED


@pytest.fixture(scope="module")
def ctrl():
    return MPCController()


def _problems(B, N, seed=0):
    """``B`` finite trotting QPs (x0, xref, r, yaw, contacts): a push sideways, a velocity to track."""
    rng = np.random.default_rng(seed)
    com = np.array([0.0, 0.0, 0.3])
    x0 = np.zeros((B, 13))
    x0[:, 3:6], x0[:, 12] = com, 1.0
    x0[:, 9:11] = rng.uniform(-0.5, 0.5, (B, 2))
    xref = np.zeros((B, 13, N))
    xref[:, 3:6], xref[:, 12] = com[None, :, None], 1.0
    xref[:, 9] = 1.0
    r = np.tile((FEET - com).reshape(1, 12, 1), (B, 1, N))
    contacts = np.zeros((B, N, 4), dtype=bool)
    contacts[:, :, [0, 3]] = (np.arange(N) % 6 < 3)[None, :, None]
    contacts[:, :, [1, 2]] = ~contacts[:, :, [0, 3]]
    return x0, xref, r, np.zeros((B, N)), contacts


def _failing(mpc, fail_attempts):
    """Replace ``mpc._solve_many`` by the real solve whose results are reported as not solved on the
    given attempts (0: the warm start, 1: the cold retry)."""
    real, calls = mpc._solve_many, []

    def solve_many(jobs):
        out = real(jobs)
        calls.append(len(jobs))
        return [(x, MAX_ITER) for x, _ in out] if len(calls) - 1 in fail_attempts else out
    mpc._solve_many = solve_many
    return calls


def test_an_iteration_budget_too_small_fails_the_qp_then_the_retry_then_falls_back_to_the_static_stance(ctrl):
    cfg = replace(ctrl.cfg.mpc, max_iter=1)
    mpc = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, cfg)
    B, N = 4, cfg.horizon
    mpc.resize(B)
    x0, xref, r, yaw, contacts = _problems(B, N)
    forces, ok = mpc.solve(x0, xref, r, yaw, contacts)
    assert not ok.any() and all(s == "PROXQP_MAX_ITER_REACHED" for s in mpc.last_status)
    assert (mpc.retry_count == 1).all() and (mpc.fail_count == 1).all()
    assert (mpc.fallback_static_count == 1).all() and not mpc.fallback_shift_count.any()  # nothing to shift
    stance = contacts[..., None]
    np.testing.assert_allclose(forces[..., 2].sum(-1), mpc.mass * GRAVITY)  # the weight on the stance feet
    np.testing.assert_array_equal(forces * ~stance, 0.0)
    np.testing.assert_array_equal(forces[..., :2], 0.0)


def test_the_cold_retry_solves_what_the_warm_start_did_not(ctrl):
    cfg = ctrl.cfg.mpc
    B, N = 3, cfg.horizon
    probs = _problems(B, N, seed=1)
    good = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, cfg)
    good.resize(B)
    f_good, ok_good = good.solve(*probs)
    mpc = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, cfg)
    mpc.resize(B)
    calls = _failing(mpc, fail_attempts={0})
    forces, ok = mpc.solve(*probs)
    assert calls == [B, B]  # every env retried
    assert ok.all() and ok_good.all()
    assert (mpc.retry_count == 1).all() and not mpc.fail_count.any()
    # the cold start's solution: as good as the warm start's (the QP is flat in some directions, so the
    # forces themselves may differ by tens of N at the solver's tolerance)
    Hs, Hc, g = mpc.matrices(*probs[:4])
    for e in range(B):
        cost = [0.5 * u @ (Hs[e] + Hc) @ u + g[e] @ u for u in (forces[e].reshape(-1), f_good[e].reshape(-1))]
        assert cost[0] == pytest.approx(cost[1], rel=1e-3), cost


def test_a_failed_qp_with_a_previous_solution_uses_it_shifted_by_one_step(ctrl):
    cfg = ctrl.cfg.mpc
    B, N = 3, cfg.horizon
    mpc = BatchedConvexMPC(ctrl.mass, ctrl.inertia_b, cfg)
    mpc.resize(B)
    x0, xref, r, yaw, contacts = _problems(B, N, seed=2)
    prev, ok = mpc.solve(x0, xref, r, yaw, contacts)
    assert ok.all()
    nxt = np.roll(contacts, -1, axis=1)  # the schedule one step later
    calls = _failing(mpc, fail_attempts={0, 1})
    forces, ok = mpc.solve(x0, xref, r, yaw, nxt)
    assert calls == [B, B] and not ok.any()
    assert (mpc.retry_count == 1).all() and (mpc.fail_count == 1).all()
    assert (mpc.fallback_shift_count == 1).all() and not mpc.fallback_static_count.any()
    shifted = np.concatenate([prev[:, 1:], prev[:, -1:]], axis=1) * nxt[..., None]
    lim = np.array([cfg.mu * cfg.fz_max, cfg.mu * cfg.fz_max, cfg.fz_max])
    lo = nxt[..., None] * np.array([-lim[0], -lim[1], cfg.fz_min])
    expected = project_to_cone(np.clip(shifted, lo, nxt[..., None] * lim), cfg.mu, cfg.friction_cone)
    np.testing.assert_allclose(forces, expected, atol=1e-12)
    assert np.abs(forces - prev).max() > 1.0  # shifted, not the old solution itself
    # a previous solution that carries under 30 % of the weight is not used: the static stance
    mpc.prev_u[:] *= 0.1
    _failing(mpc, fail_attempts={0, 1})
    forces, ok = mpc.solve(x0, xref, r, yaw, contacts)
    assert (mpc.fallback_static_count == 1).all()
    np.testing.assert_allclose(forces[..., 2].sum(-1), mpc.mass * GRAVITY)


def _commands(B=1, goal=(1.0, 0.0, 0.0)):
    g = np.tile(np.asarray(goal, dtype=float)[None, None], (B, 1, 1))
    return Commands(np.zeros((B, 1, 3)), g, np.ones(B, int), np.zeros(B, int), np.full(B, 10.0), np.full(B, 10.0))


def _sim(B, seconds, ctrl, cm, on_step=None):
    sim = Simulation(B, SimConfig(dt=0.005, decimation=1, nthread=1), Randomization.evaluation(), seed=0)
    st = sim.reset()
    ctrl.reset(np.arange(B), cm, st)
    start = st.pose_w.copy()
    for n in range(int(round(seconds / ctrl.control_dt))):
        cmd = ctrl.act(st, cm)
        assert np.isfinite(cmd.tau).all() and np.isfinite(cmd.dq).all()
        st = sim.step(cmd)
        if on_step is not None:
            on_step(n, st)
        assert not st.fallen.any()
    return st, start


def test_qp_failures_inside_the_controller_are_counted_per_episode():
    """An MPC whose QPs never solve (iteration budget 1) runs on its fallbacks and counts every failure."""
    ctrl = MPCController(replace(MPCControllerConfig(), mpc=replace(MPCConfig(), max_iter=1)))
    _sim(1, 0.3, ctrl, _commands(goal=(0.0, 0.0, 0.0)))
    ev = ctrl.episode_events(0)
    assert ev["mpc_solves"] >= 10 and ev["qp_failures"] == ev["mpc_solves"]
    assert ev["qp_fallback_shift"] + ev["qp_fallback_static"] == ev["qp_failures"] and ev["qp_fallback_shift"] > 0
    assert ev["controller_errors"] == 0


def test_a_planner_error_at_reset_makes_the_env_hold_its_pose(monkeypatch):
    def broken(self, goals_w, state_w, t=0.0):
        raise PlannerError("ruckig failed", {})
    monkeypatch.setattr(LookaheadPlanner, "reset", broken)
    ctrl = MPCController()
    st, start = _sim(1, 1.0, ctrl, _commands())
    assert ctrl.episode_events(0)["planner_errors"] == 1
    np.testing.assert_allclose(ctrl.ref_pos[0], np.tile(start[0], (ctrl.cfg.mpc.horizon + 1, 1)))
    assert not ctrl.ref_vel[0].any()
    assert np.linalg.norm(st.base_pos_w[0, :2] - start[0, :2]) < 0.05  # stood where it was
    assert ctrl.gait.stance().all()


def test_a_planner_error_mid_episode_holds_that_env_only_and_is_counted_once(monkeypatch):
    """Env 0's planner fails at 0.5 s: from then on env 0's reference is its pose at that moment, at rest,
    and its planner is not asked again; env 1 walks on."""
    real = LookaheadPlanner.update
    failing = []

    def update(self, t, state_w, goal_index, ref_now=None):
        if t >= 0.5 and self is failing[0]:
            raise PlannerError("ruckig failed", {})
        return real(self, t, state_w, goal_index, ref_now)
    monkeypatch.setattr(LookaheadPlanner, "update", update)
    ctrl = MPCController()
    held = {}

    def on_step(n, st):
        if not failing:
            failing.append(ctrl.planners[0])
        if ctrl.holding[0] and "pose" not in held:
            held["pose"] = ctrl.ref_hold[0].copy()
            held["dist"] = []
        if "pose" in held:
            held["dist"].append(float(np.linalg.norm(st.base_pos_w[0, :2] - held["pose"][:2])))
    cm = _commands(2)
    st, start = _sim(2, 1.5, ctrl, cm, on_step)
    ev0, ev1 = ctrl.episode_events(0), ctrl.episode_events(1)
    assert ev0["planner_errors"] == 1 and ev1["planner_errors"] == 0
    assert ctrl.holding.tolist() == [True, False]
    np.testing.assert_allclose(ctrl.ref_pos[0, 0], held["pose"])
    assert not ctrl.ref_vel[0].any()
    assert 0.05 < held["pose"][0] < 0.9  # it had set off toward the goal 1 m ahead
    assert st.base_pos_w[1, 0] - start[1, 0] > held["pose"][0] - start[0, 0] + 0.1  # env 1 went on
    # env 0, at 1.6 m/s when its planner failed, brakes within 0.5 m and walks back toward the held pose
    assert st.planar_speed[0] < 0.3 and max(held["dist"]) < 0.5 and held["dist"][-1] < max(held["dist"]) - 0.02
