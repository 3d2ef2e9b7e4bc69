"""Tests for smoothturn.planners: limits, goal passing, lookahead rule, stop-and-go, replanning.

Trajectories are sampled at 1 ms. Jerk is checked by finite differences of the sampled
acceleration, which never exceed the (piecewise-constant) jerk bound; all limits get a 1e-3
relative tolerance for float round-off.
"""

import math

import numpy as np
import pytest

from smoothturn.controllers.mpc import mpc_planner_config
from smoothturn.planners import (
    LookaheadPlanner,
    PlannerConfig,
    PlannerError,
    PlannerLimits,
    StopAndGoPlanner,
    plan_through_goals,
)
from smoothturn.tracks import PAPER_TRACKS, paper_track

DT = 1e-3
TOL = 1e-3
START = np.zeros(6)


#: the paper's tracks as the task ships them, and a straight one
TRACKS = {"90ccw": paper_track("90ccw").goals_w, "150zigzag": paper_track("150zigzag").goals_w,
          "straight": np.array([[3.0, 0.0, 0.0], [6.0, 0.0, 0.0], [9.0, 0.0, 0.0]])}


def dense(traj):
    times = traj.t_start + np.arange(0.0, traj.duration + DT, DT)
    return times, traj.sample(times)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("name", PAPER_TRACKS)
def test_mpc_planner_on_the_paper_tracks_keeps_its_limits_and_passes_every_goal(name):
    """The shipped MPC planner on each paper track: dense samples within every limit, each goal passed
    at its pass time with its heading, the last passed moving and at rest ``run_out`` beyond it, and the
    sampled position, velocity and acceleration consistent (each the integral of the next)."""
    cfg = mpc_planner_config()
    lim = cfg.limits
    goals = paper_track(name).goals_w
    planner = LookaheadPlanner(cfg)
    planner.reset(goals, START)
    traj = planner.trajectory
    times, ref = dense(traj)
    bound = 1.0 + TOL
    jerk = np.diff(ref.acc, axis=0) / DT
    assert np.linalg.norm(ref.vel[:, :2], axis=1).max() <= lim.v_max * bound
    assert np.linalg.norm(ref.acc[:, :2], axis=1).max() <= lim.a_max * bound
    assert np.linalg.norm(jerk[:, :2], axis=1).max() <= lim.j_max * bound
    assert np.abs(ref.vel[:, 2]).max() <= lim.yaw_rate_max * bound
    assert np.abs(ref.acc[:, 2]).max() <= lim.yaw_acc_max * bound
    assert np.abs(jerk[:, 2]).max() <= lim.yaw_jerk_max * bound
    assert traj.num_segments == len(goals) + 1  # the run-out point
    for goal, t in zip(goals, traj.segment_end_times, strict=False):
        at = traj.at_time(t)
        assert np.linalg.norm(at.pos[:2] - goal[:2]) < 1e-6 and abs(wrap(at.pos[2] - goal[2])) < 1e-6
    assert np.linalg.norm(traj.at_time(traj.segment_end_times[len(goals) - 1]).vel[:2]) > 1.0
    end = traj.at_time(traj.t_end)
    last = goals[-1]
    np.testing.assert_allclose(end.pos[:2], last[:2] + cfg.run_out * np.array([np.cos(last[2]), np.sin(last[2])]),
                               atol=1e-6)
    assert np.abs(end.vel).max() < 1e-6
    # trapezoidal integrals over the 1-ms samples
    for lower, upper in ((ref.pos, ref.vel), (ref.vel, ref.acc)):
        steps = 0.5 * (upper[1:] + upper[:-1]) * np.diff(times)[:, None]
        integral = lower[0] + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, 0)])
        assert np.abs(integral - lower).max() < 1e-3


