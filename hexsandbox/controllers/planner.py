"""The classical baseline: a shortest path on a cost grid of the obstacles, followed with nominal
footholds.

What the learned HLC must beat. The planner sees the world's exact obstacles (not the height map),
treats every obstacle as impassable (it never steps over a low one: that is the HLC's advantage),
finds a path for the body centre on a grid of ``cell``-sized cells (Dijkstra's search, scipy), and
walks it with the greedy baseline's stepping rule aimed at a look-ahead point on the path.

With ``horizon`` (the ``planner-local`` policies, see :data:`PLANNERS`) it sees only the obstacles
the learned HLC's height map shows and takes the rest of the ground for free, plans afresh every
step (``memoryless``) and pays a ``heading_weight`` for leaving the start off the body's heading.
Its answer is then a function of what the learner observes, which makes it the teacher a learner
can copy: the remembered path of the global planner often differs from a fresh plan's in the
states a learner visits, and which way round an obstacle it goes depends on obstacles the learner
cannot see.

With ``step_over`` (the ``planner-step`` policy, a learner's teacher with ``--teacher planner-step``) it
walks round only the tall obstacles: cells near a low one cost ``low_weight`` more per metre (so
it crosses a long low wall and goes round a small low stone), each swing foothold that would land
within :data:`FOOT_CLEARANCE` of any obstacle moves to the nearest clear spot, and the safety
filter tries strides of other lengths (:data:`STEP_OVER_CANDIDATES`) and checks striding on as
well as standing and turning after each candidate.

Clearance: a cell whose centre is closer than ``hard_clearance`` to an obstacle is impassable; one
between ``hard_clearance`` and ``clearance`` is passable at a higher cost (up to ``1 +
soft_weight`` per metre). A hard inflation by the full body half-width would block every cell the
robot starts in when it stands near an obstacle, and a target close to a wall would become
unreachable; the graded band keeps the path a full half-width away wherever there is room and still
lets it through where there is not.

Without ``memoryless``, a path is planned once per world for each target and each set of
obstacles (the cache key is the obstacle arrays and the target), and again when the body strays
more than ``replan_distance`` from it. Without a path (target walled in, or inside an obstacle)
the planner falls back to greedy toward the target.

Safety filter (``check``): the stepping rule alone clashes in about a third of the suite's episodes
-- mostly "two footholds closer than the minimum distance" when the look-ahead point zig-zags
along the grid path and the turn flips from step to step, the rest feet and actuators touching
obstacles the path passes close by. So each step the planner proposes a short list of candidate
steps (see :data:`CANDIDATES`: the rule's step, shorter ones, turning in place, side-stepping,
standing, backing away from the nearest obstacle) and simulates them with the world's own step
function and exact IK, on robot parts inflated by ``check_margin`` (the learned leg controller
does not land exactly where exact IK does). It takes the first candidate that neither clashes nor
leaves the robot where both standing and turning in place would clash next step; when none passes
with the margin, the first that passes without it; when none passes, the first that does not clash
in this step; when every candidate clashes, the rule's step.

A target closer than ``hard_clearance`` to an obstacle is approached at the point within
``approach`` of it that lies farthest from the obstacles (capped at ``hard_clearance``): the
robot reaches a target within 0.5 m of its centre, so it need not stand on it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from hexsandbox.controllers.greedy import Greedy, step_toward
from hexsandbox.controllers.leg import ExactIK
from hexsandbox.core.maps import LOW_HEIGHTS
from hexsandbox.core.obs import ACTION_SCALE, OBS_SLICES, action_to_footholds, footholds_to_action
from hexsandbox.core.robot import Robot, swing_legs
from hexsandbox.world import step as world
from hexsandbox.world.gait import rotate2
from hexsandbox.world.geometry import clearance
from hexsandbox.world.step import WorldConfig, WorldState

OCTILE = math.sqrt(2.0)
TARGET_MOVED = 0.05  # a target that moved farther than this is a new target: re-plan [m]


@dataclass(frozen=True)
class PlannerConfig:
    """Grid and path-following settings of the planner baseline."""

    cell: float = 0.1  # grid cell edge [m]
    clearance: float = 1.3  # preferred body-centre distance to any obstacle [m]: half-width + margin
    hard_clearance: float = 0.95  # body-centre distance below which a cell is impassable [m]
    soft_weight: float = 4.0  # extra cost per metre at hard_clearance, falling linearly to 0 at clearance
    escape_weight: float = 20.0  # extra cost per metre inside the hard band around the start or goal
    margin: float = 4.0  # the grid spans start and goal plus this much on every side [m]
    lookahead: float = 0.6  # the stepping goal is this far ahead along the path [m]
    replan_distance: float = 0.8  # re-plan when the body is farther than this from the path [m]
    check: bool = True  # simulate candidate steps and take the first without a clash (docstring)
    check_margin: float = 0.04  # the check inflates the robot's parts and foothold spacing by this [m]
    approach: float = 0.4  # a target near an obstacle is approached up to this far from it [m]
    step_over: float = 0.0  # obstacles at most this tall are stepped over, not walked round [m]; 0: none
    low_band: float = 0.25  # with step_over, cells this close to a low obstacle cost more [m] ...
    low_weight: float = 1.0  # ... this much more per metre: cross a long low wall, round a small one
    heading_weight: float = 0.0  # extra cost per metre of the cells near the start that lie ...
    heading_radius: float = 1.5  # ... within this distance of the body [m] ...
    heading_cone: float = 1.0  # ... and more than this far off its heading [rad]: keep going the way it faces
    memoryless: bool = False  # plan afresh every step: the action depends on the present state only
    horizon: float = 0.0  # > 0: see only the obstacles within this half-width square round the body,
    # turning with it, as the height map does (``planner-local``); 0: every obstacle [m]

    def __post_init__(self) -> None:
        if self.check_margin < 0 or not 0 <= self.approach < 0.5:
            raise ValueError(f"PlannerConfig: need check_margin >= 0 and 0 <= approach < 0.5 m: {self}")
        if self.cell <= 0 or self.lookahead <= 0 or self.margin < 0 or self.replan_distance <= 0:
            raise ValueError(
                f"PlannerConfig: cell, lookahead, replan_distance must be > 0, margin >= 0: {self}"
            )
        if self.horizon < 0:
            raise ValueError(f"PlannerConfig: horizon must be >= 0 (0: the whole map), got {self}")
        if not 0 <= self.hard_clearance <= self.clearance:
            raise ValueError(f"PlannerConfig: need 0 <= hard_clearance <= clearance, got {self}")


# Crossing a low obstacle puts feet a few cm from it: with the full check margin no stride passes
# (the learned LLC lands within 2 mm of exact IK, see ``hexsandbox bench llc``).
STEP_OVER_MARGIN = 0.015  # [m]


def stepping_config() -> PlannerConfig:
    """The planner that steps over every low obstacle of ``hexsandbox.core.maps`` (``planner-step``)."""
    return PlannerConfig(step_over=LOW_HEIGHTS[1], check_margin=STEP_OVER_MARGIN)


# What the learned HLC sees: the height map's coarse grid, 4.8 m square (hexsandbox.world.heightmap).
VIEW_HALF_WIDTH = 2.4  # [m]
# Without a heading cost the local planner dithers: each obstacle that comes into view (or leaves
# it) re-plans the path, and a path that flips from one side of an obstacle to the other stalls
# the robot. Paying 6 per metre more for the cells within 1.5 m that lie more than 1 rad off the
# body's heading keeps it going the way it already turned (suite: README, "A teacher that sees
# only what the learner sees").
LOCAL_HEADING_WEIGHT = 6.0
PLANNERS = ("planner", "planner-step", "planner-local", "planner-step-local")
"""The planner baselines by name. ``-local`` ones see only the obstacles the height map shows
(``horizon`` = :data:`VIEW_HALF_WIDTH`) and take the unseen ground for free: their actions depend
on little more than the learner's observation, so a learner can imitate them without guessing."""


