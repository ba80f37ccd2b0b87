"""The HLC's terrain input (SPEC §4, paper Fig. 3): obstacle heights round the body, in its frame.

Layout of the ``(N, 1744)`` float32 height map:

- ``[0, 1600)``: the fine grid, 40 x 40 cells of 0.05 m (2 x 2 m), flattened row-major ``[i, j]``;
- ``[1600, 1744)``: the coarse grid, 12 x 12 cells of 0.4 m (4.8 x 4.8 m), flattened the same way.

Both grids are centred on the body's xy and turn with its yaw (BCS, the roll and pitch of the body
ignored). ``i`` runs along body +x (rear -> front) and ``j`` along body +y (right -> left): the centre
of fine cell ``[i, j]`` is ``(-1 + 0.05 (i + 0.5), -1 + 0.05 (j + 0.5))`` in BCS, of coarse cell
``[i, j]`` ``(-2.4 + 0.4 (i + 0.5), -2.4 + 0.4 (j + 0.5))``. The coarse grid covers the fine one too.

A cell holds the largest height of any obstacle whose footprint overlaps the cell's closed square,
0 for bare ground. This conservative rasterisation keeps a wall thinner than a cell in every cell it
crosses, so a thin wall never vanishes from the coarse grid.

Method: obstacles farther than the grid's half diagonal are culled (the test of ``Obstacles.near``)
and the rest moved into BCS. For each obstacle and grid row ``i`` the cells it overlaps form one run
of ``j`` (both shapes are convex), found in closed form: a circle against a square by the clamped
distance, an oriented rectangle against a square by the separating-axis test on its four axes, each
axis giving an interval of the cell centre's y. The runs are then painted sparsely: only the cells
they cover are touched, with ``np.maximum.at`` keeping the tallest.
"""

from __future__ import annotations

import numpy as np

from hexsandbox.core.obs import (
    COARSE_CELLS,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
)
from hexsandbox.world.obstacles import WALL, Obstacles

_TOL = 1e-9  # squares are grown by this much [m] so that touching (on the edge, in floating point) counts


def cell_centers() -> tuple[np.ndarray, np.ndarray]:
    """Cell centres in BCS: fine ``(40, 40, 2)`` and coarse ``(12, 12, 2)`` (x, y) [m], ``[i, j]``."""
    out = []
    for cells, res in ((FINE_CELLS, FINE_RES), (COARSE_CELLS, COARSE_RES)):
        g = _centers(cells, res)
        out.append(np.stack(np.meshgrid(g, g, indexing="ij"), -1))
    return out[0], out[1]


