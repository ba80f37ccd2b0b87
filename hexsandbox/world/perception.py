"""Perception as a robot has it: the height map seen from an estimated pose, noisy and occluded.

The exact observation (``hexsandbox.world.heightmap.height_map``) is the terrain round the body's
true pose. A real robot builds it from a depth camera on its body, placed by a pose estimate that
drifts between corrections (paper §VI: a RealSense camera and SLAM over a prior terrain). Three
parts, each switched by :class:`PerceptionConfig`:

- **pose drift**: the map (and the target, which the robot knows in the world frame) is placed by
  an estimate ``true pose + error``; the error is a random walk in (x, y, yaw), one increment per HLC
  step, set back to zero every ``correction_steps`` steps (a SLAM correction against the prior map);
- **height noise**: each obstacle cell's height gets Gaussian noise whose sd grows with the square
  of the range from the camera (stereo depth error), floored at 0; bare ground stays 0, as a depth
  pipeline's ground-plane fit, averaged over thousands of points, is far more precise than one cell;
- **occlusion**: cells the camera cannot see, outside its horizontal field of view or behind a
  taller cell along the ray from the camera to the cell's top (2.5-D ray casting on the same grid),
  read ``unknown_height``;
- **memory** (``memory``, on by default): what the camera saw earlier in the episode stays known, as
  a robot's elevation map keeps it (Fankhauser et al., "Robot-centric elevation mapping with
  uncertainty estimates", CLAWAR 2014; "Probabilistic terrain mapping for mobile robots with
  uncertain localization", RA-L 2018): a raster of the places seen (:class:`SeenMemory`, 0.1 m
  cells in the world frame, placed by the pose estimate), and a cell of the height map is known if
  its place was seen, now or before. Its height is read from the terrain round the estimated pose,
  so a remembered place drifts with the estimate, as a robot-centric map does. Without memory a
  front-facing camera never sees the ground under the feet (a front foot is about 69° off its
  axis): every foothold check reads unknown cells.

The occlusion is cast in the estimated frame on the true heights, before the noise: the drift
moves the map, not what the camera's optics can see. Everything is deterministic in the episode's
seed and the step count (:func:`step_seed`), so an observation is a pure function of the state.
The world's own checks never see any of this: only the observation changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from hexsandbox.core.obs import COARSE_CELLS, COARSE_RES, FINE_CELLS, FINE_RES, FINE_SIZE
from hexsandbox.world.gait import rotate2
from hexsandbox.world.heightmap import cell_centers, height_map, split
from hexsandbox.world.obstacles import Obstacles

PERCEPTIONS = ("exact", "noisy")  # what the envs' and ``hexsandbox eval``'s perception option takes
_DRIFT, _NOISE = 1, 2  # stream tags of the per-step generators (step_seed)


@dataclass(frozen=True)
class PerceptionConfig:
    """The noisy perception's parameters. Defaults of the order of published figures:

    - Intel RealSense D400 series datasheet (rev. 2019+): depth RMS error below 2 % of the range at
      2 m; Intel's "Tuning depth cameras for best performance" white paper gives the stereo RMS error
      as ``range² × subpixel / (focal × baseline)``, growing with the range squared. Hence the sd
      ``depth_sd_2m × (r / 2 m)²`` with 2 % of 2 m. D435 depth field of view 87° × 58°.
    - Visual SLAM drift of the order of 1 % of the distance travelled (ORB-SLAM2, Mur-Artal &
      Tardós 2017, KITTI stereo: a translation error of the order of 1 %). At about 0.2 m per HLC
      step (``ACTION_SCALE`` allows 0.27 m) and a correction every 25 steps (5 m), 1 % of 5 m is
      0.05 m, a random walk's sd after 25 steps: 0.05 / sqrt(25) = 0.01 m per step. The yaw's 0.2°
      per step (1° at a correction) is our choice, far above ORB-SLAM2's KITTI rotation error (under
      0.01° per metre), as a walking body's shaking makes yaw the weak axis of a robot's estimate.
    """

    pose_sd_xy: float = 0.01  # sd of the pose error's increment per HLC step, each of x, y [m]
    pose_sd_yaw: float = float(np.radians(0.2))  # sd of the yaw error's increment per HLC step [rad]
    correction_steps: int = 25  # the pose error is set back to zero every this many HLC steps
    depth_sd_2m: float = 0.04  # sd of a cell's height at 2 m from the camera (2 % of 2 m) [m]
    camera_x: float = 0.25  # the camera's place on the body's front, along BCS x [m]
    camera_height: float = 1.0  # the camera above the ground (the hip plane is at 0.96 m) [m]
    hfov: float = float(np.radians(87.0))  # the camera's horizontal field of view (D435 depth) [rad]
    occlusion: bool = True  # hide the cells behind taller ones along the camera's rays
    # What an unseen cell reads [m]: 0, bare ground. A tall value would wall the robot in on every
    # side its camera does not face; the tallest low obstacle (0.10 m) marks every unseen cell as an
    # obstacle to the foothold checks, which leaves no foothold beside or behind the body (the shipped
    # policy then does not move at all).
    unknown_height: float = 0.0
    memory: bool = True  # cells seen earlier in the episode stay known (module docstring)


def perception_config(perception: str | PerceptionConfig | None) -> PerceptionConfig | None:
    """The config the envs' ``perception`` option means: ``"exact"`` or None, none (the true map);
    ``"noisy"``, the defaults; a ``PerceptionConfig``, that one."""
    if perception is None or isinstance(perception, PerceptionConfig):
        return perception
    if perception not in PERCEPTIONS:
        raise ValueError(f"perception must be one of {PERCEPTIONS} or a PerceptionConfig, got {perception!r}")
    return PerceptionConfig() if perception == "noisy" else None


def step_seed(seed: tuple[int, ...], stream: int, step: int) -> np.random.Generator:
    """The generator of one world's ``stream`` at HLC step ``step``, from its episode's ``seed``."""
    return np.random.default_rng([*seed, 7919, stream, step])


def drift(
    cfg: PerceptionConfig, error: np.ndarray, steps: np.ndarray, seeds: list[tuple[int, ...]]
) -> np.ndarray:
    """The pose errors ``(N, 3)`` (x, y [m], yaw [rad]) after the HLC step that brought world ``n``
    to ``steps[n]`` steps: zero at a correction (``steps % correction_steps == 0``), else ``error``
    plus one increment of the random walk."""
    out = np.zeros_like(error)
    sd = np.array([cfg.pose_sd_xy, cfg.pose_sd_xy, cfg.pose_sd_yaw])
    for n, (seed, k) in enumerate(zip(seeds, steps, strict=True)):
        if k % cfg.correction_steps:
            out[n] = error[n] + sd * step_seed(seed, _DRIFT, int(k)).standard_normal(3)
    return out


def perceive(
    cfg: PerceptionConfig, obstacles: Obstacles, xy: np.ndarray, yaw: np.ndarray, steps: np.ndarray,
    seeds: list[tuple[int, ...]], memory: SeenMemory | None = None, idx: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Height maps ``(N, 1744)`` float32 as the camera sees them from the (estimated) poses ``xy``
    ``(N, 2)`` [m], ``yaw`` ``(N,)`` [rad]: unknown cells ``unknown_height``, the known obstacle
    cells noisy (module docstring); the noise of world ``n`` drawn from its seed and step. With
    ``memory`` (``cfg.memory``), the places seen now are added to worlds ``idx`` of it (default all)
    and a cell is known if its place was ever seen; else only the cells seen now are."""
    hm = height_map(obstacles, xy, yaw)
    seen = known_cells(cfg, hm, xy, yaw, memory, idx)
    rngs = [step_seed(s, _NOISE, int(k)) for s, k in zip(seeds, steps, strict=True)]
    noise = np.stack([rng.standard_normal(hm.shape[1]) for rng in rngs])
    noisy = np.where(hm > 0, np.maximum(hm + noise * _depth_sd(cfg), 0.0), 0.0)
    return np.where(seen, noisy, cfg.unknown_height).astype(np.float32)