def named_config(name: str) -> PlannerConfig:
    """The :class:`PlannerConfig` of one of :data:`PLANNERS`."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {PLANNERS}")
    cfg = stepping_config() if name.startswith("planner-step") else PlannerConfig()
    if name.endswith("-local"):
        cfg = replace(cfg, horizon=VIEW_HALF_WIDTH, heading_weight=LOCAL_HEADING_WEIGHT, memoryless=True)
    return cfg


# --- the grid -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """A cost grid over the ground. Cell ``[i, j]`` has its centre at ``origin + cell * (i, j)``:
    ``i`` runs along world x, ``j`` along world y."""

    origin: np.ndarray  # (2,) world xy of cell [0, 0]'s centre [m]
    cell: float  # cell edge [m]
    cost: np.ndarray  # (nx, ny) cost per metre of crossing the cell; inf = impassable
    distance: np.ndarray  # (nx, ny) distance from the cell centre to the nearest obstacle [m]

    def to_cell(self, xy: np.ndarray) -> tuple[int, int]:
        """The cell holding world point ``xy`` ``(2,)``, clipped onto the grid."""
        ij = np.rint((np.asarray(xy, dtype=np.float64) - self.origin) / self.cell).astype(int)
        ij = np.clip(ij, 0, np.array(self.cost.shape) - 1)
        return int(ij[0]), int(ij[1])

    def to_world(self, cells: np.ndarray) -> np.ndarray:
        """Cell indices ``(K, 2)`` -> world xy of their centres ``(K, 2)`` [m]."""
        return self.origin + self.cell * np.asarray(cells, dtype=np.float64)


def obstacle_distance(
    points: np.ndarray,
    kind: np.ndarray,
    center: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
) -> np.ndarray:
    """Horizontal distance ``(P,)`` [m] from points ``(P, 2)`` to the nearest obstacle footprint
    (0 inside one; inf without obstacles).

    Obstacles of one world, padded as in ``hexsandbox.world.obstacles``: ``kind (M,)`` 0 cylinder,
    1 wall, -1 empty slot; ``center (M, 2)``; ``yaw (M,)`` [rad]; ``half (M, 2)`` (radius, radius)
    for a cylinder, (length/2, thickness/2) for a wall [m].
    """
    kind = np.asarray(kind)
    best = np.full(len(points), np.inf)
    for k in np.flatnonzero(kind >= 0):
        rel = points - center[k]
        if kind[k] == 0:
            d = np.linalg.norm(rel, axis=-1) - half[k, 0]
        else:
            c, s = math.cos(yaw[k]), math.sin(yaw[k])
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
            d = np.linalg.norm(np.maximum(np.abs(local) - half[k], 0.0), axis=-1)
        np.minimum(best, np.maximum(d, 0.0), out=best)
    return best


def in_view(
    kind: np.ndarray,
    center: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    body_xy: np.ndarray,
    body_yaw: float,
    extent: float,
) -> np.ndarray:
    """Which obstacles ``(M,)`` bool (arrays as in :func:`obstacle_distance`) overlap the square of
    half-width ``extent`` [m] centred on ``body_xy`` ``(2,)`` and turned by ``body_yaw`` [rad]: what
    the height map's coarse grid shows (``extent`` 2.4 m). Separating-axis test, the square's two
    axes and, for a wall, its own two; empty slots are never in view."""
    c, s = math.cos(body_yaw), math.sin(body_yaw)
    rel = np.asarray(center, dtype=np.float64) - body_xy
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)  # BCS
    kind = np.asarray(kind)
    cyl = np.linalg.norm(np.maximum(np.abs(local) - extent, 0.0), axis=-1) <= half[:, 0]
    t = np.asarray(yaw) - body_yaw  # the wall's yaw in BCS
    ct, st = np.abs(np.cos(t)), np.abs(np.sin(t))
    a, b = half[:, 0], half[:, 1]
    u = np.abs(local[:, 0] * np.cos(t) + local[:, 1] * np.sin(t))  # along the wall
    v = np.abs(-local[:, 0] * np.sin(t) + local[:, 1] * np.cos(t))  # across it
    wall = (
        (np.abs(local[:, 0]) <= extent + a * ct + b * st)
        & (np.abs(local[:, 1]) <= extent + a * st + b * ct)
        & (u <= a + extent * (ct + st))
        & (v <= b + extent * (ct + st))
    )
    return (kind >= 0) & np.where(kind == 0, cyl, wall)


def cost_grid(
    kind: np.ndarray,
    center: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    cfg: PlannerConfig,
    low: tuple[np.ndarray, ...] | None = None,
) -> Grid:
    """The cost grid over the box ``lo``..``hi`` (world xy, ``(2,)`` each) for one world's obstacles
    (arrays as in :func:`obstacle_distance`). ``low``: obstacles to step over, as the same four
    arrays; cells within ``cfg.low_band`` of them cost ``cfg.low_weight`` more per metre."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if np.any(hi < lo):
        raise ValueError(f"cost_grid: box upper corner {hi} below lower corner {lo}")
    shape = (np.floor((hi - lo) / cfg.cell).astype(int) + 1).tolist()
    gx, gy = np.meshgrid(
        lo[0] + cfg.cell * np.arange(shape[0]), lo[1] + cfg.cell * np.arange(shape[1]), indexing="ij"
    )
    d = obstacle_distance(np.stack([gx.ravel(), gy.ravel()], -1), kind, center, yaw, half).reshape(shape)
    band = max(cfg.clearance - cfg.hard_clearance, 1e-9)
    cost = 1.0 + cfg.soft_weight * np.clip((cfg.clearance - d) / band, 0.0, 1.0)
    if low is not None:
        d_low = obstacle_distance(np.stack([gx.ravel(), gy.ravel()], -1), *low).reshape(shape)
        cost += cfg.low_weight * (d_low < cfg.low_band)
    cost[d < cfg.hard_clearance] = np.inf
    return Grid(origin=lo, cell=cfg.cell, cost=cost, distance=d)


