"""Convex-MPC controllers for the Go2: ``mpc`` (ruckig lookahead planner) and ``mpc-stop`` (stop-and-go).

Submodules: :mod:`.srb` (single-rigid-body condensed QP, CasADi + proxsuite), :mod:`.gait`
(trot scheduler), :mod:`.swing` (Raibert footholds, swing trajectories), :mod:`.controller`
(the :class:`MPCController`).
"""
from ..base import register
from .controller import MPCController, MPCControllerConfig
from .gait import GaitConfig, GaitScheduler
from .srb import ConvexMPC, MPCConfig, build_qp_function, friction_pyramid
from .swing import SwingConfig, raibert_foothold, swing_point

register("mpc", lambda arg=None: MPCController(), default=True)
register("mpc-stop", lambda arg=None: MPCController(stop_and_go=True), default=True)

__all__ = ["ConvexMPC", "GaitConfig", "GaitScheduler", "MPCConfig", "MPCController", "MPCControllerConfig",
           "SwingConfig", "build_qp_function", "friction_pyramid", "raibert_foothold", "swing_point"]
