"""The paper's four tracks and user track files.

Track file (JSON or YAML), yaw in degrees at this boundary, radians in :class:`Track`::

    {"name": "my-track", "goals": [[x, y, yaw_deg], ...], "start": [x, y, yaw_deg], "time_limit": 20}

``name`` defaults to the file stem, ``start`` to ``[0, 0, 0]``; ``goals`` needs at least one entry;
``time_limit`` [s] is optional (without it, :func:`default_time_limit`).

Random tracks (:func:`random_track`, ``smoothturn tracks random``, or the name ``random:N:SEED``
wherever a track is accepted) draw N goals from the paper's goal sampler at full curriculum
(:class:`smoothturn.task.GoalSampler`, c = 1): each goal turns by Δθ ~ U[−π, π] from the previous
goal's heading, sits 0.5 m ahead of the previous goal plus a leg of U[0, 4.5] m along its own
heading, and faces along that leg.
"""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smoothturn.geometry import wrap_to_pi
from smoothturn.task import GoalSampler, SamplerConfig

__all__ = ["Track", "TrackFileError", "paper_track", "random_track", "default_time_limit", "BUILTIN_TRACKS",
           "PAPER_TRACKS", "PAPER_TIME_LIMIT", "load_track", "add_cli"]

#: Paper track step length [m].
STEP_LENGTH = 3.0
#: Turns in degrees (positive = counter-clockwise) of the paper's tracks, in Table-1 order.
_PAPER_TURNS_DEG = {
    "60cw": (0.0, -60.0, -60.0),
    "90ccw": (0.0, 90.0, 90.0),
    "120zigzag": (0.0, -120.0, 120.0),
    "150zigzag": (0.0, -150.0, 150.0),
}
PAPER_TRACKS: tuple[str, ...] = tuple(_PAPER_TURNS_DEG)


class TrackFileError(ValueError):
    """A track name or file the user gave cannot be used; the message names it and the problem."""


@dataclass(frozen=True, eq=False)  # eq=False: numpy fields have no scalar ==
class Track:
    """An ordered goal sequence: ``goals_w`` ``(N, 3)`` and ``start_w`` ``(3,)`` as ``(x, y, yaw)`` [m, m, rad]."""

    name: str
    goals_w: np.ndarray
    start_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: episode time limit [s] this track asks for (None: :func:`default_time_limit`)
    time_limit: float | None = None

    @property
    def num_goals(self) -> int:
        """Number of goals N."""
        return int(self.goals_w.shape[0])

    def length(self) -> float:
        """Polyline length start -> g_1 -> ... -> g_N [m]."""
        pts = np.vstack([self.start_w[None, :2], self.goals_w[:, :2]])
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def turning(self) -> float:
        """Sum of the heading changes start → g_1 → ... → g_N [rad] (each wrapped to (−π, π])."""
        yaws = np.concatenate([[self.start_w[2]], self.goals_w[:, 2]])
        return float(np.abs(wrap_to_pi(np.diff(yaws))).sum())

    def effective_time_limit(self) -> float:
        """This track's ``time_limit`` if it has one, else :func:`default_time_limit` [s]."""
        return float(self.time_limit) if self.time_limit is not None else default_time_limit(self)

    def to_json_dict(self) -> dict:
        """File form ``{"name", "goals": [[x, y, yaw_deg], ...], "start": [x, y, yaw_deg]}`` (+ ``"time_limit"``
        when set), rounded to 1e-9."""
        def row(p):
            # rounding drops float noise such as -59.999999999999986 deg; + 0.0 turns -0.0 into 0.0
            return [round(v, 9) + 0.0 for v in (float(p[0]), float(p[1]), math.degrees(float(p[2])))]
        d = {"name": self.name, "goals": [row(g) for g in self.goals_w], "start": row(self.start_w)}
        if self.time_limit is not None:
            d["time_limit"] = float(self.time_limit)
        return d


