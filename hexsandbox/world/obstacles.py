"""The obstacles of N worlds as padded arrays, the input of every clash test and of the height map.

World ``n`` holds its obstacles in slots ``0 .. M-1``; a world with fewer obstacles pads the rest
with empty slots (``kind == -1``), which no test ever reports. Cylinders and walls share one layout:

- ``kind (N, M) int8``: 0 cylinder, 1 wall, -1 empty slot;
- ``center (N, M, 2)``: the cylinder's axis or the wall's centre (x, y) [m];
- ``yaw (N, M)``: the direction of the wall's length [rad] (0 for cylinders);
- ``half (N, M, 2)``: (radius, radius) for a cylinder, (length / 2, thickness / 2) for a wall [m];
- ``height (N, M)``: the top of the solid above the ground [m];
- ``source (N, M) int``: the obstacle's index in its world's list as given to :meth:`from_maps`
  (-1 in empty slots). Culled copies keep it, so a hit reports the same obstacle with or without
  culling.

For the geometry every footprint is written as a *rounded rectangle*: the rectangle ``core`` (half
extents along ``axis`` and across it) grown by a disc of radius ``rounding``. A wall is its
rectangle with no rounding; a cylinder is a point (core 0) rounded by its radius. One formula then
serves both kinds (see ``geometry.py``). These derived fields are computed once, in the constructor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np

CYLINDER, WALL, EMPTY = 0, 1, -1
_KINDS = {"cylinder": CYLINDER, "wall": WALL}


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Obstacles of N worlds padded to M slots (module docstring). Build with :meth:`from_maps`.
    Not comparable with ``==`` (its fields are arrays); its methods return new instances and never
    write into its arrays."""

    kind: np.ndarray  # (N, M) int8: 0 cylinder, 1 wall, -1 empty slot
    center: np.ndarray  # (N, M, 2) footprint centre (x, y) in the world [m]
    yaw: np.ndarray  # (N, M) direction of a wall's length [rad]; 0 for cylinders
    half: np.ndarray  # (N, M, 2) (radius, radius) or (length / 2, thickness / 2) [m]
    height: np.ndarray  # (N, M) top of the solid above the ground [m]
    source: np.ndarray | None = None  # (N, M) index in the world's obstacle list, -1 empty; None: slot index
    validate: InitVar[bool] = True  # check shapes and values (internal copies of checked data skip it)

    valid: np.ndarray = field(init=False, repr=False)  # (N, M) bool: the slot holds an obstacle
    axis: np.ndarray = field(init=False, repr=False)  # (N, M, 2) unit vector (cos yaw, sin yaw)
    core: np.ndarray = field(init=False, repr=False)  # (N, M, 2) half extents of the core rectangle [m]
    rounding: np.ndarray = field(init=False, repr=False)  # (N, M) radius the core is grown by [m]
    bound: np.ndarray = field(init=False, repr=False)  # (N, M) radius of a disc round centre holding it [m]

    def __post_init__(self, validate: bool) -> None:
        if validate:
            _check(self)
        valid = self.kind >= 0
        cyl = self.kind == CYLINDER
        wall = self.kind == WALL
        source = self.source
        if source is None:
            source = np.where(valid, np.arange(self.kind.shape[1]), -1)
        core = np.where(wall[..., None], self.half, 0.0)
        rounding = np.where(cyl, self.half[..., 0], 0.0)
        sets = {
            "source": source,
            "valid": valid,
            "axis": np.stack([np.cos(self.yaw), np.sin(self.yaw)], -1),
            "core": core,
            "rounding": rounding,
            "bound": np.hypot(core[..., 0], core[..., 1]) + rounding,
        }
        for name, value in sets.items():
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        """Number of worlds N."""
        return self.kind.shape[0]

    @property
    def slots(self) -> int:
        """Number of slots M per world."""
        return self.kind.shape[1]

    def count(self) -> np.ndarray:
        """Obstacles per world ``(N,)``."""
        return self.valid.sum(1)

    # --- constructors ------------------------------------------------------------------------

    @classmethod
    def from_maps(cls, worlds: Sequence[Any], slots: int | None = None) -> Obstacles:
        """The obstacles of ``len(worlds)`` worlds; each item is a ``hexsandbox.core.maps.Map`` (anything
        with ``.obstacles``) or a sequence of obstacle objects (``kind`` "cylinder" with ``x, y,
        radius, height``, or "wall" with ``x, y, yaw, length, thickness, height``). ``slots``: M,
        by default the largest obstacle count (at least 1)."""
        lists = [list(w.obstacles) if hasattr(w, "obstacles") else list(w) for w in worlds]
        counts = [len(o) for o in lists]
        m = max([1, *counts]) if slots is None else int(slots)
        if m < 1:
            raise ValueError(f"Obstacles.from_maps: slots must be >= 1, got {slots}")
        n = len(lists)
        kind = np.full((n, m), EMPTY, dtype=np.int8)
        center = np.zeros((n, m, 2))
        yaw = np.zeros((n, m))
        half = np.zeros((n, m, 2))
        height = np.zeros((n, m))
        for w, obstacles in enumerate(lists):
            if len(obstacles) > m:
                raise ValueError(f"Obstacles.from_maps: world {w} has {len(obstacles)} obstacles, "
                                 f"more than slots={m}")
            for k, o in enumerate(obstacles):
                row = _row(o, f"world {w} obstacle {k}")
                kind[w, k], center[w, k], yaw[w, k], half[w, k], height[w, k] = row
        return cls(kind, center, yaw, half, height)

    @classmethod
    def empty(cls, n: int) -> Obstacles:
        """N worlds without obstacles (one empty slot each)."""
        return cls.from_maps([[] for _ in range(n)])

    # --- copies ------------------------------------------------------------------------------

    def _primary(self) -> tuple[np.ndarray, ...]:
        return self.kind, self.center, self.yaw, self.half, self.height, self.source

    def take(self, idx: Any) -> Obstacles:
        """The worlds ``idx`` (an index array, a boolean mask or a slice), with the same slots."""
        if isinstance(idx, int | np.integer):
            idx = [idx]
        return Obstacles(*(a[idx] for a in self._primary()), validate=False)

    def padded(self, slots: int) -> Obstacles:
        """A copy with ``slots`` >= M slots (the new ones empty)."""
        extra = slots - self.slots
        if extra < 0:
            raise ValueError(f"Obstacles.padded: cannot shrink {self.slots} slots to {slots}")
        if extra == 0:
            return self
        fill = (EMPTY, 0.0, 0.0, 0.0, 0.0, -1)
        arrays = [
            np.concatenate([a, np.full((self.n, extra, *a.shape[2:]), f, dtype=a.dtype)], 1)
            for a, f in zip(self._primary(), fill, strict=True)
        ]
        return Obstacles(*arrays, validate=False)

    def set_world(self, i: int, world: Any) -> Obstacles:
        """A copy with world ``i`` replaced by ``world`` (a Map or a sequence of obstacles, as in
        :meth:`from_maps`); the slots grow if it needs more."""
        if not -self.n <= i < self.n:
            raise IndexError(f"Obstacles.set_world: world {i} out of range for {self.n} worlds")
        return self.set_worlds([i], [world])

    def set_worlds(self, idx: Sequence[int], worlds: Sequence[Any]) -> Obstacles:
        """A copy with worlds ``idx`` replaced by ``worlds`` (in order); the slots grow if needed.
        Only the new worlds are converted, so resetting a few of many worlds stays cheap."""
        new = Obstacles.from_maps(worlds)
        m = max(self.slots, new.slots)
        out, new = self.padded(m), new.padded(m)
        arrays = [a.copy() for a in out._primary()]
        for a, b in zip(arrays, new._primary(), strict=True):
            a[np.asarray(idx, dtype=int)] = b
        return Obstacles(*arrays, validate=False)

    def footprint_distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance ``(N, P, M)`` [m] from ground points ``x, y`` ``(N, P)`` [m] to each footprint of
        their world: 0 inside, inf for empty slots."""
        ux, uy = self.axis[:, None, :, 0], self.axis[:, None, :, 1]
        rx, ry = x[..., None] - self.center[:, None, :, 0], y[..., None] - self.center[:, None, :, 1]
        dx = np.maximum(np.abs(rx * ux + ry * uy) - self.core[:, None, :, 0], 0.0)
        dy = np.maximum(np.abs(ry * ux - rx * uy) - self.core[:, None, :, 1], 0.0)
        d = np.maximum(np.sqrt(dx * dx + dy * dy) - self.rounding[:, None], 0.0)
        return np.where(self.valid[:, None], d, np.inf)

    def near(self, xy: np.ndarray, radius: float) -> Obstacles:
        """A culled copy: per world, the obstacles whose footprint comes within ``radius`` [m] of
        the point ``xy`` ``(N, 2)`` [m], in their original order, packed into as few slots as the
        fullest world needs (at least 1). ``source`` keeps their original indices."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape != (self.n, 2):
            raise ValueError(f"Obstacles.near: xy must have shape ({self.n}, 2), got {xy.shape}")
        keep = self.footprint_distance(xy[:, :1], xy[:, 1:])[:, 0] <= radius  # (N, M)
        m = max(1, int(keep.sum(1).max(initial=0)))
        order = np.argsort(~keep, axis=1, kind="stable")[:, :m]  # kept slots first, in order
        kept = np.take_along_axis(keep, order, 1)
        arrays = []
        for a, fill in zip(self._primary(), (EMPTY, 0.0, 0.0, 0.0, 0.0, -1), strict=True):
            idx = order.reshape(order.shape + (1,) * (a.ndim - 2))
            b = np.take_along_axis(a, idx, 1)
            arrays.append(np.where(kept.reshape(idx.shape), b, np.asarray(fill, dtype=a.dtype)))
        return Obstacles(*arrays, validate=False)


