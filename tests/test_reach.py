"""Tests for smoothturn.planners.reach: pass targets inside the reach regions, against brute force,
the planner that uses them, and the point-mass lower bound."""

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from smoothturn.controllers.mpc import mpc_planner_config
from smoothturn.eval.metrics import GRAVITY, lower_bound_time
from smoothturn.planners import LookaheadPlanner
from smoothturn.planners.reach import disc_path, interval_path, pass_targets
from smoothturn.task import Thresholds
from smoothturn.tracks import PAPER_TRACKS, paper_track, random_track

HEADLINE = Thresholds(0.2, math.pi / 6, 0.5, math.pi / 3)


def path_length(start_xy, points) -> float:
    """Length of the polyline from ``start_xy`` through ``points`` (m, 2)."""
    pts = np.vstack([np.reshape(start_xy, (1, 2)), np.reshape(points, (-1, 2))])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def _disc_grid(c, r, n=121):
    xs = np.linspace(-r, r, n)
    g = np.stack(np.meshgrid(xs, xs), axis=-1).reshape(-1, 2)
    return c + g[np.linalg.norm(g, axis=1) <= r]


@pytest.mark.parametrize("seed", range(6))
def test_disc_path_matches_brute_force_on_two_discs(seed):
    """Through two discs the descent's length equals a grid search over the first disc (with the
    second disc's nearest point in closed form) to the grid's resolution."""
    rng = np.random.default_rng(seed)
    start = np.zeros(2)
    centers = rng.uniform(-2.0, 2.0, size=(2, 2)) + np.array([[2.0, 0.0], [3.0, 2.0]])
    radii = rng.uniform(0.1, 0.6, size=2)
    p = disc_path(start, centers, radii)
    assert np.all(np.linalg.norm(p - centers, axis=1) <= radii + 1e-9)
    grid = _disc_grid(centers[0], radii[0])
    d2 = np.linalg.norm(grid - centers[1], axis=1)
    best = np.linalg.norm(grid - start, axis=1) + np.maximum(d2 - radii[1], 0.0)
    brute = float(best.min())
    step = 2 * radii[0] / 120
    assert brute - 2 * step <= path_length(start, p) <= brute + 1e-7


def test_disc_path_cuts_a_corner_on_its_inside_and_goes_straight_through_a_crossed_disc():
    start = np.zeros(2)
    centers = np.array([[2.0, 0.0], [2.0, 2.0], [4.0, 2.0]])
    p = disc_path(start, centers, np.full(3, 0.2))
    # the 90° left turn at (2, 0) is cut toward (-x, +y): the inside of the corner, on the boundary
    assert p[0, 0] < 2.0 and p[0, 1] > 0.0
    assert np.linalg.norm(p[0] - centers[0]) == pytest.approx(0.2, abs=1e-6)
    # a disc on a straight run is crossed at the point nearest its centre, not detoured to
    p2 = disc_path(start, np.array([[1.0, 0.05], [2.0, 0.0]]), np.array([0.2, 0.0]))
    np.testing.assert_allclose(p2[0], [1.0, 0.0], atol=1e-9)
    # radius zero: the centres themselves
    np.testing.assert_allclose(disc_path(start, centers, np.zeros(3)), centers)


@pytest.mark.parametrize("seed", range(8))
def test_interval_path_matches_brute_force(seed):
    """Least total travel through three intervals, against every combination on a 0.05 grid."""
    rng = np.random.default_rng(seed)
    start = float(rng.uniform(-1, 1))
    centers = np.round(rng.uniform(-3, 3, size=3) / 0.05) * 0.05
    half = np.round(rng.uniform(0.0, 1.0, size=3) / 0.05) * 0.05
    y = interval_path(start, centers, half)
    assert np.all(np.abs(y - centers) <= half + 1e-12)
    travel = abs(y[0] - start) + float(np.abs(np.diff(y)).sum())
    grids = [np.arange(c - h, c + h + 1e-9, 0.05) for c, h in zip(centers, half, strict=True)]
    brute = min(abs(a - start) + abs(b - a) + abs(c - b) for a, b, c in itertools.product(*grids))
    assert travel <= brute + 1e-9
    # no slack: the centres
    np.testing.assert_allclose(interval_path(start, centers, 0.0), centers)


def test_interval_path_stays_near_the_centres_where_travel_allows():
    # a straight run of equal headings: no heading travel, each at its centre
    np.testing.assert_allclose(interval_path(0.0, np.zeros(3), 0.5), np.zeros(3))
    # a 90° turn then straight: the first window's near edge, then the rest at the new heading's edge
    y = interval_path(0.0, np.array([math.pi / 2, math.pi / 2]), 0.3)
    np.testing.assert_allclose(y, [math.pi / 2 - 0.3, math.pi / 2 - 0.3])


