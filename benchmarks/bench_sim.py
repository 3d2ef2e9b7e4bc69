"""Batched simulation throughput: Simulation.step (command → physics → RobotState with contacts and
fall checks) against raw ``mujoco.rollout`` of the same models, envs and controls, same run.

    python benchmarks/bench_sim.py [--envs 1024] [--threads 2] [--steps 25] [--rounds 5]

Rounds alternate between the two so background load hits both alike; medians are reported.
"""
from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from smoothturn import go2
from smoothturn.sim import MotorCommand, Randomization, SimConfig, Simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=25, help="policy steps per round")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    B = args.envs
    sim = Simulation(B, SimConfig(nthread=args.threads), Randomization.evaluation(), seed=0)
    rng = np.random.default_rng(0)
    targets = go2.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((B, 12))
    cmd = MotorCommand.pd(targets, 60.0, 3.0)  # standing robots: four feet in contact
    sim.step(cmd)
    raw_state = sim.state.copy()
    ctrl = np.repeat((60.0 * targets)[:, None, :], sim.config.decimation, axis=1)
    out_s = np.zeros((B, sim.config.decimation, sim.nstate))
    out_d = np.zeros((B, sim.config.decimation, sim.model.nsensordata))
    runner = mujoco.rollout.Rollout(nthread=args.threads)

    def raw_round():
        nonlocal raw_state
        t = time.perf_counter()
        for _ in range(args.steps):
            runner.rollout(sim.models, sim._datas, raw_state, ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL,
                           skip_checks=True, nstep=sim.config.decimation, state=out_s, sensordata=out_d)
            raw_state = out_s[:, -1].copy()
        return args.steps * B / (time.perf_counter() - t)

    def wrapped_round():
        t = time.perf_counter()
        for _ in range(args.steps):
            st = sim.step(cmd)
            _ = st.fallen, st.foot_contact, st.pose_w
        return args.steps * B / (time.perf_counter() - t)

    raw, wrapped = [], []
    for _ in range(args.rounds):
        raw.append(raw_round())
        wrapped.append(wrapped_round())
    r, w = float(np.median(raw)), float(np.median(wrapped))
    print(f"envs {B}, threads {args.threads}, dt {sim.config.dt}, decimation {sim.config.decimation}")
    print(f"raw mujoco.rollout : {r:9.0f} policy steps/s ({r * sim.config.decimation:9.0f} physics steps/s)")
    print(f"Simulation.step    : {w:9.0f} policy steps/s (state readout, contacts, fall checks)")
    print(f"ratio wrapper/raw  : {w / r:.3f}  (goal >= 0.85)")
    print(f"falls during benchmark: {int(sim.get_state().fallen.sum())} of {B}")


if __name__ == "__main__":
    main()