@pytest.mark.parametrize("lookahead", [True, False])
@pytest.mark.parametrize("name", ["90ccw", "150zigzag"])
def test_limits_hold_on_dense_samples(name, lookahead):
    lim = PlannerLimits()
    traj = plan_through_goals(START, TRACKS[name], PlannerConfig(lookahead=lookahead))
    _, ref = dense(traj)
    jerk = np.diff(ref.acc, axis=0) / DT
    bound = 1.0 + TOL
    # planar norms (which also bound each world axis)
    assert np.linalg.norm(ref.vel[:, :2], axis=1).max() <= lim.v_max * bound
    assert np.linalg.norm(ref.acc[:, :2], axis=1).max() <= lim.a_max * bound
    assert np.linalg.norm(jerk[:, :2], axis=1).max() <= lim.j_max * bound
    assert np.abs(ref.vel[:, :2]).max() <= lim.v_max * bound
    # yaw
    assert np.abs(ref.vel[:, 2]).max() <= lim.yaw_rate_max * bound
    assert np.abs(ref.acc[:, 2]).max() <= lim.yaw_acc_max * bound
    assert np.abs(jerk[:, 2]).max() <= lim.yaw_jerk_max * bound
    # continuity: no jumps in position/velocity between samples
    assert np.abs(np.diff(ref.pos[:, :2], axis=0)).max() <= lim.v_max * DT * bound + 1e-9
    assert np.abs(np.diff(ref.pos[:, 2])).max() <= lim.yaw_rate_max * DT * bound + 1e-9


def test_custom_limits_hold():
    lim = PlannerLimits(v_max=1.0, a_max=1.0, j_max=4.0, yaw_rate_max=1.0, yaw_acc_max=2.0, yaw_jerk_max=8.0)
    traj = plan_through_goals(START, TRACKS["90ccw"], PlannerConfig(limits=lim))
    _, ref = dense(traj)
    assert np.linalg.norm(ref.vel[:, :2], axis=1).max() <= lim.v_max * (1 + TOL)
    assert np.linalg.norm(ref.acc[:, :2], axis=1).max() <= lim.a_max * (1 + TOL)
    assert np.abs(ref.vel[:, 2]).max() <= lim.yaw_rate_max * (1 + TOL)


@pytest.mark.parametrize("lookahead", [True, False])
@pytest.mark.parametrize("name", ["90ccw", "150zigzag"])
def test_goals_passed_at_segment_end_times(name, lookahead):
    goals = TRACKS[name]
    traj = plan_through_goals(START, goals, PlannerConfig(lookahead=lookahead))
    assert traj.segment_end_times.shape == (3,)
    assert np.all(np.diff(traj.segment_end_times) > 0)
    for goal, t in zip(goals, traj.segment_end_times, strict=True):
        ref = traj.at_time(t)
        assert np.linalg.norm(ref.pos[:2] - goal[:2]) < 0.01
        assert abs(wrap(ref.pos[2] - goal[2])) < 1e-3
    assert traj.duration == pytest.approx(traj.segment_end_times[-1])


def test_yaw_turns_the_short_way():
    goals = np.array([[1.0, 0.0, math.radians(170)], [2.0, 0.0, math.radians(-170)]])
    _, ref = dense(plan_through_goals(START, goals, PlannerConfig()))
    # 170 -> -170 deg is a +20 deg turn, never a 340 deg one
    assert ref.pos[-1, 2] == pytest.approx(math.radians(190), abs=1e-6)
    assert np.all(np.diff(ref.pos[:, 2]) >= -1e-9)


def pass_speeds(name, config=None):
    traj = plan_through_goals(START, TRACKS[name], config or PlannerConfig())
    return np.array([np.linalg.norm(traj.at_time(t).vel[:2]) for t in traj.segment_end_times]), traj


RULE = PlannerConfig(pass_speed_fractions=())  # the lookahead rule alone, no search