def open_escape(grid: Grid, cell: tuple[int, int], escape_cost: float, reach: float = math.inf) -> None:
    """Make the impassable band region around ``cell`` passable at ``escape_cost`` (in place).

    A robot may stand (or a target lie) closer to an obstacle than ``hard_clearance``; the cells of
    the hard band connected to it (outside every obstacle's footprint) become passable so that the
    path can leave (or reach) it, at a cost high enough that the path spends as little as it can
    there. Only cells at least as far from the obstacles as ``cell`` open (less one cell edge, for
    the grid's rounding) and within ``reach`` [m] of it: the path may climb out of the band,
    never go deeper into it nor follow it far, so that a robot standing in the band is not routed
    along it through a gap too narrow to pass. Nothing happens when ``cell`` is passable or inside
    an obstacle.
    """
    cost, dist = grid.cost, grid.distance
    if np.isfinite(cost[cell]) or dist[cell] <= 0.0:
        return
    floor = max(dist[cell] - grid.cell, 1e-9)
    ci, cj = cell
    nx, ny = cost.shape
    todo = [cell]
    cost[cell] = escape_cost
    while todo:
        i, j = todo.pop()
        for vi, vj in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if (
                0 <= vi < nx
                and 0 <= vj < ny
                and cost[vi, vj] == math.inf
                and dist[vi, vj] >= floor
                and math.hypot(vi - ci, vj - cj) * grid.cell <= reach
            ):
                cost[vi, vj] = escape_cost
                todo.append((vi, vj))


