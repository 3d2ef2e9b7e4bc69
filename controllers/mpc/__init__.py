"""Convex-MPC controllers for the Go2: ``mpc`` (ruckig lookahead planner) and ``mpc-stop`` (stop-and-go).

Submodules: :mod:`.srb` (single-rigid-body condensed QP: numpy condensing for B envs, CasADi for
one, solved by proxsuite), :mod:`.kinematics` (batched foot kinematics and leg dynamics),
:mod:`.gait` (trot scheduler), :mod:`.swing` (Raibert footholds, swing trajectories),
:mod:`.controller` (the batched :class:`MPCController`), :mod:`.unbatched` (the one-env reference).
"""
from smoothturn.kinematics import LegKinematics

from ..base import register
from .controller import MPCController, MPCControllerConfig
from .gait import GaitConfig, GaitScheduler
from .srb import BatchedConvexMPC, ConvexMPC, MPCConfig, build_qp_function, condense_batch, friction_pyramid
from .swing import SwingConfig, raibert_foothold, swing_point
from .unbatched import UnbatchedMPCController

register("mpc", lambda arg=None: MPCController(), default=True)
register("mpc-stop", lambda arg=None: MPCController(stop_and_go=True), default=True)

__all__ = ["BatchedConvexMPC", "ConvexMPC", "GaitConfig", "GaitScheduler", "LegKinematics", "MPCConfig",
           "MPCController", "MPCControllerConfig", "SwingConfig", "UnbatchedMPCController", "build_qp_function",
           "condense_batch", "friction_pyramid", "raibert_foothold", "swing_point"]
