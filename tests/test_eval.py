"""Tests for smoothturn.eval: metrics, the runner's outcomes, seeding, plug-ins, resume, outputs, CLI."""
import csv
import importlib.metadata
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from smoothturn.controllers import Stand
from smoothturn.controllers import base as ctrl_base
from smoothturn.eval import (
    EvalError,
    default_controllers,
    evaluate,
    lower_bound_length,
    lower_bound_time,
    point_mass_time,
    run_cell,
    summarize,
)
from smoothturn.sim import SimConfig
from smoothturn.task import Thresholds
from smoothturn.tracks import Track, paper_track

TH = "0.2,30,0.5,60"
FAST = dict(progress=False, plots=False, jobs=1)


# --------------------------------------------------------------------------- test controllers


class CountingStand(Stand):
    """Stand that counts reset() calls (one per cell batch) and can raise KeyboardInterrupt on the n-th."""

    resets = 0
    interrupt_on = None

    def reset(self, env_ids, commands, state):
        type(self).resets += 1
        if type(self).resets == type(self).interrupt_on:
            raise KeyboardInterrupt


class NaNForFirstEnv(Stand):
    """Stand, except env 0 of the batch gets NaN targets from t = 0.1 s on."""

    def act(self, state, commands):
        cmd = super().act(state, commands)
        if state.time[0] >= 0.1:
            cmd.q[0, 3] = np.nan
        return cmd


class RaisesAfter(Stand):
    """Stand that raises RuntimeError('boom') in act() from t = 0.1 s on."""

    def act(self, state, commands):
        if state.time[0] >= 0.1:
            raise RuntimeError("boom")
        return super().act(state, commands)


class UnbatchedStand(Stand):
    name = "unbatched-stand"
    batched = False


class Lookahead3(Stand):
    """Records the lookahead window it is given."""

    n_lookahead = 3
    seen = []

    def act(self, state, commands):
        type(self).seen.append(commands.lookahead_b.shape)
        return super().act(state, commands)


def spec(cls) -> str:
    return f"{__name__}:{cls.__name__}"


# --------------------------------------------------------------------------- metrics


def test_summarize_rates_and_success_only_times():
    recs = ([{"outcome": "success", "time": t, "path_length": 2 * t, "goals_reached": 3} for t in (4.0, 5.0, 6.0)]
            + [{"outcome": "fall", "time": 1.0, "path_length": 9.0, "goals_reached": 1}] * 2
            + [{"outcome": "timeout", "time": 10.0, "path_length": 1.0, "goals_reached": 2}] * 4
            + [{"outcome": "error", "time": 0.5, "path_length": 0.0, "goals_reached": 0}])
    s = summarize(recs)
    assert s["episodes"] == 10
    assert (s["success_rate"], s["fall_rate"], s["timeout_rate"], s["error_rate"]) == (0.3, 0.2, 0.4, 0.1)
    assert s["time_mean"] == pytest.approx(5.0)
    assert s["time_std"] == pytest.approx(np.std([4.0, 5.0, 6.0]))
    assert s["mean_speed"] == pytest.approx(2.0)
    assert s["goals_reached_mean"] == pytest.approx((9 + 2 + 8) / 10)
    none = summarize([{"outcome": "timeout", "time": 10.0, "path_length": 0.0, "goals_reached": 0}])
    assert none["time_mean"] is None and none["time_std"] is None and none["mean_speed"] is None
    with pytest.raises(ValueError):
        summarize([{"outcome": "exploded", "time": 1.0, "path_length": 0.0}])


