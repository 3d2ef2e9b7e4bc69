"""Perturbations (eval/perturb.py), effort metrics (eval/effort.py), ``smoothturn stress`` and the Ray backend."""
import json
from dataclasses import fields

import mujoco
import numpy as np
import pytest

from smoothturn import cli, go2
from smoothturn.controllers import Stand
from smoothturn.eval import EpisodeBatch, evaluate
from smoothturn.eval.effort import EffortMeter, cost_of_transport, positive_work
from smoothturn.eval.perturb import (
    AXES,
    Perturbation,
    PerturbationError,
    latency_steps,
    parse_levels,
    push_schedule,
)
from smoothturn.sim import MotorCommand, Randomization, RobotState, SimConfig, Simulation
from smoothturn.task import Thresholds
from smoothturn.tracks import paper_track

TH = Thresholds.parse("0.2,30,0.5,60")
FAST = dict(progress=False, plots=False, jobs=1)
NEUTRAL = {a: v[0] for a, v in AXES.items()}


def _stand_cmd(n):
    return MotorCommand.pd(np.tile(go2.DEFAULT_JOINT_POS, (n, 1)), 40.0, 1.0)


def _batch(p, controller=None, episodes=(0, 1), time_limit=2.0, rand=None):
    return EpisodeBatch(controller or Stand(), paper_track("90ccw"), TH, list(episodes), 0, time_limit,
                        randomization=rand, perturbation=p)


def _rows(res):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in res.runs]


# --------------------------------------------------------------------------- parsing and bad input


def test_parse_and_bad_input():
    assert Perturbation.parse("push=0.5") == Perturbation("push", 0.5)
    assert parse_levels("payload", "0, 2.5,5") == [0.0, 2.5, 5.0]
    for bad, what in [("pus=1", "unknown perturbation axis"), ("push", "not AXIS=LEVEL"), ("push=", "not AXIS=LEVEL"),
                      ("push=abc", "not a number"), ("push=-1", ">= 0"), ("friction=0", "> 0"),
                      ("motor=nan", "finite")]:
        with pytest.raises(PerturbationError, match=what):
            Perturbation.parse(bad)
    with pytest.raises(PerturbationError, match="comma-separated"):
        parse_levels("push", "0,,1")
    with pytest.raises(PerturbationError, match="repeats"):
        parse_levels("push", "0,0")
    with pytest.raises(PerturbationError, match="multiple of the sim dt"):
        latency_steps(7.0, 0.005)
    assert latency_steps(30.0, 0.005) == (3, 3) and latency_steps(25.0, 0.005) == (2, 3)


def test_cli_errors_are_one_line(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("smoothturn.eval.cli",))
    assert cli.main(["stress", "--axis", "push", "--levels", "0,fast", "--controller", "stand",
                     "--out", str(tmp_path)]) == 2
    assert "push level 'fast' is not a number" in capsys.readouterr().err
    assert cli.main(["eval", "--perturb", "latency=12", "--controller", "stand", "--track", "90ccw",
                     "--out", str(tmp_path)]) == 2
    assert "latency 12 ms is not a multiple of the sim dt 5 ms" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["stress", "--axis", "wind", "--levels", "1"])
    assert "invalid choice: 'wind'" in capsys.readouterr().err


# --------------------------------------------------------------------------- each axis on a standing robot


def test_push_changes_trunk_velocity_by_the_asked_amount():
    level = 0.8
    b = _batch(Perturbation("push", level), time_limit=3.0)
    plain = _batch(None, time_limit=3.0)
    times, dirs = push_schedule(0, 0, 3.0)
    assert len(times) >= 1 and np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    first = int(round(times[0] / b.control_dt))
    nq = b.sim.model.nq
    seen = []
    real_step = b.sim.step

    def spy(cmd):  # the velocity the physics starts the pushed control step from
        seen.append(b.sim.state[:, 1 + nq:1 + nq + 3].copy())
        return real_step(cmd)

    for n in range(first + 1):
        if n == first:
            before = b.state.base_lin_vel_w.copy()
            b.sim.step = spy
        b.step()
        plain.step()
    dv = seen[0][0] - before[0]
    assert np.allclose(dv[:2], level * dirs[0], atol=1e-12) and dv[2] == 0.0
    assert np.linalg.norm(dv[:2]) == pytest.approx(level, abs=1e-12)
    # after the 20 ms control step the trunk still moves by about the push relative to the unpushed twin
    diff = b.state.base_lin_vel_w[0, :2] - plain.state.base_lin_vel_w[0, :2]
    assert np.linalg.norm(diff) == pytest.approx(level, rel=0.2)
    assert b.layer.pushes_done[0][0][0] == pytest.approx(times[0])


