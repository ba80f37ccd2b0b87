"""Exact clash tests against the obstacle solids (SPEC §2: "clash geometry is exact against the
obstacle shapes, not against the sampled height map").

A cylinder is the solid vertical cylinder from z = 0 to its height; a wall is the solid oriented box
from z = 0 to its height. Every footprint is a rounded rectangle (``obstacles.py``): a core
rectangle, half extents ``core`` in the obstacle's frame (``axis``), grown by ``rounding``. So the
distance from anything to a footprint is its distance to the core rectangle minus the rounding, one
formula for cylinders and walls alike.

Segments against solids (:func:`segment_hits`): a robot part is a capsule, the segment a -> b
thickened by ``radius``. Per obstacle the segment is clipped to its part with z <= height + radius,
and the capsule touches the obstacle when the ground projection of that part comes within
``radius`` of the footprint. This is exact for the segment itself and conservative only above the
top edge, where the capsule is treated as reaching a full ``radius`` sideways at every height up to
``radius`` above the top instead of rounding off: at radius / sqrt(2) above the top it reaches
radius * (1 - 1 / sqrt(2)) further sideways than the true capsule, and a segment passing diagonally
over the edge is reported touching while its true clearance is up to radius * (sqrt(2) - 1). Robot
parts are a few cm thick, so this errs by millimetres, on the safe side. Segments are taken to be
above the ground (the robot never goes below z = 0).

2-D segment to rectangle distance, in the rectangle's frame: 0 when they intersect (separating-axis
test on the rectangle's two axes and the segment's normal); otherwise the closest pair involves a
vertex, so it is the smallest of the endpoints' distances to the rectangle and the distance from the
segment to the one rectangle corner that lies furthest towards the segment's line (the only corner
that can be closest to an interior point of the segment). Degenerate segments (a == b) are points.

Every function returns, per query, the ``source`` index of an obstacle hit (its index in the world's
obstacle list, so the same with or without culling by ``Obstacles.near``; the lowest such index
among the slots hit), or -1. Empty slots never hit. Arrays broadcast as ``(N, S, M)``: N worlds,
S queries, M obstacle slots; no Python loops over any of them.
"""

from __future__ import annotations

import numpy as np

from hexsandbox.world.obstacles import Obstacles


def _first(obs: Obstacles, hit: np.ndarray) -> np.ndarray:
    """``source`` index of the first slot hit along the last axis of ``hit`` ``(N, S, M)``, or -1."""
    slot = hit.argmax(-1)  # (N, S): the first True, or 0 when none
    src = np.take_along_axis(obs.source, slot, 1)
    return np.where(hit.any(-1), src, -1)


def _points(xy: np.ndarray, n: int, name: str) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 3 or xy.shape[0] != n or xy.shape[2] != 2:
        raise ValueError(f"{name}: xy must have shape ({n}, P, 2), got {xy.shape}")
    return xy