def test_lookahead_rule_pass_through_speed():
    straight, _ = pass_speeds("straight", RULE)
    sharp, traj = pass_speeds("150zigzag", RULE)
    right, _ = pass_speeds("90ccw", RULE)
    assert straight[0] > right[0] > sharp[0] > 0.1
    cfg = RULE
    assert straight[0] == pytest.approx(2.5 * math.cos(cfg.cross_angle_min), rel=1e-6)
    for speeds in (straight, sharp, right):
        assert speeds[-1] < 1e-6  # last goal at rest
    # rule: v_max cos(turn / 2) for the 150 deg turn (not limited by braking on 3 m)
    assert sharp[0] == pytest.approx(2.5 * math.cos(math.radians(75)), rel=1e-6)
    # direction: bisector of incoming (+x) and outgoing (-150 deg) segments
    v = traj.at_time(traj.segment_end_times[0]).vel[:2]
    assert math.atan2(v[1], v[0]) == pytest.approx(math.radians(-75), abs=1e-6)
    assert abs(traj.at_time(traj.segment_end_times[0]).vel[2]) < 1e-9  # yaw rate 0 at goals


def test_lookahead_brakes_for_short_next_segment():
    goals = np.array([[3.0, 0.0, 0.0], [3.2, 0.0, 0.0]])
    speeds, _ = pass_speeds("straight", None)
    traj = plan_through_goals(START, goals, PlannerConfig())
    v0 = np.linalg.norm(traj.at_time(traj.segment_end_times[0]).vel[:2])
    assert v0 == pytest.approx(math.sqrt(2 * 0.5 * 3.0 * 0.2), rel=1e-6) and v0 < speeds[0]
    _, ref = dense(traj)
    assert ref.pos[:, 0].max() <= 3.2 + 0.01  # no overshoot past the final goal


def test_lookahead_is_faster_than_stop_and_go():
    for name in ("90ccw", "straight"):
        fast = plan_through_goals(START, TRACKS[name], PlannerConfig()).duration
        stop = plan_through_goals(START, TRACKS[name], PlannerConfig(lookahead=False)).duration
        assert fast < stop


@pytest.mark.parametrize("name", ["90ccw", "150zigzag"])
def test_stop_and_go_stops_at_every_goal(name):
    planner = StopAndGoPlanner()
    assert planner.config.lookahead is False
    planner.reset(TRACKS[name], START)
    traj = planner.trajectory
    for t in traj.segment_end_times:
        ref = traj.at_time(t)
        assert np.abs(ref.vel).max() < 1e-6
        assert np.abs(ref.acc).max() < 1e-6


def follow(planner, t):
    ref = planner.sample(t)
    return np.concatenate([ref.pos, ref.vel])


def test_replans_on_goal_index_and_large_error_only():
    goals = TRACKS["90ccw"]
    planner = LookaheadPlanner()
    planner.reset(goals, START)
    t_goal = planner.trajectory.segment_end_times[0]
    # perfect and small-error tracking: no replan
    for t in np.arange(0.0, 1.0, 0.05):
        planner.update(t, follow(planner, t), 0)
    state = follow(planner, 1.0)
    state[:2] += [0.1, -0.1]
    state[2] += 0.2
    planner.update(1.0, state, 0)
    assert planner.replan_count == 0
    # large position error: replan from the measured state
    state = follow(planner, 1.2)
    state[1] += 0.5
    planner.update(1.2, state, 0)
    assert planner.replan_count == 1 and planner.last_replan_reason == "tracking_error"
    np.testing.assert_allclose(planner.sample(1.2).pos[:2], state[:2], atol=1e-9)
    # large yaw error alone also replans
    state = follow(planner, 1.3)
    state[2] += 0.8
    planner.update(1.3, state, 0)
    assert planner.replan_count == 2
    # goal index advances: replan through the remaining goals
    t = t_goal
    planner.update(t, follow(planner, t), 1)
    assert planner.replan_count == 3 and planner.last_replan_reason == "goal_index"
    assert planner.trajectory.num_segments == 2
    end = planner.trajectory.at_time(planner.trajectory.t_end)
    np.testing.assert_allclose(end.pos[:2], goals[-1, :2], atol=0.01)
    planner.update(t + 0.01, follow(planner, t + 0.01), 1)
    assert planner.replan_count == 3


def test_replan_keeps_reference_continuous():
    planner = LookaheadPlanner()
    planner.reset(TRACKS["150zigzag"], START)
    t = 1.5
    before = planner.sample(t)
    planner.update(t, follow(planner, t), 1)
    after = planner.sample(t)
    np.testing.assert_allclose(after.pos, before.pos, atol=1e-9)
    np.testing.assert_allclose(after.vel, before.vel, atol=1e-9)