@pytest.mark.slow
def test_same_seed_same_pushes_for_two_controllers_and_levels():
    a = _batch(Perturbation("push", 1.0), Stand(), episodes=[3, 4], time_limit=10.0).run()
    from smoothturn.controllers import make
    b = _batch(Perturbation("push", 1.0), make("smoothturn"), episodes=[3, 4], time_limit=10.0).run()
    for j in range(2):  # the policy's batch stops when its episodes end: compare what both met
        n = len(b.layer.pushes_done[j])
        assert n >= 2 and a.layer.pushes_done[j][:n] == b.layer.pushes_done[j]
    # a record counts the pushes before its episode ended (the policy succeeds early, Stand times out)
    rec_a, rec_b = a.records()[0], b.records()[0]
    assert rec_b["outcome"] == "success" and rec_a["outcome"] == "timeout"
    times, _ = push_schedule(0, 3, 10.0)
    assert rec_a["perturb"]["pushes"] == len(times)
    assert rec_b["perturb"]["pushes"] == int(np.sum(times < rec_b["time"])) < len(times)
    t1, d1 = push_schedule(0, 3, 10.0)
    t2, d2 = push_schedule(0, 3, 10.0)
    assert np.array_equal(t1, t2) and np.array_equal(d1, d2)
    t3, _ = push_schedule(0, 4, 10.0)
    assert not np.array_equal(t1[:3], t3[:3])  # another episode, other times
    assert np.allclose(t1 / 0.02, np.round(t1 / 0.02)) and t1[0] >= 0.5 and np.all(np.diff(t1) >= 1.0 - 1e-9)


def test_payload_changes_total_mass_and_the_weight_on_the_feet():
    rand = Randomization(init_joint_scale=(1.0, 1.0))
    plain = _batch(None, time_limit=1.0, rand=rand)
    b = _batch(Perturbation("payload", 4.0), time_limit=1.0, rand=rand)
    m0 = plain.sim.models[0].body_mass.sum()
    assert b.sim.models[0].body_mass.sum() == pytest.approx(m0 + 4.0)
    tid = b.sim.model.body("base").id
    ratio = b.sim.models[0].body_mass[tid] / plain.sim.models[0].body_mass[tid]
    assert np.allclose(b.sim.models[0].body_inertia[tid], plain.sim.models[0].body_inertia[tid] * ratio)
    for batch in (plain, b):
        for _ in range(50):
            batch.step()
    w_plain = plain.state.foot_force.sum(1).mean()
    w = b.state.foot_force.sum(1).mean()  # touch sensors carry the total weight once standing still
    assert w_plain == pytest.approx(m0 * 9.81, rel=0.05)
    assert w - w_plain == pytest.approx(4.0 * 9.81, rel=0.1)