def known_cells(
    cfg: PerceptionConfig, hm: np.ndarray, xy: np.ndarray, yaw: np.ndarray, memory: SeenMemory | None,
    idx: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """``(N, 1744)`` bool: the cells of the exact height maps ``hm`` round the estimated poses ``xy``,
    ``yaw`` that the robot knows: seen now, or (with ``memory`` and ``cfg.memory``) seen before in
    worlds ``idx`` of the memory, to which the places seen now are added first."""
    seen = seen_cells(cfg, hm)
    if memory is None or not cfg.memory:
        return seen
    idx = np.arange(len(hm)) if idx is None else np.asarray(idx)
    return memory.see(idx, xy, yaw, seen)


class SeenMemory:
    """The places each of ``n`` worlds' cameras has seen this episode: a boolean raster per world in
    the world frame (as the pose estimate places it), :data:`MEMORY_RES` cells over a square of side
    :data:`MEMORY_SIDE` centred on the episode's start; places outside it are never remembered.

    A fine cell (0.05 m) marks the raster cell under its centre; a coarse cell (0.4 m) the raster
    cells under a 5 x 5 grid of points across it, its centre among them. A cell of the height map
    is recalled by the raster cell under its centre. The raster's cells are twice the fine cells,
    so that a rotated fine grid leaves no raster cell unmarked between its centres."""

    def __init__(self, n: int) -> None:
        side = round(MEMORY_SIDE / MEMORY_RES)
        self.grid = np.zeros((n, side, side), dtype=bool)
        self.origin = np.zeros((n, 2))  # each raster's lower corner, world frame [m]

    def reset(self, idx: np.ndarray, start_xy: np.ndarray) -> None:
        """Forget worlds ``idx``; their rasters centred on ``start_xy`` ``(len(idx), 2)`` [m]."""
        self.grid[idx] = False
        self.origin[idx] = np.asarray(start_xy, dtype=np.float64) - MEMORY_SIDE / 2

    def _cells(self, idx: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, ...]:
        """Raster indices of points ``world (K, P, 2)`` of worlds ``idx (K,)``, and which lie inside."""
        ij = np.floor((world - self.origin[idx][:, None]) / MEMORY_RES).astype(np.int64)
        side = self.grid.shape[1]
        inside = ((ij >= 0) & (ij < side)).all(-1)
        ij = np.clip(ij, 0, side - 1)
        return np.broadcast_to(np.asarray(idx)[:, None], inside.shape), ij[..., 0], ij[..., 1], inside

    def see(self, idx: np.ndarray, xy: np.ndarray, yaw: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """Add to worlds ``idx`` the places of the cells ``seen (K, 1744)`` of height maps round poses
        ``xy``, ``yaw``; then ``(K, 1744)`` bool: the cells of those maps whose places the worlds have
        seen, now or before (each by its centre, one of the points it marks)."""
        fine, coarse, centres = _memory_points()
        world = _to_world(np.concatenate([fine, coarse.reshape(-1, 2)]), xy, yaw)
        coarse_seen = np.repeat(seen[:, FINE_SIZE:], coarse.shape[1], axis=1)  # each of its points
        hit = np.concatenate([seen[:, :FINE_SIZE], coarse_seen], 1)
        w, i, j, inside = self._cells(idx, world)
        keep = hit & inside
        self.grid[w[keep], i[keep], j[keep]] = True
        return self.grid[w[:, centres], i[:, centres], j[:, centres]] & inside[:, centres]


MEMORY_RES = 0.1  # the memory raster's cell [m]
MEMORY_SIDE = 80.0  # the memory raster's side, centred on the episode's start [m]


def _to_world(points: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Body-frame points ``(P, 2)`` placed by poses ``xy (K, 2)``, ``yaw (K,)``: ``(K, P, 2)``."""
    return xy[:, None] + rotate2(points[None], yaw[:, None])


@lru_cache(maxsize=1)
def _memory_points() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The body-frame points a seen cell marks: each fine centre ``(1600, 2)``, and a 5 x 5 grid
    across each coarse cell ``(144, 25, 2)``, its centre and points 0.08 m apart (closer than the
    raster's cells, so that every raster cell under it is marked); and ``(1744,)`` the index, among
    them all (fine, then coarse flattened), of each cell's centre, the point it is recalled by."""
    fine, coarse = cell_centers()
    k = np.linspace(-0.4, 0.4, 5)  # its centre among them, 0.08 m apart
    sub = np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2) * COARSE_RES
    middle = int(np.flatnonzero((sub == 0.0).all(-1))[0])
    coarse_centres = FINE_SIZE + np.arange(COARSE_CELLS**2) * len(sub) + middle
    centres = np.concatenate([np.arange(FINE_SIZE), coarse_centres])
    return fine.reshape(-1, 2), coarse.reshape(-1, 1, 2) + sub[None], centres


def seen_cells(cfg: PerceptionConfig, hm: np.ndarray) -> np.ndarray:
    """``(N, 1744)`` bool: the cells of the exact height maps ``hm`` ``(N, 1744)``, taken round the
    estimated poses, that the camera sees; the others are what :func:`perceive` reads as
    ``unknown_height`` (public so that a viewer can mark them)."""
    fine, coarse = split(hm)
    return np.concatenate(
        [_visible(cfg, fine, FINE_CELLS, FINE_RES), _visible(cfg, coarse, COARSE_CELLS, COARSE_RES)], axis=1
    )


@lru_cache(maxsize=8)
def _depth_sd(cfg: PerceptionConfig) -> np.ndarray:
    """``(1744,)`` [m]: each cell's height sd, from its centre's range to the camera."""
    out = []
    for c in cell_centers():
        r2 = (c[..., 0] - cfg.camera_x) ** 2 + c[..., 1] ** 2 + cfg.camera_height**2
        out.append((cfg.depth_sd_2m * r2 / 4.0).reshape(-1))
    return np.concatenate(out)


def _visible(cfg: PerceptionConfig, grid: np.ndarray, cells: int, res: float) -> np.ndarray:
    """``(N, cells * cells)`` bool, flat: the cells of one grid ``grid (N, cells, cells)`` [m] the camera
    sees: inside its field of view, and no other cell along the ray to the cell's top above the ray."""
    in_fov, ray_cells, ray_t, own = _rays(cfg, cells, res)
    n = len(grid)
    if not cfg.occlusion:
        return np.broadcast_to(in_fov, (n, len(in_fov)))
    flat = grid.reshape(n, -1)
    top = flat[:, :, None]  # (N, C, 1) the target cells' tops
    ray_z = cfg.camera_height + ray_t * (top - cfg.camera_height)  # (N, C, K) the ray's height
    above = (flat[:, ray_cells] > ray_z + 1e-6) & ~own  # (N, C, K)
    return in_fov & ~above.any(-1)


@lru_cache(maxsize=8)
def _rays(cfg: PerceptionConfig, cells: int, res: float) -> tuple[np.ndarray, ...]:
    """A grid's rays from the camera to each cell centre, sampled every half cell: whether the
    cell is inside the field of view ``(C,)``, the cell of each sample ``(C, K)`` (flat index), the
    samples' fraction of the way ``(K,)`` -> broadcast ``(C, K)``, and whether a sample lies in the
    ray's own target cell ``(C, K)`` (it does not occlude itself)."""
    centers = (cell_centers()[0] if cells == FINE_CELLS else cell_centers()[1]).reshape(-1, 2)
    d = centers - np.array([cfg.camera_x, 0.0])
    in_fov = np.abs(np.arctan2(d[:, 1], d[:, 0])) <= cfg.hfov / 2
    k = int(np.ceil(np.hypot(*(np.abs(d).max(0))) / (res / 2))) + 1
    t = (np.arange(k) + 0.5) / k
    pts = np.array([cfg.camera_x, 0.0]) + t[None, :, None] * d[:, None, :]  # (C, K, 2)
    ij = np.clip(np.floor((pts + cells * res / 2) / res).astype(np.int64), 0, cells - 1)
    ray_cells = ij[..., 0] * cells + ij[..., 1]
    own = ray_cells == np.arange(len(centers))[:, None]
    return in_fov, ray_cells, np.broadcast_to(t, ray_cells.shape), own