def test_sample_horizon_shape_and_continuity_across_boundary():
    planner = LookaheadPlanner(PlannerConfig(dt=0.02, horizon_steps=10))
    planner.reset(TRACKS["90ccw"], START)
    t_b = planner.trajectory.segment_end_times[0]
    hor = planner.sample_horizon(t_b - 0.1)
    assert hor.pos.shape == hor.vel.shape == hor.acc.shape == (10, 3)
    assert hor.as_array().shape == (10, 9)
    # matches single samples and crosses the boundary smoothly
    for i in (0, 5, 9):
        np.testing.assert_allclose(hor.pos[i], planner.sample(t_b - 0.1 + 0.02 * i).pos, atol=1e-12)
    fine = planner.sample_horizon(t_b - 0.05, dt=DT, steps=100)
    assert np.abs(np.diff(fine.pos, axis=0)).max() < 2.5 * DT * 1.01
    assert np.abs(np.diff(fine.vel[:, :2], axis=0)).max() < 3.0 * DT * 1.01
    assert np.linalg.norm(planner.sample(t_b).pos[:2] - [3.0, 0.0]) < 0.01
    # past the end: hold the final goal at rest
    late = planner.sample(planner.trajectory.t_end + 5.0)
    np.testing.assert_allclose(late.pos[:2], [0.0, 3.0], atol=0.01)
    assert np.abs(late.vel).max() == 0.0


def test_input_validation_and_errors():
    goals = TRACKS["90ccw"]
    with pytest.raises(ValueError):
        plan_through_goals(np.array([0, 0, np.nan, 0, 0, 0]), goals)
    with pytest.raises(ValueError):
        plan_through_goals(START, goals[:, :2])
    with pytest.raises(ValueError):
        plan_through_goals(START, np.array([[1.0, np.inf, 0.0]]))
    with pytest.raises(ValueError):
        PlannerLimits(v_max=-1.0)
    with pytest.raises(ValueError):
        PlannerConfig(corner_speed_rule="nope")
    planner = LookaheadPlanner()
    with pytest.raises(RuntimeError):
        planner.sample(0.0)
    planner.reset(goals, START)
    with pytest.raises(ValueError):
        planner.update(0.0, START, 7)
    assert issubclass(PlannerError, RuntimeError)


def test_custom_corner_rule():
    cfg = PlannerConfig(corner_speed_rule=lambda turn, lim: 0.5)
    speeds, _ = pass_speeds("90ccw", cfg)
    assert speeds[0] == pytest.approx(0.5, rel=1e-6)


@pytest.mark.parametrize("turn_deg", [30.0, 90.0, 150.0])
def test_lateral_corner_rule_is_the_speed_of_the_largest_fitting_arc(turn_deg):
    """"lateral": the circle tangent to both segments at half the shorter one from the corner, found
    here by least squares on its two tangency conditions, gives v = sqrt(a R); no turn gives the cap,
    a half turn gives 0; and a plan with the rule keeps the planner's limits."""
    a, l_in, l_out = 4.0, 1.2, 2.0
    cfg = PlannerConfig(corner_speed_rule="lateral", corner_lateral_acc=a, corner_tangent_fraction=0.5)
    phi = math.radians(turn_deg)
    d1, d2 = np.array([1.0, 0.0]), np.array([math.cos(phi), math.sin(phi)])
    t = 0.5 * min(l_in, l_out)
    p1, p2 = -t * d1, t * d2  # tangency points, the corner at the origin
    n1, n2 = np.array([-d1[1], d1[0]]), np.array([-d2[1], d2[0]])  # normals toward the turn (left)
    # centre c = p1 + R n1 = p2 + R n2: two equations in (R, and the consistency of c)
    A = np.column_stack([n1 - n2])
    radius = float(np.linalg.lstsq(A, p2 - p1, rcond=None)[0][0])
    assert np.linalg.norm(p1 + radius * n1 - (p2 + radius * n2)) < 1e-9
    assert cfg.corner_speed(phi, l_in, l_out) == pytest.approx(min(cfg.limits.v_max, math.sqrt(a * radius)), rel=1e-9)
    assert cfg.corner_speed(0.0, l_in, l_out) == pytest.approx(cfg.limits.v_max)
    assert cfg.corner_speed(math.pi, l_in, l_out) == pytest.approx(0.0, abs=1e-6)
    # longer legs allow a faster corner
    assert cfg.corner_speed(phi, 2 * l_in, 2 * l_out) >= cfg.corner_speed(phi, l_in, l_out)
    lim = cfg.limits
    _, ref = dense(plan_through_goals(START, TRACKS["150zigzag"], cfg))
    assert np.linalg.norm(ref.vel[:, :2], axis=1).max() <= lim.v_max * (1 + TOL)
    assert np.linalg.norm(ref.acc[:, :2], axis=1).max() <= lim.a_max * (1 + TOL)
    with pytest.raises(ValueError, match="corner_speed_rule"):
        PlannerConfig(corner_speed_rule="arc")


