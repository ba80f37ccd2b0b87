"""The batched clash tests (``hexsandbox.world.geometry``) against pymunk's shape queries, the oracle.

Every robot part kind (leg and actuator capsules, swing-foot paths, footholds, the body) meets
cylinders and walls in at least 10,000 seeded random configurations each, drawn close to contact
so that a millimetre error flips some of them. The numpy side answers all of a pair's configurations
in one batched call; pymunk answers them one by one. A configuration within ``EPS`` = 1e-6 m of
contact is skipped, since either answer is right there: pymunk is asked with the part shrunk and
grown by ``EPS`` and the configuration counts only where both agree. A last test puts whole robots
on random maps, as ``robot_hits`` sees them: several obstacles per world (the lowest index must
win), culled by ``Obstacles.near``, the radii of the four capsules of a leg.

How each 3-D question becomes pymunk's 2-D one (the obstacles are vertical prisms on the ground,
footprint x [0, height]):

- footholds (``footprint_hits``) are 2-D already: a foot within ``margin`` of a footprint, pymunk's
  ``point_query`` distance of the point to the footprint shape <= margin.
- the body (``disc_hits``) is the disc x [z_bottom, oo): it meets a solid iff the z intervals
  overlap, height >= z_bottom (an exact interval test, done here), and the discs' footprints meet,
  ``point_query`` distance of the centre <= the body radius.
- a capsule (``segment_hits``: actuators, lower legs, the swing foot's path between ticks) is
  treated as in geometry.py's docstring: a point p of the segment reaches the solid iff
  p.z <= height + radius and its ground projection is within radius of the footprint. The points
  with z <= height + radius are one parameter interval of the segment (closed form, done here),
  and the question left is 2-D: does pymunk's ``Segment`` of that radius along the interval's
  ground projection touch the footprint (``Space.shape_query``; a ``Circle`` when the projection is
  a point, as for a vertical segment).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import pymunk  # the test extra's: a missing oracle fails here rather than skipping
import pytest

from hexsandbox.core.maps import (
    CYLINDER_RADII,
    LOW_HEIGHTS,
    TALL_HEIGHTS,
    WALL_LENGTHS,
    WALL_THICKNESSES,
    Cylinder,
    Wall,
    random_map,
)
from hexsandbox.core.robot import LEG_NAMES, leg_points, load_robot
from hexsandbox.world import geometry
from hexsandbox.world.gait import rpy_to_matrix, transform
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.step import BODY, WorldConfig, robot_hits

EPS = 1e-6  # configurations this close to contact may go either way [m]
NEAR = 1e-3  # "close to contact" for the power checks: a 1 mm error must flip some configurations [m]
CONFIGS = 10_000  # decided configurations needed per (part kind, obstacle kind)
CFG = WorldConfig()
KINDS = ("cylinder", "wall")

Obstacle = Cylinder | Wall
Point = tuple[float, float]


# --- pymunk's side ------------------------------------------------------------------------------


def _footprint(body: pymunk.Body, o: Obstacle) -> pymunk.Shape:
    """The obstacle's footprint as a pymunk shape on ``body`` (placed by pymunk's own transform)."""
    if isinstance(o, Cylinder):
        return pymunk.Circle(body, o.radius, (o.x, o.y))
    hx, hy = o.length / 2, o.thickness / 2
    box = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    return pymunk.Poly(body, box, transform=pymunk.Transform.translation(o.x, o.y).rotated(o.yaw))


def _below(a: np.ndarray, b: np.ndarray, top: float) -> tuple[Point, Point] | None:
    """Ground projection of the part of the 3-D segment ``a -> b`` with z <= ``top``, or None."""
    lo, hi = 0.0, 1.0
    dz = b[2] - a[2]
    if dz == 0.0:
        if a[2] > top:
            return None
    elif dz > 0.0:
        hi = min(hi, (top - a[2]) / dz)
    else:
        lo = max(lo, (top - a[2]) / dz)
    if lo > hi:
        return None
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (float(a[0] + lo * dx), float(a[1] + lo * dy)), (float(a[0] + hi * dx), float(a[1] + hi * dy))


class Oracle:
    """pymunk's answers about one obstacle at a time: its footprint alone in a pymunk Space."""

    def __init__(self) -> None:
        self.space = pymunk.Space()
        self.mover = pymunk.Body(body_type=pymunk.Body.KINEMATIC)  # carries the query shapes, at the origin

    @contextmanager
    def alone(self, o: Obstacle) -> Iterator[pymunk.Shape]:
        shape = _footprint(self.space.static_body, o)
        self.space.add(shape)
        try:
            yield shape
        finally:
            self.space.remove(shape)

    def _touches(self, ends: tuple[Point, Point] | None, r: float) -> bool:
        """Does the 2-D capsule ``ends`` of radius ``r`` touch what the space holds?"""
        if ends is None:
            return False
        p, q = ends
        if math.dist(p, q) < 1e-9:  # a point in plan (a vertical segment): a disc, 1e-9 m from the truth
            return bool(self.space.shape_query(pymunk.Circle(self.mover, r, p)))
        return bool(self.space.shape_query(pymunk.Segment(self.mover, p, q, r)))

    def capsule(self, o: Obstacle, a: np.ndarray, b: np.ndarray, r: float, eps: float) -> int:
        """+1: the capsule ``a -> b`` (3-D) of radius ``r`` reaches ``o`` (module docstring) with
        ``eps`` to spare; -1: it stays clear by more than ``eps``; 0: in between. ``o`` must be the
        one obstacle in the space (:meth:`alone`)."""
        if not self._touches(_below(a, b, o.height + r + eps), r + eps):
            return -1
        return 1 if self._touches(_below(a, b, o.height + r - eps), r - eps) else 0


