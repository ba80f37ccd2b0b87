"""The tripod gait: what one HLC step asks of the six legs (SPEC §2, paper §III).

One step is planned as a list of waypoints, all legs at once:
- the swing feet follow a rectangle in the world frame: straight up by ``swing_lift`` from where
  they stand, straight across at that height to above the foothold, straight down onto it;
- the body travels, uniformly over the waypoints, from its pose at the start of the step to the
  planar pose (x, y, yaw) that best fits the nominal stance pattern to the six footholds after the
  step (2-D least-squares rigid fit), at the nominal hip height, level;
- the stance feet stay where they are in the world, so in BCS they move opposite to the body.

Everything is batched over N worlds; poses are ``(N, 3)`` positions with ``(N, 3, 3)`` rotations.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GaitConfig:
    """The hand-designed part of the controller."""

    hip_height: float = 0.96  # nominal hip-plane height above the ground [m] (json reference stance)
    swing_lift: float = 0.14  # height of the swing rectangle [m]; clears obstacles up to ~0.10 m
    lift_waypoints: int = 1  # waypoints on the way up (the path between ticks is clash-tested)
    across_waypoints: int = 5  # waypoints across
    down_waypoints: int = 1  # waypoints on the way down
    stability_margin: float = 0.04  # the COM must stay this far inside the stance triangle [m]
    min_foot_distance: float = 0.15  # footholds closer than this are a dangerous state [m]

    @property
    def waypoints(self) -> int:
        return self.lift_waypoints + self.across_waypoints + self.down_waypoints


def rotate2(xy: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Planar vectors ``(..., 2)`` turned by ``angle`` [rad] (broadcast against ``xy[..., 0]``)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def transform(rot: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``rot @ p + t`` for points ``(..., P, 3)``, rotations ``(..., 3, 3)``, translations ``(..., 3)``."""
    return np.matmul(pts, np.swapaxes(rot, -1, -2)) + t[..., None, :]


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from ``(..., 3)`` roll, pitch, yaw."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def matrix_to_rpy(rot: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`: ``(..., 3)`` roll, pitch, yaw."""
    roll = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    pitch = np.arcsin(np.clip(-rot[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    return np.stack([roll, pitch, yaw], -1)


def fit_planar(pattern: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-D least-squares rigid fit carrying ``pattern`` ``(P, 2)`` onto ``points`` ``(N, P, 2)``.

    Returns translation ``(N, 2)`` and yaw ``(N,)``.
    """
    cp = pattern.mean(0)
    cq = points.mean(1)
    a = pattern - cp
    b = points - cq[:, None]
    sxx = np.einsum("p,np->n", a[:, 0], b[..., 0]) + np.einsum("p,np->n", a[:, 1], b[..., 1])
    sxy = np.einsum("p,np->n", a[:, 0], b[..., 1]) - np.einsum("p,np->n", a[:, 1], b[..., 0])
    yaw = np.arctan2(sxy, sxx)
    c, s = np.cos(yaw), np.sin(yaw)
    t = cq - np.stack([c * cp[0] - s * cp[1], s * cp[0] + c * cp[1]], -1)
    return t, yaw


def fit_rigid(body_pts: np.ndarray, world_pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3-D least-squares rigid fit (Kabsch) with ``world ≈ R @ body + t``.

    ``body_pts``, ``world_pts``: ``(N, P, 3)``. Returns ``t (N, 3)``, ``R (N, 3, 3)`` and the largest
    residual distance ``(N,)`` [m] — the foot slip.
    """
    cb = body_pts.mean(1)
    cw = world_pts.mean(1)
    h = np.matmul(np.swapaxes(body_pts - cb[:, None], 1, 2), world_pts - cw[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.matmul(u, vt)))
    u[:, :, 2] *= d[:, None]
    rot = np.swapaxes(np.matmul(u, vt), 1, 2)
    t = cw - np.matmul(rot, cb[..., None])[..., 0]
    fitted = transform(rot, t, body_pts)
    residual = np.linalg.norm(fitted - world_pts, axis=-1).max(1)
    return t, rot, residual


@functools.cache
def _swing_fractions(lift: int, across: int, down: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How far each of the swing's lift, across and down waypoints has gone along its side."""
    out = (np.linspace(0.0, 1.0, lift + 1)[1:], np.linspace(0.0, 1.0, across + 1)[1:],
           np.linspace(1.0, 0.0, down + 1)[1:])  # fmt: skip
    for a in out:
        a.flags.writeable = False
    return out


def swing_path(start: np.ndarray, end: np.ndarray, cfg: GaitConfig) -> np.ndarray:
    """Waypoints ``(N, K, L, 3)`` of the rectangular swing path from ground points ``start`` to
    ``end`` ``(N, L, 3)`` (world frame, z = ground)."""
    up, across, down = _swing_fractions(cfg.lift_waypoints, cfg.across_waypoints, cfg.down_waypoints)
    lift = np.array([0.0, 0.0, cfg.swing_lift])
    top0, top1 = start + lift, end + lift
    legs_up = start[:, None] + up[None, :, None, None] * lift
    legs_across = top0[:, None] + across[None, :, None, None] * (top1 - top0)[:, None]
    legs_down = end[:, None] + down[None, :, None, None] * lift
    return np.concatenate([legs_up, legs_across, legs_down], axis=1)


def body_path(
    p0: np.ndarray, rpy0: np.ndarray, p1: np.ndarray, rpy1: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Planned body poses at the ``k`` waypoints, uniformly from pose 0 to pose 1 (both ``(N, 3)``
    positions and roll-pitch-yaw). Returns positions ``(N, K, 3)`` and rotations ``(N, K, 3, 3)``."""
    s = np.arange(1, k + 1) / k
    d_rpy = rpy1 - rpy0
    d_rpy[:, 2] = (d_rpy[:, 2] + np.pi) % (2 * np.pi) - np.pi
    pos = p0[:, None] + s[None, :, None] * (p1 - p0)[:, None]
    rpy = rpy0[:, None] + s[None, :, None] * d_rpy[:, None]
    return pos, rpy_to_matrix(rpy)


def stability_margin(com_xy: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Signed distance ``(...)`` from the COM's ground projection ``(..., 2)`` to the edges of the
    stance triangle ``(..., 3, 2)`` (the leading dimensions broadcast): positive inside [m]."""
    # With x and y apart, (..., 3) each: the same arithmetic (the edge lengths summed as
    # np.linalg.norm sums them), cheaper than on (..., 3, 2) arrays.
    x, y = tri[..., 0], tri[..., 1]
    ex, ey = x[..., [1, 2, 0]] - x, y[..., [1, 2, 0]] - y  # each corner to the next one
    # Orientation of the triangle, so that 'inside' is positive whichever way it winds.
    area2 = ex[..., 0] * ey[..., 1] - ey[..., 0] * ex[..., 1]
    rx, ry = com_xy[..., 0, None] - x, com_xy[..., 1, None] - y
    cross = ex * ry - ey * rx
    dist = cross / np.maximum(np.sqrt(ex * ex + ey * ey), 1e-12)
    return (dist * np.sign(area2)[..., None]).min(-1)


def segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Whether 2-D segments p1-p2 and q1-q2 ``(..., 2)`` properly intersect."""

    def orient(a: np.ndarray, ab: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Which side of the line from ``a`` along ``ab`` (= b - a) the point ``c`` lies on (the sign)."""
        ac = c - a
        return ab[..., 0] * ac[..., 1] - ab[..., 1] * ac[..., 0]

    p, q = p2 - p1, q2 - q1
    d1, d2 = orient(q1, q, p1), orient(q1, q, p2)
    d3, d4 = orient(p1, p, q1), orient(p1, p, q2)
    return (d1 * d2 < 0) & (d3 * d4 < 0)