def test_a_pass_velocity_scaled_onto_its_box_is_not_rejected_by_rounding():
    """A segment whose pass velocity is scaled down to the along-track speed bound (random:8:3, arc corner
    speeds at 8 m/s²): the scaled component sat one rounding step above the bound and ruckig rejected it."""
    from dataclasses import replace

    from smoothturn.planners.segments import plan_segment

    cfg = replace(mpc_planner_config(), reach_slack=True, corner_speed_rule="lateral")
    cfg = replace(cfg, limits=replace(cfg.limits, a_max=8.0, j_max=48.0))
    pos = np.array([-5.198550494715159, 3.209624174988678, -4.949874185917894])
    vel = np.array([2.7964940159045804, 0.9530152215712294, 0.0])
    goal_xy, pass_vel = np.array([-2.198005248881675, 0.6359631396819858]), np.array([2.1419658318377732,
                                                                                     -1.8372307526487108])
    _, _, _, duration, v_used = plan_segment(pos, vel, np.zeros(3), goal_xy, -6.738731787676315, pass_vel, cfg)
    assert duration > 0 and np.linalg.norm(v_used) <= cfg.limits.v_max * (1 + 1e-9)


# ---------------------------------------------------------------- missed goals, holds, unwrapping,
# the pass-velocity search, the speed × yaw-rate bound

def test_missed_goal_is_replanned_to_a_stop_and_held():
    goals = TRACKS["90ccw"]
    cfg = PlannerConfig(miss_grace=0.2)
    planner = LookaheadPlanner(cfg)
    planner.reset(goals, START)
    t_pass = planner.trajectory.segment_end_times[0]
    # the task has not reported goal 0 by its pass time + grace: replan to goal 0 alone, at rest
    t = t_pass + 0.25
    assert planner.update(t, follow(planner, t), 0)
    assert planner.last_replan_reason == "missed_goal" and planner.miss_count == 1
    traj = planner.trajectory
    assert traj.num_segments == 1
    late = traj.at_time(traj.t_end + 3.0)
    np.testing.assert_allclose(late.pos[:2], goals[0, :2], atol=1e-6)
    assert np.abs(late.vel).max() == 0.0
    # it holds there (no second miss) until the task reports the goal reached
    assert not planner.update(traj.t_end + 3.0, follow(planner, traj.t_end + 3.0), 0)
    t2 = traj.t_end + 3.0
    assert planner.update(t2, follow(planner, t2), 1) and planner.last_replan_reason == "goal_index"
    assert planner.trajectory.num_segments == 2  # through the remaining goals again