def _band(gap: np.ndarray, eps: float) -> np.ndarray:
    """+1 / -1 / 0 from the signed distance to contact ``gap`` (< 0: touching) [m]."""
    return np.where(gap <= -eps, 1, np.where(gap > eps, -1, 0))


def _check(
    name: str, ours: np.ndarray, status: np.ndarray, near: np.ndarray, describe: Callable[[int], str]
) -> None:
    """``ours`` (K,) bool against the oracle's ``status`` (K,) at EPS; ``near`` (K,) is its status at
    NEAR, for the checks that the configurations are hard enough to catch a millimetre error."""
    decided = status != 0
    wrong = np.flatnonzero(decided & (ours != (status > 0)))
    lines = [describe(int(k)) for k in wrong[:5]]
    assert len(wrong) == 0, (
        f"{name}: {len(wrong)} of {decided.sum()} disagree with pymunk, e.g.\n" + "\n".join(lines)
    )
    assert decided.sum() >= CONFIGS, f"{name}: only {decided.sum()} decided configurations"
    hits = (status > 0).mean()
    assert 0.25 < hits < 0.75, f"{name}: {hits:.0%} touch; the configurations should be balanced"
    for side, label in ((1, "touching"), (-1, "clear")):
        close = int(((near == 0) & (status == side)).sum())
        assert close >= 50, f"{name}: only {close} configurations {label} within {NEAR} m of contact"


# --- random configurations ----------------------------------------------------------------------


def _obstacles(rng: np.random.Generator, kind: str, n: int) -> list[Obstacle]:
    """``n`` obstacles of one kind, a little beyond random_map's ranges, low and tall in equal shares,
    anywhere in a 12 m arena; some walls axis-aligned or diagonal (special cases of the SAT)."""
    x, y = rng.uniform(-6.0, 6.0, (2, n))
    h = np.where(rng.random(n) < 0.5, rng.uniform(*LOW_HEIGHTS, n), rng.uniform(*TALL_HEIGHTS, n))
    if kind == "cylinder":
        r = rng.uniform(CYLINDER_RADII[0] / 4, CYLINDER_RADII[1] * 1.5, n)
        return [Cylinder(x[i], y[i], radius=r[i], height=h[i]) for i in range(n)]
    yaw = np.where(
        rng.random(n) < 0.1,
        rng.choice([0.0, math.pi / 2, math.pi / 4, -math.pi], n),
        rng.uniform(-math.pi, math.pi, n),
    )
    length = rng.uniform(WALL_LENGTHS[0] / 5, WALL_LENGTHS[1] * 1.2, n)
    thick = rng.uniform(WALL_THICKNESSES[0] / 5, WALL_THICKNESSES[1] * 1.5, n)
    return [Wall(x[i], y[i], yaw=yaw[i], length=length[i], thickness=thick[i], height=h[i]) for i in range(n)]


