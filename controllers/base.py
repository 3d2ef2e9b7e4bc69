"""The controller plug-in contract and the registry.

A controller turns a :class:`~smoothturn.sim.RobotState` and the task's :class:`Commands` into a
:class:`~smoothturn.sim.MotorCommand` for a batch of envs::

    class MyController(Controller):
        name = "mine"
        control_dt = 0.02        # seconds between act() calls (a multiple of the sim dt)
        batched = True           # handles B envs per call; False → the evaluator uses B = 1
        n_lookahead = 2          # goals it wants in commands.lookahead_b
        default_episodes = None  # episodes per cell when --episodes is not given (None: 256 batched, 16 not)

        def reset(self, env_ids, commands, state): ...   # new episodes in env_ids
        def act(self, state, commands) -> MotorCommand: ...

Everything is batch first: ``state`` and ``commands`` hold all B envs; ``act`` returns ``(B, 12)``
fields. ``reset`` gets the ids of the envs that start a new episode (their goals are already in
``commands``); a controller keeps per-env memory (previous action, planner state) indexed by env.

Register a controller for ``--controller NAME`` in one of three ways: built-ins in
:data:`BUILTINS`; the entry-point group ``smoothturn.controllers`` in a package's metadata
(``mine = "my_pkg.ctrl:MyController"``); or ``module:Class`` on the command line. ``NAME:ARG``
passes ``ARG`` to a registered factory that takes one (``smoothturn:path/to/policy``); naming an
ARG for one that takes none is an :class:`UnknownControllerError`.
"""
from __future__ import annotations

import importlib
import importlib.metadata
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from smoothturn.sim import MotorCommand, RobotState
from smoothturn.task import Thresholds

ENTRY_POINT_GROUP = "smoothturn.controllers"


@dataclass
class Commands:
    """What the task tells a controller each control step, batch first.

    ``lookahead_b (B, n, 3)``: the next n goals (Δx, Δy [m], Δθ [rad]) in the robot's yaw frame,
    the last goal repeated (n = the controller's ``n_lookahead``); ``goals_w (B, G, 3)``: the whole
    goal sequence in the world frame (x, y, yaw), padded by repeating the last goal;
    ``num_goals (B,)``; ``k (B,)`` goals reached so far; ``time_left (B,)`` s until the episode's
    time limit; ``episode_length (B,)`` s, the time limit; ``thresholds``: the task's reach
    thresholds (:class:`~smoothturn.task.Thresholds`, scalar fields or ``(B,)`` arrays; None where
    the caller does not say), for controllers that plan through the reach regions.
    """

    lookahead_b: np.ndarray
    goals_w: np.ndarray
    num_goals: np.ndarray
    k: np.ndarray
    time_left: np.ndarray
    episode_length: np.ndarray
    thresholds: Thresholds | None = None

    def select(self, idx) -> Commands:
        out = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "thresholds"}
        return Commands(**out, thresholds=select_thresholds(self.thresholds, idx))

    def thresholds_of(self, env: int) -> Thresholds | None:
        """The reach thresholds of env ``env`` with scalar fields (None if unknown)."""
        th = select_thresholds(self.thresholds, env)
        return None if th is None else Thresholds(*(float(getattr(th, f.name)) for f in fields(th)))


def select_thresholds(th: Thresholds | None, idx) -> Thresholds | None:
    """``th`` with its per-env ``(B,)`` fields indexed by ``idx`` (scalar fields kept)."""
    if th is None:
        return None
    return Thresholds(*(getattr(th, f.name)[idx] if np.ndim(getattr(th, f.name)) else getattr(th, f.name)
                        for f in fields(th)))


class Controller(ABC):
    """Base class of every controller (see the module docstring for the contract)."""

    name: str = "controller"
    control_dt: float = 0.02
    batched: bool = True
    n_lookahead: int = 1
    #: episodes per cell in an evaluation without ``--episodes`` (None: 256 if batched, else 16)
    default_episodes: int | None = None
    #: the controller's row label in an evaluation when it is passed as an instance (None: ``name``)
    label: str | None = None

    def reset(self, env_ids: np.ndarray, commands: Commands, state: RobotState) -> None:  # noqa: B027 — optional hook
        """Start new episodes in ``env_ids``; default: nothing to reset."""

    @abstractmethod
    def act(self, state: RobotState, commands: Commands) -> MotorCommand:
        """Motor command ``(B, 12)`` per field for every env of ``state``."""

    def episode_events(self, env_id: int) -> dict:
        """Counters to store in that env's episode record (e.g. QP fallbacks); default none."""
        return {}

    def fingerprint(self) -> str | None:
        """What the controller's behaviour depends on beyond its spec (a policy file's hash, a
        configuration's), or None. The evaluation puts it in every cell's key, so a resumed
        ``--out`` never reuses the cells of another policy or configuration under the same name."""
        return None