def test_pass_targets_lie_inside_the_reach_region_less_the_margins():
    goals = paper_track("150zigzag").goals_w
    yaws = goals[:, 2]
    pts, pyaws = pass_targets(np.zeros(2), 0.0, goals, yaws, 0.2, math.pi / 6, 0.08, math.radians(10), math.radians(45))
    assert np.all(np.linalg.norm(pts - goals[:, :2], axis=1) <= 0.12 + 1e-9)
    assert np.all(np.abs(pyaws - yaws) <= math.pi / 6 - math.radians(10) + 1e-12)
    assert path_length(np.zeros(2), pts) < path_length(np.zeros(2), goals[:, :2]) - 0.1
    # inf heading threshold: capped at yaw_max
    _, free = pass_targets(np.zeros(2), 0.0, goals, yaws, 0.2, math.inf, 0.08, 0.1, math.radians(45))
    assert np.all(np.abs(free - yaws) <= math.radians(45) + 1e-12)
    # an unbounded position region: the centres
    pts_inf, _ = pass_targets(np.zeros(2), 0.0, goals, yaws, math.inf, 0.5, 0.08, 0.1, 0.5)
    np.testing.assert_allclose(pts_inf, goals[:, :2])


@pytest.mark.parametrize("seed", range(5))
def test_reach_planner_plans_random_tracks_and_a_start_inside_the_first_region(seed):
    track = random_track(8, seed)
    for start_xy in (track.start_w[:2], track.goals_w[0, :2] + 0.05):
        planner = _reach_planner(HEADLINE)
        planner.reset(track.goals_w, np.array([*start_xy, track.start_w[2], 0.0, 0.0, 0.0]), thresholds=HEADLINE)
        traj = planner.trajectory
        assert np.all(np.isfinite(traj.segment_end_times)) and traj.num_segments == track.num_goals + 1


def _reach_planner(thresholds, **kw):
    planner = LookaheadPlanner(replace(mpc_planner_config(), reach_slack=True, **kw))
    return planner


@pytest.mark.parametrize("name", PAPER_TRACKS)
def test_reach_planner_passes_every_goal_inside_its_region_and_is_faster(name):
    """With the thresholds the reference is inside each goal's region (less the margins) at its
    pass time, and the chain to the last goal is shorter in time than the centre-aiming one."""
    goals = paper_track(name).goals_w
    cfg = mpc_planner_config()
    slack = _reach_planner(HEADLINE)
    slack.reset(goals, np.zeros(6), thresholds=HEADLINE)
    centre = LookaheadPlanner(cfg)
    centre.reset(goals, np.zeros(6), thresholds=HEADLINE)
    traj = slack.trajectory
    for i, goal in enumerate(goals):
        ref = traj.at_time(float(traj.segment_end_times[i]))
        assert math.hypot(*(ref.pos[:2] - goal[:2])) <= HEADLINE.xy - cfg.reach_xy_margin + 1e-6
        yaw_err = abs((ref.pos[2] - goal[2] + math.pi) % (2 * math.pi) - math.pi)
        assert yaw_err <= HEADLINE.yaw - cfg.reach_yaw_margin + 1e-6
    n = len(goals)
    assert traj.segment_end_times[n - 1] < centre.trajectory.segment_end_times[n - 1] - 0.05
    # without thresholds (or with reach_slack off) the plan is the centre-aiming one
    blind = _reach_planner(None)
    blind.reset(goals, np.zeros(6))
    np.testing.assert_allclose(blind.trajectory.segment_end_times, centre.trajectory.segment_end_times)


def test_reach_planner_recovers_a_missed_goal_at_its_centre():
    goals = paper_track("90ccw").goals_w
    planner = _reach_planner(HEADLINE)
    planner.reset(goals, np.zeros(6), thresholds=HEADLINE)
    t = planner.trajectory.segment_end_times[0] + planner.config.miss_grace + 0.05
    ref = planner.sample(t)
    assert planner.update(t, np.concatenate([ref.pos, ref.vel]), 0)
    assert planner.last_replan_reason == "missed_goal"
    late = planner.trajectory.at_time(planner.trajectory.t_end + 1.0)
    np.testing.assert_allclose(late.pos[:2], goals[0, :2], atol=1e-6)


@pytest.mark.parametrize("track", [*(paper_track(n) for n in PAPER_TRACKS), *(random_track(8, s) for s in range(4))],
                         ids=lambda t: t.name)