def split(hm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Height maps ``(..., 1744)`` -> fine ``(..., 40, 40)`` and coarse ``(..., 12, 12)`` views."""
    if hm.shape[-1] != HEIGHT_MAP_SIZE:
        raise ValueError(f"split: the last axis must hold {HEIGHT_MAP_SIZE} values, got {hm.shape}")
    lead = hm.shape[:-1]
    fine = hm[..., :FINE_SIZE].reshape(*lead, FINE_CELLS, FINE_CELLS)
    coarse = hm[..., FINE_SIZE:].reshape(*lead, COARSE_CELLS, COARSE_CELLS)
    return fine, coarse


def height_map(obs: Obstacles, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Height maps ``(N, 1744)`` float32 [m] of bodies at ``xy`` ``(N, 2)`` [m] with heading ``yaw``
    ``(N,)`` [rad] in their worlds' obstacles (layout in the module docstring)."""
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.shape != (obs.n, 2) or yaw.shape != (obs.n,):
        raise ValueError(f"height_map: xy must have shape ({obs.n}, 2) and yaw ({obs.n},), "
                         f"got {xy.shape}, {yaw.shape}")
    # Cull as Obstacles.near does, but into a flat list of (world, slot) pairs: every point of a
    # square of half side h lies within h sqrt(2) of its centre.
    d = obs.footprint_distance(xy[:, :1], xy[:, 1:])[:, 0]  # (N, M)
    w, m = np.nonzero(d <= COARSE_CELLS * COARSE_RES / 2 * np.sqrt(2) + 1e-6)
    fine = d[w, m] <= FINE_CELLS * FINE_RES / 2 * np.sqrt(2) + 1e-6

    # The K obstacles in their body's frame.
    c, s = np.cos(yaw[w]), np.sin(yaw[w])
    rx, ry = obs.center[w, m, 0] - xy[w, 0], obs.center[w, m, 1] - xy[w, 1]
    ox, oy = obs.axis[w, m, 0], obs.axis[w, m, 1]
    shape = {
        "cx": c * rx + s * ry, "cy": c * ry - s * rx, "ux": c * ox + s * oy, "uy": c * oy - s * ox,
        "a": obs.core[w, m, 0], "b": obs.core[w, m, 1], "rho": obs.rounding[w, m],
        "wall": obs.kind[w, m] == WALL,
    }  # fmt: skip
    heights = obs.height[w, m].astype(np.float32)

    out = np.zeros((obs.n, HEIGHT_MAP_SIZE), dtype=np.float32)
    flat = out.reshape(-1)
    base = w * HEIGHT_MAP_SIZE
    _paint(flat, base + FINE_SIZE, heights, *_runs(COARSE_CELLS, COARSE_RES, **shape), COARSE_CELLS)
    fine_shape = {k: v[fine] for k, v in shape.items()}
    _paint(flat, base[fine], heights[fine], *_runs(FINE_CELLS, FINE_RES, **fine_shape), FINE_CELLS)
    return out


def _centers(cells: int, res: float) -> np.ndarray:
    """Cell centre coordinates along one side ``(cells,)`` [m], the grid centred on 0."""
    return -cells * res / 2 + res * (np.arange(cells) + 0.5)


def _runs(
    cells: int, res: float, cx: np.ndarray, cy: np.ndarray, ux: np.ndarray, uy: np.ndarray, a: np.ndarray,
    b: np.ndarray, rho: np.ndarray, wall: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The cells of one grid that each of K footprints overlaps: per row i the run of columns
    ``j_lo[k, i] <= j <= j_hi[k, i]`` (empty when j_lo > j_hi), each ``(K, cells)`` int.

    Footprint k, in BCS: centre (cx, cy), axis (ux, uy), core half extents (a, b), rounding rho
    (``obstacles.py``), a wall when ``wall`` (else a cylinder, core 0); all ``(K,)`` [m]."""
    cx, cy, ux, uy, a, b, rho, wall = (v[:, None] for v in (cx, cy, ux, uy, a, b, rho, wall))
    g = _centers(cells, res)  # row centres x_i = column centres y_j
    h = res / 2 + _TOL  # half side of a cell's square

    # Cylinders: the clamped x gap leaves a y half-width of sqrt(rho² - gap²) beyond the square.
    gap = np.maximum(np.abs(cx - g) - h, 0.0)  # (K, cells)
    room = rho * rho - gap * gap
    w = np.sqrt(np.maximum(room, 0.0))
    cyl_ok = room >= 0.0
    cyl_lo, cyl_hi = cy - h - w, cy + h + w

    # Walls, by separating axes: x (per row), y, the wall's u = (ux, uy) and v = (-uy, ux).
    aux, auy = np.abs(ux), np.abs(uy)
    wall_ok = np.abs(cx - g) <= h + a * aux + b * auy
    ty = h + a * auy + b * aux
    # u: |u.c - ux x - uy y| <= a + h (|ux| + |uy|); v: |v.c + uy x - ux y| <= b + h (|ux| + |uy|).
    # A tiny coefficient turns an interval into (-huge, huge) or an empty far one, as the limit does.
    uy_s = np.where(auy < 1e-12, 1e-12, uy)
    ux_s = np.where(aux < 1e-12, 1e-12, ux)
    su = (ux * cx + uy * cy - ux * g) / uy_s
    tu = (a + h * (aux + auy)) / np.abs(uy_s)
    sv = (ux * cy - uy * (cx - g)) / ux_s
    tv = (b + h * (aux + auy)) / np.abs(ux_s)
    wall_lo = np.maximum(np.maximum(cy - ty, su - tu), sv - tv)
    wall_hi = np.minimum(np.minimum(cy + ty, su + tu), sv + tv)

    ok = np.where(wall, wall_ok, cyl_ok)
    lo = np.where(wall, wall_lo, cyl_lo)
    hi = np.where(wall, wall_hi, cyl_hi)
    # Columns j whose centre g0 + res j lies in [lo, hi], clipped to the grid.
    j_lo = np.where(ok, np.ceil(np.clip((lo - g[0]) / res, 0, cells)), cells).astype(np.int64)
    j_hi = np.where(ok, np.floor(np.clip((hi - g[0]) / res, -1, cells - 1)), -1).astype(np.int64)
    return j_lo, j_hi


def _paint(
    flat: np.ndarray, base: np.ndarray, heights: np.ndarray, j_lo: np.ndarray, j_hi: np.ndarray, cells: int
) -> None:
    """Raise the cells of runs ``j_lo, j_hi`` ``(K, cells)`` to ``heights`` ``(K,)``, in place, in
    the flat height maps ``flat``; grid k starts at ``flat[base[k]]`` ``(K,)``, row-major."""
    length = j_hi - j_lo + 1
    k, i = np.nonzero(length > 0)
    run = length[k, i]
    start = base[k] + i * cells + j_lo[k, i]  # flat index of each run's first cell
    offset = np.cumsum(run) - run  # where each run begins in the list of all painted cells
    cell = np.repeat(start - offset, run) + np.arange(run.sum())
    np.maximum.at(flat, cell, np.repeat(heights[k], run))
