"""Maps: the obstacles, start pose and targets of one world, and the ``hexsandbox.map/1`` file format.

Obstacles stand on flat ground (SPEC §3). A :class:`Cylinder` has a radius and a height; a
:class:`Wall` is a box whose centre is (x, y) and whose length runs along ``yaw`` (yaw 0 is a wall
along world x). Units are m and rad. A map with no targets asks the world for random ones.

Every value is validated when it is built, so a :class:`Map` that exists is a valid map; a bad file
raises :class:`MapError`, naming the field (``obstacles[2].radius``), before anything is returned.
The format is defined once: the dataclasses' fields and :data:`NUMBERS` (the rule of each number)
give the checks of :func:`load_map` and :func:`check_limits`, and :func:`map_schema` its JSON Schema.

The footprint of an obstacle is its ground shape (disc or oriented rectangle); :func:`clearance` is
the exact distance to the nearest footprint. :func:`random_map` draws seeded training maps.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from hexsandbox.core.files import write_atomic

FORMAT = "hexsandbox.map/1"

# random_map: obstacle ranges, each (min, max)
LOW_HEIGHTS = (0.04, 0.10)  # obstacles to step over, below the gait's swing lift (0.14 m) [m]
TALL_HEIGHTS = (0.5, 1.2)  # obstacles to walk round [m]
CYLINDER_RADII = (0.1, 0.4)  # [m]
WALL_LENGTHS = (0.5, 2.5)  # [m]
WALL_THICKNESSES = (0.05, 0.2)  # [m]
WALL_FRACTION = 0.4  # share of walls among the obstacles (the rest are cylinders)
START_CLEARANCE = 1.5  # no footprint this close to the start; the robot spans about ±0.8 m [m]
TARGET_CLEARANCE = 0.6  # random targets at least this far from any footprint [m]
TARGET_MIN_DISTANCE = 2.0  # random targets at least this far from the start and the previous target [m]
DECIMALS = 3  # random maps round to 1 mm / 1 mrad so that their files read cleanly
_MAX_TRIES = 1000  # placement attempts per obstacle before random_map gives up

# check_limits: what a map handed to a long-running world (the sandbox) may hold. The file format itself
# has no limits (training maps are built in code); these keep a live world steppable and its edits quick.
AREA = 30.0  # the start, every target and every obstacle centre lie within |x|, |y| <= AREA [m]
MAX_OBSTACLES = 1000  # obstacles in one map (each edit rebuilds the world's obstacle arrays)
MAX_TARGETS = 100  # targets in one map
MAX_NAME = 100  # characters of a map's name
MAX_SIZE = {"radius": 10.0, "length": 2 * AREA, "thickness": 10.0, "height": 10.0}  # largest sizes [m]
MAX_ANGLE = 100.0  # |yaw| of the start and of walls at most this (the world works in float32) [rad]
MIN_SIZE = 0.001  # smallest radius, length, thickness, height: 1 mm (the world works in float32) [m]
_NAME_CHAR = "[^\\x00-\\x1f\\x7f-\\x9f]"  # a name's characters: none of Unicode's control characters (Cc)
_TARGET_BATCH = 256  # candidate target points drawn at once


@dataclass(frozen=True)
class NumberRule:
    """The rule of one number of the format, the same in every object that has it: ``positive`` (a size)
    holds in every map, ``[low, high]`` [``unit``] in a map that :func:`check_limits` accepts."""

    low: float
    high: float
    unit: str
    positive: bool = False
    refusal: str = "must be in [{low:g}, {high:g}] {unit}, got {value}"  # the message of a value outside

    def limits(self) -> dict[str, float]:
        """``[low, high]`` as JSON Schema keywords."""
        return {"minimum": self.low, "maximum": self.high}


_IN_AREA = "{value} is outside the area |x|, |y| <= {high:g} m"
NUMBERS: dict[str, NumberRule] = {  # every number field of Pose2, Target, Cylinder and Wall, by name
    "x": NumberRule(-AREA, AREA, "m", refusal=_IN_AREA),
    "y": NumberRule(-AREA, AREA, "m", refusal=_IN_AREA),
    "yaw": NumberRule(-MAX_ANGLE, MAX_ANGLE, "rad"),
    **{name: NumberRule(MIN_SIZE, top, "m", positive=True) for name, top in MAX_SIZE.items()},
}


class MapError(ValueError):
    """A map that cannot be accepted. ``field`` is the path of the bad value (``obstacles[2].radius``;
    ``""`` for the file as a whole), ``problem`` what is wrong, ``source`` the file, if any."""

    def __init__(self, field: str, problem: str, source: str | None = None) -> None:
        field = field if len(field) <= 200 else field[:200] + "..."  # a key from a file may be huge
        self.field, self.problem, self.source = field, problem, source
        where = ": ".join(part for part in (source, field) if part)
        super().__init__(f"{where}: {problem}" if where else problem)

    def __reduce__(self) -> tuple:  # keeps field and problem across processes (pickle)
        return MapError, (self.field, self.problem, self.source)


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: errors quote bad values, whatever their size."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(value: Any, field: str, positive: bool = False) -> float:
    """``value`` as a finite float, refusing bools, strings and non-finite numbers."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise MapError(field, f"must be a number, got {type(value).__name__} {_short(value)}")
    out = float(value)
    if not math.isfinite(out):
        raise MapError(field, f"must be finite, got {out}")
    if positive and out <= 0.0:
        raise MapError(field, f"must be > 0, got {out}")
    return out