def test_missed_goal_through_recovery_replans_moving_from_the_robot_then_stops_on_a_second_miss():
    """``miss_recovery="through"``: the first miss replans from the measured state through the goal's centre
    (not a pass point inside its region) and on through the rest, moving; a second miss of it, to a stop."""
    from smoothturn.task import Thresholds

    goals = TRACKS["90ccw"]
    cfg = PlannerConfig(miss_grace=0.2, reach_slack=True, miss_recovery="through")
    planner = LookaheadPlanner(cfg)
    planner.reset(goals, START, thresholds=Thresholds.parse("0.2,30,0.5,60"))
    first = planner.trajectory.at_time(planner.trajectory.segment_end_times[0]).pos[:2]
    assert np.linalg.norm(first - goals[0, :2]) > 1e-3  # the plan passes inside the region, off the centre
    t = planner.trajectory.segment_end_times[0] + 0.25
    robot = follow(planner, t)
    robot[:2] += [0.05, -0.12]  # where the robot is, off the reference
    assert planner.update(t, robot, 0) and planner.last_replan_reason == "missed_goal"
    traj = planner.trajectory
    assert traj.num_segments == goals.shape[0]  # through every remaining goal
    np.testing.assert_allclose(traj.at_time(t).pos[:2], robot[:2], atol=1e-9)
    at_goal = traj.at_time(traj.segment_end_times[0])
    np.testing.assert_allclose(at_goal.pos[:2], goals[0, :2], atol=1e-6)
    assert np.linalg.norm(at_goal.vel[:2]) > 0.1  # passed moving
    # missed again: that goal alone, at rest
    t2 = traj.segment_end_times[0] + 0.25
    assert planner.update(t2, follow(planner, t2), 0) and planner.miss_count == 2
    late = planner.trajectory.at_time(planner.trajectory.t_end + 3.0)
    assert planner.trajectory.num_segments == 1 and np.abs(late.vel).max() == 0.0
    np.testing.assert_allclose(late.pos[:2], goals[0, :2], atol=1e-6)
    # reached: the next goal's misses start from none
    t3 = planner.trajectory.t_end + 3.0
    assert planner.update(t3, follow(planner, t3), 1) and planner.trajectory.num_segments == goals.shape[0] - 1
    with pytest.raises(ValueError, match="miss_recovery"):
        PlannerConfig(miss_recovery="retry")


def test_stop_and_go_holds_the_current_goal_until_reached():
    goals = TRACKS["150zigzag"]
    planner = StopAndGoPlanner()
    planner.reset(goals, START)
    assert planner.trajectory.num_segments == 1
    far = planner.sample(planner.trajectory.t_end + 10.0)
    np.testing.assert_allclose(far.pos, [*goals[0, :2], goals[0, 2]], atol=1e-6)
    t = planner.trajectory.t_end + 10.0
    assert not planner.update(t, follow(planner, t), 0)  # no "missed goal" for stop-and-go
    assert planner.update(t, follow(planner, t), 1)
    end = planner.trajectory.at_time(planner.trajectory.t_end)
    np.testing.assert_allclose(end.pos[:2], goals[1, :2], atol=1e-6)


def test_half_turns_go_toward_the_goal_side_and_replans_keep_the_direction():
    # U-turn: 180° heading change with a lateral step to the left -> turn counter-clockwise
    goals = np.array([[1.0, 0.0, 0.0], [1.0, 0.6, math.pi]])
    planner = LookaheadPlanner()
    planner.reset(goals, START)
    assert planner.goal_yaws[1] == pytest.approx(math.pi)
    mirrored = LookaheadPlanner()
    mirrored.reset(goals * [1, -1, 1], START)
    assert mirrored.goal_yaws[1] == pytest.approx(-math.pi)
    # halfway through the turn, a measured yaw just past the other side (noise) must not flip it
    planner.update(planner.trajectory.segment_end_times[0], follow(planner, planner.trajectory.segment_end_times[0]), 1)
    t = planner.trajectory.t_start + 0.5 * planner.trajectory.duration
    state = follow(planner, t)
    state[2] = wrap(state[2]) + 0.8  # large yaw error: a tracking-error replan
    planner.update(t, state, 1)
    assert planner.last_replan_reason == "tracking_error"
    end = planner.trajectory.at_time(planner.trajectory.t_end).pos[2]
    assert abs(wrap(end - math.pi)) < 1e-6 and abs(end - state[2]) < math.pi + 0.8


