"""Map families: the kinds of map a user builds in the sandbox, drawn by seed.

Each family is one skill in many seeded variations (the canonical layout is built with the way
ahead along +x, then the whole map turns by a random angle, the start facing the way within
±0.4 rad; ``open`` keeps ``random_map``'s frame):

- ``open``: today's random clutter, ``random_map(seed, OPEN_DENSITY)`` (0.12 obstacles per m², half
  low) with one target :data:`OPEN_TARGET_DISTANCE` away, as the old suite's random maps.
- ``corridor``: an L, a bend or a zig-zag corridor 2.5-3.5 m wide between tall walls; a target past
  the first turn and one at the corridor's far end.
- ``dead_end``: a tall U (1.8-3.0 m wide, arms 1.0-2.2 m) opening toward the robot with the target
  0.7-1.5 m behind it; sometimes a second U opening toward the first target (at least
  :data:`SEPARATION` from the first), a second target behind it. No trap is wider than 3 m, so the
  4.8 m height map sees round it from inside.
- ``low_field``: 2-4 long low barriers (3-7 m, 0.04-0.09 m high) across the way, nearly
  parallel, 1.0-1.6 m apart (never closer than 0.9 m), and a few low stones: step over them.
- ``wall_gaps``: one or two tall walls across the way (8-11 m long) with a gap of
  :data:`GAP_WIDTHS` each, off the straight line by up to 2 m.
- ``forest``: 8-14 tall cylinders at least :data:`FOREST_PASSAGE` apart (surface to surface) and
  8-16 low ones among them; two targets inside.
- ``behind_wall``: a tall wall (2-4 m) with the target just behind it or beside its end (0.65-1.0 m
  from it), sometimes with a second wall at right angles (an L); sometimes a second such wall and
  target (at least :data:`SEPARATION` from the first).
- ``stepping``: a field of small low cylinders and blocks on a 0.5-0.75 m pitch with clear gaps of
  at least :data:`STEPPING_GAP` between them, 5-8 m wide, 2.5-4 m deep: step through it.
- ``mix``: two or three of a low barrier, a gap wall, a stepping patch and tall pillars, one after
  the other, with a little clutter beside the way.

Besides them, :data:`EXTRA_FAMILIES` are named and drawn the same way but are not in :data:`FAMILIES`,
so the suite, validation and ``maps="families"`` training do not meet them:

- ``empty``: open ground, no obstacles at all, one target 3-6 m away in any direction (the
  robot may have to turn round first): the task on which the paper's DDPG is checked to walk at
  all (greedy reaches the first target in every episode).

Every map (:func:`family_map`) has its start clear of footprints by ``START_CLEARANCE``, its targets
clear by ``TARGET_CLEARANCE``, the first target 3-6 m from the start, and every target reachable by
:func:`reachable`: a flood fill on a 0.1 m grid whose tall footprints are inflated by
:data:`PASSAGE_HALF_WIDTH` (so every route is at least twice that wide between tall obstacles). A
draw that fails a check is drawn again from the same generator, so a seed always gives one map.

Map names are ``<family>-<seed>``; :func:`family_of` reads the family back (evaluation groups by it).
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable, Sequence

import numpy as np
from scipy import ndimage

from hexsandbox.core.maps import (
    DECIMALS,
    LOW_HEIGHTS,
    START_CLEARANCE,
    TALL_HEIGHTS,
    TARGET_CLEARANCE,
    Cylinder,
    Map,
    Obstacle,
    Pose2,
    Target,
    Wall,
    builtin_map,
    builtin_map_names,
    clearance,
    random_map,
    random_target,
)

FAMILIES = (
    "open",
    "corridor",
    "dead_end",
    "low_field",
    "wall_gaps",
    "forest",
    "behind_wall",
    "stepping",
    "mix",
)
EXTRA_FAMILIES = ("empty",)  # named family maps outside the suite, validation and training draws
NAMED_FAMILIES = (*FAMILIES, *EXTRA_FAMILIES)  # every family ``family_map`` and map names know

# The checks every family map passes.
# The planners keep the body centre at least 0.95 m from a tall obstacle (PlannerConfig.hard_clearance;
# the robot itself spans about ±0.8 m): a passage must be a little wider than 1.9 m.
PASSAGE_HALF_WIDTH = 1.0  # tall footprints inflated by this in the reachability check [m]
REACH = 0.45  # a target counts as reached from a free cell this close to it (the world: 0.5 m) [m]
GRID_CELL = 0.1  # the reachability check's grid [m]
FIRST_TARGET_DISTANCE = (3.0, 6.0)  # the first target this far from the start [m]
MAX_TRIES = 300  # draws per map before family_map gives up (none needs more than a few dozen)

# Family parameters (see the module docstring).
OPEN_DENSITY = 0.12  # obstacles per m² of the 12 m arena, as the suite's random maps
OPEN_TARGET_DISTANCE = (3.5, 6.0)  # [m]
CORRIDOR_WIDTHS = (2.5, 3.5)  # wall to wall [m]
TRAP_WIDTHS = (1.8, 3.0)  # a U's outer width [m]
GAP_WIDTHS = (2.0, 2.6)  # a gap wall's gap [m]
FOREST_PASSAGE = 2.1  # tall cylinders at least this far apart, surface to surface [m]
STEPPING_GAP = 0.25  # stepping stones at least this far apart, footprint to footprint [m]
STEPPING_PITCH = (0.5, 0.75)  # [m]
BARRIER_SPACING = (1.0, 1.6)  # low_field: barriers this far apart at their centres [m] ...
BARRIER_GAP = 0.9  # ... and at least this far apart anywhere [m]
# low_field's long barriers at most this tall: the stepping planner (the teacher) stalls before a long
# barrier near LOW_HEIGHTS' top (0.097 m: no stride passes its checks; 0.08 m: it crosses), and the
# hand-made low_barriers map's are at most 0.09 m [m]
BARRIER_TOP = 0.09
SEPARATION = 2.6  # a second trap or wall at least this far from the first's footprints (no squeeze) [m]
LOW_GAP = 0.3  # low obstacles this far from each other and from tall ones in forest and mix [m]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _tall(rng: np.random.Generator) -> float:
    return _u(rng, *TALL_HEIGHTS)


def _low(rng: np.random.Generator) -> float:
    return _u(rng, *LOW_HEIGHTS)


def _wall(a: np.ndarray, b: np.ndarray, thickness: float, height: float, extend: float = 0.0) -> Wall:
    """A wall from point ``a`` to point ``b`` (lengthened by ``extend`` at each end)."""
    d = np.asarray(b, float) - np.asarray(a, float)
    c = (np.asarray(a, float) + np.asarray(b, float)) / 2
    return Wall(c[0], c[1], math.atan2(d[1], d[0]), float(np.hypot(*d)) + 2 * extend, thickness, height)


def _across(x: float, y: float, tilt: float, half_length: float, gap: tuple[float, float] | None,
            thickness: float, height: float) -> list[Wall]:  # fmt: skip
    """A wall across the way (along y, turned by ``tilt``) centred at (x, y), ``half_length`` each
    side; ``gap = (offset, width)`` leaves a gap centred ``offset`` along it."""
    along = np.array([-math.sin(tilt), math.cos(tilt)])
    c = np.array([x, y])
    if gap is None:
        return [_wall(c - half_length * along, c + half_length * along, thickness, height)]
    off, width = gap
    out = []
    for lo, hi in ((-half_length, off - width / 2), (off + width / 2, half_length)):
        if hi - lo > 0.1:
            out.append(_wall(c + lo * along, c + hi * along, thickness, height))
    return out


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _apart(o: Obstacle, others: Sequence[Obstacle], gap: float) -> bool:
    """Whether ``o``'s footprint lies at least ``gap`` from every footprint of ``others`` (exact for
    a cylinder ``o``; for a wall ``o``, checked at its centre line's points)."""
    if not others:
        return True
    if isinstance(o, Cylinder):
        return bool(clearance(others, o.x, o.y) >= gap + o.radius)
    pts = np.linspace(-0.5, 0.5, max(2, int(o.length / 0.05)))[:, None] * o.length
    xy = np.array([o.x, o.y]) + pts * np.array([math.cos(o.yaw), math.sin(o.yaw)])
    return bool(np.min(clearance(others, xy[:, 0], xy[:, 1])) >= gap + o.thickness / 2)