def shortest_path(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> np.ndarray | None:
    """Cheapest 8-connected path of cells from ``start`` to ``goal`` on ``cost`` ``(nx, ny)`` (cost
    per cell edge length; inf impassable). A step costs its length times the mean cost of the two
    cells. Returns the cells ``(K, 2)`` from start to goal, or None when the goal cannot be reached.
    See :func:`open_escape` for a start or goal inside the impassable band.

    Dijkstra's search of ``scipy.sparse.csgraph`` on the grid's graph: the same path costs as a
    heap-based A* in Python, several times faster, which the memoryless planners need."""
    nx, ny = cost.shape
    if not (0 <= start[0] < nx and 0 <= start[1] < ny and 0 <= goal[0] < nx and 0 <= goal[1] < ny):
        raise ValueError(f"shortest_path: start {start} or goal {goal} outside the grid {cost.shape}")
    flat = cost.ravel()
    src, dst = start[0] * ny + start[1], goal[0] * ny + goal[1]
    if not (np.isfinite(flat[dst]) and np.isfinite(flat[src])):
        return None
    index = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):  # each undirected edge once
        a = index[: nx - di, max(0, -dj) : ny - max(0, dj)].ravel()
        b = index[di:, max(0, dj) : ny + min(0, dj) or None].ravel()
        w = 0.5 * math.hypot(di, dj) * (flat[a] + flat[b])
        ok = np.isfinite(w)
        rows.append(a[ok])
        cols.append(b[ok])
        weights.append(w[ok])
    graph = csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(nx * ny, nx * ny))  # fmt: skip
    dist, pred = dijkstra(graph, directed=False, indices=src, return_predecessors=True)
    if not np.isfinite(dist[dst]):
        return None
    path = [dst]
    while path[-1] != src:
        path.append(int(pred[path[-1]]))
    return np.array([divmod(p, ny) for p in reversed(path)], dtype=int)