#: The paper's episode time limit [s] (its tracks keep it).
PAPER_TIME_LIMIT = 10.0
#: Speed and turn rate [m/s, rad/s] of :func:`default_time_limit`'s budget.
BUDGET_SPEED, BUDGET_TURN_RATE = 1.0, 2.0


def default_time_limit(track: Track) -> float:
    """The time limit [s] of a track that names none: the paper's 10 s for its four tracks, else
    ``max(10 s, length / 1 m/s + turning / 2 rad/s)`` (:meth:`Track.length`, :meth:`Track.turning`):
    a generous budget that ends stuck episodes rather than racing (docs/eval.md).
    """
    paper = BUILTIN_TRACKS.get(track.name)
    if paper is not None and np.array_equal(paper.goals_w, track.goals_w) and np.array_equal(paper.start_w,
                                                                                               track.start_w):
        return PAPER_TIME_LIMIT
    return max(PAPER_TIME_LIMIT, track.length() / BUDGET_SPEED + track.turning() / BUDGET_TURN_RATE)


def _paper_track(name: str) -> Track:
    """Build a paper track: ``theta_i = theta_{i-1} + turn_i``, ``p_i = p_{i-1} + 3 m * h(theta_i)``."""
    yaw = 0.0
    p = np.zeros(2)
    goals = []
    for turn_deg in _PAPER_TURNS_DEG[name]:
        yaw += math.radians(turn_deg)
        p = p + STEP_LENGTH * np.array([math.cos(yaw), math.sin(yaw)])
        goals.append([p[0], p[1], float(wrap_to_pi(yaw))])
    goals_w = np.array(goals)
    goals_w.setflags(write=False)
    return Track(name, goals_w, np.zeros(3))


BUILTIN_TRACKS: dict[str, Track] = {name: _paper_track(name) for name in PAPER_TRACKS}


def paper_track(name: str) -> Track:
    """One of the paper's tracks by name (``60cw``, ``90ccw``, ``120zigzag``, ``150zigzag``)."""
    try:
        return BUILTIN_TRACKS[name]
    except KeyError:
        raise TrackFileError(_unknown(name)) from None


def random_track(num_goals: int = 8, seed: int = 0, max_turn_deg: float = 180.0,
                 length: tuple[float, float] = (0.0, 4.5), name: str | None = None) -> Track:
    """A seeded random track from the paper's goal sampler at full curriculum (module docstring).

    ``num_goals`` ≥ 1 goals; turns ~ U[−max_turn_deg, max_turn_deg] (0…180°), legs ~ U[length]
    [m] after the sampler's 0.5 m pre-step; start at the origin facing +x. The same arguments give
    the same track on every machine (``numpy.random.default_rng(seed)``).
    """
    if int(num_goals) != num_goals or num_goals < 1:
        raise TrackFileError(f"a random track needs num_goals >= 1, got {num_goals!r}")
    if not 0.0 <= max_turn_deg <= 180.0:
        raise TrackFileError(f"max_turn_deg must be in [0, 180], got {max_turn_deg!r}")
    lo, hi = (float(v) for v in length)
    if not 0.0 <= lo <= hi:
        raise TrackFileError(f"leg length range must satisfy 0 <= lo <= hi, got {length!r}")
    turn = math.radians(max_turn_deg)
    cfg = SamplerConfig(hard_turn=(-turn, turn), hard_length=(lo, hi))
    goals = GoalSampler(cfg).sample(np.random.default_rng(int(seed)), np.zeros((1, 3)), int(num_goals), c=1.0)[0]
    goals.setflags(write=False)
    return Track(name or f"random-{int(num_goals)}-{int(seed)}", goals, np.zeros(3))


def _random_spec(text: str) -> Track:
    """``random:N:SEED`` → :func:`random_track` (N goals, seed SEED, default ranges)."""
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        n, seed = int(parts[1]), int(parts[2])
    except ValueError:
        raise TrackFileError(f"bad random track {text!r}: expected random:N:SEED with integers N >= 1 and SEED >= 0, "
                             "e.g. random:8:0") from None
    if seed < 0:
        raise TrackFileError(f"bad random track {text!r}: SEED must be >= 0")
    return random_track(n, seed)