def test_friction_scales_the_contact_friction_mujoco_uses():
    plain = _batch(None)
    b = _batch(Perturbation("friction", 0.3))
    d = mujoco.MjData(b.sim.model)
    for i in range(2):
        assert b.sim.friction[i] == pytest.approx(0.3 * plain.sim.friction[i])
        mujoco.mj_setState(b.sim.models[i], d, b.sim.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        d.qpos[2] -= 0.01  # press the feet into the floor so that contacts exist
        mujoco.mj_forward(b.sim.models[i], d)
        assert d.ncon >= 4
        assert np.allclose(d.contact.friction[:d.ncon, 0], 0.3 * plain.sim.friction[i])
    assert b.initial["friction"] == pytest.approx(0.3 * plain.initial["friction"])


def test_latency_delays_the_command_and_the_state_by_the_asked_steps():
    p = Perturbation("latency", 30.0)  # 6 physics steps of 5 ms: 3 on the state read, 3 on the command
    obs, delay = latency_steps(30.0, 0.005)
    sim = Simulation(1, SimConfig(decimation=p.sim_decimation(4, 0.005), nthread=1), Randomization())
    assert sim.config.decimation == 1  # gcd(4, 3, 3)
    sim.reset()
    layer = p.layer(sim, [0], 0, 0.02, 10.0)
    applied = []

    def record(cmd):
        applied.append(float(cmd.tau[0, 0]))
        return sim.step(cmd)

    state = sim.get_state()
    for k in range(5):
        seen = layer.observe(state)
        assert seen.time[0] == pytest.approx(max(0.0, state.time[0] - obs * 0.005))
        cmd = _stand_cmd(1)
        cmd.tau[:] = k + 1.0  # a command that names its control step
        state = layer.step(cmd, 0.02 * k, record)
    # physics step i gets the command sent at control step floor((i - delay) / 4); before the first arrives, the first
    expect = [max(1.0, (i - delay) // 4 + 1.0) for i in range(20)]
    assert applied == expect


def test_motor_scales_limits_and_torque():
    b = _batch(Perturbation("motor", 0.6))
    assert np.allclose(b.sim.models[1].jnt_actfrcrange[1:, 1], 0.6 * go2.TORQUE_LIMIT)
    sent = []
    b.layer.step(_stand_cmd(2), 0.0, lambda c: sent.append(c) or b.sim.step(c))
    assert np.allclose(sent[0].kp, 0.6 * 40.0) and np.allclose(sent[0].kd, 0.6 * 1.0)
    assert np.allclose(b.effort.limit, 0.6 * go2.TORQUE_LIMIT)


def test_noise_is_bounded_seeded_and_only_on_what_the_controller_reads():
    b = _batch(Perturbation("noise", 2.0))
    c = _batch(Perturbation("noise", 2.0))
    s = b.state
    seen = b.seen
    assert not np.array_equal(seen.joint_pos, s.joint_pos)
    assert np.abs(seen.joint_pos - s.joint_pos).max() <= 2.0 * 0.01 + 1e-12
    assert np.abs(seen.joint_vel - s.joint_vel).max() <= 2.0 * 1.5 + 1e-12
    assert np.allclose(np.linalg.norm(seen.projected_gravity_b, axis=1), 1.0)
    assert np.array_equal(seen.joint_pos, c.seen.joint_pos)  # same seed → same noise
    # Stand's command ignores what it reads, so the physics under noise is the plain physics to the
    # bit: the noise reaches the controller's view only, never the simulated robot.
    plain = _batch(None)
    for _ in range(10):
        b.step()
        plain.step()
    for f in fields(RobotState):
        np.testing.assert_array_equal(getattr(b.state, f.name), getattr(plain.state, f.name), err_msg=f.name)
    assert not np.array_equal(b.seen.joint_pos, b.state.joint_pos)  # the view is still noisy
    assert not np.array_equal(b.seen.base_ang_vel_b, b.state.base_ang_vel_b)


@pytest.mark.slow
@pytest.mark.parametrize("axis", list(AXES))
def test_neutral_level_is_the_plain_evaluation_and_others_are_not(axis):
    kw = dict(controllers=["smoothturn"], tracks=["90ccw"], thresholds=["0.2,30,0.5,60"], episodes=3, **FAST)
    plain = evaluate(**kw)
    neutral = evaluate(**kw, perturb=Perturbation(axis, NEUTRAL[axis]))
    assert _rows(neutral) == _rows(plain)
    strong = {"push": 1.5, "friction": 0.2, "payload": 5.0, "motor": 0.5, "latency": 40.0, "noise": 2.0}[axis]
    other = evaluate(**kw, perturb=Perturbation(axis, strong))
    assert _rows(other)[0]["perturb"] == {"axis": axis, "level": strong}
    assert _rows(other)[0]["time_mean"] != _rows(plain)[0]["time_mean"] or \
        _rows(other)[0]["fall_rate"] != _rows(plain)[0]["fall_rate"]


# --------------------------------------------------------------------------- effort metrics


def test_cost_of_transport_of_standing_still_is_zero():
    T = 50
    tau = np.tile(np.array([0.5, -3.0, 8.0] * 4), (T, 1))  # holding the weight
    q = np.tile(go2.DEFAULT_JOINT_POS, (T + 1, 1))  # not moving
    w = positive_work(tau, q)
    assert w == 0.0 and cost_of_transport(w, 15.0, 0.0) == 0.0
    assert cost_of_transport(1.0, 15.0, 0.0) is None


def test_positive_work_and_cot_of_a_constant_force_move_match_hand_computation():
    """A 2 kg block pushed by a constant 3 N along a frictionless slide for 1 s (MuJoCo):
    work = F Δx = ½ m v² = F² t² / (2 m); CoT = F Δx / (m g Δx) = F / (m g)."""
    m, F, dt, n = 2.0, 3.0, 0.001, 1000
    model = mujoco.MjModel.from_xml_string(f"""
    <mujoco><option timestep="{dt}" gravity="0 0 -9.81" integrator="RK4"/>
      <worldbody><body><joint name="x" type="slide" axis="1 0 0"/>
        <geom type="box" size=".1 .1 .1" mass="{m}" contype="0" conaffinity="0"/></body></worldbody>
      <actuator><motor joint="x"/></actuator></mujoco>""")
    d = mujoco.MjData(model)
    d.ctrl[0] = F
    q = [d.qpos[0]]
    tau = []
    for _ in range(n):
        tau.append(d.qfrc_actuator[0] if d.time > 0 else F)
        mujoco.mj_step(model, d)
        q.append(d.qpos[0])
    w = positive_work(np.array(tau)[:, None], np.array(q)[:, None])
    t = n * dt
    assert w == pytest.approx(F ** 2 * t ** 2 / (2 * m), rel=1e-6)
    assert w == pytest.approx(0.5 * m * d.qvel[0] ** 2, rel=1e-6)
    assert cost_of_transport(w, m, d.qpos[0]) == pytest.approx(F / (m * 9.81), rel=1e-6)
    # negative work (braking) does not count
    assert positive_work(-np.array(tau)[:, None], np.array(q)[:, None]) == 0.0


def test_meter_torques_are_the_ones_mujoco_applies():
    """Replay the step in MuJoCo from the same state and controls, one physics step at a time: the
    meter's torque of each step is MuJoCo's own joint actuator force of that step."""
    sim = Simulation(2, SimConfig(nthread=1), Randomization.evaluation(), seed=3)
    sim.reset()
    meter = EffortMeter(sim)
    cmd = MotorCommand.pd(np.tile(go2.DEFAULT_JOINT_POS + 0.3, (2, 1)), 40.0, 1.0,
                          tau=np.full((2, 12), 30.0))  # large enough to saturate some joints
    start = sim.state.copy()
    meter.step(sim.step, cmd, np.ones(2, dtype=bool))
    dec = sim.config.decimation
    assert meter.last_tau.shape == (2, dec, 12)
    d = mujoco.MjData(sim.model)
    for i in range(2):
        mujoco.mj_setState(sim.models[i], d, start[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        d.ctrl[:] = sim._ctrl[i, 0]  # the controls the simulation handed MuJoCo
        for k in range(dec):
            mujoco.mj_step(sim.models[i], d)  # qfrc_actuator: the force applied during this step
            np.testing.assert_allclose(meter.last_tau[i, k], d.qfrc_actuator[6:], rtol=0, atol=1e-9)
        replay = np.empty_like(start[i])
        mujoco.mj_getState(sim.models[i], d, replay, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        # the replay is the step that ran (to rounding: the rollout's solver warm start is not in the state)
        np.testing.assert_allclose(replay, sim.state[i], rtol=0, atol=1e-9)
    assert np.any(np.abs(meter.last_tau) >= meter.limit[:, None] - 1e-9)  # some joints saturated
    assert meter.peak.max() == pytest.approx(1.0)
    assert np.all(meter.work > 0)


def test_every_record_and_row_has_the_effort_metrics():
    res = evaluate(["smoothturn", "stand"], ["90ccw"], ["0.2,30,0.5,60"], episodes=2, time_limit=2.5, **FAST)
    for cell in res.cells:
        for r in cell.records:
            assert r["cost_of_transport"] is not None and r["cost_of_transport"] >= 0
            assert 0 < r["peak_torque_ratio"] <= 1.0 + 1e-9
            assert r["foot_slip"] is not None and r["foot_slip"] >= 0
        assert cell.row["cost_of_transport"] == pytest.approx(np.mean([r["cost_of_transport"] for r in cell.records]))
    walk, stand = (c.row for c in res.cells)
    assert walk["cost_of_transport"] > 0.1 and walk["base_angular_jerk"] > stand["base_angular_jerk"]
    assert res.cells[1].records[0]["positive_work"] < 0.05 * res.cells[0].records[0]["positive_work"]
    res.metrics = True
    assert "CoT" in res.table() and "slip" in res.table()


# --------------------------------------------------------------------------- stress CLI and resume


def test_stress_writes_json_table_plot_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("smoothturn.eval.cli",))
    args = ["stress", "--controller", "stand", "--controller", "smoothturn", "--track", "90ccw", "--threshold",
            "0.2,30,0.5,60", "--axis", "push", "--levels", "0,1.5", "--episodes", "2", "--time-limit", "1.5",
            "--jobs", "1", "--no-progress", "--out", str(tmp_path)]
    assert cli.main(args) == 0
    doc = json.loads((tmp_path / "stress.json").read_text())
    assert doc["axis"] == "push" and doc["levels"] == [0.0, 1.5]
    assert sorted((r["controller"], r["level"]) for r in doc["runs"]) == [
        ("smoothturn", 0.0), ("smoothturn", 1.5), ("stand", 0.0), ("stand", 1.5)]
    assert all(r["cost_of_transport"] is not None for r in doc["runs"])
    assert (tmp_path / "plots" / "stress_push_90ccw.png").stat().st_size > 1000
    assert "push 1.5 m/s" in (tmp_path / "stress.md").read_text()
    stamps = {f: f.stat().st_mtime_ns for f in tmp_path.glob("cells/*/cell.json")}
    assert len(stamps) == 4
    assert cli.main(args) == 0  # every cell reused: none rewritten
    assert {f: f.stat().st_mtime_ns for f in tmp_path.glob("cells/*/cell.json")} == stamps
    assert json.loads((tmp_path / "stress.json").read_text())["runs"] == doc["runs"]


def test_stress_all_is_the_preset_and_each_row_is_its_own_evaluation(tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("smoothturn.eval.cli",))
    common = dict(tracks=["90ccw"], thresholds=["0.2,30,0.5,60"], episodes=2, time_limit=1.5, jobs=1, progress=False,
                  plots=False)
    args = ["stress", "--axis", "all", "--controller", "smoothturn", "--track", "90ccw", "--threshold", "0.2,30,0.5,60",
            "--episodes", "2", "--time-limit", "1.5", "--jobs", "1", "--no-progress", "--no-plots",
            "--out", str(tmp_path)]
    assert cli.main(args) == 0
    doc = json.loads((tmp_path / "robustness.json").read_text())
    assert [(r["axis"], r["level"]) for r in doc["runs"]] == [("none", None), ("latency", 20.0), ("motor", 0.8),
                                                              ("payload", 5.0), ("push", 1.5), ("friction", 0.4)]
    plain = evaluate(controllers=["smoothturn"], **common).runs[0]
    payload = evaluate(controllers=["smoothturn"], perturb="payload=5", **common).runs[0]
    keys = ("success_rate", "fall_rate", "time_mean", "goals_reached_mean")
    assert {k: doc["runs"][0][k] for k in keys} == {k: plain[k] for k in keys}
    assert {k: doc["runs"][3][k] for k in keys} == {k: payload[k] for k in keys}
    md = (tmp_path / "robustness.md").read_text()
    assert "| `smoothturn` | payload 5 kg |" in md and "| `smoothturn` | none |" in md
    assert cli.main(args[:3] + ["--levels", "1"] + args[3:]) == 2  # the preset takes no levels


# --------------------------------------------------------------------------- Ray backend


@pytest.mark.slow
def test_ray_backend_gives_the_local_rows_and_resumes(tmp_path):
    ray = pytest.importorskip("ray")
    kw = dict(controllers=["smoothturn", "stand"], tracks=["90ccw"], thresholds=["0.2,30,0.5,60"], episodes=4,
              time_limit=5.0, progress=False, plots=False, perturb=[Perturbation("push", 0), Perturbation("push", 1)])
    local = evaluate(**kw, out_dir=tmp_path / "local", jobs=2)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        remote = evaluate(**kw, out_dir=tmp_path / "ray", backend="ray")
        again = evaluate(**kw, out_dir=tmp_path / "ray", backend="ray")
    finally:
        ray.shutdown()
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    lj = json.loads((tmp_path / "local" / "results.json").read_text())["runs"]
    rj = json.loads((tmp_path / "ray" / "results.json").read_text())["runs"]
    assert len(rj) == 4 and strip(rj) == strip(lj)
    assert strip(remote.runs) == strip(local.runs)
    assert all(c.resumed for c in again.cells) and strip(again.runs) == strip(remote.runs)
