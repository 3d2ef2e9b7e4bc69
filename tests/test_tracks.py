"""Tests for smoothturn.tracks: paper geometry, track files and their errors, the tracks CLI."""
import json
import math

import numpy as np
import pytest

from smoothturn import cli
from smoothturn.tracks import BUILTIN_TRACKS, PAPER_TRACKS, Track, TrackFileError, load_track, paper_track

S3 = 3 * math.sqrt(3) / 2


def test_paper_track_names_in_order():
    assert PAPER_TRACKS == ("60cw", "90ccw", "120zigzag", "150zigzag")
    assert set(BUILTIN_TRACKS) == set(PAPER_TRACKS)


@pytest.mark.parametrize("name, expected_deg", [
    ("60cw", [[3, 0, 0], [4.5, -S3, -60], [3, -2 * S3, -120]]),
    ("90ccw", [[3, 0, 0], [3, 3, 90], [0, 3, 180]]),
    ("120zigzag", [[3, 0, 0], [1.5, -S3, -120], [4.5, -S3, 0]]),
    ("150zigzag", [[3, 0, 0], [3 - S3, -1.5, -150], [6 - S3, -1.5, 0]]),
])
def test_paper_track_geometry(name, expected_deg):
    t = paper_track(name)
    exp = np.array(expected_deg, float)
    np.testing.assert_allclose(t.goals_w[:, :2], exp[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(t.goals_w[:, 2] - np.radians(exp[:, 2])), 1.0, atol=1e-12)
    assert np.all(t.goals_w[:, 2] > -math.pi) and np.all(t.goals_w[:, 2] <= math.pi)
    np.testing.assert_array_equal(t.start_w, [0, 0, 0])
    assert t.length() == pytest.approx(9.0)                       # three 3 m steps
    # consecutive goals are 3 m apart along the new goal's heading
    pts = np.vstack([[0, 0], t.goals_w[:, :2]])
    steps = np.diff(pts, axis=0)
    np.testing.assert_allclose(steps, 3 * np.stack([np.cos(t.goals_w[:, 2]), np.sin(t.goals_w[:, 2])], 1), atol=1e-9)


def test_load_builtin_and_roundtrip_json(tmp_path):
    assert load_track("90ccw") is BUILTIN_TRACKS["90ccw"]
    d = paper_track("150zigzag").to_json_dict()
    f = tmp_path / "z.json"
    f.write_text(json.dumps(d))
    t = load_track(f)
    assert t.name == "150zigzag"
    np.testing.assert_allclose(t.goals_w, paper_track("150zigzag").goals_w, atol=1e-8)


def test_load_yaml_with_defaults(tmp_path):
    f = tmp_path / "loop.yaml"
    f.write_text("goals:\n  - [1, 0, 0]\n  - [1, 1, 90]\nstart: [0, 0, -90]\n")
    t = load_track(str(f))
    assert isinstance(t, Track) and t.name == "loop" and t.num_goals == 2
    assert t.goals_w[1, 2] == pytest.approx(math.pi / 2)
    assert t.start_w[2] == pytest.approx(-math.pi / 2)
    f2 = tmp_path / "nostart.yml"
    f2.write_text("name: a\ngoals: [[1, 2, 3]]\n")
    np.testing.assert_array_equal(load_track(f2).start_w, [0, 0, 0])


BAD_FILES = [
    ("nogoals.json", '{"name": "x"}', "missing field 'goals'"),
    ("empty.json", '{"name": "x", "goals": []}', "at least one goal"),
    ("short.json", '{"goals": [[1, 2]]}', "goals[0]"),
    ("str.json", '{"goals": [[1, "a", 0]]}', "must be a number"),
    ("bool.json", '{"goals": [[1, true, 0]]}', "must be a number"),
    ("nan.json", '{"goals": [[1, NaN, 0]]}', "finite"),
    ("inf.yaml", "goals: [[1, .inf, 0]]\n", "finite"),
    ("badstart.json", '{"goals": [[1, 0, 0]], "start": [0, 0]}', "start"),
    ("list.json", "[[1, 0, 0]]", "top level"),
    ("name.json", '{"name": 3, "goals": [[1, 0, 0]]}', "'name'"),
    ("extra.json", '{"goals": [[1, 0, 0]], "goal": 1}', "unknown field"),
    ("syntax.json", '{"goals": [[1, 0, 0]', "invalid JSON"),
    ("syntax.yaml", "goals: [[1, 0, 0]\n", "invalid YAML"),
]


@pytest.mark.parametrize("fname, text, needle", BAD_FILES)
def test_malformed_files_name_the_file_and_problem(tmp_path, fname, text, needle):
    f = tmp_path / fname
    f.write_text(text)
    with pytest.raises(TrackFileError) as info:
        load_track(f)
    msg = str(info.value)
    assert fname in msg and needle in msg and "\n" not in msg


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(TrackFileError, match="not found") as info:
        load_track(tmp_path / "absent.yaml")
    assert "absent.yaml" in str(info.value)
    with pytest.raises(TrackFileError) as info:
        load_track("91ccw")
    assert "91ccw" in str(info.value) and all(n in str(info.value) for n in PAPER_TRACKS)
    assert issubclass(TrackFileError, ValueError)


def test_cli_show_json(capsys):
    assert cli.main(["tracks", "show", "60cw", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["name"] == "60cw"
    np.testing.assert_allclose(d["goals"], [[3, 0, 0], [4.5, -S3, -60], [3, -2 * S3, -120]], atol=1e-8)


def test_cli_show_table_and_list(capsys):
    assert cli.main(["tracks", "show", "90ccw"]) == 0
    out = capsys.readouterr().out
    assert "180.0" in out and "90ccw" in out
    assert cli.main(["tracks", "list"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in PAPER_TRACKS) and "9.00" in out


def test_cli_bad_file_exits_2_with_one_line(tmp_path, capsys):
    f = tmp_path / "bad.json"
    f.write_text('{"goals": []}')
    assert cli.main(["tracks", "show", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.json" in err and "Traceback" not in err
    assert cli.main(["tracks", "show", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


# --------------------------------------------------------------------------- random tracks, time limits

def test_random_track_follows_the_goal_sampler_and_is_seeded():
    import math

    from smoothturn.geometry import wrap_to_pi
    from smoothturn.tracks import random_track
    t = random_track(8, seed=5, max_turn_deg=120.0, length=(1.0, 3.0))
    assert t.num_goals == 8 and t.name == "random-8-5"
    np.testing.assert_array_equal(t.goals_w, random_track(8, seed=5, max_turn_deg=120.0, length=(1.0, 3.0)).goals_w)
    assert not np.array_equal(t.goals_w, random_track(8, seed=6, max_turn_deg=120.0, length=(1.0, 3.0)).goals_w)
    prev = np.zeros(3)
    for g in t.goals_w:
        turn = wrap_to_pi(g[2] - prev[2])
        assert abs(turn) <= math.radians(120.0) + 1e-12
        h_prev = np.array([math.cos(prev[2]), math.sin(prev[2])])
        h = np.array([math.cos(g[2]), math.sin(g[2])])
        leg = g[:2] - prev[:2] - 0.5 * h_prev  # the sampler's 0.5 m pre-step, then the leg along the new heading
        assert 1.0 - 1e-9 <= leg @ h <= 3.0 + 1e-9
        assert abs(leg @ np.array([-h[1], h[0]])) < 1e-9
        prev = g


def test_random_spec_and_cli_file_give_the_same_track(tmp_path, capsys):
    from smoothturn import cli
    from smoothturn.tracks import random_track
    t = load_track("random:5:2")
    np.testing.assert_array_equal(t.goals_w, random_track(5, 2).goals_w)
    out = tmp_path / "r.json"
    assert cli.main(["tracks", "random", "--goals", "5", "--seed", "2", "--out", str(out)]) == 0
    np.testing.assert_allclose(load_track(out).goals_w, t.goals_w, atol=1e-8)
    for bad in ("random:0:1", "random:x:1", "random:3", "random:3:-1"):
        with pytest.raises(TrackFileError, match="random"):
            load_track(bad)


def test_time_limit_convention(tmp_path):
    from smoothturn.tracks import PAPER_TIME_LIMIT, default_time_limit
    for name in ("60cw", "150zigzag"):
        assert paper_track(name).effective_time_limit() == PAPER_TIME_LIMIT == 10.0
    t = load_track("random:8:0")
    assert t.time_limit is None
    expected = max(10.0, t.length() / 1.0 + t.turning() / 2.0)
    assert default_time_limit(t) == pytest.approx(expected) and expected > 10.0
    f = tmp_path / "t.json"
    f.write_text('{"goals": [[3, 0, 0], [3, 3, 90]], "time_limit": 25}')
    assert load_track(f).effective_time_limit() == 25.0
    assert load_track(f).to_json_dict()["time_limit"] == 25.0
    for bad in ("-1", "0", '"ten"'):
        f.write_text(f'{{"goals": [[3, 0, 0]], "time_limit": {bad}}}')
        with pytest.raises(TrackFileError, match="time_limit"):
            load_track(f)