# --- the families, each in its canonical frame: start at (0, 0), the way ahead along +x ----------

Layout = tuple[list[Obstacle], list[tuple[float, float]]]  # obstacles and targets


def _corridor(rng: np.random.Generator) -> Layout:
    width, t, h = _u(rng, *CORRIDOR_WIDTHS), _u(rng, 0.1, 0.2), _tall(rng)
    kind = rng.choice(["L", "bend", "zigzag"])
    sign = float(rng.choice([-1.0, 1.0]))
    if kind == "L":
        turns = [sign * math.pi / 2]
    elif kind == "bend":
        turns = [sign * _u(rng, math.pi / 6, math.pi / 3)]
    else:
        turns = [sign * _u(rng, math.pi / 4, math.pi / 2), -sign * _u(rng, math.pi / 4, math.pi / 2)]
    lengths = [_u(rng, 2.5, 4.0)] + [_u(rng, 3.0, 4.5) for _ in turns]
    heading, p = 0.0, np.array([_u(rng, 0.9, 1.5), 0.0])
    centre = [p.copy()]  # the centre line, from the mouth
    headings = []
    for i, length in enumerate(lengths):
        headings.append(heading)
        p = p + length * np.array([math.cos(heading), math.sin(heading)])
        centre.append(p.copy())
        if i < len(turns):
            heading += turns[i]
    obstacles: list[Obstacle] = []
    for side in (-1.0, 1.0):
        pts = []
        for k, v in enumerate(centre):  # the side's polyline, mitred at the turns
            if k == 0 or k == len(centre) - 1:
                a = headings[0] if k == 0 else headings[-1]
                pts.append(v + side * width / 2 * np.array([-math.sin(a), math.cos(a)]))
            else:
                a0, a1 = headings[k - 1], headings[k]
                mid = (a0 + a1) / 2
                scale = width / 2 / math.cos((a1 - a0) / 2)
                pts.append(v + side * scale * np.array([-math.sin(mid), math.cos(mid)]))
        for a, b in itertools.pairwise(pts):
            obstacles.append(_wall(a, b, t, h, extend=t / 2))
    # The first target past the first turn, 3-6 m from the start; the second at the far end.
    seg = np.linspace(0.3, 0.8, 6)
    after = [centre[1] + s * (centre[2] - centre[1]) for s in seg]
    before = [centre[0] + s * (centre[1] - centre[0]) for s in np.linspace(0.6, 0.95, 4)]
    ok = [q for q in after if 3.0 <= np.hypot(*q) <= 6.0] or [q for q in before if 3.0 <= np.hypot(*q) <= 6.0]
    if not ok:
        return obstacles, []
    first = ok[int(rng.integers(len(ok)))]
    last = centre[-1] - 0.5 * (centre[-1] - centre[-2]) / np.linalg.norm(centre[-1] - centre[-2])
    return obstacles, [tuple(first), tuple(last)]