def _gaps(
    rng: np.random.Generator, shape: tuple[int, ...], centre: float | np.ndarray, spread: float
) -> np.ndarray:
    """Signed distances ``shape`` clustered round ``centre``: ``centre`` +- ``spread`` times a uniform
    number squared, so that many lie within a millimetre of it and some far off."""
    return centre + spread * rng.choice([-1.0, 1.0], shape) * rng.uniform(0.0, 1.0, shape) ** 2


def _at_gap(
    rng: np.random.Generator, obstacles: Sequence[Obstacle], gap: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ground points ``(N, K, 2)`` at signed distance ``gap`` ``(N, K)`` [m] from footprint i (< 0:
    inside), uniform along the curve of such points (a wall's has corner arcs outside), and the
    footprint's outward normal there ``(N, K, 2)``. Only to draw configurations: pymunk judges them.
    A cylinder is drawn as a wall of no length and thickness, its points all on the "corner arcs"."""
    n, k = gap.shape
    cyl = np.array([isinstance(o, Cylinder) for o in obstacles])[:, None]
    x, y, yaw = (np.array([getattr(o, f, 0.0) for o in obstacles])[:, None] for f in ("x", "y", "yaw"))
    hx = np.array([0.0 if isinstance(o, Cylinder) else o.length / 2 for o in obstacles])[:, None]
    hy = np.array([0.0 if isinstance(o, Cylinder) else o.thickness / 2 for o in obstacles])[:, None]
    rc = np.array([o.radius if isinstance(o, Cylinder) else 0.0 for o in obstacles])[:, None]
    g = np.maximum(gap, np.where(cyl, -0.95 * rc, -0.95 * np.minimum(hx, hy)))
    arc = np.where(cyl, rc + g, np.maximum(g, 0.0))  # radius of the corner arcs (a cylinder: its circle)
    ex, ey = hx + np.where(cyl, 0.0, np.minimum(g, 0.0)), hy + np.where(cyl, 0.0, np.minimum(g, 0.0))
    lengths = np.stack([4 * ex, 4 * ey, 2 * math.pi * arc], -1)  # (N, K, 3): sides along, across, arcs
    piece = (rng.uniform(0, 1, (n, k, 1)) * lengths.sum(-1, keepdims=True) > np.cumsum(lengths, -1)).sum(-1)
    su, sv = rng.choice([-1.0, 1.0], (2, n, k))
    w = rng.uniform(-1.0, 1.0, (n, k))
    t = rng.uniform(0.0, math.pi / 2, (n, k))
    along, across = piece == 0, piece == 1
    nu = np.select([along, across], [0.0, su], su * np.cos(t))
    nv = np.select([along, across], [sv, 0.0], sv * np.sin(t))
    u = np.where(along, w * ex, su * ex + arc * nu)
    v = np.where(across, w * ey, sv * ey + arc * nv)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = np.stack([x + c * u - s * v, y + s * u + c * v], -1)
    return xy, np.stack([c * nu - s * nv, s * nu + c * nv], -1)


def _heights_near(rng: np.random.Generator, top: np.ndarray, spread: float, high: float) -> np.ndarray:
    """z values ``top.shape``: half clustered round ``top`` (an obstacle's top edge as the part sees
    it), half anywhere in [0, ``high``]; never below the ground."""
    near = _gaps(rng, top.shape, top, spread)
    return np.abs(np.where(rng.random(top.shape) < 0.5, near, rng.uniform(0.0, high, top.shape)))


def _unit(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    v = rng.normal(size=(*shape, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _segments(
    rng: np.random.Generator,
    obstacles: Sequence[Obstacle],
    radius: np.ndarray,
    length: np.ndarray,
    direction: np.ndarray,
    z_spread: float,
    z_high: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Segments ``(N, S, 3)`` of ``length`` ``(N, S)`` each through a point about ``radius`` ``(S,)``
    from footprint i, at a height clustered round the top + radius (where the clip starts).
    ``direction`` ``(N, S, 3)`` unit vectors, or 0 where the segment should run along the footprint's
    edge (tangent in plan, any slope): its plan distance is then the point's, a near miss or touch."""
    n, s = length.shape
    height = np.array([o.height for o in obstacles])[:, None]
    xy, normal = _at_gap(rng, obstacles, _gaps(rng, (n, s), radius, 0.15))
    z = _heights_near(rng, np.broadcast_to(height + radius, (n, s)), z_spread, z_high)
    slope = rng.uniform(-1.4, 1.4, (n, s))
    tangent = np.concatenate(
        [
            np.stack([-normal[..., 1], normal[..., 0]], -1) * np.cos(slope)[..., None],
            np.sin(slope)[..., None],
        ],
        -1,
    )
    d = np.where((direction == 0).all(-1, keepdims=True), tangent, direction)
    a = np.concatenate([xy, z[..., None]], -1) - (rng.uniform(0, 1, (n, s)) * length)[..., None] * d
    b = a + length[..., None] * d
    a[..., 2], b[..., 2] = np.abs(a[..., 2]), np.abs(b[..., 2])
    return a, b


def _leg_segments(
    rng: np.random.Generator, obstacles: Sequence[Obstacle], radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Actuator and lower-leg capsules ``(N, S, 3)`` near each obstacle, 0.1 to 0.95 m long (an
    actuator is about 0.9 m): a third along the footprint's edge, a third steep like the legs, a
    third any way (a tenth of those level)."""
    n, s = len(obstacles), len(radius)
    mode = rng.integers(0, 3, (n, s))
    d = _unit(rng, (n, s))
    d[mode == 0] = 0.0
    d[mode == 1] *= [0.35, 0.35, 1.0]
    d[(mode == 2) & (rng.random((n, s)) < 0.1), 2] = 0.0
    d[mode != 0] /= np.linalg.norm(d[mode != 0], axis=-1, keepdims=True)
    return _segments(rng, obstacles, radius, rng.uniform(0.1, 0.95, (n, s)), d, 0.1, 1.2)


def _swing_segments(
    rng: np.random.Generator, obstacles: Sequence[Obstacle], s: int, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """A swing foot's moves between two ticks ``(N, S, 3)``, up to 8 cm: a fifth each vertical (lift
    and lowering), level, along the footprint's edge, any way, and not moving at all (a == b)."""
    n = len(obstacles)
    mode = rng.integers(0, 5, (n, s))
    d = _unit(rng, (n, s))
    d[mode == 0] = [0.0, 0.0, 1.0]
    d[mode == 1, 2] = 0.0
    d[mode == 2] = 0.0
    d[mode != 2] /= np.linalg.norm(d[mode != 2], axis=-1, keepdims=True)
    length = rng.uniform(-0.08, 0.08, (n, s)) * (mode != 4)
    return _segments(rng, obstacles, np.full(s, radius), length, d, 0.05, 0.3)


def _one_each(obstacles: Sequence[Obstacle]) -> Obstacles:
    """N worlds, world i holding ``obstacles[i]`` alone."""
    return Obstacles.from_maps([[o] for o in obstacles])


# --- one test per (part kind, obstacle kind) ----------------------------------------------------


def _capsule_pair(
    name: str, obstacles: list[Obstacle], a: np.ndarray, b: np.ndarray, radius: float | np.ndarray
) -> None:
    """Batched segment_hits on (N, S) capsules ``a -> b``, world i against ``obstacles[i]``, radius a
    float or (S,), vs the oracle."""
    hits = geometry.segment_hits(_one_each(obstacles), a, b, radius)  # (N, S), one call
    assert set(np.unique(hits)) <= {-1, 0}
    oracle = Oracle()
    n, s = hits.shape
    radius = np.broadcast_to(radius, (s,))
    status, near = np.zeros((n, s), dtype=int), np.zeros((n, s), dtype=int)
    for i, o in enumerate(obstacles):
        with oracle.alone(o):
            for j in range(s):
                status[i, j] = oracle.capsule(o, a[i, j], b[i, j], float(radius[j]), EPS)
                near[i, j] = oracle.capsule(o, a[i, j], b[i, j], float(radius[j]), NEAR)

    def describe(k: int) -> str:
        i, j = divmod(k, s)
        return (
            f"  {obstacles[i]}\n    a={a[i, j].tolist()} b={b[i, j].tolist()} r={radius[j]}: "
            f"numpy {hits[i, j] >= 0}, pymunk {status[i, j] > 0}"
        )

    _check(name, (hits >= 0).ravel(), status.ravel(), near.ravel(), describe)


@pytest.mark.parametrize("kind", KINDS)
def test_leg_capsules_agree_with_pymunk(kind: str) -> None:
    """The four capsules of a leg, with the radii robot_hits gives them (actuator, lower leg,
    actuator, actuator), as one (S,) radius array."""
    rng = np.random.default_rng(12_000 + KINDS.index(kind))
    radius = np.array([CFG.actuator_radius, CFG.foot_radius, CFG.actuator_radius, CFG.actuator_radius])
    obstacles = _obstacles(rng, kind, 2_560)
    a, b = _leg_segments(rng, obstacles, radius)
    _capsule_pair(f"leg capsules x {kind}s", obstacles, a, b, radius)


@pytest.mark.parametrize("kind", KINDS)
def test_swing_foot_paths_agree_with_pymunk(kind: str) -> None:
    """Three swing feet per world, the path since the previous tick, with the foot radius as a float
    (as the world passes it)."""
    rng = np.random.default_rng(12_100 + KINDS.index(kind))
    obstacles = _obstacles(rng, kind, 3_420)
    a, b = _swing_segments(rng, obstacles, 3, CFG.foot_radius)
    assert (a == b).all(-1).sum() > 1_000  # feet standing still are points
    _capsule_pair(f"swing-foot paths x {kind}s", obstacles, a, b, CFG.foot_radius)


@pytest.mark.parametrize("kind", KINDS)
def test_footholds_agree_with_pymunk(kind: str) -> None:
    """Three footholds per world within the foot radius of a footprint."""
    rng = np.random.default_rng(12_200 + KINDS.index(kind))
    obstacles = _obstacles(rng, kind, 3_420)
    xy, _ = _at_gap(rng, obstacles, _gaps(rng, (len(obstacles), 3), CFG.foot_radius, 0.1))  # (N, 3, 2)
    hits = geometry.footprint_hits(_one_each(obstacles), xy, CFG.foot_radius)  # one call
    assert set(np.unique(hits)) <= {-1, 0}
    oracle = Oracle()
    gap = np.empty(xy.shape[:2])
    for i, o in enumerate(obstacles):
        with oracle.alone(o) as shape:
            for j in range(xy.shape[1]):
                gap[i, j] = shape.point_query(tuple(xy[i, j])).distance - CFG.foot_radius

    def describe(k: int) -> str:
        i, j = divmod(k, xy.shape[1])
        return f"  {obstacles[i]}\n    xy={xy[i, j].tolist()}: numpy {hits[i, j] >= 0}, gap {gap[i, j]:.3g} m"

    _check(
        f"footholds x {kind}s",
        (hits >= 0).ravel(),
        _band(gap, EPS).ravel(),
        _band(gap, NEAR).ravel(),
        describe,
    )


@pytest.mark.parametrize("kind", KINDS)
def test_body_discs_agree_with_pymunk(kind: str) -> None:
    """The body disc (WorldConfig's radius) over low and tall obstacles, its bottom often near their
    tops: the height part is the interval test height >= z_bottom, the planar part pymunk's."""
    rng = np.random.default_rng(12_300 + KINDS.index(kind))
    n = 10_200
    obstacles = _obstacles(rng, kind, n)
    radius = CFG.body_radius
    # Centres about a radius from the footprint (a little less: the height test rejects many).
    centre = _at_gap(rng, obstacles, _gaps(rng, (n, 1), radius - 0.1, 0.3))[0][:, 0]
    height = np.array([o.height for o in obstacles])
    z_bottom = _heights_near(rng, height, 0.02, 1.3)
    hits = geometry.disc_hits(_one_each(obstacles), centre, radius, z_bottom)  # one call
    assert set(np.unique(hits)) <= {-1, 0}
    oracle = Oracle()
    planar = np.empty(n)
    for i, o in enumerate(obstacles):
        with oracle.alone(o) as shape:
            planar[i] = shape.point_query(tuple(centre[i])).distance - radius
    # Distance to contact: both the planar gap and the height gap must close for the solids to meet.
    gap = np.maximum(planar, z_bottom - height)

    def describe(k: int) -> str:
        return (
            f"  {obstacles[k]}\n    centre={centre[k].tolist()} z_bottom={z_bottom[k]}: "
            f"numpy {hits[k] >= 0}, planar gap {planar[k]:.3g} m"
        )

    _check(f"body x {kind}s", hits >= 0, _band(gap, EPS), _band(gap, NEAR), describe)
    above = (planar < -NEAR) & (z_bottom > height + NEAR)
    assert above.sum() > 500, "the body should often be over an obstacle lower than its bottom"


# --- whole robots on random maps: what robot_hits relies on -------------------------------------


# The four capsules of a leg (from joint, to joint, radius, name), as WorldConfig describes them.
PARTS = (
    ("u1", "knee", CFG.actuator_radius, "actuator 1"),
    ("knee", "foot", CFG.foot_radius, "foot"),
    ("u2", "s2", CFG.actuator_radius, "actuator 2"),
    ("u3", "s3", CFG.actuator_radius, "actuator 3"),
)


def _lowest(status: dict[int, int]) -> int | None:
    """The lowest obstacle index touched, given each candidate's status (+1 / 0; the rest -1); -1
    when none is; None when a band case (0) leaves the answer open."""
    for k in sorted(status):
        if status[k] != -1:
            return k if status[k] > 0 else None
    return -1


def test_robots_on_random_maps_agree_with_pymunk() -> None:
    """Whole robots near the obstacles of random maps, the obstacles culled round the body as the
    world does (``Obstacles.near``): each leg capsule, the body and each foot, batched over all
    robots, must name the lowest-indexed obstacle pymunk finds it touching; and ``robot_hits`` must
    report a clash exactly when some part touches, naming a part and obstacle that do touch."""
    rng = np.random.default_rng(12_400)
    robot = load_robot()
    maps = [random_map(seed, density=0.16) for seed in range(16)]  # twice the usual: more overlaps
    n = 1_024
    which = np.arange(n) % len(maps)
    # Bodies within a metre of a random obstacle's edge, any heading, a little tilted, feet moved.
    close_to = [maps[m].obstacles[rng.integers(len(maps[m].obstacles))] for m in which]
    centre = _at_gap(rng, close_to, rng.uniform(0.0, 1.0, (n, 1)))[0][:, 0]
    tilt = rng.uniform(-0.1, 0.1, (n, 2))
    rotation = rpy_to_matrix(np.concatenate([tilt, rng.uniform(-math.pi, math.pi, (n, 1))], -1))
    position = np.concatenate([centre, (robot.hip_height + rng.uniform(-0.2, 0.1, n))[:, None]], -1)
    feet_body = robot.reference_feet + rng.uniform(-0.05, 0.05, (n, 6, 3))
    near = Obstacles.from_maps([maps[m] for m in which]).near(centre, CFG.cull_radius)

    pts = leg_points(robot, feet_body)
    ends = {k: transform(rotation, position, v) for k, v in pts.items()}  # (N, 6, 3) in the world
    a = np.concatenate([ends[p[0]] for p in PARTS], 1)  # (N, 24, 3), part-major like robot_hits
    b = np.concatenate([ends[p[1]] for p in PARTS], 1)
    radius = np.repeat([p[2] for p in PARTS], 6)
    names = [f"{LEG_NAMES[j % 6]} {PARTS[j // 6][3]}" for j in range(24)]
    bottom = position[:, 2] - CFG.body_below_hips
    feet = ends["foot"][..., :2]
    seg = geometry.segment_hits(near, a, b, radius)  # (N, 24)
    body = geometry.disc_hits(near, centre, CFG.body_radius, bottom)  # (N,)
    foot = geometry.footprint_hits(near, feet, CFG.foot_radius)  # (N, 6)
    hit, what, _ = robot_hits(robot, position, rotation, feet_body, near, CFG)

    # pymunk: one space per map finds the candidate obstacles among all the map's (so a cull that
    # dropped a reachable obstacle shows), then each candidate alone decides.
    spaces = []
    for m in maps:
        space = pymunk.Space()
        shapes = [_footprint(space.static_body, o) for o in m.obstacles]
        space.add(*shapes)
        spaces.append((space, {s: k for k, s in enumerate(shapes)}))
    oracle, mover = Oracle(), pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    checked = {"capsules": 0, "bodies": 0, "feet": 0, "robots": 0}
    clashes = several = 0
    for i in range(n):
        m = maps[which[i]]
        space, index = spaces[which[i]]
        parts: dict[str, dict[int, int]] = {}  # part name -> {obstacle: status}, candidates only
        for k, o in enumerate(m.obstacles):
            with oracle.alone(o) as shape:
                g_body = max(
                    shape.point_query(tuple(centre[i])).distance - CFG.body_radius, bottom[i] - o.height
                )
                g_feet = [shape.point_query(tuple(f)).distance - CFG.foot_radius for f in feet[i]]
            parts.setdefault(BODY, {})[k] = int(_band(np.array(g_body), EPS))
            for j, g in enumerate(g_feet):
                parts.setdefault(f"foot {j}", {})[k] = int(_band(np.array(g), EPS))
        for j in range(24):
            p, q = a[i, j, :2], b[i, j, :2]
            reach = pymunk.Segment(mover, tuple(p), tuple(q), radius[j] + EPS)  # the whole ground projection
            status = {}
            for info in space.shape_query(reach):
                k = index[info.shape]
                with oracle.alone(m.obstacles[k]):
                    status[k] = oracle.capsule(m.obstacles[k], a[i, j], b[i, j], float(radius[j]), EPS)
            parts[names[j]] = status
            several += sum(v > 0 for v in status.values()) > 1
        answers = {name: _lowest(status) for name, status in parts.items()}

        for j in range(24):
            if answers[names[j]] is not None:
                checked["capsules"] += 1
                assert seg[i, j] == answers[names[j]], (
                    f"robot {i} {names[j]}: numpy {seg[i, j]}, pymunk {parts[names[j]]}"
                )
        if answers[BODY] is not None:
            checked["bodies"] += 1
            assert body[i] == answers[BODY], f"robot {i} body: numpy {body[i]}, pymunk {parts[BODY]}"
        for j in range(6):
            if answers[f"foot {j}"] is not None:
                checked["feet"] += 1
                assert foot[i, j] == answers[f"foot {j}"], f"robot {i} foot {j}: numpy {foot[i, j]}"

        robot_parts = [BODY, *names]
        touching = any(v > 0 for p in robot_parts for v in parts[p].values())
        open_case = any(v == 0 for p in robot_parts for v in parts[p].values())
        if touching or not open_case:
            checked["robots"] += 1
            assert (hit[i] >= 0) == touching, f"robot {i}: robot_hits {what[i]!r} {hit[i]}, pymunk {answers}"
        if hit[i] >= 0:
            clashes += 1
            assert what[i] in robot_parts, f"robot {i}: robot_hits names an unknown part {what[i]!r}"
            assert parts[what[i]].get(int(hit[i]), -1) >= 0, f"robot {i}: {what[i]} does not touch {hit[i]}"
    assert checked["capsules"] >= 20_000 and checked["bodies"] >= 1_000 and checked["robots"] >= 1_000, (
        checked
    )
    assert 0.2 * n < clashes < 0.8 * n, f"{clashes} of {n} robots clash; the poses should be balanced"
    assert several >= 100, f"only {several} capsules touch two obstacles: the lowest index is barely tested"