def approach_point(
    kind: np.ndarray,
    center: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    target: np.ndarray,
    cfg: PlannerConfig | None = None,
) -> np.ndarray:
    """Where the body should head for ``target`` ``(2,)``: the target itself when it is at least
    ``hard_clearance`` from every obstacle, else the point within ``cfg.approach`` of it farthest
    from the obstacles (up to ``hard_clearance``; the nearest such point to the target)."""
    cfg = cfg or PlannerConfig()
    target = np.asarray(target, dtype=np.float64)
    if obstacle_distance(target[None], kind, center, yaw, half)[0] >= cfg.hard_clearance or cfg.approach <= 0:
        return target
    r = np.arange(-cfg.approach, cfg.approach + 1e-9, 0.05)
    off = np.stack(np.meshgrid(r, r, indexing="ij"), -1).reshape(-1, 2)
    off = off[np.linalg.norm(off, axis=-1) <= cfg.approach + 1e-9]
    d = np.minimum(obstacle_distance(target + off, kind, center, yaw, half), cfg.hard_clearance)
    score = d - 1e-3 * np.linalg.norm(off, axis=-1)  # ties: the point nearest the target
    return target + off[int(np.argmax(score))]


def plan_path(
    kind: np.ndarray,
    center: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    cfg: PlannerConfig | None = None,
    low: tuple[np.ndarray, ...] | None = None,
    heading: float | None = None,
) -> np.ndarray | None:
    """A body path ``(K, 2)`` (world xy [m], from ``start`` to ``goal``, both ``(2,)``) around one
    world's obstacles (arrays as in :func:`obstacle_distance`), or None when there is none. A goal
    near an obstacle is replaced by its :func:`approach_point`, where the path then ends. ``low``:
    obstacles to step over (see :func:`cost_grid`)."""
    cfg = cfg or PlannerConfig()
    start = np.asarray(start, dtype=np.float64)
    goal = approach_point(kind, center, yaw, half, goal, cfg)
    lo = np.minimum(start, goal) - cfg.margin
    hi = np.maximum(start, goal) + cfg.margin
    grid = cost_grid(kind, center, yaw, half, lo, hi, cfg, low)
    if heading is not None and cfg.heading_weight > 0:
        rel = grid.to_world(np.stack(np.indices(grid.cost.shape), -1)) - start
        off = np.abs(np.angle(np.exp(1j * (np.arctan2(rel[..., 1], rel[..., 0]) - heading))))
        near = np.hypot(rel[..., 0], rel[..., 1]) <= cfg.heading_radius
        grid.cost[near & (off > cfg.heading_cone)] += cfg.heading_weight
    src, dst = grid.to_cell(start), grid.to_cell(goal)
    for c in (src, dst):
        open_escape(grid, c, 1.0 + cfg.escape_weight, cfg.hard_clearance)
    cells = shortest_path(grid.cost, src, dst)
    if cells is None:
        return None
    path = grid.to_world(cells)
    path[0], path[-1] = start, goal
    return path


def lookahead_point(path: np.ndarray, xy: np.ndarray, distance: float) -> np.ndarray:
    """The point ``(2,)`` ``distance`` [m] further along ``path`` ``(K, 2)`` than the path vertex
    nearest ``xy`` ``(2,)``, or the path's end if that is closer."""
    k = int(np.argmin(np.linalg.norm(path - xy, axis=-1)))
    seg = np.linalg.norm(np.diff(path[k:], axis=0), axis=-1)
    along = np.concatenate([[0.0], np.cumsum(seg)])
    m = int(np.searchsorted(along, distance))
    if m >= len(along):
        return path[-1].copy()
    t = (distance - along[m - 1]) / max(seg[m - 1], 1e-12)
    return path[k + m - 1] + t * (path[k + m] - path[k + m - 1])


# --- the policy -----------------------------------------------------------------------------


@dataclass
class _WorldPlan:
    """What the planner remembers about one world."""

    key: bytes  # digest of the obstacle arrays the path was planned on
    target: np.ndarray  # (2,) world xy of the target it leads to [m]
    origin: np.ndarray  # (2,) body xy when it was planned [m]
    path: np.ndarray | None  # (K, 2) world xy [m]; None: there was no path, go greedy