def test_point_mass_lower_bound():
    a = 9.81
    # long track: accelerate to 3.5 m/s (0.624 m) then cruise
    assert point_mass_time(9.0, 3.5, a) == pytest.approx(3.5 / a + (9.0 - 3.5 ** 2 / (2 * a)) / 3.5)
    assert point_mass_time(0.2, 3.5, a) == pytest.approx(math.sqrt(2 * 0.2 / a))  # never reaches v_max
    assert point_mass_time(9.0, 3.5, a, v0=0.5) < point_mass_time(9.0, 3.5, a)
    t = paper_track("60cw")
    assert lower_bound_length(t) == pytest.approx(9.0)
    # reach slack: first leg end cut by eps once (start exact), the other legs' both ends
    th = Thresholds.parse("0.2,30,0.5,60")
    assert lower_bound_length(t, th) == pytest.approx(9.0 - 0.5 - 2 * 0.5 * 2)
    assert lower_bound_time(t, Thresholds.parse("inf,inf,inf,inf")) == 0.0
    assert 2.0 < lower_bound_time(t) < 4.04  # below the paper's best time on this track


# --------------------------------------------------------------------------- outcomes


def test_stand_times_out_on_a_paper_track():
    res = evaluate(["stand"], ["60cw"], [TH], episodes=4, seed=0, time_limit=1.5, **FAST)
    (row,) = res.runs
    assert row["episodes"] == 4
    assert row["success_rate"] == 0 and row["fall_rate"] == 0 and row["timeout_rate"] == 1.0
    assert row["time_mean"] is None
    recs = res.cells[0].records
    assert [r["outcome"] for r in recs] == ["timeout"] * 4
    assert all(r["time"] == pytest.approx(1.5) for r in recs)
    assert row["thresholds"] == {"xy": 0.2, "yaw_deg": 30.0, "xy_stop": 0.5, "yaw_stop_deg": 60.0}


def test_limp_falls():
    res = evaluate(["limp"], ["90ccw"], [TH], episodes=4, time_limit=1.5, **FAST)
    assert res.runs[0]["fall_rate"] == 1.0 and res.runs[0]["success_rate"] == 0.0
    assert all(r["outcome"] == "fall" and r["time"] < 1.5 for r in res.cells[0].records)


def test_goal_at_start_is_a_success_with_time_stats():
    here = Track("here", np.array([[0.0, 0.0, 0.0]]))
    res = evaluate(["stand"], [here], ["0.5,60,0.5,60"], episodes=3, time_limit=1.0, **FAST)
    row = res.runs[0]
    assert row["success_rate"] == 1.0 and row["track"] == "here"
    assert row["time_mean"] == pytest.approx(0.02) and row["time_std"] == pytest.approx(0.0)


def test_same_seed_same_episodes_for_different_controllers():
    track, th = paper_track("60cw"), Thresholds.parse(TH)
    a = run_cell("stand", track, th, 3, seed=7, time_limit=0.2)
    b = run_cell("limp", track, th, 3, seed=7, time_limit=0.2)
    c = run_cell("stand", track, th, 3, seed=8, time_limit=0.2)
    ia = [r["initial"] for r in a.records]
    assert ia == [r["initial"] for r in b.records]
    assert ia != [r["initial"] for r in c.records]
    assert len({r["initial"]["friction"] for r in a.records}) == 3  # episodes differ from each other
    # episode i depends on (seed, i) alone, not on the batch it runs in
    d = run_cell(spec(UnbatchedStand), track, th, 3, seed=7, time_limit=0.2)
    assert [r["initial"] for r in d.records] == ia


def test_lookahead_window_follows_controller():
    Lookahead3.seen = []
    evaluate([spec(Lookahead3)], ["60cw"], [TH], episodes=2, time_limit=0.1, **FAST)
    assert Lookahead3.seen and all(s == (2, 3, 3) for s in Lookahead3.seen)


# --------------------------------------------------------------------------- plug-ins and failures


def test_controller_from_entry_point_and_module_class(monkeypatch):
    ep = importlib.metadata.EntryPoint(name="ep-stand", value=spec(UnbatchedStand), group=ctrl_base.ENTRY_POINT_GROUP)
    monkeypatch.setattr(ctrl_base, "_entry_points", lambda: {"ep-stand": ep})
    res = evaluate(["ep-stand", spec(CountingStand)], ["60cw"], [TH], episodes=2, time_limit=0.3, **FAST)
    assert [r["controller"] for r in res.runs] == ["ep-stand", spec(CountingStand)]
    assert all(r["timeout_rate"] == 1.0 for r in res.runs)


