"""Reference-trajectory planners (ruckig lookahead, stop-and-go).

Jerk-limited references for the base (x, y, yaw and their rates) through an ordered goal
sequence, usable by any controller::

    from smoothturn.planners import LookaheadPlanner, PlannerConfig, plan_through_goals

    traj = plan_through_goals(start_state_w, goals_w, PlannerConfig())
    ref = traj.at_time(0.5)           # Reference(pos (3,), vel (3,), acc (3,))

See :mod:`smoothturn.planners.ruckig_planner` for the limits approach and the lookahead rule;
:mod:`.config` holds the settings, :mod:`.segments` the ruckig segments and their chain.
"""

from .config import PlannerConfig, PlannerError, PlannerLimits, Reference
from .ruckig_planner import (
    LookaheadPlanner,
    StopAndGoPlanner,
    pass_through_velocities,
    plan_through_goals,
    unwrap_goal_yaws,
)
from .segments import ChainTrajectory

__all__ = [
    "ChainTrajectory",
    "LookaheadPlanner",
    "PlannerConfig",
    "PlannerError",
    "PlannerLimits",
    "Reference",
    "StopAndGoPlanner",
    "pass_through_velocities",
    "plan_through_goals",
    "unwrap_goal_yaws",
]