@pytest.mark.parametrize("name", ["90ccw", "150zigzag", "straight"])
def test_pass_search_is_never_slower_than_the_rule(name):
    rule = plan_through_goals(START, TRACKS[name], RULE)
    searched = plan_through_goals(START, TRACKS[name], PlannerConfig())
    assert searched.duration <= rule.duration + 1e-9
    _, ref = dense(searched)  # and it keeps the limits
    assert np.linalg.norm(ref.vel[:, :2], axis=1).max() <= PlannerLimits().v_max * (1 + TOL)
    for t, g in zip(searched.segment_end_times, TRACKS[name], strict=True):
        assert np.linalg.norm(searched.at_time(t).pos[:2] - g[:2]) < 1e-6


def test_speed_times_yaw_rate_bound_on_random_tracks():
    from smoothturn.tracks import random_track

    c = 1.2
    cfg = PlannerConfig(turn_speed_product=c, limits=PlannerLimits(v_max=2.0, a_max=3.0, j_max=18.0,
                                                                   yaw_rate_max=1.5, yaw_acc_max=4.0,
                                                                   yaw_jerk_max=24.0))
    free = replace_cfg(cfg, turn_speed_product=math.inf)
    exceeded = 0
    for seed in range(6):
        goals = random_track(6, seed).goals_w
        for config in (cfg, free):
            traj = plan_through_goals(START, goals, config)
            times = traj.t_start + np.arange(0.0, traj.duration, 0.005)
            ref = traj.sample(times)
            prod = np.linalg.norm(ref.vel[:, :2], axis=1) * np.abs(ref.vel[:, 2])
            if config is cfg:
                assert prod.max() <= c * 1.03
            else:
                exceeded += prod.max() > c * 1.03
            for t, g in zip(traj.segment_end_times, goals, strict=True):  # goals still passed, with their yaw
                ref_t = traj.at_time(t)
                assert np.linalg.norm(ref_t.pos[:2] - g[:2]) < 1e-6
                assert abs(wrap(ref_t.pos[2] - g[2])) < 1e-6
    assert exceeded >= 3  # the bound is active on these tracks, not vacuous


def replace_cfg(cfg, **kw):
    from dataclasses import replace

    return replace(cfg, **kw)


def test_independent_yaw_timing_arrives_early_and_holds():
    cfg = PlannerConfig(yaw_timing="independent")
    traj = plan_through_goals(START, TRACKS["90ccw"], cfg)
    t0, t1 = traj.segment_end_times[0], traj.segment_end_times[1]
    mid = traj.at_time(t0 + 0.75 * (t1 - t0))  # heading already at goal 1's yaw before the goal
    assert mid.pos[2] == pytest.approx(math.pi / 2, abs=1e-6) and mid.vel[2] == 0.0
    sync = plan_through_goals(START, TRACKS["90ccw"], PlannerConfig(yaw_timing="synchronized"))
    assert abs(sync.at_time(0.5 * (sync.segment_end_times[0] + sync.segment_end_times[1])).pos[2] - math.pi / 2) > 0.1


def test_unknown_ruckig_result_is_a_planner_error(monkeypatch):
    """ruckig's bindings raise ValueError for an error code missing from its Result enum (-101, seen
    on the pass-velocity search's candidates): a PlannerError, which the search skips and the MPC
    counts, not an exception that escapes the planner."""
    import smoothturn.planners.segments as segments

    limits = PlannerLimits(v_max=3.0, a_max=5.0, j_max=30.0, yaw_rate_max=4.0, yaw_acc_max=16.0, yaw_jerk_max=96.0)
    goals = paper_track("60cw").goals_w
    last = goals[-1]
    goals = np.vstack([goals, [last[0] + math.cos(last[2]), last[1] + math.sin(last[2]), last[2]]])
    traj = plan_through_goals(START, goals, PlannerConfig(limits=limits, corner_exponent=0.5, dt=0.025))
    assert np.isfinite(traj.duration) and traj.duration > 0

    class Broken:
        def __init__(self, ndof):
            pass

        def calculate(self, inp, traj):
            raise ValueError("-101 is not a valid Result")
    monkeypatch.setattr(segments, "Ruckig", Broken)
    with pytest.raises(PlannerError, match="unknown result"):
        plan_through_goals(START, TRACKS["90ccw"])