def _u_trap(rng: np.random.Generator, base: np.ndarray, heading: float) -> Layout:
    """A tall U whose back lies 2.6-3.6 m from ``base`` along ``heading`` (± a tilt), opening toward
    ``base``, with a target 0.7-1.5 m behind it."""
    width, t, h = _u(rng, *TRAP_WIDTHS), _u(rng, 0.1, 0.2), _tall(rng)
    back = _u(rng, 2.6, 3.6)
    a = heading + _u(rng, -0.3, 0.3)
    f, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    c = base + back * np.array([math.cos(heading), math.sin(heading)]) + _u(rng, -0.5, 0.5) * n
    half = width / 2 - t / 2
    obstacles: list[Obstacle] = [_wall(c - half * n, c + half * n, t, h, extend=t / 2)]
    for side in (-1.0, 1.0):
        arm = _u(rng, 1.0, 2.2)
        obstacles.append(_wall(c + side * half * n, c + side * half * n - arm * f, t, h))
    target = c + (t / 2 + _u(rng, 0.7, 1.5)) * f + _u(rng, -0.5, 0.5) * n
    return obstacles, [tuple(target)]


def _dead_end(rng: np.random.Generator) -> Layout:
    obstacles, targets = _u_trap(rng, np.zeros(2), 0.0)
    if rng.random() < 0.4:  # a second trap, opening toward the first target, well clear of the first
        more, second = _u_trap(rng, np.array(targets[0]), _u(rng, -1.0, 1.0))
        if all(_apart(o, obstacles, SEPARATION) for o in more):
            obstacles += more
            targets += second
    for _ in range(int(rng.integers(0, 4))):  # a few low stones about
        obstacles.append(Cylinder(_u(rng, -1.0, 6.0), _u(rng, -4.0, 4.0), _u(rng, 0.1, 0.3), _low(rng)))
    return obstacles, targets