class Stand(Controller):
    """PD to the default standing pose at ``go2.STAND_KP``/``STAND_KD``: stays up, never moves."""

    name = "stand"

    def act(self, state: RobotState, commands: Commands) -> MotorCommand:
        return MotorCommand.stand(state.num_envs)


class Limp(Controller):
    """Zero command: no torque at all, the robot collapses."""

    name = "limp"

    def act(self, state: RobotState, commands: Commands) -> MotorCommand:
        return MotorCommand.zeros(state.num_envs)


class UnknownControllerError(KeyError):
    def __str__(self) -> str:
        return self.args[0]


#: Built-in controllers by short name → factory: ``factory(arg: str | None)`` for the names in
#: :data:`TAKES_ARG`, ``factory()`` for the others. Other modules add theirs with :func:`register`.
BUILTINS: dict[str, Callable[..., Controller]] = {
    "stand": Stand,
    "limp": Limp,
}
#: Built-in names whose factory takes the ``ARG`` of ``NAME:ARG`` (e.g. a policy directory).
TAKES_ARG: set[str] = set()
#: Names run by ``smoothturn eval`` when no --controller is given (in this order).
DEFAULT_EVAL_CONTROLLERS: list[str] = []


def register(name: str, factory: Callable[..., Controller], default: bool = False, takes_arg: bool = False) -> None:
    """Add a built-in ``name``; ``default`` puts it in the default comparison. ``takes_arg``: the
    factory is called as ``factory(arg)`` with the ``ARG`` of ``NAME:ARG`` (None without one);
    otherwise as ``factory()``, and ``NAME:ARG`` is refused."""
    BUILTINS[name] = factory
    if takes_arg:
        TAKES_ARG.add(name)
    else:
        TAKES_ARG.discard(name)
    if default and name not in DEFAULT_EVAL_CONTROLLERS:
        DEFAULT_EVAL_CONTROLLERS.append(name)


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def load_builtin_modules() -> None:
    """Import the modules that register the shipped controllers (policies, MPC) if present."""
    for mod in ("smoothturn.controllers.policy", "smoothturn.controllers.mpc"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


def available() -> list[str]:
    """Names accepted by :func:`make`: built-ins and entry points (``module:Class`` works too)."""
    load_builtin_modules()
    return sorted(set(BUILTINS) | set(_entry_points()))


def make(spec: str) -> Controller:
    """A controller from ``NAME``, ``NAME:ARG`` or ``module:Class`` (see module docstring)."""
    load_builtin_modules()
    name, _, arg_text = spec.partition(":")
    arg = arg_text or None
    if name in BUILTINS:
        if name in TAKES_ARG:
            return BUILTINS[name](arg)
        if arg is not None:
            raise UnknownControllerError(f"controller {name!r} takes no argument (got --controller {spec!r}); "
                                         f"use --controller {name}")
        return BUILTINS[name]()
    eps = _entry_points()
    if name in eps:
        obj = eps[name].load()
        return _instantiate(obj, arg, spec)
    if arg is not None:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError:
            module = None
        if module is not None:
            obj = getattr(module, arg, None)
            if obj is None:
                raise UnknownControllerError(f"module {name!r} has no attribute {arg!r} (from --controller {spec!r})")
            return _instantiate(obj, None, spec)
    raise UnknownControllerError(
        f"unknown controller {spec!r}; available: {', '.join(available())} (or module:Class)")


def _instantiate(obj, arg, spec) -> Controller:
    ctrl = obj(arg) if arg is not None else obj()
    if not isinstance(ctrl, Controller):
        raise TypeError(f"--controller {spec!r} did not produce a smoothturn Controller (got {type(ctrl).__name__})")
    return ctrl


def config_fingerprint(*parts) -> str:
    """sha256 (16 hex digits) of ``parts`` (dataclasses as their fields, the rest as JSON or ``repr``):
    a :meth:`Controller.fingerprint` for controllers whose behaviour is their configuration."""
    import hashlib
    import json
    from dataclasses import asdict, is_dataclass

    items = [asdict(p) if is_dataclass(p) and not isinstance(p, type) else p for p in parts]
    blob = json.dumps(items, sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