def _row(o: Any, where: str) -> tuple[int, tuple[float, float], float, tuple[float, float], float]:
    """(kind, center, yaw, half, height) of one obstacle object, validated."""
    kind = getattr(o, "kind", None)
    if kind not in _KINDS:
        raise ValueError(f"Obstacles.from_maps: {where}: kind must be one of {sorted(_KINDS)}, got {kind!r}")
    names = ("x", "y", "radius", "height") if kind == "cylinder" else ("x", "y", "yaw", "length", "thickness",
                                                                      "height")
    v: dict[str, float] = {}
    for name in names:
        if not hasattr(o, name):
            raise ValueError(f"Obstacles.from_maps: {where}: a {kind} needs a field {name!r}")
        v[name] = float(getattr(o, name))
        if not np.isfinite(v[name]):
            raise ValueError(f"Obstacles.from_maps: {where}: {name} must be finite, got {v[name]}")
        if name not in ("x", "y", "yaw") and v[name] <= 0:
            raise ValueError(f"Obstacles.from_maps: {where}: {name} must be > 0, got {v[name]}")
    if kind == "cylinder":
        return CYLINDER, (v["x"], v["y"]), 0.0, (v["radius"], v["radius"]), v["height"]
    return WALL, (v["x"], v["y"]), v["yaw"], (v["length"] / 2, v["thickness"] / 2), v["height"]