def _low_field(rng: np.random.Generator) -> Layout:
    obstacles: list[Obstacle] = []
    x, tilt = _u(rng, 1.7, 2.2), _u(rng, -0.35, 0.35)
    for i in range(int(rng.integers(2, 5))):
        if i:
            x += _u(rng, *BARRIER_SPACING)
        for _ in range(5):  # nearly parallel, never closer than BARRIER_GAP (room for the feet)
            barrier = _across(x, _u(rng, -1.0, 1.0), tilt + _u(rng, -0.1, 0.1), _u(rng, 1.5, 3.5), None,
                              _u(rng, 0.05, 0.2), _u(rng, LOW_HEIGHTS[0], BARRIER_TOP))  # fmt: skip
            if _apart(barrier[0], obstacles, BARRIER_GAP):
                obstacles += barrier
                break
            x += 0.3
    for _ in range(int(rng.integers(0, 5))):
        obstacles.append(Cylinder(_u(rng, 1.5, x), _u(rng, -3.5, 3.5), _u(rng, 0.1, 0.3), _low(rng)))
    return obstacles, [(x + _u(rng, 0.8, 1.5), _u(rng, -1.5, 1.5))]


def _wall_gaps(rng: np.random.Generator) -> Layout:
    obstacles: list[Obstacle] = []
    n = int(rng.integers(1, 3))
    x = _u(rng, 2.0, 2.8) if n == 1 else _u(rng, 2.0, 2.4)
    for i in range(n):
        if i:
            x += _u(rng, 2.2, 2.7)
        gap = (_u(rng, -2.0, 2.0), _u(rng, *GAP_WIDTHS))
        obstacles += _across(x, _u(rng, -0.5, 0.5), _u(rng, -0.25, 0.25), _u(rng, 4.0, 5.5), gap,
                             _u(rng, 0.1, 0.2), _tall(rng))  # fmt: skip
    return obstacles, [(x + _u(rng, 0.9, 1.8) if n == 1 else x + _u(rng, 0.8, 1.1), _u(rng, -1.5, 1.5))]


def _place(rng: np.random.Generator, n: int, make: Callable[[], Obstacle],
           fits: Callable[[Obstacle], bool], tries: int = 40) -> list[Obstacle]:  # fmt: skip
    """Up to ``n`` obstacles from ``make`` that ``fits`` accepts (it sees those placed so far)."""
    out: list[Obstacle] = []
    for _ in range(n * tries):
        if len(out) == n:
            break
        o = make()
        if fits(o):
            out.append(o)
    return out


