"""Convex-MPC controllers for the Go2: ``mpc`` (ruckig lookahead planner), ``mpc-stop`` (stop-and-go),
``mpc-agile`` (the lookahead through the reach regions at the trot's limits) and ``mpc-robust``.

Submodules: :mod:`.srb` (the single-rigid-body condensed QP: its CasADi definition and the batched
numpy condensing), :mod:`.solver` (B envs' QPs solved by proxsuite, with fallbacks), :mod:`.gait`
(trot scheduler), :mod:`.swing` (Raibert footholds, swing trajectories), :mod:`.horizon` (the MPC's
reference from a planner), :mod:`.config` (:class:`MPCControllerConfig`), :mod:`.controller`
(:class:`MPCController`), :mod:`.reference` (a constant-twist reference for tests and benchmarks),
:mod:`.robust` (:class:`RobustConfig`: delay compensation, disturbance observer, torque-aware force
bounds, friction-aware cone; all off by default).
"""
from smoothturn.kinematics import LegKinematics

from ..base import register
from .config import MPCControllerConfig, agile_config, agile_planner_config, mpc_planner_config
from .controller import MPCController
from .gait import GaitConfig, GaitScheduler
from .robust import RobustConfig
from .solver import BatchedConvexMPC
from .srb import MPCConfig, build_qp_function, condense_batch, friction_pyramid
from .swing import SwingConfig, raibert_foothold, swing_point

register("mpc", MPCController, default=True)
register("mpc-stop", lambda: MPCController(stop_and_go=True), default=True)
# The reference that uses the task's slack and the trot's limits (:func:`agile_config`): closer to
# SmoothTurn's times, not in the default comparison (it falls where `mpc` does not: docs/results.md).
register("mpc-agile", lambda: MPCController(agile_config()))
# The switches of :class:`RobustConfig` that need nothing told (online mass, motor-strength, friction and
# latency estimates, torque-limit-aware force bounds), the MPC solved every 10 ms (a push is answered
# sooner); not in the default comparison.
register("mpc-robust", lambda: MPCController(MPCControllerConfig(mpc_every=2, robust=RobustConfig(
    mass_estimate=True, strength_estimate=True, friction_estimate=True, torque_bounds=True,
    latency_estimate=True, latency_reference_scale=0.8))))

__all__ = ["BatchedConvexMPC", "agile_config", "agile_planner_config",
           "GaitConfig", "GaitScheduler", "LegKinematics", "MPCConfig", "MPCController",
           "MPCControllerConfig", "RobustConfig", "SwingConfig", "build_qp_function", "condense_batch",
           "friction_pyramid", "mpc_planner_config", "raibert_foothold", "swing_point"]
