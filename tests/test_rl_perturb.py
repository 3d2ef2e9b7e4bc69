"""Training perturbations (smoothturn.rl.perturb): latency, weak motors, pushes, checked against a
simulation stepped at the physics rate and against MuJoCo's own limits."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from smoothturn import go2
from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.rl.perturb import Perturber, TrainingPerturbation
from smoothturn.sim import MotorCommand, Randomization, SimConfig, Simulation


def _pair(num_envs=3):
    """A 4-substep simulation and a 1-substep reference from the same start states."""
    sim = Simulation(num_envs, SimConfig(decimation=4, nthread=1), Randomization(), seed=3)
    ref = Simulation(num_envs, SimConfig(decimation=1, nthread=1), Randomization(), seed=3)
    ref.state[:] = sim.state
    ref.sensordata[:] = sim.sensordata
    return sim, ref


def _cmd(num_envs, offset):
    q = np.tile(go2.DEFAULT_JOINT_POS, (num_envs, 1)) + offset
    return MotorCommand.pd(q, go2.PD_KP, go2.PD_KD)


def test_hold_steps_keep_the_previous_command_on_for_that_many_physics_steps():
    sim, ref = _pair()
    a, b = _cmd(3, 0.0), _cmd(3, 0.3)
    sim.step(a)
    for _ in range(4):
        ref.step(a)
    sim.step(b, hold_steps=np.array([0, 2, 4]))
    finals = {}
    for hold in (0, 2, 4):
        r = Simulation(3, SimConfig(decimation=1, nthread=1), Randomization(), seed=3)
        r.state[:] = ref.state
        for k in range(4):
            r.step(a if k < hold else b)
        finals[hold] = r.state.copy()
    for env, hold in enumerate((0, 2, 4)):
        np.testing.assert_allclose(sim.state[env], finals[hold][env], atol=1e-9)
    assert not np.allclose(finals[0], finals[2])


def test_a_freshly_reset_env_takes_its_first_command_at_once():
    sim, ref = _pair(1)
    b = _cmd(1, 0.3)
    sim.step(b, hold_steps=np.array([4]))
    for _ in range(4):
        ref.step(b)
    np.testing.assert_allclose(sim.state, ref.state, atol=1e-9)


def test_delayed_state_is_the_state_that_many_physics_steps_ago():
    sim, ref = _pair()
    a = _cmd(3, 0.2)
    sim.step(a)
    states = []
    for _ in range(4):
        states.append(ref.step(a))
    got = sim.delayed_state(np.array([0, 1, 3]))
    for env, k in enumerate((0, 1, 3)):
        np.testing.assert_allclose(got.joint_pos[env], states[3 - k].joint_pos[env], atol=1e-9)
        np.testing.assert_allclose(got.base_pos_w[env], states[3 - k].base_pos_w[env], atol=1e-9)
    with pytest.raises(ValueError):
        sim.delayed_state(np.array([0, 0, 4]))


def test_perturber_draws_levels_in_range_and_scales_the_motors():
    sim = Simulation(64, SimConfig(nthread=1), Randomization(), seed=0)
    cfg = TrainingPerturbation(latency_ms=(0.0, 20.0), motor_strength=(0.8, 1.2), push_max=1.5)
    p = Perturber(cfg, sim, seed=0, control_dt=0.02)
    p.reset(np.arange(64))
    n = p.obs_delay + p.cmd_delay
    assert n.min() >= 0 and n.max() <= 4 and (p.cmd_delay - p.obs_delay).min() >= 0
    assert len(set(n.tolist())) > 2
    assert 0.8 <= p.strength.min() and p.strength.max() <= 1.2
    for i in (0, 17):
        np.testing.assert_allclose(sim.models[i].jnt_actfrcrange[1:, 1], go2.TORQUE_LIMIT * p.strength[i])
    cmd = p.command(_cmd(64, 0.0))
    np.testing.assert_allclose(cmd.kp[:, 0], go2.PD_KP * p.strength)
    with pytest.raises(ValueError, match="at most 35 ms"):
        Perturber(TrainingPerturbation(latency_ms=(0.0, 40.0)), sim, 0, 0.02)
    with pytest.raises(ValueError):
        TrainingPerturbation(motor_strength=(1.2, 0.8))


def test_pushes_change_the_trunk_velocity_by_at_most_push_max_when_due():
    sim = Simulation(32, SimConfig(nthread=1), Randomization(), seed=0)
    p = Perturber(TrainingPerturbation(push_max=1.5, push_interval=(0.1, 0.1)), sim, seed=0, control_dt=0.02)
    p.reset(np.arange(32))
    i = 1 + sim.model.nq
    for step in range(5):
        before = sim.state[:, i:i + 2].copy()
        p.push()
        dv = np.linalg.norm(sim.state[:, i:i + 2] - before, axis=1)
        if step < 5 and abs(step * 0.02 - 0.1) < 1e-9:
            assert (dv > 0).all() and dv.max() <= 1.5
        else:
            assert (dv == 0).all()


def test_training_env_under_perturbations_keeps_the_episodes_goals_and_runs():
    base = EnvConfig.for_task("smoothturn", num_envs=8, sim=SimConfig(nthread=1))
    pert = dataclasses.replace(base, perturb=TrainingPerturbation(latency_ms=(0.0, 20.0), motor_strength=(0.8, 1.2),
                                                                  push_max=1.0))
    e0, e1 = NavEnv(base), NavEnv(pert)
    assert e0.perturber is None and e1.perturber is not None
    np.testing.assert_array_equal(e0.tracker.goals_w, e1.tracker.goals_w)  # same goals: the draws are separate
    np.testing.assert_array_equal(e0.sim.state, e1.sim.state)
    for _ in range(30):
        obs, rew, done, _ = e1.step(torch.zeros(8, 12))
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert EnvConfig.from_dict(pert.to_dict()) == pert


def test_probability_leaves_that_fraction_of_episodes_nominal_and_keeps_the_stream_at_one():
    sim = Simulation(400, SimConfig(nthread=1), Randomization(), seed=0)
    kw = dict(latency_ms=(5.0, 20.0), motor_strength=(0.8, 0.9), push_max=1.5)
    full = Perturber(TrainingPerturbation(**kw), sim, seed=0, control_dt=0.02)
    part = Perturber(TrainingPerturbation(**kw, probability=0.25), sim, seed=0, control_dt=0.02)
    full.reset(np.arange(400))
    part.reset(np.arange(400))
    nominal = part.strength == 1.0
    # nominal means all three off together; the rest keep the draws of the fully perturbed stream
    np.testing.assert_array_equal(nominal, (part.obs_delay + part.cmd_delay) == 0)
    np.testing.assert_array_equal(nominal, np.isinf(part.next_push))
    assert 0.65 < nominal.mean() < 0.85
    np.testing.assert_array_equal(part.strength[~nominal], full.strength[~nominal])
    np.testing.assert_array_equal(part.next_push[~nominal], full.next_push[~nominal])
    with pytest.raises(ValueError, match="probability"):
        TrainingPerturbation(probability=0.0)