def _forest(rng: np.random.Generator) -> Layout:
    placed: list[Obstacle] = []

    def cylinder(height: float, radius: tuple[float, float]) -> Cylinder:
        return Cylinder(_u(rng, 0.5, 7.5), _u(rng, -4.5, 4.5), _u(rng, *radius), height)

    def fits_tall(o: Obstacle) -> bool:
        ok = clearance([o], 0.0, 0.0) >= START_CLEARANCE and _apart(o, placed, FOREST_PASSAGE)
        if ok:
            placed.append(o)
        return ok

    tall = _place(rng, int(rng.integers(8, 15)), lambda: cylinder(_tall(rng), (0.1, 0.4)), fits_tall)

    def fits_low(o: Obstacle) -> bool:
        ok = clearance([o], 0.0, 0.0) >= START_CLEARANCE and _apart(o, placed, LOW_GAP)
        if ok:
            placed.append(o)
        return ok

    low = _place(rng, int(rng.integers(8, 17)), lambda: cylinder(_low(rng), (0.1, 0.3)), fits_low)
    obstacles = tall + low
    targets: list[tuple[float, float]] = []
    for lo, hi in ((3.5, 6.0), (2.0, 4.0)):
        for _ in range(200):
            if not targets:
                r, a = _u(rng, lo, hi), _u(rng, -0.6, 0.6)
                q = (r * math.cos(a), r * math.sin(a))
            else:
                r, a = _u(rng, lo, hi), _u(rng, -math.pi, math.pi)
                q = (targets[0][0] + r * math.cos(a), targets[0][1] + r * math.sin(a))
            if clearance(obstacles, *q) >= TARGET_CLEARANCE + 0.05 and abs(q[1]) < 5.0:
                targets.append(q)
                break
    return obstacles, targets


def _behind(rng: np.random.Generator, base: np.ndarray, heading: float) -> Layout:
    """A tall wall 2.4-4 m from ``base`` along ``heading`` (±0.5 rad), across the line of sight,
    with a target just behind it or beside its end; sometimes a second wall at right angles."""
    r, a = _u(rng, 2.4, 4.0), heading + _u(rng, -0.5, 0.5)
    c = base + r * np.array([math.cos(a), math.sin(a)])
    f = _rot(np.array([1.0, 0.0]), a + _u(rng, -0.3, 0.3))  # the wall's normal, away from base
    n = np.array([-f[1], f[0]])  # along the wall
    length, t, h = _u(rng, 2.0, 4.0), _u(rng, 0.1, 0.25), _tall(rng)
    obstacles: list[Obstacle] = [_wall(c - length / 2 * n, c + length / 2 * n, t, h)]
    side = float(rng.choice([-1.0, 1.0]))
    if rng.random() < 0.6:  # behind
        target = c + (t / 2 + _u(rng, 0.65, 1.0)) * f + _u(rng, -length / 2 + 0.3, length / 2 - 0.3) * n
    else:  # beside its end, level with it or a little behind
        target = c + side * (length / 2 + _u(rng, 0.65, 1.0)) * n + _u(rng, 0.0, 0.5) * f
    if rng.random() < 0.35:  # an L: a second wall from the other end, back toward base or away
        end = c - side * length / 2 * n
        arm = _u(rng, 1.5, 2.5) * float(rng.choice([-1.0, 1.0]))
        obstacles.append(_wall(end, end + arm * f, t, h, extend=t / 2))
    return obstacles, [tuple(target)]


def _behind_wall(rng: np.random.Generator) -> Layout:
    obstacles, targets = _behind(rng, np.zeros(2), 0.0)
    if rng.random() < 0.5:
        more, second = _behind(rng, np.array(targets[0]), _u(rng, -math.pi, math.pi))
        if all(_apart(o, obstacles, SEPARATION) for o in more):
            obstacles += more
            targets += second
    return obstacles, targets