def _check(o: Obstacles) -> None:
    """Shapes, dtypes and values of arrays given to the constructor directly."""
    if o.kind.ndim != 2 or o.kind.shape[1] < 1:
        raise ValueError(f"Obstacles: kind must have shape (N, M) with M >= 1, got {o.kind.shape}")
    n, m = o.kind.shape
    shapes = {"center": (n, m, 2), "yaw": (n, m), "half": (n, m, 2), "height": (n, m)}
    if o.source is not None:
        shapes["source"] = (n, m)
    for name, shape in shapes.items():
        a = getattr(o, name)
        if not isinstance(a, np.ndarray) or a.shape != shape:
            got = a.shape if isinstance(a, np.ndarray) else type(a).__name__
            raise ValueError(f"Obstacles: {name} must be an array of shape {shape}, got {got}")
        if name != "source" and not np.isfinite(a).all():
            raise ValueError(f"Obstacles: {name} must be finite")
    if not np.isin(o.kind, (EMPTY, CYLINDER, WALL)).all():
        raise ValueError(f"Obstacles: kind values must be -1, 0 or 1, got {np.unique(o.kind).tolist()}")
    used = o.kind >= 0
    if (o.half[used] <= 0).any():
        raise ValueError("Obstacles: half extents must be > 0 in used slots")
    if (o.height[used] < 0).any():
        raise ValueError("Obstacles: heights must be >= 0 in used slots")