def _unknown(name: str) -> str:
    """Message for an unknown built-in name."""
    return (f"unknown track {name!r}: not a built-in track ({', '.join(PAPER_TRACKS)}), "
            f"a random track (random:N:SEED) nor a .json/.yaml/.yml file")


def _number(value, where: str, src: str) -> float:
    """A finite real number from a parsed file, else TrackFileError naming ``src`` and ``where``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrackFileError(f"{src}: {where} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise TrackFileError(f"{src}: {where} must be finite, got {value!r}")
    return v


def _pose(value, where: str, src: str) -> list[float]:
    """``[x, y, yaw_deg]`` -> ``[x, y, yaw_rad]``, validated."""
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise TrackFileError(f"{src}: {where} must be a list [x, y, yaw_deg] of 3 numbers, got {value!r}")
    x, y, yaw_deg = (_number(v, f"{where}[{j}]", src) for j, v in enumerate(value))
    return [x, y, math.radians(yaw_deg)]


def track_from_dict(data, src: str, default_name: str = "track") -> Track:
    """Validate a parsed track file (see module doc) into a :class:`Track`; ``src`` names it in errors."""
    if not isinstance(data, dict):
        raise TrackFileError(f"{src}: top level must be a mapping with 'goals', got {type(data).__name__}")
    unknown = set(data) - {"name", "goals", "start", "time_limit"}
    if unknown:
        raise TrackFileError(f"{src}: unknown field(s) {sorted(map(str, unknown))}; "
                             "allowed: name, goals, start, time_limit")
    if "goals" not in data:
        raise TrackFileError(f"{src}: missing field 'goals' (a list of [x, y, yaw_deg])")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise TrackFileError(f"{src}: 'name' must be a non-empty string, got {name!r}")
    goals = data["goals"]
    if not isinstance(goals, list):
        raise TrackFileError(f"{src}: 'goals' must be a list of [x, y, yaw_deg], got {goals!r}")
    if not goals:
        raise TrackFileError(f"{src}: 'goals' is empty; a track needs at least one goal")
    goals_w = np.array([_pose(g, f"goals[{i}]", src) for i, g in enumerate(goals)])
    start_w = np.array(_pose(data["start"], "start", src)) if "start" in data else np.zeros(3)
    time_limit = None
    if "time_limit" in data:
        time_limit = _number(data["time_limit"], "time_limit", src)
        if time_limit <= 0:
            raise TrackFileError(f"{src}: time_limit must be > 0 seconds, got {data['time_limit']!r}")
    return Track(name, goals_w, start_w, time_limit)


def load_track(name_or_path) -> Track:
    """A built-in track by name, ``random:N:SEED``, or a track from a ``.json``/``.yaml``/``.yml`` file;
    raises TrackFileError."""
    text = str(name_or_path)
    if text in BUILTIN_TRACKS:
        return BUILTIN_TRACKS[text]
    if text.startswith("random:"):
        return _random_spec(text)
    path = Path(text)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        if path.is_file():
            raise TrackFileError(f"{path}: unsupported track file type {suffix!r}; use .json, .yaml or .yml")
        raise TrackFileError(_unknown(text))
    try:
        raw = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TrackFileError(f"{path}: track file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackFileError(f"{path}: cannot read track file ({exc})") from None
    if suffix == ".json":
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise TrackFileError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    else:
        import yaml
        try:
            data = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            detail = str(exc).replace("\n", " ")
            raise TrackFileError(f"{path}: invalid YAML: {detail}") from None
    return track_from_dict(data, str(path), default_name=path.stem)


# --------------------------------------------------------------------------- CLI


def _load_for_cli(name_or_path) -> Track:
    """load_track with errors turned into the CLI's one-line UserError."""
    from smoothturn.errors import UserError
    try:
        return load_track(name_or_path)
    except TrackFileError as exc:
        raise UserError(str(exc)) from None