def _stones(
    rng: np.random.Generator, x0: float, depth: float, y0: float, half_width: float
) -> list[Obstacle]:
    """A stepping field: small low cylinders and blocks on a jittered grid over
    ``x0 .. x0 + depth`` by ``y0 ± half_width``, at least :data:`STEPPING_GAP` apart."""
    pitch = _u(rng, *STEPPING_PITCH)
    fill = _u(rng, 0.6, 0.9)
    placed: list[Obstacle] = []
    for x in np.arange(x0, x0 + depth, pitch):
        for y in np.arange(y0 - half_width, y0 + half_width, pitch):
            if rng.random() > fill:
                continue
            jx, jy = x + _u(rng, -0.1, 0.1) * pitch, y + _u(rng, -0.1, 0.1) * pitch
            if rng.random() < 0.5:
                o: Obstacle = Cylinder(jx, jy, _u(rng, 0.07, 0.14), _low(rng))
            else:
                o = Wall(jx, jy, _u(rng, 0.0, math.pi), _u(rng, 0.15, 0.3), _u(rng, 0.1, 0.25), _low(rng))
            if _apart(o, placed, STEPPING_GAP):
                placed.append(o)
    return placed


def _stepping(rng: np.random.Generator) -> Layout:
    x0, depth = _u(rng, 1.6, 2.0), _u(rng, 2.5, 4.0)
    obstacles = _stones(rng, x0, depth, _u(rng, -0.5, 0.5), _u(rng, 2.5, 4.0))
    return obstacles, [(x0 + depth + _u(rng, 0.8, 1.5), _u(rng, -1.0, 1.0))]


def _mix(rng: np.random.Generator) -> Layout:
    elements = ["low_barrier", "gap_wall", "stones", "pillars"]
    chosen = rng.permutation(elements)[: int(rng.integers(2, 4))]
    obstacles: list[Obstacle] = []
    x = _u(rng, 1.7, 2.0)
    for e in chosen:
        if e == "low_barrier":
            obstacles += _across(x, _u(rng, -1.0, 1.0), _u(rng, -0.3, 0.3), _u(rng, 2.0, 3.5), None,
                                 _u(rng, 0.05, 0.2), _low(rng))  # fmt: skip
            x += _u(rng, 0.8, 1.2)
        elif e == "gap_wall":
            x += 0.3
            gap = (_u(rng, -1.5, 1.5), _u(rng, *GAP_WIDTHS))
            obstacles += _across(x, 0.0, _u(rng, -0.2, 0.2), _u(rng, 3.5, 5.0), gap, _u(rng, 0.1, 0.2),
                                 _tall(rng))  # fmt: skip
            x += _u(rng, 2.0, 2.4)
        elif e == "stones":
            depth = _u(rng, 1.2, 1.8)
            obstacles += _stones(rng, x, depth, _u(rng, -0.5, 0.5), _u(rng, 1.5, 2.5))
            x += depth + 0.6
        else:  # pillars
            placed: list[Obstacle] = []
            for _ in range(int(rng.integers(2, 5)) * 20):
                o = Cylinder(x + _u(rng, 0.0, 1.5), _u(rng, -3.0, 3.0), _u(rng, 0.15, 0.4), _tall(rng))
                if len(placed) < 4 and _apart(o, obstacles + placed, FOREST_PASSAGE):
                    placed.append(o)
            obstacles += placed
            x += 2.3
    for _ in range(int(rng.integers(2, 6))):  # clutter beside the way
        y = _u(rng, 2.8, 5.0) * float(rng.choice([-1.0, 1.0]))
        height = _tall(rng) if rng.random() < 0.5 else _low(rng)
        obstacles.append(Cylinder(_u(rng, 0.0, x), y, _u(rng, 0.1, 0.4), height))
    return obstacles, [(x + _u(rng, 0.5, 1.0), _u(rng, -1.0, 1.0))]