@pytest.mark.parametrize("slack", [False, True])
def test_no_plan_beats_the_point_mass_lower_bound(track, slack):
    """Every plan under the same speed and acceleration limits reaches the last goal's region no
    sooner than the evaluation's point-mass bound at those limits."""
    cfg = mpc_planner_config()
    planner = LookaheadPlanner(replace(cfg, reach_slack=slack))
    start = np.array([*track.start_w, 0.0, 0.0, 0.0])
    planner.reset(track.goals_w, start, thresholds=HEADLINE)
    t_last = planner.trajectory.segment_end_times[track.num_goals - 1]
    bound = lower_bound_time(track, HEADLINE, v_max=cfg.limits.v_max, friction=cfg.limits.a_max / GRAVITY)
    assert 0.0 < bound <= t_last


def test_an_evaluation_tells_controllers_its_thresholds():
    """``Commands.thresholds`` carries the cell's reach thresholds to ``reset`` and ``act``;
    ``select`` and ``thresholds_of`` index per-env thresholds and keep scalar ones."""
    from smoothturn.controllers.base import Commands, Controller
    from smoothturn.eval.runner import EpisodeBatch
    from smoothturn.sim import MotorCommand

    class Recorder(Controller):
        name, control_dt, batched, n_lookahead = "recorder", 0.02, True, 1
        seen: list = []

        def reset(self, env_ids, commands, state):
            self.seen.append(commands.thresholds)

        def act(self, state, commands):
            self.seen.append(commands.thresholds)
            return MotorCommand.zeros(state.num_envs)

    rec = Recorder()
    EpisodeBatch(rec, paper_track("90ccw"), HEADLINE, [0, 1], 0, 0.1).run()
    assert len(rec.seen) > 2 and all(th == HEADLINE for th in rec.seen)
    B = 3
    per_env = Thresholds(np.array([0.1, 0.2, 0.5]), np.full(B, 0.5), 0.5, 1.0)
    cmd = Commands(np.zeros((B, 1, 3)), np.zeros((B, 1, 3)), np.ones(B, int), np.zeros(B, int),
                   np.ones(B), np.ones(B), thresholds=per_env)
    sub = cmd.select(np.array([2, 0]))
    np.testing.assert_array_equal(sub.thresholds.xy, [0.5, 0.1])
    assert sub.thresholds.xy_stop == 0.5
    assert cmd.thresholds_of(1) == Thresholds(0.2, 0.5, 0.5, 1.0)
    assert Commands(*(getattr(cmd, f) for f in ("lookahead_b", "goals_w", "num_goals", "k", "time_left",
                                                   "episode_length"))).thresholds_of(0) is None


@pytest.mark.parametrize("name", ["90ccw", "150zigzag"])
def test_the_agile_planner_keeps_its_limits_passes_inside_the_regions_and_is_faster(name):
    """``mpc-agile``'s planner on a paper track at the headline thresholds: every sampled speed,
    acceleration and yaw rate within its limits (1 % for sampling), speed × yaw rate within 3 % of its bound
    (the planner stretches a segment where its samples exceed it, module docstring), each goal passed
    inside its region less the margins, and the last goal reached sooner than by ``mpc``'s planner."""
    from smoothturn.controllers.mpc import agile_config, agile_planner_config

    cfg = agile_planner_config()
    assert agile_config().planner == cfg and agile_config().mpc.mu == 0.6
    goals = paper_track(name).goals_w
    agile, shipped = LookaheadPlanner(cfg), LookaheadPlanner(mpc_planner_config())
    agile.reset(goals, np.zeros(6), thresholds=HEADLINE)
    shipped.reset(goals, np.zeros(6), thresholds=HEADLINE)
    traj, lim = agile.trajectory, cfg.limits
    ref = traj.sample(np.arange(traj.t_start, traj.t_start + traj.duration, 0.005))
    speed = np.linalg.norm(ref.vel[:, :2], axis=1)
    assert speed.max() <= lim.v_max * 1.01 and np.linalg.norm(ref.acc[:, :2], axis=1).max() <= lim.a_max * 1.01
    assert np.abs(ref.vel[:, 2]).max() <= lim.yaw_rate_max * 1.01
    assert (speed * np.abs(ref.vel[:, 2])).max() <= cfg.turn_speed_product * 1.03
    for i, goal in enumerate(goals):
        at = traj.at_time(float(traj.segment_end_times[i]))
        assert math.hypot(*(at.pos[:2] - goal[:2])) <= HEADLINE.xy - cfg.reach_xy_margin + 1e-6
    n = len(goals)
    assert traj.segment_end_times[n - 1] < shipped.trajectory.segment_end_times[n - 1] - 0.1
