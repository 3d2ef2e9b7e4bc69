"""Simulation: PD standing, falls, torque clamp, determinism, divergence, randomization."""
import copy

import numpy as np
import pytest

from smoothturn import go2
from smoothturn.geometry import quat_rotate_inverse, yaw_to_quat
from smoothturn.sim import MotorCommand, Randomization, SimConfig, Simulation


def test_pd_stand_stays_up_and_zero_command_falls():
    sim = Simulation(2, SimConfig(nthread=1), seed=0)
    sim.reset()
    cmd = MotorCommand.stand(2)
    cmd.kp[1] = 0.0  # env 1: limp (zero command)
    cmd.kd[1] = 0.0
    cmd.q[1] = 0.0
    fell_at = None
    for _ in range(250):  # 5 s at 50 Hz
        st = sim.step(cmd)
        if fell_at is None and st.fallen[1]:
            fell_at = st.time[1]
        assert not st.fallen[0]
    assert st.time[0] == pytest.approx(5.0)
    assert 0.25 < st.base_pos_w[0, 2] < 0.36
    assert st.foot_contact[0].all()
    np.testing.assert_allclose(st.projected_gravity_b[0], [0, 0, -1], atol=0.05)
    assert fell_at is not None and fell_at < 2.0


def _replay_with_torque(sim: Simulation, state0: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """The physics state after one MuJoCo step from ``state0`` with ``torque`` (12,) [N·m] applied
    as plain motor forces (gain 1, no bias): MuJoCo's own dynamics as the reference."""
    import mujoco

    m = copy.copy(sim.models[0])
    m.actuator_gainprm[:, 0] = 1.0
    m.actuator_biasprm[:] = 0.0
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    d.ctrl[:] = torque
    mujoco.mj_step(m, d)
    np.testing.assert_allclose(d.qfrc_actuator[6:], torque, atol=1e-9)  # MuJoCo applied exactly this torque
    out = np.empty_like(state0)
    mujoco.mj_getState(m, d, out, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return out


@pytest.mark.parametrize("gain", [40.0, 100.0])
def test_torque_is_pd_law_and_clamped(gain):
    """One physics step of the simulation equals MuJoCo stepping the same model with the documented
    torque ``clip(kp (q* − q) + kd (dq* − dq) + tau, ±TORQUE_LIMIT)`` applied directly; at kp 100 and
    targets 5 rad away every joint is at its torque limit. (Explicit Euler, so that the PD's velocity
    term is not integrated implicitly and both sides apply the same force.)"""
    sim = Simulation(1, SimConfig(decimation=1, nthread=1, integrator="euler"),
                     Randomization(init_lin_vel=0.3, init_ang_vel=0.3, init_joint_scale=(0.9, 1.1)), seed=4)
    st = sim.reset()
    offset = 5.0 if gain == 100.0 else 0.3
    cmd = MotorCommand(q=go2.DEFAULT_JOINT_POS[None] + offset, dq=np.full((1, 12), 0.5), kp=np.full((1, 12), gain),
                       kd=np.full((1, 12), 1.0), tau=np.full((1, 12), 2.0))
    state0 = sim.state[0].copy()
    pd = gain * (cmd.q[0] - st.joint_pos[0]) + 1.0 * (0.5 - st.joint_vel[0]) + 2.0
    torque = np.clip(pd, -go2.TORQUE_LIMIT, go2.TORQUE_LIMIT)
    assert (np.abs(pd) > go2.TORQUE_LIMIT).all() == (gain == 100.0)
    sim.step(cmd)
    np.testing.assert_allclose(sim.state[0], _replay_with_torque(sim, state0, torque), rtol=0, atol=1e-9)


def test_same_seed_bit_identical_states():
    def run(seed):
        sim = Simulation(3, SimConfig(nthread=2), Randomization.training(), seed=seed)
        sim.reset()
        rng = np.random.default_rng(5)
        for _ in range(20):
            q = go2.DEFAULT_JOINT_POS + 0.2 * rng.standard_normal((3, 12))
            sim.step(MotorCommand.pd(q, 25.0, 0.6))
        return sim.state.copy(), sim.friction.copy()

    a, fa = run(7)
    b, fb = run(7)
    c, _ = run(8)
    assert np.array_equal(a, b) and np.array_equal(fa, fb)
    assert not np.array_equal(a, c)


def test_per_episode_seeds_do_not_depend_on_env_slot():
    sim1 = Simulation(2, randomization=Randomization.training())
    sim2 = Simulation(3, randomization=Randomization.training())
    s1 = sim1.reset([1], seeds=[123]).base_pos_w[1]
    s2 = sim2.reset([0], seeds=[123]).base_pos_w[0]
    np.testing.assert_array_equal(s1, s2)
    assert sim1.friction[1] == sim2.friction[0]
    lo, hi = Randomization.training().friction
    assert lo <= sim1.friction[1] <= hi


def test_start_pose_and_frames():
    sim = Simulation(1, SimConfig(nthread=1))
    st = sim.reset(start_poses_w=[[1.0, -2.0, 2.5]])
    np.testing.assert_allclose(st.pose_w[0], [1.0, -2.0, 2.5], atol=1e-12)
    q = yaw_to_quat(np.array([2.5]))
    heading_w = np.array([[np.cos(2.5), np.sin(2.5), 0.0]])
    np.testing.assert_allclose(quat_rotate_inverse(q, heading_w), [[1, 0, 0]], atol=1e-12)


def test_nonfinite_command_rejected_and_divergence_frozen():
    sim = Simulation(2, SimConfig(nthread=1))
    sim.reset()
    cmd = MotorCommand.stand(2)
    cmd.tau[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"envs \[1\]"):
        sim.step(cmd)
    # Drive env 1 into a non-finite physics state directly: it is marked diverged and frozen.
    sim.state[1, 5] = np.inf
    st = sim.step(MotorCommand.stand(2))
    assert st.diverged[1] and st.fallen[1] and not st.diverged[0]
    frozen = sim.state[1].copy()
    sim.step(MotorCommand.stand(2))
    assert np.array_equal(sim.state[1], frozen, equal_nan=True)
    st = sim.reset([1])
    assert not st.diverged.any()