def _empty(rng: np.random.Generator) -> Layout:
    """No obstacles; the target :data:`FIRST_TARGET_DISTANCE` away at any bearing from the heading."""
    d, bearing = _u(rng, *FIRST_TARGET_DISTANCE), _u(rng, -math.pi, math.pi)
    return [], [(d * math.cos(bearing), d * math.sin(bearing))]


_LAYOUTS: dict[str, Callable[[np.random.Generator], Layout]] = {
    "corridor": _corridor,
    "dead_end": _dead_end,
    "low_field": _low_field,
    "wall_gaps": _wall_gaps,
    "forest": _forest,
    "behind_wall": _behind_wall,
    "stepping": _stepping,
    "mix": _mix,
    "empty": _empty,
}


# --- checks and the public face ------------------------------------------------------------------


def is_tall(o: Obstacle) -> bool:
    """An obstacle to walk round (taller than ``LOW_HEIGHTS``' top), not to step over."""
    return o.height > LOW_HEIGHTS[1]


def reachable(
    m: Map,
    points: Sequence[tuple[float, float]] | None = None,
    half_width: float = PASSAGE_HALF_WIDTH,
    reach: float = REACH,
) -> np.ndarray:
    """Which ``points`` (default: the map's targets) the body centre can reach from the start,
    ``(K,)`` bool: a flood fill (4-connected) on a :data:`GRID_CELL` grid whose cells closer than
    ``half_width`` to a tall footprint are blocked (low obstacles are stepped over); a point counts
    as reached from a free connected cell within ``reach`` of it."""
    pts = np.array([(t.x, t.y) for t in m.targets] if points is None else points, float).reshape(-1, 2)
    tall = [o for o in m.obstacles if is_tall(o)]
    start = np.array([m.start.x, m.start.y])
    every = np.concatenate([pts, start[None], [(o.x, o.y) for o in tall] or np.zeros((0, 2))])
    lo, hi = every.min(0) - 3.0 - half_width, every.max(0) + 3.0 + half_width
    shape = (np.ceil((hi - lo) / GRID_CELL).astype(int) + 1).tolist()
    gx, gy = np.meshgrid(lo[0] + GRID_CELL * np.arange(shape[0]), lo[1] + GRID_CELL * np.arange(shape[1]),
                         indexing="ij")  # fmt: skip
    free = np.asarray(clearance(tall, gx, gy)) >= half_width
    labels, _ = ndimage.label(free)
    i, j = np.rint((start - lo) / GRID_CELL).astype(int)
    own = labels[i, j]
    if own == 0:
        return np.zeros(len(pts), bool)
    mine = labels == own
    out = np.zeros(len(pts), bool)
    for k, p in enumerate(pts):
        near = np.hypot(gx - p[0], gy - p[1]) <= reach
        out[k] = bool(np.any(mine & near))
    return out


def check_family_map(m: Map) -> str | None:
    """What a family map violates (None if nothing): the start's and targets' clearances, the first
    target's distance, reachability."""
    if not m.targets:
        return "no targets"
    if m.obstacles and clearance(m, m.start.x, m.start.y) < START_CLEARANCE:
        return f"start within {START_CLEARANCE} m of a footprint"
    for k, t in enumerate(m.targets):
        if m.obstacles and clearance(m, t.x, t.y) < TARGET_CLEARANCE:
            return f"target {k} within {TARGET_CLEARANCE} m of a footprint"
    d = math.hypot(m.targets[0].x - m.start.x, m.targets[0].y - m.start.y)
    if not FIRST_TARGET_DISTANCE[0] <= d <= FIRST_TARGET_DISTANCE[1]:
        return f"first target {d:.2f} m from the start"
    if not reachable(m).all():
        return "a target is not reachable"
    return None


def _r(v: float) -> float:
    return round(float(v), DECIMALS)


def _turned(o: Obstacle, a: float) -> Obstacle:
    x, y = _rot(np.array([o.x, o.y]), a)
    if isinstance(o, Cylinder):
        return Cylinder(_r(x), _r(y), _r(o.radius), _r(o.height))
    yaw = math.remainder(o.yaw + a, math.pi)  # a wall turned by pi is the same wall
    return Wall(_r(x), _r(y), _r(yaw), _r(o.length), _r(o.thickness), _r(o.height))


