"""Settings of the convex-MPC controller (:class:`.controller.MPCController`)."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from smoothturn.planners import PlannerConfig, PlannerLimits

from .gait import GaitConfig
from .robust import RobustConfig
from .srb import MPCConfig
from .swing import SwingConfig


def mpc_planner_config() -> PlannerConfig:
    """The reference planner of ``mpc`` and ``mpc-stop`` (``MPCControllerConfig.planner``).

    Planar speed 3 m/s, acceleration 5 m/s² (the trot reaches ~4; replans absorb the lag), yaw rate
    3 rad/s and yaw acceleration 8 rad/s² (12 fell on random six-goal tracks), jerks 6× the
    accelerations; corner speeds scale with 3 m/s; a missed goal is replanned to a stop 0.15 s
    after its pass time; the last goal is passed moving, at rest 1 m beyond it (the task ends at
    the last goal, so braking to rest on it only costs time; ``mpc-stop`` stops at every goal).
    The step and horizon are the MPC's (the controller samples at ``MPCConfig.dt`` anyway).
    """
    limits = PlannerLimits(v_max=3.0, a_max=5.0, j_max=30.0, yaw_rate_max=3.0, yaw_acc_max=8.0, yaw_jerk_max=48.0)
    return PlannerConfig(limits=limits, dt=0.025, horizon_steps=12, corner_speed_max=3.0, miss_grace=0.15,
                         run_out=1.0)


def agile_planner_config() -> PlannerConfig:
    """The reference planner of ``mpc-agile``: :func:`mpc_planner_config` passing each goal inside its
    reach region (``reach_slack``: pass points within ε_xy − 0.14 m of the centre, pass yaws within
    ε_θ − 0.26 rad of the goal's), a missed goal replanned through its centre while moving
    (``miss_recovery="through"``), planar speed 3.3 m/s (about the trot's top speed: running
    straight at 3.1–3.2 m/s the trunk pitches forward by ~0.2 rad), acceleration 8 m/s² and jerk
    48 m/s³ (past the friction pyramid's μ g, which then limits the push-off; at 12 m/s² the MPC
    pushed its base up to straight legs after sharp corners and fell), yaw rate 6 rad/s, yaw
    acceleration 20 rad/s² and jerk 120 rad/s³, with planar speed × yaw rate at most 6 m·rad/s² (the
    random tracks' short legs turn the heading far).
    """
    limits = PlannerLimits(v_max=3.3, a_max=8.0, j_max=48.0, yaw_rate_max=6.0, yaw_acc_max=20.0, yaw_jerk_max=120.0)
    return replace(mpc_planner_config(), limits=limits, reach_slack=True, reach_xy_margin=0.14, reach_yaw_margin=0.26,
                   miss_recovery="through", turn_speed_product=6.0)


def agile_config(**overrides) -> MPCControllerConfig:
    """``mpc-agile``'s config: :func:`agile_planner_config` on a friction pyramid with μ 0.6 (the
    evaluation's lowest floor: MuJoCo's pyramid is the diamond, so forces inside it stay inside every
    such floor's cone), with ``overrides`` (``MPCControllerConfig`` fields)."""
    return MPCControllerConfig(**{"mpc": replace(MPCConfig(), mu=0.6), "planner": agile_planner_config(), **overrides})


@dataclass(frozen=True)
class MPCControllerConfig:
    """Settings of the convex-MPC controller."""

    mpc: MPCConfig = field(default_factory=MPCConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    swing: SwingConfig = field(default_factory=SwingConfig)
    #: the reference planner's settings (``stop_and_go`` turns its lookahead off)
    planner: PlannerConfig = field(default_factory=mpc_planner_config)
    mpc_every: int = 5  #: act() calls per MPC solve (control_dt · mpc_every should equal mpc.dt)
    base_height: float = 0.30  #: reference base height [m]
    max_pos_error: float = 0.25  #: reference position clipped to this distance from the robot [m]
    #: cross-track feedback [1/s] (:func:`.horizon.add_cross_track_feedback`): the velocity reference
    #: gains this times the robot's offset from the reference across the reference velocity
    cross_track_gain: float = 2.0
    #: the yaw reference is the planner's yaw this many seconds ahead [s] (:mod:`.horizon`); a short
    #: lead spreads a corner's spin over more of the next segment
    yaw_preview: float = 0.15
    #: the previewed yaw stops at the current goal's heading until that goal's pass time
    preview_stops_at_goal: bool = True
    always_trot: bool = False  #: never stand, even when the reference is at rest
    #: MPC inertia = trunk inertia + this fraction of (composite − trunk). With the feet on the
    #: ground the legs barely rotate with the trunk, so the full composite inertia (fraction 1)
    #: overestimates the roll inertia ~7× and the MPC's roll loop oscillates at its own rate.
    leg_inertia_fraction: float = 0.3
    #: threads for the QPs of one MPC tick (0: all cores). 1: on a 2-core machine a second thread
    #: makes a 64-env cell slower; the evaluation uses the cores with worker processes instead
    qp_threads: int = 1
    #: how the QPs of one tick are solved in parallel (:class:`.solver.BatchedConvexMPC`): ``"threads"``
    #: (``solve_no_gil`` on a thread pool) or ``"batchqp"`` (``BatchQP`` + ``solve_in_parallel``)
    qp_backend: str = "threads"
    #: delay compensation, disturbance observer, torque-aware force bounds, friction-aware cone
    #: (:mod:`.robust`; all off by default)
    robust: RobustConfig = field(default_factory=RobustConfig)