def _cmd_list(args) -> int:
    """Print the built-in tracks with goal count and length."""
    print(f"{'name':<12} {'goals':>5} {'length_m':>9}")
    for name in PAPER_TRACKS:
        t = BUILTIN_TRACKS[name]
        print(f"{name:<12} {t.num_goals:>5d} {t.length():>9.2f}")
    return 0


def _cmd_show(args) -> int:
    """Print one track's goals (yaw in degrees), as a table or JSON."""
    track = _load_for_cli(args.track)
    d = track.to_json_dict()
    if args.json:
        print(json.dumps(d))
        return 0
    print(f"track {track.name}: {track.num_goals} goals, {track.length():.2f} m")
    sx, sy, syaw = d["start"]
    print(f"{'goal':>5} {'x_m':>8} {'y_m':>8} {'yaw_deg':>8}")
    print(f"{'start':>5} {sx:>8.3f} {sy:>8.3f} {syaw:>8.1f}")
    for i, (x, y, yaw_deg) in enumerate(d["goals"], start=1):
        print(f"{i:>5d} {x:>8.3f} {y:>8.3f} {yaw_deg:>8.1f}")
    return 0


def _cmd_random(args) -> int:
    """Write (or print) a seeded random track file."""
    from smoothturn.errors import UserError
    try:
        lo, hi = (float(v) for v in args.length.split(","))
    except ValueError:
        raise UserError(f"--length must be LO,HI in metres, got {args.length!r}") from None
    try:
        track = random_track(args.goals, args.seed, args.max_turn_deg, (lo, hi), args.name)
    except TrackFileError as exc:
        raise UserError(str(exc)) from None
    d = track.to_json_dict()
    text = "{\n" + f' "name": {json.dumps(d["name"])},\n "goals": [\n' + ",\n".join(
        f"  {json.dumps(g)}" for g in d["goals"]) + f'\n ],\n "start": {json.dumps(d["start"])}\n}}'
    if args.out:
        Path(args.out).write_text(text + "\n", encoding="utf-8")
        print(f"wrote {args.out}: {track.num_goals} goals, {track.length():.2f} m, "
              f"default time limit {track.effective_time_limit():.1f} s")
    else:
        print(text)
    return 0


def add_cli(subparsers) -> None:
    """Register ``smoothturn tracks list``, ``show NAME|FILE [--json]`` and ``random``."""
    p = subparsers.add_parser("tracks", help="list and inspect tracks", description="List and inspect tracks.")
    sub = p.add_subparsers(dest="tracks_command", required=True)
    p_list = sub.add_parser("list", help="list the built-in tracks")
    p_list.set_defaults(func=_cmd_list)
    p_show = sub.add_parser("show", help="show a built-in track or a track file")
    p_show.add_argument("track", metavar="NAME|FILE", help="built-in track name or .json/.yaml/.yml file")
    p_show.add_argument("--json", action="store_true", help="print {name, goals: [[x, y, yaw_deg], ...], start}")
    p_show.set_defaults(func=_cmd_show)
    p_rand = sub.add_parser("random", help="a seeded random track from the paper's goal sampler",
                            description="Draw a track from the paper's goal sampler at full curriculum (turns "
                                        "up to ±180°, legs 0.5 m + U[0, 4.5] m); random:N:SEED names the same "
                                        "track (default ranges) in `smoothturn eval --track`.",
                            formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p_rand.add_argument("--goals", type=int, default=8, help="number of goals")
    p_rand.add_argument("--seed", type=int, default=0, help="random seed (same seed, same track)")
    p_rand.add_argument("--max-turn-deg", type=float, default=180.0, help="turns drawn from ±this [deg]")
    p_rand.add_argument("--length", default="0,4.5", metavar="LO,HI",
                        help="leg length range after the 0.5 m pre-step [m]")
    p_rand.add_argument("--name", default=None, help="track name (default random-N-SEED)")
    p_rand.add_argument("--out", default=None, metavar="FILE.json", help="write here instead of printing")
    p_rand.set_defaults(func=_cmd_random)