def test_position_replan_keeps_the_reference_heading():
    """A replan for a large position error takes position and velocity from the measured state but the
    heading and yaw rate from the reference (the trot's momentary yaw rate once made the heading reference
    jump by ~30° and the MPC fell); a large heading error takes the measured heading and yaw rate."""
    planner = LookaheadPlanner()
    planner.reset(TRACKS["150zigzag"], START)
    t = planner.trajectory.segment_end_times[0] + 0.3  # turning toward goal 2
    planner.update(t, follow(planner, t), 1)
    ref = planner.sample(t)
    assert abs(ref.vel[2]) > 0.1  # the heading is turning here
    state = follow(planner, t)
    state[:2] += [0.4, -0.2]  # far off the path
    state[3:5] *= 0.5
    state[2] += 0.1  # a little off in heading, with the trot's sway in the yaw rate
    state[5] = ref.vel[2] + 1.5
    assert planner.update(t, state, 1) and planner.last_replan_reason == "tracking_error"
    after = planner.sample(t)
    np.testing.assert_allclose(after.pos[:2], state[:2], atol=1e-9)
    np.testing.assert_allclose(after.vel[:2], state[3:5], atol=1e-9)
    np.testing.assert_allclose([after.pos[2], after.vel[2]], [ref.pos[2], ref.vel[2]], atol=1e-9)
    # a large heading error: the measured heading and yaw rate
    state = follow(planner, t + 0.1)
    state[2] += 0.8
    state[5] += 0.7
    assert planner.update(t + 0.1, state, 1)
    after = planner.sample(t + 0.1)
    np.testing.assert_allclose([after.pos[2], after.vel[2]], [state[2], state[5]], atol=1e-9)


@pytest.mark.parametrize("name", ["90ccw", "150zigzag"])
def test_sample_at_a_pass_time_is_the_pass_state(name):
    """At exactly a goal's pass time the reference is moving at that goal's pass velocity (a pass
    time can exceed its segment's end by rounding; only the chain's end holds at rest)."""
    planner = LookaheadPlanner(mpc_planner_config())
    planner.reset(TRACKS[name], START)
    traj = planner.trajectory
    for i, t in enumerate(traj.segment_end_times[:-1]):
        ref = traj.at_time(float(t))
        np.testing.assert_allclose(ref.vel[:2], traj.pass_velocities_w[i], atol=1e-6)


def test_reconfigure_plans_on_from_the_reference_under_the_new_limits():
    """``reconfigure`` mid-track: the new plan starts at the old plan's reference (position, velocity),
    keeps the new config's speed × yaw-rate bound, still passes the goals left, and is slower than the old."""
    cfg = mpc_planner_config()
    goals = TRACKS["150zigzag"]
    planner = LookaheadPlanner(cfg)
    planner.reset(goals, START)
    old = planner.trajectory
    t = 0.6
    before = old.at_time(t)
    slow = replace_cfg(cfg, turn_speed_product=2.0)
    planner.reconfigure(slow, t)
    new = planner.trajectory
    assert planner.config is slow and planner.last_replan_reason == "reconfigure"
    after = new.at_time(t)
    np.testing.assert_allclose(after.pos, before.pos, atol=1e-6)
    np.testing.assert_allclose(after.vel, before.vel, atol=1e-6)
    times = np.arange(t, new.t_start + new.duration, 0.005)
    ref = new.sample(times)
    assert (np.linalg.norm(ref.vel[:, :2], axis=1) * np.abs(ref.vel[:, 2])).max() <= 2.0 * 1.03
    for tg, g in zip(new.segment_end_times, goals, strict=False):
        assert np.linalg.norm(new.at_time(tg).pos[:2] - g[:2]) < 1e-6
    assert new.t_start + new.duration > old.t_start + old.duration