def obstacle_key(kind: np.ndarray, center: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> bytes:
    """Digest of one world's obstacle arrays: equal digests, same obstacles."""
    h = hashlib.blake2b(digest_size=16)
    for a in (kind, center, yaw, half):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.digest()


def _target_world(state: WorldState, i: int, goal: np.ndarray) -> np.ndarray:
    """World xy ``(2,)`` of the target from its BCS (x, y) ``goal`` ``(2,)`` in world ``i``.

    The observation holds ``(R^T (target - body))[:2]`` with the target on the ground; the BCS z
    that is left out follows from the target's world height being 0, which inverts it exactly."""
    r, p = state.rotation[i], state.position[i]
    gz = (-p[2] - r[2, 0] * goal[0] - r[2, 1] * goal[1]) / r[2, 2]
    return p[:2] + (r @ np.array([goal[0], goal[1], gz]))[:2]


def _to_body(state: WorldState, i: int, xy: np.ndarray) -> np.ndarray:
    """A ground point ``(2,)`` in the world -> its (x, y) in world ``i``'s BCS ``(2,)``."""
    p = state.position[i]
    return (state.rotation[i].T @ np.array([xy[0] - p[0], xy[1] - p[1], -p[2]]))[:2]


# The candidate steps of the safety filter, in order of preference: (what to aim at, share of the
# greedy rule's max advance, share of its max turn). "aim": the look-ahead point; "stand": the
# body's own centre (nominal footholds, no move); "away": 1 m away from the nearest obstacle.
CANDIDATES = (
    ("aim", 1.0, 1.0),
    ("aim", 0.5, 1.0),
    ("aim", 0.5, 0.5),
    ("aim", 0.0, 1.0),  # turn in place
    ("aim", 0.5, 0.0),  # side-step without turning
    ("away", 0.5, 0.0),  # out of the clearance band, so that the aim's steps become safe again
    ("stand", 0.0, 0.0),
)
# With ``step_over``, strides of other lengths come next to the full one: across a low obstacle
# the first that puts no foot on it is taken.
STEP_OVER_CANDIDATES = (
    CANDIDATES[0],
    ("aim", 0.75, 1.0),
    ("aim", 1.25, 1.0),
    CANDIDATES[1],
    ("aim", 0.25, 1.0),
    *CANDIDATES[2:],
)
NO_TURN = 1e-6  # the stepping rule's max turn when a candidate must not turn [rad]
# With ``step_over``, a swing foothold closer than this to an obstacle's footprint moves to the
# shortest of these offsets (BCS, sorted by length, the zero offset first) that is not.
FOOT_CLEARANCE = 0.08  # foot radius 0.03 + the lower leg's slope above a low obstacle's edge [m]
_RINGS = [np.zeros((1, 2))] + [
    r * np.stack([np.cos(a), np.sin(a)], -1)
    for r in np.arange(1, 11) * 0.04
    for a in [np.linspace(0, 2 * np.pi, 12, endpoint=False)]
]
FOOT_OFFSETS = np.concatenate(_RINGS)  # (121, 2), up to 0.40 m: across a low cylinder's radius [m]


def inflated(cfg: WorldConfig, margin: float) -> WorldConfig:
    """``cfg`` with the robot's capsules, body disc and foothold spacing grown by ``margin`` [m]."""
    if margin == 0:
        return cfg
    return replace(
        cfg,
        actuator_radius=cfg.actuator_radius + margin,
        foot_radius=cfg.foot_radius + margin,
        body_radius=cfg.body_radius + margin,
        gait=replace(cfg.gait, min_foot_distance=cfg.gait.min_foot_distance + margin),
    )


class Planner:
    """The planner baseline as a ``Policy``: a shortest path round every obstacle, then the greedy
    stepping rule (``hexsandbox.controllers.policies.step_toward``) toward a look-ahead point on the
    path.

    It needs the world state (``state.obstacles``, the body pose) and keeps one path per world (see
    the module docstring for when it re-plans). ``plans_made`` counts the path searches run. The
    safety filter simulates steps under ``world_config`` (the env's ``EnvConfig().world`` by
    default); ``filtered`` counts the steps where it chose another step than the rule's.
    """

    def __init__(
        self,
        config: PlannerConfig | None = None,
        robot: Robot | None = None,
        world_config: WorldConfig | None = None,
        name: str = "planner",
    ) -> None:
        self.name = name  # as reports label it: one of PLANNERS for the named configs
        self.config = config or PlannerConfig()
        self.greedy = Greedy(robot)
        self.world_config = world_config or WorldConfig()
        self.check_config = inflated(self.world_config, self.config.check_margin)
        self.exact = ExactIK(self.greedy.robot)
        self.steps_over = self.config.step_over > 0.0
        self.candidates = STEP_OVER_CANDIDATES if self.steps_over else CANDIDATES
        # The follow-ups after a candidate besides standing: turning in place (advance 0) and, when
        # stepping over, striding on (standing may put a foot on the low obstacle being crossed).
        self.follow_advance = (0.0, 1.0, 0.5) if self.steps_over else (0.0,)
        self.plans: dict[int, _WorldPlan] = {}
        self.plans_made = 0
        self.filtered = 0

    def _round(self, state: WorldState, i: int, low: bool = False) -> tuple[np.ndarray, ...]:
        """World ``i``'s obstacles to walk round, as (kind, center, yaw, half): all of them, or
        with ``step_over`` only those taller than it (the others are empty slots); with ``step_over``
        and ``low`` the others instead (those to step over)."""
        ob = state.obstacles
        kind = ob.kind[i]
        if self.steps_over:
            over = ob.height[i] <= self.config.step_over
            kind = np.where(over != low, -1, kind)
        if self.config.horizon > 0:
            yaw = math.atan2(state.rotation[i, 1, 0], state.rotation[i, 0, 0])
            seen = in_view(kind, ob.center[i], ob.yaw[i], ob.half[i], state.position[i, :2], yaw,
                           self.config.horizon)  # fmt: skip
            kind = np.where(seen, kind, -1)
        return kind, ob.center[i], ob.yaw[i], ob.half[i]

    def _plan(self, state: WorldState, i: int, target: np.ndarray) -> _WorldPlan:
        args = self._round(state, i)
        low = self._round(state, i, low=True) if self.steps_over else None
        key = obstacle_key(*args) + (obstacle_key(*low) if low is not None else b"")
        body = state.position[i, :2]
        old = None if self.config.memoryless else self.plans.get(i)
        if old is not None and old.key == key and np.linalg.norm(old.target - target) < TARGET_MOVED:
            if old.path is None:
                stale = np.linalg.norm(body - old.origin) > self.config.replan_distance
            else:
                stale = np.linalg.norm(old.path - body, axis=-1).min() > self.config.replan_distance
            if not stale:
                return old
        self.plans_made += 1
        heading = math.atan2(state.rotation[i, 1, 0], state.rotation[i, 0, 0])
        path = plan_path(*args, body, target, self.config, low, heading)
        plan = _WorldPlan(key, target.copy(), body.copy(), path)
        self.plans[i] = plan
        return plan

    def act(self, obs: np.ndarray, state: WorldState | None = None) -> np.ndarray:
        """Actions ``(N, 6)`` for observations ``(N, 1759)`` of the worlds in ``state``."""
        if state is None:
            raise ValueError("Planner.act needs the world state (obstacles and body pose), got None")
        obs = np.atleast_2d(obs)
        if len(obs) != state.n:
            raise ValueError(f"Planner.act: {len(obs)} observations for {state.n} worlds")
        goal = obs[:, OBS_SLICES["goal"]].astype(np.float64)
        phase = obs[:, OBS_SLICES["phase"]][:, 0].round().astype(int)
        aim = goal.copy()
        for i in range(state.n):
            plan = self._plan(state, i, _target_world(state, i, goal[i]))
            if plan.path is not None:
                point = lookahead_point(plan.path, state.position[i, :2], self.config.lookahead)
                aim[i] = _to_body(state, i, point)
        g = self.greedy
        if not self.config.check:
            return step_toward(g.robot, aim, phase, g.max_advance, g.max_turn)
        return self._safe_actions(state, aim, phase)

    def _candidate_actions(self, state: WorldState, aim: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """The :data:`CANDIDATES` as actions ``(N, K, 6)`` for BCS aims ``(N, 2)``."""
        g = self.greedy
        away = np.zeros_like(aim)
        for i in range(state.n):
            p = state.position[i, :2]
            e = 0.01 * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
            d = obstacle_distance(p + e, *self._round(state, i))
            if not np.all(np.isfinite(d)):  # nothing to walk round
                continue
            grad = np.array([d[0] - d[1], d[2] - d[3]])
            if np.linalg.norm(grad) > 1e-9:
                away[i] = _to_body(state, i, p + grad / np.linalg.norm(grad))
        goals = {"aim": aim, "stand": np.zeros_like(aim), "away": away}
        acts = [
            step_toward(g.robot, goals[what], phase, g.max_advance * adv, max(g.max_turn * turn, NO_TURN))
            for what, adv, turn in self.candidates
        ]
        cand = np.stack(acts, 1)
        if self.steps_over:
            cand = self._off_obstacles(state, cand, phase)
        return cand

    def _off_obstacles(self, state: WorldState, cand: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """Candidate actions ``(N, K, 6)`` with every swing foothold that lands within
        :data:`FOOT_CLEARANCE` of an obstacle moved to the nearest spot of :data:`FOOT_OFFSETS` that
        does not (where none is clear, to the one farthest from the obstacles)."""
        n, k = cand.shape[:2]
        robot = self.greedy.robot
        phase_k = np.repeat(phase, k)
        fh = action_to_footholds(robot, cand.reshape(n * k, 6), phase_k).reshape(n, k * 3, 2)
        yaw = np.arctan2(state.rotation[:, 1, 0], state.rotation[:, 0, 0])
        pos = state.position[:, None, :2]
        near = clearance(state.obstacles, rotate2(fh, yaw[:, None]) + pos) < FOOT_CLEARANCE  # (N, K*3)
        w, j = np.nonzero(near)
        if len(w):  # only those footholds try the offsets, one "world" each
            tries = fh[w, j][:, None, :] + FOOT_OFFSETS  # (P, O, 2) BCS
            d = clearance(state.obstacles.take(w), rotate2(tries, yaw[w, None]) + pos[w])
            # Only footholds an action can ask for (the rest would be clipped back onto the obstacle).
            nominal = robot.reference_feet[swing_legs(phase_k), :2].reshape(n, k * 3, 2)[w, j][:, None]
            d[(np.abs(tries - nominal) > ACTION_SCALE + 1e-9).any(-1)] = -np.inf
            clear = d >= FOOT_CLEARANCE
            first = np.where(clear.any(-1), clear.argmax(-1), d.argmax(-1))  # offsets sorted by length
            fh[w, j] = tries[np.arange(len(w)), first]
        return footholds_to_action(robot, fh.reshape(n * k, 3, 2), phase_k).reshape(n, k, 6)

    def _clashes(self, state: WorldState, actions: np.ndarray, cfg: WorldConfig) -> tuple:
        """Simulate ``actions`` ``(N, 6)`` one step from ``state``; (clashed ``(N,)``, next state)."""
        footholds = action_to_footholds(self.greedy.robot, actions, state.phase)
        nxt, info = world.step(self.greedy.robot, state, footholds, self.exact, cfg)
        return np.isin(info.event, world.CLASH_EVENTS), nxt

    def _safe_actions(self, state: WorldState, aim: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """Per world, the first candidate step that passes the check (module docstring)."""
        n, k = state.n, len(self.candidates)
        cand = self._candidate_actions(state, aim, phase)  # (N, K, 6)
        tiled = state.take(np.repeat(np.arange(n), k))
        flat = cand.reshape(n * k, 6)
        # The follow-ups from each candidate's end state: stand, turn in place toward the aim and,
        # when stepping over, stride on toward it.
        g = self.greedy
        aim_k = np.repeat(aim, k, axis=0)
        ok = np.zeros((n, k), dtype=bool)
        for cfg in (self.check_config, self.world_config):
            clash, nxt = self._clashes(tiled, flat, cfg)
            follow = [step_toward(g.robot, np.zeros_like(aim_k), nxt.phase, 0.0, NO_TURN)]
            follow += [step_toward(g.robot, aim_k, nxt.phase, g.max_advance * adv, g.max_turn)
                       for adv in self.follow_advance]  # fmt: skip
            follow = np.stack(follow, 1)  # (N*K, F, 6)
            if self.steps_over:  # as the next step's candidates will be
                follow = self._off_obstacles(nxt, follow, nxt.phase)
            f = follow.shape[1]
            clash2, _ = self._clashes(nxt.take(np.repeat(np.arange(n * k), f)), follow.reshape(-1, 6), cfg)
            stuck = clash2.reshape(n * k, f).all(1)
            ok |= ~(clash | stuck).reshape(n, k) & ~ok.any(1, keepdims=True)
            if ok.any(1).all():
                break
        else:  # trapped: the first candidate that at least does not clash now
            ok |= ~clash.reshape(n, k) & ~ok.any(1, keepdims=True)
        pick = np.where(ok.any(1), ok.argmax(1), 0)
        self.filtered += int((pick > 0).sum())
        return cand[np.arange(n), pick]