def segment_hits(obs: Obstacles, a: np.ndarray, b: np.ndarray, radius: float | np.ndarray) -> np.ndarray:
    """For each capsule ``a -> b`` (``(N, S, 3)`` each [m]) of ``radius`` [m] (a float or ``(S,)``),
    the index of an obstacle it touches, or -1: ``(N, S)`` int. Method in the module docstring.

    A cheap bounding test (the segment's bounding disc against the footprint's, its lowest point
    against the top) picks the candidate (segment, obstacle) pairs; only those get the exact test.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] != obs.n or b.shape != a.shape:
        raise ValueError(f"segment_hits: a and b must both have shape ({obs.n}, S, 3), "
                         f"got {a.shape}, {b.shape}")
    n, s = a.shape[:2]
    r = np.asarray(radius, dtype=np.float64)
    if r.ndim > 1 or (r.ndim == 1 and len(r) != s) or (r < 0).any():
        raise ValueError(f"segment_hits: radius must be >= 0, a float or of shape ({s},), "
                         f"got shape {r.shape}")
    r = np.broadcast_to(r, (s,))

    mid = 0.5 * (a[..., :2] + b[..., :2])  # (N, S, 2)
    reach = (0.5 * np.hypot(b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]) + r)[..., None] + obs.bound[:, None]
    dx = mid[..., 0, None] - obs.center[:, None, :, 0]
    dy = mid[..., 1, None] - obs.center[:, None, :, 1]
    top = np.where(obs.valid, obs.height, -np.inf)[:, None]  # (N, 1, M); empty slots never pass
    low = (np.minimum(a[..., 2], b[..., 2]) - r)[..., None]
    ni, si, mi = np.nonzero((dx * dx + dy * dy <= reach * reach) & (low <= top))

    hit = _capsule_touches(a[ni, si], b[ni, si], r[si], obs.center[ni, mi], obs.axis[ni, mi],
                           obs.core[ni, mi], obs.rounding[ni, mi], obs.height[ni, mi])  # fmt: skip
    out = np.full((n, s), -1, dtype=np.int64)
    key = (ni * s + si)[hit]  # sorted, and within one segment by slot: the first of each is the lowest
    first = np.ones(len(key), dtype=bool)
    first[1:] = key[1:] != key[:-1]
    out.flat[key[first]] = obs.source[ni[hit][first], mi[hit][first]]
    return out


def _capsule_touches(
    a: np.ndarray, b: np.ndarray, r: np.ndarray, center: np.ndarray, axis: np.ndarray, core: np.ndarray,
    rounding: np.ndarray, height: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """The exact test for K (segment, obstacle) pairs: segments ``a, b`` ``(K, 3)``, radii ``(K,)``,
    obstacle fields as in ``Obstacles`` (``(K, 2)`` or ``(K,)``). Returns ``(K,)`` bool."""
    # Clip to z <= height + radius: the parameter range [t0, t1] of a -> b below the top.
    top = height + r
    az, bz = a[:, 2], b[:, 2]
    dz = bz - az
    below_a, below_b = az <= top, bz <= top
    tc = np.clip((top - az) / np.where(dz == 0.0, 1.0, dz), 0.0, 1.0)  # dz == 0: below_a == below_b, unused
    t0 = np.where(below_a, 0.0, tc)
    t1 = np.where(below_b, 1.0, tc)

    # The clipped part's ground projection, q0 -> q1 = q0 + e, in the obstacle's frame.
    ux, uy = axis[:, 0], axis[:, 1]
    hx, hy = core[:, 0], core[:, 1]
    rx, ry = a[:, 0] - center[:, 0], a[:, 1] - center[:, 1]
    wx, wy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    dx, dy = wx * ux + wy * uy, wy * ux - wx * uy
    q0x, q0y = rx * ux + ry * uy + t0 * dx, ry * ux - rx * uy + t0 * dy
    span = t1 - t0
    ex, ey = span * dx, span * dy
    q1x, q1y = q0x + ex, q0y + ey

    # Intersection by separating axes: the rectangle's x and y, and the segment's normal (-ey, ex).
    off = ex * q0y - ey * q0x  # normal . q0
    crosses = (
        (np.minimum(q0x, q1x) <= hx) & (np.maximum(q0x, q1x) >= -hx)
        & (np.minimum(q0y, q1y) <= hy) & (np.maximum(q0y, q1y) >= -hy)
        & (np.abs(off) <= np.abs(ey) * hx + np.abs(ex) * hy)
    )  # fmt: skip

    # Otherwise: endpoints to the rectangle, and the corner furthest along sign(off) * normal to the segment.
    d0 = np.maximum(np.abs(q0x) - hx, 0.0) ** 2 + np.maximum(np.abs(q0y) - hy, 0.0) ** 2
    d1 = np.maximum(np.abs(q1x) - hx, 0.0) ** 2 + np.maximum(np.abs(q1y) - hy, 0.0) ** 2
    kx = np.copysign(hx, -off * ey) - q0x  # corner minus q0
    ky = np.copysign(hy, off * ex) - q0y
    ee = ex * ex + ey * ey
    t = np.clip((kx * ex + ky * ey) / np.maximum(ee, 1e-300), 0.0, 1.0)
    dk = (kx - t * ex) ** 2 + (ky - t * ey) ** 2
    dist2 = np.where(crosses, 0.0, np.minimum(np.minimum(d0, d1), dk))
    reach = r + rounding
    return (below_a | below_b) & (dist2 <= reach * reach)


def footprint_hits(obs: Obstacles, xy: np.ndarray, margin: float) -> np.ndarray:
    """For each ground point ``xy`` ``(N, P, 2)`` [m], the index of an obstacle whose footprint is
    within ``margin`` [m] of it (at any height), or -1: ``(N, P)`` int. For feet landing on
    obstacles."""
    xy = _points(xy, obs.n, "footprint_hits")
    return _first(obs, obs.footprint_distance(xy[..., 0], xy[..., 1]) <= margin)


def disc_hits(obs: Obstacles, center: np.ndarray, radius: float, z_bottom: np.ndarray) -> np.ndarray:
    """For each body, a horizontal disc of ``radius`` [m] round ``center`` ``(N, 2)`` [m] whose
    bottom is at ``z_bottom`` ``(N,)`` [m], the index of an obstacle taller than ``z_bottom`` whose
    footprint the disc touches, or -1: ``(N,)`` int."""
    center = np.asarray(center, dtype=np.float64)
    z_bottom = np.asarray(z_bottom, dtype=np.float64)
    if center.shape != (obs.n, 2) or z_bottom.shape != (obs.n,):
        raise ValueError(f"disc_hits: center must have shape ({obs.n}, 2) and z_bottom ({obs.n},), "
                         f"got {center.shape}, {z_bottom.shape}")
    d = obs.footprint_distance(center[:, :1], center[:, 1:])  # (N, 1, M)
    return _first(obs, (d <= radius) & (obs.height > z_bottom[:, None])[:, None])[:, 0]


def clearance(obs: Obstacles, xy: np.ndarray) -> np.ndarray:
    """Distance ``(N, P)`` [m] from ground points ``xy`` ``(N, P, 2)`` [m] to the nearest obstacle
    footprint of their world: 0 inside one, inf in a world without obstacles."""
    xy = _points(xy, obs.n, "clearance")
    return obs.footprint_distance(xy[..., 0], xy[..., 1]).min(-1)