def test_non_finite_commands_fail_only_those_episodes():
    res = evaluate([spec(NaNForFirstEnv)], ["60cw"], [TH], episodes=3, time_limit=0.5, **FAST)
    recs = res.cells[0].records
    assert recs[0]["outcome"] == "error" and "non-finite MotorCommand (q)" in recs[0]["reason"]
    assert [r["outcome"] for r in recs[1:]] == ["timeout", "timeout"]
    assert res.runs[0]["error_rate"] == pytest.approx(1 / 3)


def test_controller_exception_fails_episodes_and_run_goes_on():
    res = evaluate([spec(RaisesAfter), "stand"], ["60cw"], [TH], episodes=2, time_limit=0.5, **FAST)
    bad, good = res.cells
    assert bad.row["error_rate"] == 1.0
    assert all("RuntimeError in act(): boom" == r["reason"] and "boom" in r["traceback"] for r in bad.records)
    assert good.row["timeout_rate"] == 1.0


def test_bad_sim_dt_is_an_error():
    with pytest.raises(EvalError, match="not a multiple"):
        evaluate(["stand"], ["60cw"], [TH], episodes=1, sim_config=SimConfig(dt=0.003), **FAST)


# --------------------------------------------------------------------------- resume


def test_interrupt_and_resume_skips_finished_cells(tmp_path):
    tracks = ["60cw", "90ccw", "120zigzag"]
    kw = dict(episodes=2, time_limit=0.3, out_dir=tmp_path, **FAST)
    CountingStand.resets, CountingStand.interrupt_on = 0, 2
    with pytest.raises(KeyboardInterrupt):
        evaluate([spec(CountingStand)], tracks, [TH], **kw)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert [r["track"] for r in saved["runs"]] == ["60cw"]  # the finished cell was written
    CountingStand.resets, CountingStand.interrupt_on = 0, None
    res = evaluate([spec(CountingStand)], tracks, [TH], **kw)
    assert CountingStand.resets == 2  # only the two unfinished cells ran
    assert [r["track"] for r in res.runs] == tracks and [c.resumed for c in res.cells] == [True, False, False]
    evaluate([spec(CountingStand)], tracks, [TH], **kw)
    assert CountingStand.resets == 2  # all reused
    evaluate([spec(CountingStand)], tracks, [TH], **{**kw, "time_limit": 0.2})
    assert CountingStand.resets == 5  # a changed config reruns everything


# --------------------------------------------------------------------------- outputs and CLI


def test_cli_writes_all_outputs(tmp_path, eval_cli):
    out = tmp_path / "o"
    rc = eval_cli(["eval", "--controller", "stand", "--controller", "limp", "--track", "60cw",
                   "--threshold", "0.5,inf,0.5,inf", "--episodes", "2", "--time-limit", "0.6",
                   "--out", str(out), "--jobs", "1", "--no-progress"])
    assert rc == 0
    def no_constants(c):
        raise AssertionError(f"non-JSON constant {c}")
    data = json.loads((out / "results.json").read_text(), parse_constant=no_constants)
    assert len(data["runs"]) == 2 and data["config"]["episodes"] == {"stand": 2, "limp": 2}
    import mujoco
    import numpy
    assert data["config"]["packages"]["mujoco"] == mujoco.__version__  # provenance of the numbers
    assert data["config"]["packages"]["numpy"] == numpy.__version__
    assert data["runs"][0]["thresholds"] == {"xy": 0.5, "yaw_deg": "inf", "xy_stop": 0.5, "yaw_stop_deg": "inf"}
    for r in data["runs"]:
        for k in ("success_rate", "fall_rate", "timeout_rate", "error_rate"):
            assert 0.0 <= r[k] <= 1.0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 and rows[0]["controller"] == "stand" and rows[1]["fall_rate"] == "1.0"
    assert rows[0]["yaw_deg"] == "inf" and rows[0]["time_mean"] == ""
    table = (out / "table.md").read_text()
    assert "60cw FR (%)" in table and "point-mass lower bound" in table and "**0.0**" in table
    assert (out / "plots" / "60cw_trajectories.png").stat().st_size > 1000
    assert (out / "plots" / "60cw_speed.png").stat().st_size > 1000
    cells = sorted((out / "cells").iterdir())
    assert len(cells) == 2 and all((c / "episodes.jsonl").exists() and (c / "traj.npz").exists() for c in cells)