def _check_numbers(obj: Any) -> None:
    """Validate and coerce to float every field of a frozen dataclass (the ``__post_init__`` of each),
    sizes > 0 as :data:`NUMBERS` says."""
    for f in dataclasses.fields(obj):
        value = _number(getattr(obj, f.name), f.name, NUMBERS[f.name].positive)
        object.__setattr__(obj, f.name, value)


@dataclass(frozen=True)
class Pose2:
    """A planar pose in the world: position [m] and heading about z [rad]."""

    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        _check_numbers(self)


@dataclass(frozen=True)
class Target:
    """A ground point to walk to [m]."""

    x: float
    y: float

    def __post_init__(self) -> None:
        _check_numbers(self)


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder on the ground; (x, y) is its axis [m]."""

    x: float
    y: float
    radius: float  # [m], > 0
    height: float  # [m], > 0

    def __post_init__(self) -> None:
        _check_numbers(self)

    @property
    def kind(self) -> str:
        return "cylinder"


@dataclass(frozen=True)
class Wall:
    """A box on the ground; (x, y) is its centre [m], its length runs along ``yaw`` [rad]."""

    x: float
    y: float
    yaw: float  # 0: the length runs along world x [rad]
    length: float  # [m], > 0
    thickness: float  # [m], > 0
    height: float  # [m], > 0

    def __post_init__(self) -> None:
        _check_numbers(self)

    @property
    def kind(self) -> str:
        return "wall"

    def corners(self) -> np.ndarray:
        """The four footprint corners in the world, counter-clockwise, ``(4, 2)`` [m]."""
        along = np.array([math.cos(self.yaw), math.sin(self.yaw)]) * self.length / 2
        across = np.array([-math.sin(self.yaw), math.cos(self.yaw)]) * self.thickness / 2
        centre = np.array([self.x, self.y])
        return centre + np.array([-along - across, along - across, along + across, -along + across])


Obstacle = Cylinder | Wall
OBSTACLE_KINDS: dict[str, type[Cylinder] | type[Wall]] = {"cylinder": Cylinder, "wall": Wall}


@dataclass(frozen=True)
class Map:
    """One world: its name, the robot's start pose, the targets in order (empty: random targets) and
    the obstacles. Lists given for ``targets`` / ``obstacles`` are stored as tuples."""

    name: str
    start: Pose2
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise MapError("name", f"must be a non-empty string, got {_short(self.name)}")
        if not isinstance(self.start, Pose2):
            raise MapError("start", f"must be a Pose2, got {type(self.start).__name__}")
        for field, cls, what in (("targets", Target, "Target"), ("obstacles", Obstacle, "Cylinder or Wall")):
            items = getattr(self, field)
            if not isinstance(items, list | tuple):
                raise MapError(field, f"must be a list, got {type(items).__name__}")
            for i, item in enumerate(items):
                if not isinstance(item, cls):
                    raise MapError(f"{field}[{i}]", f"must be a {what}, got {type(item).__name__}")
            object.__setattr__(self, field, tuple(items))

    def with_obstacles(self, obstacles: Sequence[Obstacle]) -> Map:
        return dataclasses.replace(self, obstacles=tuple(obstacles))

    def with_targets(self, targets: Sequence[Target]) -> Map:
        return dataclasses.replace(self, targets=tuple(targets))

    def to_dict(self) -> dict[str, Any]:
        """The ``hexsandbox.map/1`` JSON object."""
        return {
            "format": FORMAT,
            "name": self.name,
            "start": dataclasses.asdict(self.start),
            "targets": [dataclasses.asdict(t) for t in self.targets],
            "obstacles": [{"kind": o.kind, **dataclasses.asdict(o)} for o in self.obstacles],
        }

    def to_json(self) -> str:
        """Pretty JSON with one target or obstacle per line, so that map files are easy to edit."""
        d = self.to_dict()
        lines = [f"  {json.dumps(k)}: {json.dumps(d[k])}," for k in ("format", "name", "start")]
        for key in ("targets", "obstacles"):
            items = ",\n".join(f"    {json.dumps(item)}" for item in d[key])
            lines.append(f'  "{key}": [\n{items}\n  ],' if items else f'  "{key}": [],')
        return "{\n" + "\n".join(lines)[:-1] + "\n}\n"  # [:-1]: no comma after the last key

    @classmethod
    def from_dict(cls, d: Any) -> Map:
        """Validate a parsed ``hexsandbox.map/1`` object strictly (unknown keys are errors too)."""
        _keys(d, "", ("format", *_names(cls)))
        if d["format"] != FORMAT:
            raise MapError("format", f"must be {FORMAT!r}, got {_short(d['format'])}")
        for key in ("targets", "obstacles"):
            if not isinstance(d[key], list):
                raise MapError(key, f"must be a list, got {type(d[key]).__name__}")
        targets = tuple(_build(Target, t, f"targets[{i}]") for i, t in enumerate(d["targets"]))
        obstacles = tuple(_build_obstacle(o, f"obstacles[{i}]") for i, o in enumerate(d["obstacles"]))
        return cls(d["name"], _build(Pose2, d["start"], "start"), targets, obstacles)


def _fmt(value: float) -> str:
    return f"{value:.6g}"  # 1e308 prints as 1e+308, not as its 309 digits


def check_item_limits(item: Target | Obstacle | Pose2, path: str = "") -> None:
    """Every field within its :data:`NUMBERS` range (:data:`AREA` for the position, :data:`MAX_ANGLE` for
    a yaw, :data:`MIN_SIZE` and :data:`MAX_SIZE` for the sizes); :class:`MapError` names the first bad
    field (``path.x``; just ``x`` when ``path`` is empty)."""
    prefix = f"{path}." if path else ""
    for name in _names(type(item)):
        rule, value = NUMBERS[name], getattr(item, name)
        if not rule.low <= value <= rule.high:
            problem = rule.refusal.format(low=rule.low, high=rule.high, unit=rule.unit, value=_fmt(value))
            raise MapError(prefix + name, problem)


def check_name(name: str) -> None:
    """A map name: 1 to :data:`MAX_NAME` characters, no control characters."""
    if not isinstance(name, str) or not 1 <= len(name) <= MAX_NAME:
        shown = f"{len(name)} characters" if isinstance(name, str) else type(name).__name__
        raise MapError("name", f"must be 1 to {MAX_NAME} characters, got {shown}")
    if not re.fullmatch(f"{_NAME_CHAR}*", name):
        raise MapError("name", "must not contain control characters")


def check_limits(m: Map) -> None:
    """The generic limits of a map played by a long-running world (the sandbox), on top of what every
    :class:`Map` satisfies: :data:`AREA`, :data:`MAX_SIZE`, :data:`MAX_OBSTACLES`, :data:`MAX_TARGETS`,
    :func:`check_name`. :class:`MapError` names the first bad field. (Whether the robot's start pose
    is clear of the obstacles needs the robot: the app checks that.)"""
    check_name(m.name)
    if len(m.obstacles) > MAX_OBSTACLES:
        raise MapError("obstacles", f"at most {MAX_OBSTACLES} obstacles, got {len(m.obstacles)}")
    if len(m.targets) > MAX_TARGETS:
        raise MapError("targets", f"at most {MAX_TARGETS} targets, got {len(m.targets)}")
    check_item_limits(m.start, "start")
    for field, items in (("targets", m.targets), ("obstacles", m.obstacles)):
        for i, item in enumerate(items):
            check_item_limits(item, f"{field}[{i}]")


def map_schema() -> dict[str, Any]:
    """The JSON Schema of a ``hexsandbox.map/1`` object within :func:`check_limits` (the body of the
    sandbox's ``PUT /api/map``), made from the fields and :data:`NUMBERS` that :func:`load_map` and
    :func:`check_limits` check. The robot's clearance at the start is not in it: that needs the robot."""

    def exactly(props: dict[str, Any]) -> dict[str, Any]:
        return {"type": "object", "properties": props, "required": list(props), "additionalProperties": False}

    def numbers(cls: type) -> dict[str, Any]:
        return {name: {"type": "number", **NUMBERS[name].limits()} for name in _names(cls)}

    kinds = [exactly({"kind": {"type": "string", "enum": [kind]}, **numbers(cls)})
             for kind, cls in OBSTACLE_KINDS.items()]  # fmt: skip
    return exactly({
        "format": {"type": "string", "enum": [FORMAT]},
        # (?!.*\n): Python's $ also matches before a final newline, ECMA's does not
        "name": {"type": "string", "minLength": 1, "maxLength": MAX_NAME,
                 "pattern": f"^(?!.*\\n){_NAME_CHAR}*$"},
        "start": exactly(numbers(Pose2)),
        "targets": {"type": "array", "maxItems": MAX_TARGETS, "items": exactly(numbers(Target))},
        "obstacles": {"type": "array", "maxItems": MAX_OBSTACLES, "items": {"oneOf": kinds}},
    })  # fmt: skip


def _names(cls: type) -> list[str]:
    """The field names of a dataclass, in order: the keys of its JSON object."""
    return [f.name for f in dataclasses.fields(cls)]


def _build_obstacle(o: Any, path: str) -> Obstacle:
    if not isinstance(o, dict):
        raise MapError(path, f"must be an object, got {type(o).__name__}")
    if "kind" not in o:
        raise MapError(f"{path}.kind", "missing")
    kind = o["kind"]
    if not isinstance(kind, str) or kind not in OBSTACLE_KINDS:
        expected = sorted(OBSTACLE_KINDS)
        raise MapError(f"{path}.kind", f"unknown kind {_short(kind)}, expected one of {expected}")
    return _build(OBSTACLE_KINDS[kind], o, path, extra=("kind",))


def _keys(d: Any, path: str, expected: Sequence[str]) -> None:
    """``d`` must be a JSON object with exactly the keys ``expected``."""
    if not isinstance(d, dict):
        raise MapError(path, f"must be an object, got {type(d).__name__}")
    prefix = f"{path}." if path else ""
    for key in expected:
        if key not in d:
            raise MapError(prefix + key, "missing")
    for key in d:
        if key not in expected:
            raise MapError(prefix + str(key), f"unknown field, expected only {list(expected)}")


def _build(cls: type, d: Any, path: str, extra: Sequence[str] = ()) -> Any:
    """One dataclass from its JSON object, errors named by their full path."""
    names = _names(cls)
    _keys(d, path, (*extra, *names))
    try:
        return cls(**{name: d[name] for name in names})
    except MapError as e:
        raise MapError(f"{path}.{e.field}", e.problem) from None


def load_map(source: str | os.PathLike | dict) -> Map:
    """A map from a JSON file or from an already parsed dict; :class:`MapError` names the file and
    the field of anything wrong."""
    if isinstance(source, dict):
        return Map.from_dict(source)
    name = os.fspath(source)
    try:
        with open(name, encoding="utf-8") as f:
            d = json.load(f)
    except FileNotFoundError:
        raise MapError("", "no such file", name) from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapError("", f"cannot read: {e}", name) from None
    except json.JSONDecodeError as e:
        raise MapError("", f"not valid JSON: {e}", name) from None
    try:
        return Map.from_dict(d)
    except MapError as e:
        raise MapError(e.field, e.problem, name) from None


def save_map(m: Map, path: str | os.PathLike) -> None:
    """Write ``m`` as pretty JSON, atomically: a temporary file in the same folder, then
    ``os.replace`` and an fsync of file and folder, so that a crash leaves either the old file or the
    new one, never half of one."""
    if not isinstance(m, Map):
        raise TypeError(f"save_map: expected a Map, got {type(m).__name__}")
    write_atomic(path, m.to_json().encode("utf-8"), prefix=".map-", suffix=".json.tmp")


def builtin_map_names() -> list[str]:
    """Names of the maps shipped in ``hexsandbox/data/maps/``, sorted."""
    folder = resources.files("hexsandbox.data").joinpath("maps")
    return sorted(p.name.removesuffix(".json") for p in folder.iterdir() if p.name.endswith(".json"))


def builtin_map(name: str) -> Map:
    """One of the shipped maps (``demo``, ``low_barriers``, ``wall_gap``, ``cylinder_forest``,
    ``behind_wall``)."""
    names = builtin_map_names()
    if name not in names:
        raise ValueError(f"unknown built-in map {name!r}, expected one of {names}")
    with resources.as_file(resources.files("hexsandbox.data").joinpath("maps", f"{name}.json")) as p:
        return load_map(p)


def _footprint_distances(obstacles: Sequence[Obstacle], px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Distance from each point to each footprint, ``(M, *px.shape)`` [m], 0 inside."""
    out = np.empty((len(obstacles), *px.shape))
    for i, o in enumerate(obstacles):
        dx, dy = px - o.x, py - o.y
        if isinstance(o, Cylinder):
            out[i] = np.maximum(np.hypot(dx, dy) - o.radius, 0.0)
        else:  # the point in the wall's frame, then the distance to an axis-aligned box
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            qx = np.maximum(np.abs(c * dx + s * dy) - o.length / 2, 0.0)
            qy = np.maximum(np.abs(-s * dx + c * dy) - o.thickness / 2, 0.0)
            out[i] = np.hypot(qx, qy)
    return out


def clearance(
    m: Map | Sequence[Obstacle], x: float | np.ndarray, y: float | np.ndarray
) -> float | np.ndarray:
    """Horizontal distance from (x, y) to the nearest obstacle footprint of a map (or of a list of
    obstacles) [m]: 0 inside one, ``inf`` without obstacles. Exact for discs and oriented
    rectangles. Scalars give a float; arrays (broadcast together) give an array of their shape."""
    obstacles = m.obstacles if isinstance(m, Map) else m
    px, py = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    d = _footprint_distances(obstacles, px, py).min(axis=0, initial=np.inf)
    return float(d) if d.ndim == 0 else d


def random_target(
    m: Map,
    rng: np.random.Generator,
    half_extent: float,
    away_from: Sequence[tuple[float, float]] = (),
    min_distance: float = TARGET_MIN_DISTANCE,
    min_clearance: float = TARGET_CLEARANCE,
) -> Target:
    """A random target in the square ``|x|, |y| <= half_extent - min_clearance`` [m], at least
    ``min_clearance`` from every footprint and ``min_distance`` from every point of ``away_from``.
    Raises ValueError when no such point turns up (the map is too crowded)."""
    bound = half_extent - min_clearance
    if not bound > 0:
        raise ValueError(f"random_target: half_extent {half_extent} leaves no room inside the margin")
    for _ in range(_MAX_TRIES // 10):
        xy = rng.uniform(-bound, bound, size=(_TARGET_BATCH, 2)).round(DECIMALS)
        ok = np.asarray(clearance(m, xy[:, 0], xy[:, 1]) >= min_clearance)
        for ax, ay in away_from:
            ok &= np.hypot(xy[:, 0] - ax, xy[:, 1] - ay) >= min_distance
        if ok.any():
            x, y = xy[np.argmax(ok)]
            return Target(float(x), float(y))
    raise ValueError(f"random_target: no free point on map {m.name!r} (too crowded)")


def random_map(
    seed: int,
    density: float = 0.08,
    size: float = 12.0,
    low_fraction: float = 0.5,
    n_targets: int = 0,
    random_yaw: bool = False,
) -> Map:
    """A seeded random map: a square arena of side ``size`` [m] centred on the origin, the start at
    (0, 0) facing +x (a uniform random yaw if ``random_yaw``), ``round(density * size**2)``
    obstacles (``density`` is obstacles per m² of arena), of which ``round(WALL_FRACTION * n)``
    are walls and ``round(low_fraction * n)`` are low (the kinds and heights shuffled together).
    Every footprint lies inside the arena and at least ``START_CLEARANCE`` from the start; obstacles
    may overlap. ``n_targets`` targets follow :func:`random_target` (each ``TARGET_MIN_DISTANCE``
    from the start and from the previous target); 0 leaves the targets to the world."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"random_map: seed must be an int, got {seed!r}")
    if not (math.isfinite(density) and density >= 0):
        raise ValueError(f"random_map: density must be >= 0 obstacles per m², got {density}")
    if not (math.isfinite(size) and size > 2 * START_CLEARANCE):
        raise ValueError(
            f"random_map: size must exceed 2 * START_CLEARANCE = {2 * START_CLEARANCE} m, got {size}"
        )
    if not 0 <= low_fraction <= 1:
        raise ValueError(f"random_map: low_fraction must be in [0, 1], got {low_fraction}")
    if isinstance(n_targets, bool) or not isinstance(n_targets, numbers.Integral) or n_targets < 0:
        raise ValueError(f"random_map: n_targets must be an int >= 0, got {n_targets!r}")
    rng = np.random.default_rng(seed)
    half = size / 2
    n = round(density * size**2)
    is_wall = rng.permutation(np.arange(n) < round(WALL_FRACTION * n))
    is_low = rng.permutation(np.arange(n) < round(low_fraction * n))
    obstacles: list[Obstacle] = []
    for i in range(n):
        h = round(float(rng.uniform(*(LOW_HEIGHTS if is_low[i] else TALL_HEIGHTS))), DECIMALS)
        if is_wall[i]:
            shape = dict(
                yaw=rng.uniform(0, math.pi),  # a wall turned by pi is the same wall
                length=rng.uniform(*WALL_LENGTHS),
                thickness=rng.uniform(*WALL_THICKNESSES),
            )
        else:
            shape = dict(radius=rng.uniform(*CYLINDER_RADII))
        shape = {k: round(float(v), DECIMALS) for k, v in shape.items()}
        for _ in range(_MAX_TRIES):
            x, y = (round(float(v), DECIMALS) for v in rng.uniform(-half, half, size=2))
            o = Wall(x, y, height=h, **shape) if is_wall[i] else Cylinder(x, y, height=h, **shape)
            reach = np.abs(o.corners()).max() if isinstance(o, Wall) else max(abs(x), abs(y)) + o.radius
            if reach <= half and clearance([o], 0.0, 0.0) >= START_CLEARANCE:
                obstacles.append(o)
                break
        else:
            raise ValueError(f"random_map: cannot place obstacle {i} in a {size} m arena clear of the start")
    yaw = round(float(rng.uniform(-math.pi, math.pi)), DECIMALS) if random_yaw else 0.0
    m = Map(f"random-{seed}", Pose2(0.0, 0.0, yaw), (), tuple(obstacles))
    targets: list[Target] = []
    for _ in range(n_targets):
        away = [(m.start.x, m.start.y)] + [(t.x, t.y) for t in targets[-1:]]
        targets.append(random_target(m, rng, half, away))
    return m.with_targets(targets)