def _open(seed: int, attempt: int, rng: np.random.Generator) -> Map:
    """``random_map(seed, OPEN_DENSITY)`` (a derived seed after the first attempt) with a target drawn
    from ``rng`` :data:`OPEN_TARGET_DISTANCE` from the start."""
    base = seed if attempt == 0 else int(rng.integers(2**31))
    m = random_map(base, density=OPEN_DENSITY)
    for _ in range(20):
        t = random_target(m, rng, 6.0, [(0.0, 0.0)], OPEN_TARGET_DISTANCE[0])
        if math.hypot(t.x, t.y) <= OPEN_TARGET_DISTANCE[1]:
            return m.with_targets([t])
    return m


def family_map(family: str, seed: int) -> Map:
    """The map of ``family`` (one of :data:`NAMED_FAMILIES`) and ``seed``, named ``<family>-<seed>``:
    the same map for the same arguments. Draws from ``default_rng([family's index, seed])`` until a
    map passes :func:`check_family_map`."""
    if family not in NAMED_FAMILIES:
        raise ValueError(f"unknown map family {family!r}, expected one of {list(NAMED_FAMILIES)}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"family_map: seed must be an int >= 0, got {seed!r}")
    rng = np.random.default_rng([NAMED_FAMILIES.index(family), int(seed)])
    name = f"{family}-{seed}"
    for attempt in range(MAX_TRIES):
        if family == "open":
            m = _open(int(seed), attempt, rng)
            m = Map(name, m.start, m.targets, m.obstacles)
        else:
            obstacles, targets = _LAYOUTS[family](rng)
            a = _u(rng, -math.pi, math.pi)
            yaw = _r(math.remainder(a + _u(rng, -0.4, 0.4), 2 * math.pi))
            turned = [_rot(np.array(t), a) for t in targets]
            m = Map(name, Pose2(0.0, 0.0, yaw), tuple(Target(_r(x), _r(y)) for x, y in turned),
                    tuple(_turned(o, a) for o in obstacles))  # fmt: skip
        if check_family_map(m) is None:
            return m
    raise RuntimeError(f"family_map: no valid {family} map for seed {seed} in {MAX_TRIES} draws")


def draw_family_map(rng: np.random.Generator, families: Sequence[str] = FAMILIES) -> Map:
    """A family drawn uniformly from ``families``, then its map of a seed drawn from ``rng``
    (in [0, 2^31): training meets the suite's and validation's few seeds with negligible odds)."""
    families = list(families)
    if not families:
        raise ValueError("draw_family_map: no families given")
    family = families[int(rng.integers(len(families)))]
    return family_map(family, int(rng.integers(2**31)))


_FAMILY_NAME = re.compile(r"(?P<family>[a-z_]+)-(?P<seed>\d+)")


def named_map(name: str) -> Map | None:
    """The map a name stands for, as ``hexsandbox eval --maps`` reads one: a shipped map
    (``demo``) or a family map (``forest-30012``: ``family_map("forest", 30012)``); None for any
    other name (a path, say)."""
    if name in builtin_map_names():
        return builtin_map(name)
    family = _FAMILY_NAME.fullmatch(name)
    if family and family["family"] in NAMED_FAMILIES:
        return family_map(family["family"], int(family["seed"]))
    return None


def family_of(m: Map | str) -> str:
    """The family of a map (or of a map's name): its name's ``<family>-`` prefix; ``"random"`` for
    ``random_map``'s maps, ``"handmade"`` for the shipped maps and ``"other"`` for anything else."""
    name = m if isinstance(m, str) else m.name
    for family in (*NAMED_FAMILIES, "random"):
        if name.startswith(f"{family}-"):
            return family
    return "handmade" if name in builtin_map_names() else "other"
