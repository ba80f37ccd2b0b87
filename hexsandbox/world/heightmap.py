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

Method: obstacles are culled with ``Obstacles.near`` and moved into BCS. For each obstacle and grid
row ``i`` the cells it overlaps form one run of ``j`` (both shapes are convex), found in closed form:
a circle against a square by the clamped distance, an oriented rectangle against a square by the
separating-axis test on its four axes, each axis giving an interval of the cell centre's y. The runs
are painted at once by broadcasting ``(N, M, rows, 1)`` against ``(cols,)``.
"""

from __future__ import annotations

import numpy as np

from hexsandbox.world.obstacles import WALL, Obstacles

FINE_CELLS = 40  # cells per side of the internal grid
FINE_RES = 0.05  # internal cell size [m]
COARSE_CELLS = 12  # cells per side of the external grid
COARSE_RES = 0.4  # external cell size [m]
FINE_SIZE = FINE_CELLS * FINE_CELLS  # 1600 values
COARSE_SIZE = COARSE_CELLS * COARSE_CELLS  # 144 values
HEIGHT_MAP_SIZE = FINE_SIZE + COARSE_SIZE  # 1744 values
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
    out = np.empty((obs.n, HEIGHT_MAP_SIZE), dtype=np.float32)
    # Every point of a square of half side h lies within h * sqrt(2) of its centre.
    coarse = obs.near(xy, COARSE_CELLS * COARSE_RES / 2 * np.sqrt(2) + 1e-6)
    fine = coarse.near(xy, FINE_CELLS * FINE_RES / 2 * np.sqrt(2) + 1e-6)
    out[:, :FINE_SIZE] = _raster(fine, xy, yaw, FINE_CELLS, FINE_RES).reshape(obs.n, -1)
    out[:, FINE_SIZE:] = _raster(coarse, xy, yaw, COARSE_CELLS, COARSE_RES).reshape(obs.n, -1)
    return out


def _centers(cells: int, res: float) -> np.ndarray:
    """Cell centre coordinates along one side ``(cells,)`` [m], the grid centred on 0."""
    return -cells * res / 2 + res * (np.arange(cells) + 0.5)


def _raster(obs: Obstacles, xy: np.ndarray, yaw: np.ndarray, cells: int, res: float) -> np.ndarray:
    """One grid ``(N, cells, cells)`` float32: per cell the tallest footprint overlapping it."""
    # Obstacles in BCS, each field (N, M, 1) to broadcast against the rows (cells,).
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    rx, ry = obs.center[..., 0] - xy[:, None, 0], obs.center[..., 1] - xy[:, None, 1]
    cx, cy = (c * rx + s * ry)[..., None], (c * ry - s * rx)[..., None]
    ux = (obs.axis[..., 0] * c + obs.axis[..., 1] * s)[..., None]
    uy = (obs.axis[..., 1] * c - obs.axis[..., 0] * s)[..., None]
    a, b = obs.core[..., 0, None], obs.core[..., 1, None]
    rho = obs.rounding[..., None]
    g = _centers(cells, res)  # row centres x_i = column centres y_j
    h = res / 2 + _TOL  # half side of a cell's square

    # Cylinders: the clamped x gap leaves a y half-width of sqrt(rho² - gap²) beyond the square.
    gap = np.maximum(np.abs(cx - g) - h, 0.0)  # (N, M, cells)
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

    is_wall = (obs.kind == WALL)[..., None]
    ok = obs.valid[..., None] & np.where(is_wall, wall_ok, cyl_ok)
    lo = np.where(is_wall, wall_lo, cyl_lo)
    hi = np.where(is_wall, wall_hi, cyl_hi)
    # Columns j whose centre g0 + res j lies in [lo, hi]; rows that miss get an empty run.
    g0 = g[0]
    j_lo = np.where(ok, np.ceil(np.clip((lo - g0) / res, -1, cells)), cells).astype(np.int16)
    j_hi = np.where(ok, np.floor(np.clip((hi - g0) / res, -1, cells)), -1).astype(np.int16)

    # Paint the runs: rank the obstacles by height so that one max over M of small ints picks the tallest.
    order = np.argsort(obs.height, axis=1)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(1, obs.slots + 1), 1)
    dtype = np.uint8 if obs.slots < 256 else np.uint16
    rank = rank.astype(dtype)[..., None, None]
    col = np.arange(cells, dtype=np.int16)
    cover = (col >= j_lo[..., None]) & (col <= j_hi[..., None])  # (N, M, cells, cells)
    level = (cover * rank).max(1)  # (N, cells, cells): 0 ground, k the k-th lowest obstacle
    heights = np.concatenate([np.zeros((obs.n, 1)), np.take_along_axis(obs.height, order, 1)], 1)
    return np.take_along_axis(heights.astype(np.float32), level.reshape(obs.n, -1), 1).reshape(level.shape)