def test_cli_unknown_controller_lists_available(tmp_path, capsys, eval_cli):
    rc = eval_cli(["eval", "--controller", "nope", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown controller 'nope'" in err and "stand" in err and "limp" in err
    assert "Traceback" not in err


def test_cli_bad_track_and_threshold(tmp_path, capsys, eval_cli):
    bad = tmp_path / "t.json"
    bad.write_text('{"goals": []}')
    assert eval_cli(["eval", "--controller", "stand", "--track", str(bad), "--out", str(tmp_path)]) == 2
    assert "at least one goal" in capsys.readouterr().err
    assert eval_cli(["eval", "--controller", "stand", "--threshold", "0.2,30", "--out", str(tmp_path)]) == 2
    assert "XY,YAW_DEG,XY_STOP,YAW_STOP_DEG" in capsys.readouterr().err
    assert eval_cli(["eval", "--controller", "stand", "--sim-dt", "0.003", "--out", str(tmp_path)]) == 2
    assert "not a multiple" in capsys.readouterr().err


def test_default_comparison_with_a_missing_policy_fails_naming_it(tmp_path, capsys, monkeypatch, eval_cli):
    """No silent fallback: `smoothturn eval` without --controller stops (exit 2) when a shipped policy is missing."""
    from smoothturn.controllers import policy
    assert {"smoothturn", "baseline"} <= set(default_controllers())  # the shipped ones are found (and build)
    empty = tmp_path / "policies"
    empty.mkdir()
    (empty / "baseline").mkdir()
    for f in ("policy.pt", "policy.json"):
        (empty / "baseline" / f).write_bytes((policy.ASSETS / "baseline" / f).read_bytes())
    monkeypatch.setattr(policy, "ASSETS", empty)  # as an install without the smoothturn policy would be
    rc = eval_cli(["eval", "--out", str(tmp_path / "o"), "--episodes", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "controller 'smoothturn' cannot be built" in err and "policy.pt" in err
    assert "'baseline' cannot" not in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # nothing was evaluated
    with pytest.raises(EvalError, match="'smoothturn' cannot be built"):
        evaluate(None, ["60cw"], [TH], episodes=1, **FAST)


def test_unbuildable_default_controller_is_reported(monkeypatch):
    """Any default controller whose factory raises is named with the reason."""
    from smoothturn.eval import runner

    def broken(arg=None):
        raise RuntimeError("no QP solver")
    monkeypatch.setitem(ctrl_base.BUILTINS, "broken", broken)
    monkeypatch.setattr(runner, "DEFAULT_EVAL_CONTROLLERS", ["stand", "broken"])
    with pytest.raises(EvalError, match=r"controller 'broken' cannot be built \(RuntimeError: no QP solver\)"):
        runner.default_controllers()
    monkeypatch.setattr(runner, "DEFAULT_EVAL_CONTROLLERS", [])
    with pytest.raises(EvalError, match="no controllers are registered"):
        evaluate(None, ["60cw"], [TH], episodes=1, **FAST)


@pytest.mark.slow
def test_unbatched_controller_over_worker_processes():
    track, th = paper_track("60cw"), Thresholds.parse(TH)
    res = evaluate([spec(UnbatchedStand)], [track], [th], episodes=2, time_limit=0.3, jobs=2, progress=False,
                   plots=False)
    ref = run_cell("stand", track, th, 2, time_limit=0.3)
    assert [r["initial"] for r in res.cells[0].records] == [r["initial"] for r in ref.records]
    assert res.runs[0]["timeout_rate"] == 1.0


@pytest.mark.slow
def test_cells_in_worker_processes_give_the_in_process_numbers(tmp_path):
    """Several cells with --jobs 2 run in worker processes; every row and record (but the wall time)
    equals the one-process run, and all cells land on disk and in the report."""
    kw = dict(episodes=3, time_limit=0.4, progress=False, plots=False)
    tracks, ths = ["60cw", "90ccw"], [TH, "0.5,60,0.5,60"]
    pooled = evaluate(["smoothturn", "stand"], tracks, ths, jobs=2, out_dir=tmp_path / "a", **kw)
    single = evaluate(["smoothturn", "stand"], tracks, ths, jobs=1, **kw)

    def strip(row):
        return {k: v for k, v in row.items() if k not in ("wall_s", "cell")}
    assert [strip(r) for r in pooled.runs] == [strip(r) for r in single.runs]  # same order: the plan's
    assert [c.records for c in pooled.cells] == [c.records for c in single.cells]
    assert len(list((tmp_path / "a" / "cells").glob("*/cell.json"))) == 8
    assert len(json.loads((tmp_path / "a" / "results.json").read_text())["runs"]) == 8


def test_play_video_or_clear_gl_message(tmp_path, monkeypatch):
    import mujoco

    from smoothturn.eval.render import RenderError, play

    def no_gl(*a, **k):
        raise ImportError("no GL here")
    with monkeypatch.context() as m:
        m.setattr(mujoco, "Renderer", no_gl)
        with pytest.raises(RenderError, match="MUJOCO_GL"):
            play("stand", paper_track("60cw"), Thresholds.parse(TH), time_limit=0.1, video=str(tmp_path / "a.gif"))


def _headless_env() -> dict:
    """This process's environment without a display or a chosen GL backend (as on a fresh server)."""
    return {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                             "WAYLAND_DISPLAY")}


@pytest.mark.slow
def test_play_video_picks_a_headless_backend_itself(tmp_path):
    """`smoothturn play --video` with MUJOCO_GL unset and no display: EGL where it loads, else OSMesa."""
    probe = subprocess.run([sys.executable, "-c", "from smoothturn.gl import choose_backend; print(choose_backend())"],
                           capture_output=True, text=True, timeout=60, env=_headless_env())
    backend = probe.stdout.strip()
    if backend == "None":
        pytest.skip("neither EGL nor OSMesa loads here")
    video = tmp_path / "v.gif"
    code = (f"import sys; from smoothturn.cli import main; sys.exit(main(['play', '--controller', 'stand', "
            f"'--track', '60cw', '--time-limit', '0.2', '--video', {str(video)!r}, '--width', '64', '--height', "
            f"'48', '--fps', '10']))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env=_headless_env())
    assert out.returncode == 0, (backend, out.stderr)
    assert "video written to" in out.stdout and video.stat().st_size > 1000


def test_render_model_adds_display_only_and_steps_like_the_physics_model():
    """The video's meshes, floor texture and lights change nothing the simulation computes."""
    import mujoco

    from smoothturn import go2
    from smoothturn.eval.render import build_render_model
    phys, vis = go2.build_mj_model(), build_render_model()
    for attr in ("nq", "nv", "nu", "na", "nbody", "njnt", "nsensordata"):
        assert getattr(vis, attr) == getattr(phys, attr), attr
    for attr in ("body_mass", "body_inertia", "body_ipos", "body_pos", "dof_armature", "actuator_biasprm"):
        np.testing.assert_array_equal(getattr(vis, attr), getattr(phys, attr), err_msg=attr)

    def colliding(m):
        return [(m.geom_type[i], m.geom_bodyid[i], *m.geom_size[i], *m.geom_pos[i], *m.geom_friction[i])
                for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    assert colliding(vis) == colliding(phys)
    meshes = [i for i in range(vis.ngeom) if vis.geom_type[i] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(meshes) == len(go2.mesh_visuals()) >= 20  # trunk, 4 hips, thighs, calves (2 parts), feet
    assert all(vis.geom_contype[i] == vis.geom_conaffinity[i] == 0 for i in meshes)
    assert vis.mat_texid[vis.geom_matid[vis.geom("floor").id]].max() >= 0  # textured floor

    rng = np.random.default_rng(0)
    datas = [mujoco.MjData(m) for m in (phys, vis)]
    for d in datas:
        d.qpos[:] = go2.standing_qpos()
    contacts = 0
    for _ in range(300):  # 1.5 s on noisy PD targets (kp 25): foot contacts, sagging, a fall
        ctrl = 25.0 * (go2.DEFAULT_JOINT_POS + 0.1 * rng.standard_normal(12))
        for m, d in zip((phys, vis), datas, strict=True):
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d)
        contacts += datas[0].ncon
        np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)
    np.testing.assert_array_equal(datas[0].sensordata, datas[1].sensordata)
    assert contacts > 0


def _run_python(code: str, tmp_path, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **env})


#: Makes OSMesa's library unloadable for PyOpenGL (as on a machine without Debian's libosmesa6).
_NO_OSMESA = """
import ctypes, ctypes.util
_find, _init = ctypes.util.find_library, ctypes.CDLL.__init__
ctypes.util.find_library = lambda name: None if "OSMesa" in name else _find(name)
def _cdll(self, name, *a, **k):
    if name and "OSMesa" in str(name):
        raise OSError(f"{name}: cannot open shared object file: No such file or directory")
    _init(self, name, *a, **k)
ctypes.CDLL.__init__ = _cdll
"""


def test_osmesa_without_its_library_is_one_clear_line(tmp_path):
    code = _NO_OSMESA + (f"import sys; from smoothturn.cli import main; sys.exit(main(['play', '--controller', "
                         f"'stand', '--track', '60cw', '--video', {str(tmp_path / 'v.gif')!r}]))")
    out = _run_python(code, tmp_path, MUJOCO_GL="osmesa")
    assert out.returncode == 2, out.stderr
    assert "no OpenGL backend" in out.stderr and "MUJOCO_GL=osmesa" in out.stderr
    assert "apt-get install libosmesa6" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_play_video_shows_robot_goals_and_floor(tmp_path, backend):
    """With MUJOCO_GL=egl and =osmesa (each skipped where its library is missing): frames of the
    textured scene."""
    video = tmp_path / "v.gif"
    code = ("from smoothturn.eval.render import play, RenderError\n"
            "from smoothturn.tracks import paper_track\nfrom smoothturn.task import Thresholds\n"
            "try:\n"
            f"    play('stand', paper_track('60cw'), Thresholds.parse('{TH}'), time_limit=0.2, video={str(video)!r},"
            " width=160, height=120, fps=10)\n"
            "except RenderError as exc:\n    print('SKIP', exc)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env={**_headless_env(), "MUJOCO_GL": backend})
    assert out.returncode == 0, out.stderr
    if out.stdout.startswith("SKIP"):
        pytest.skip(out.stdout)
    from PIL import Image
    im = Image.open(video)
    assert im.n_frames == 3 and im.size == (160, 120)
    frame = np.asarray(im.convert("RGB"), dtype=float)
    assert frame.std() > 15  # not a flat grey floor: checker, grid, robot
    centre = frame[40:90, 55:105]
    assert (centre.min(axis=2) > 170).sum() > 30  # the robot's light-grey shell at the centre of view
    blue = (frame[..., 2] - frame[..., 0] > 60).sum()
    assert blue > 20  # goal markers


def test_progress_estimate_weights_episodes_by_measured_controller_cost():
    """The bar's total is the estimated wall seconds: measured rate per controller once known."""
    from smoothturn.eval.progress import CostProgress
    bar = CostProgress([("mpc", 64), ("policy", 256), ("mpc", 64), ("policy", 256)],
                        {"mpc": 1.0, "policy": 1.0}, enabled=False)
    assert bar.bar.total == pytest.approx(640.0)  # priors alike: episodes count alike
    bar.cell_done("mpc", 64, 16.0)  # 0.25 s per MPC episode
    bar.episodes("policy", 256)
    bar.cell_done("policy", 256, 2.56)  # 0.01 s per policy episode
    assert bar.rate == {"mpc": 0.25, "policy": 0.01}
    assert bar.bar.total == pytest.approx(16.0 + 2.56 + 16.0 + 2.56)  # remaining cells at measured rates
    assert bar.bar.n == pytest.approx(18.56)
    bar.cell_done("mpc", 64, None)  # reused from disk
    assert bar.episodes_done == 64 + 256 + 64 and bar.next_cell == 3
    bar.close()


@pytest.mark.slow
def test_expensive_cells_split_into_episode_chunks_with_the_same_numbers():
    from smoothturn.eval.schedule import chunk_counts
    assert chunk_counts([1.0, 4.0], [64, 64], 2, [16, 16]) == [1, 2]  # the expensive cell gets both workers
    assert chunk_counts([1.0] * 4, [64] * 4, 2, [16] * 4) == [1] * 4  # enough cells: no split
    assert chunk_counts([4.0], [20], 2, [16]) == [1]  # too few episodes for two chunks
    kw = dict(time_limit=0.3, progress=False, plots=False)
    split = evaluate(["stand"], ["60cw"], [TH], episodes=32, jobs=2, **kw)  # one cell, two chunks
    whole = evaluate(["stand"], ["60cw"], [TH], episodes=32, jobs=1, **kw)
    assert split.cells[0].records == whole.cells[0].records
    assert sorted(split.cells[0].trajectories) == sorted(whole.cells[0].trajectories) == list(range(8))
    drop = ("wall_s", "cell")
    assert {k: v for k, v in split.runs[0].items() if k not in drop} == {k: v for k, v in whole.runs[0].items()
                                                                           if k not in drop}


def test_each_track_runs_at_its_own_time_limit_unless_one_is_given(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text('{"goals": [[3, 0, 0]], "time_limit": 0.3}')
    b.write_text('{"goals": [[0, 3, 90]], "time_limit": 0.5}')
    kw = dict(episodes=1, jobs=1, progress=False, plots=False)
    res = evaluate(["stand"], [str(a), str(b)], [TH], **kw)
    assert [r["time_limit"] for r in res.runs] == [0.3, 0.5]
    assert [c.records[0]["time"] for c in res.cells] == pytest.approx([0.3, 0.5])
    assert res.config["time_limit"] == {"a": 0.3, "b": 0.5} and "per track: a 0.3 s, b 0.5 s" in res.table()
    res = evaluate(["stand"], [str(a), str(b)], [TH], time_limit=0.2, **kw)
    assert [r["time_limit"] for r in res.runs] == [0.2, 0.2] and res.config["time_limit"] == 0.2


def test_a_retrained_policy_under_the_same_name_does_not_reuse_old_cells(tmp_path):
    """The cell key holds the policy file's hash: rerunning an --out folder after the policy directory
    changed (a new export) computes the cells again; unchanged, it reuses them."""
    import shutil

    import torch

    from smoothturn.controllers.policy import ASSETS, PolicyController

    pdir = tmp_path / "policy"
    shutil.copytree(ASSETS / "smoothturn", pdir, ignore=shutil.ignore_patterns("checkpoint.pt"))
    kw = dict(episodes=2, time_limit=0.3, out_dir=tmp_path / "out", **FAST)
    first = evaluate([f"smoothturn:{pdir}"], ["60cw"], [TH], **kw).cells[0]
    assert not first.resumed
    assert evaluate([f"smoothturn:{pdir}"], ["60cw"], [TH], **kw).cells[0].resumed
    net = torch.jit.load(str(pdir / "policy.pt"))
    with torch.no_grad():
        next(net.parameters()).add_(0.01)
    torch.jit.save(net, str(pdir / "policy.pt"))
    again = evaluate([f"smoothturn:{pdir}"], ["60cw"], [TH], **kw).cells[0]
    assert not again.resumed
    assert len(list((tmp_path / "out" / "cells").iterdir())) == 2
    assert PolicyController(pdir).fingerprint() != PolicyController(ASSETS / "smoothturn").fingerprint()
