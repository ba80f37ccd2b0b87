"""The height map against an independent brute-force sampler, its layout and orientation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexsandbox.core.maps import Cylinder, Wall, clearance, random_map
from hexsandbox.world.heightmap import (
    COARSE_CELLS,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    HEIGHT_MAP_SIZE,
    cell_centers,
    height_map,
    split,
)
from hexsandbox.world.obstacles import Obstacles

SUB = 9  # samples per cell side, the cell's edges included


def _inside(o: Cylinder | Wall, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Whether world points lie in the obstacle's closed footprint."""
    if isinstance(o, Cylinder):
        return (x - o.x) ** 2 + (y - o.y) ** 2 <= o.radius**2
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    along = c * (x - o.x) + s * (y - o.y)
    across = -s * (x - o.x) + c * (y - o.y)
    return (np.abs(along) <= o.length / 2) & (np.abs(across) <= o.thickness / 2)


def _samples(i: int, j: int, cells: int, res: float, pose: tuple) -> tuple[np.ndarray, np.ndarray]:
    """World x, y ``(SUB, SUB)`` of the sample points of cell [i, j] of a body at ``pose`` (x, y, yaw)."""
    frac = np.linspace(0.0, 1.0, SUB)
    # Body x runs with i (rear -> front), body y with j (right -> left).
    bx, by = np.meshgrid(-cells * res / 2 + res * (i + frac), -cells * res / 2 + res * (j + frac))
    px, py, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return px + c * bx - s * by, py + s * bx + c * by


def _brute_grid(obstacles: list, pose: tuple, cells: int, res: float) -> np.ndarray:
    """``(cells, cells)`` heights sampled at SUB x SUB points per cell, obstacle by obstacle."""
    out = np.zeros((cells, cells))
    for i in range(cells):
        for j in range(cells):
            wx, wy = _samples(i, j, cells, res, pose)
            for o in obstacles:
                if o.height > out[i, j] and _inside(o, wx, wy).any():
                    out[i, j] = o.height
    return out


def test_height_map_against_brute_force() -> None:
    rng = np.random.default_rng(0)
    maps = [random_map(seed, density=0.3, size=7.0) for seed in range(3)]
    poses = [(rng.uniform(-2, 2), rng.uniform(-2, 2), yaw) for yaw in (0.0, 0.7, -2.3)]
    worlds = [(m, p) for m in maps for p in poses]
    obs = Obstacles.from_maps([m for m, _ in worlds])
    xy = np.array([p[:2] for _, p in worlds])
    yaw = np.array([p[2] for _, p in worlds])
    fine, coarse = split(height_map(obs, xy, yaw))
    equal = total = 0
    for k, (m, pose) in enumerate(worlds):
        near = [o for o in m.obstacles if math.hypot(o.x - pose[0], o.y - pose[1]) < 6.0]
        for ours, cells, res in ((fine[k], FINE_CELLS, FINE_RES), (coarse[k], COARSE_CELLS, COARSE_RES)):
            brute = _brute_grid(near, pose, cells, res).astype(np.float32)
            assert (ours >= brute).all(), f"world {k}: a cell lost an obstacle"
            equal += int((ours == brute).sum())
            total += ours.size
            # Where ours is higher, an obstacle of that height must pass between the samples: every
            # point of the cell lies within spacing / sqrt(2) of one of them.
            for i, j in zip(*np.nonzero(ours > brute), strict=True):
                same = [o for o in near if np.float32(o.height) == ours[i, j]]
                gap = clearance(same, *_samples(i, j, cells, res, pose)).min()
                assert gap <= res / (SUB - 1) / math.sqrt(2) + 1e-9, f"world {k}: cell {i, j} is too high"
        assert (fine[k] > 0).any() or (coarse[k] > 0).any()
    assert equal >= 0.97 * total
    assert (fine > 0).mean() > 0.02  # the poses do see obstacles


def test_thin_wall_shows_in_the_coarse_grid() -> None:
    # A 2 cm wall inside coarse cell [9, 3] of a body at (1, -2) turned by 0.4 rad, off the fine grid.
    px, py, yaw = 1.0, -2.0, 0.4
    centre = np.array([-2.4 + 0.4 * 9.37, -2.4 + 0.4 * 3.55])  # in BCS
    c, s = math.cos(yaw), math.sin(yaw)
    world = (px + c * centre[0] - s * centre[1], py + s * centre[0] + c * centre[1])
    wall = Wall(*world, yaw=1.1, length=0.15, thickness=0.02, height=0.07)
    hm = height_map(Obstacles.from_maps([[wall]]), np.array([[px, py]]), np.array([yaw]))
    fine, coarse = split(hm[0])
    assert coarse[9, 3] == np.float32(0.07)
    assert (fine == 0).all()
    assert (coarse > 0).sum() == 1


def test_orientation_and_layout() -> None:
    # A body facing +y (yaw 90 deg): an obstacle straight ahead, at +y in the world, is at +i.
    cyl = Cylinder(2.0, 3.5, radius=0.09, height=0.3)
    hm = height_map(Obstacles.from_maps([[cyl]]), np.array([[2.0, 3.0]]), np.array([math.pi / 2]))
    fine, coarse = split(hm)
    assert hm.shape == (1, HEIGHT_MAP_SIZE) and hm.dtype == np.float32
    rows, cols = np.nonzero(fine[0])
    assert set(rows) == {28, 29, 30, 31} and set(cols) == {18, 19, 20, 21}
    assert fine[0, 30, 19] == np.float32(0.3) and fine[0, 9, 19] == 0
    assert set(zip(*np.nonzero(coarse[0]), strict=True)) == {(7, 5), (7, 6)}
    # ... and one on the body's left (+y in BCS, -x in the world) is at +j.
    left = Cylinder(1.5, 3.0, radius=0.09, height=0.3)
    hm = height_map(Obstacles.from_maps([[left]]), np.array([[2.0, 3.0]]), np.array([math.pi / 2]))
    fine, _ = split(hm)
    assert fine[0, 19, 30] == np.float32(0.3) and fine[0, 19, 9] == 0
    f, c = cell_centers()
    assert f.shape == (40, 40, 2) and c.shape == (12, 12, 2)
    np.testing.assert_allclose(f[0, 0], [-0.975, -0.975])
    np.testing.assert_allclose(f[39, 0], [0.975, -0.975])
    np.testing.assert_allclose(c[2, 11], [-2.4 + 0.4 * 2.5, 2.2])


def test_overlaps_keep_the_tallest_and_empty_is_ground() -> None:
    low = Cylinder(0.5, 0.0, radius=0.3, height=0.1)
    tall = Wall(0.5, 0.0, yaw=0.0, length=0.1, thickness=0.1, height=0.8)
    worlds = [[low, tall], [tall, low], []]
    hm = height_map(Obstacles.from_maps(worlds), np.zeros((3, 2)), np.zeros(3))
    fine, _ = split(hm)
    assert fine[0, 30, 20] == np.float32(0.8) and fine[0, 25, 20] == np.float32(0.1)
    np.testing.assert_array_equal(hm[0], hm[1])
    assert (hm[2] == 0).all()


def test_bad_input_is_refused() -> None:
    obs = Obstacles.empty(2)
    with pytest.raises(ValueError, match="xy"):
        height_map(obs, np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="1744"):
        split(np.zeros((2, 100)))
