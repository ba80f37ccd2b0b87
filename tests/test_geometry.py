"""Obstacle arrays and exact clash geometry, against a brute-force sampler and hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexsandbox.core.maps import Cylinder, Map, Pose2, Wall, clearance, random_map
from hexsandbox.world import geometry
from hexsandbox.world.obstacles import Obstacles

# --- brute force: sample the segment densely, 3-D point-to-solid distance in scalar Python ------------


def _point_to_solid(o: Cylinder | Wall, x: float, y: float, z: float) -> float:
    """3-D distance from a point to the solid obstacle (0 inside)."""
    dx, dy = x - o.x, y - o.y
    if isinstance(o, Cylinder):
        horizontal = max(math.hypot(dx, dy) - o.radius, 0.0)
    else:
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        along, across = c * dx + s * dy, -s * dx + c * dy
        horizontal = math.hypot(max(abs(along) - o.length / 2, 0.0), max(abs(across) - o.thickness / 2, 0.0))
    vertical = max(z - o.height, -z, 0.0)
    return math.hypot(horizontal, vertical)


def _brute(o: Cylinder | Wall, a: np.ndarray, b: np.ndarray, samples: int) -> tuple[float, float]:
    """Smallest sampled distance from segment a -> b to the solid, and the z of that sample."""
    best, best_z = math.inf, 0.0
    for k in range(samples + 1):
        t = k / samples
        x, y, z = (float(a[i] + t * (b[i] - a[i])) for i in range(3))
        d = _point_to_solid(o, x, y, z)
        if d < best:
            best, best_z = d, z
    return best, best_z


def _random_obstacle(rng: np.random.Generator) -> Cylinder | Wall:
    x, y = rng.uniform(-0.5, 0.5, 2)
    height = float(rng.uniform(0.05, 1.0))
    if rng.random() < 0.5:
        return Cylinder(x, y, radius=rng.uniform(0.05, 0.4), height=height)
    return Wall(x, y, yaw=rng.uniform(-np.pi, np.pi), length=rng.uniform(0.1, 2.0),
                thickness=rng.uniform(0.02, 0.3), height=height)  # fmt: skip


def test_segment_hits_agrees_with_brute_force() -> None:
    rng = np.random.default_rng(0)
    cases = 400
    obstacles = [_random_obstacle(rng) for _ in range(cases)]
    obs = Obstacles.from_maps([[o] for o in obstacles])  # one obstacle per world
    a = np.concatenate([rng.uniform(-1.0, 1.0, (cases, 1, 2)), rng.uniform(0.0, 0.8, (cases, 1, 1))], -1)
    b = np.concatenate([rng.uniform(-1.0, 1.0, (cases, 1, 2)), rng.uniform(0.0, 0.8, (cases, 1, 1))], -1)
    b[::10] = a[::10]  # some degenerate segments (points)
    radius = np.array([0.0, 0.02, 0.05, 0.1])[rng.integers(0, 4, cases)]
    ours = np.array([geometry.segment_hits(obs.take([k]), a[k:k + 1], b[k:k + 1], radius[k])[0, 0]
                     for k in range(cases)])  # fmt: skip
    samples = 400
    mismatches = 0
    for k, o in enumerate(obstacles):
        d, z = _brute(o, a[k, 0], b[k, 0], samples)
        spacing = np.linalg.norm(b[k, 0] - a[k, 0]) / samples
        if d == 0.0 or d <= radius[k] - 1e-9:  # a sampled point touches: the exact test must see it
            assert ours[k] == 0, f"case {k}: missed a touch at distance {d:.4f} < radius {radius[k]}"
        elif ours[k] == 0:
            # Reported but not sampled: only near the top edge (conservative there) or between samples.
            near_top = z > o.height and d <= radius[k] * math.sqrt(2) + spacing
            assert near_top or d <= radius[k] + spacing, f"case {k}: false hit at distance {d:.4f}"
            mismatches += 1
        else:
            assert ours[k] == -1
    hits = int((ours == 0).sum())
    assert 0.2 * cases < hits < 0.8 * cases  # the cases exercise both answers
    assert mismatches <= 0.03 * cases


def test_segment_hits_batched_equals_one_by_one_and_culling() -> None:
    rng = np.random.default_rng(1)
    maps = [random_map(seed, density=0.3, size=6.0) for seed in range(8)]
    obs = Obstacles.from_maps(maps)
    n, s = obs.n, 40
    a = np.concatenate([rng.uniform(-3, 3, (n, s, 2)), rng.uniform(0, 1.3, (n, s, 1))], -1)
    b = a + rng.uniform(-0.7, 0.7, (n, s, 3))
    b[..., 2] = np.abs(b[..., 2])
    radius = rng.uniform(0.0, 0.08, s)
    hits = geometry.segment_hits(obs, a, b, radius)
    assert hits.shape == (n, s) and (hits >= 0).any() and (hits == -1).any()
    for w, m in enumerate(maps):
        for j in range(s):
            one = (a[w:w + 1, j:j + 1], b[w:w + 1, j:j + 1], radius[j])
            single = [geometry.segment_hits(Obstacles.from_maps([[o]]), *one)[0, 0] for o in m.obstacles]
            expected = next((k for k, h in enumerate(single) if h == 0), -1)
            assert hits[w, j] == expected  # the lowest index of the obstacles touched
    # Culling keeps the original indices: the same answers for segments within 1 m of the cull centre.
    centre = rng.uniform(-2, 2, (n, 2))
    culled = obs.near(centre, 1.2)
    assert culled.slots < obs.slots
    a_near = np.concatenate([centre[:, None] + rng.uniform(-0.5, 0.5, (n, s, 2)), a[..., 2:]], -1)
    b_near = a_near + rng.uniform(-0.2, 0.2, (n, s, 3))
    b_near[..., 2] = np.abs(b_near[..., 2])
    expected = geometry.segment_hits(obs, a_near, b_near, radius)
    assert (expected >= 0).any()
    np.testing.assert_array_equal(geometry.segment_hits(culled, a_near, b_near, radius), expected)


def _hit(o: Cylinder | Wall, a: tuple, b: tuple, radius: float) -> int:
    seg = np.array([[a]], dtype=float), np.array([[b]], dtype=float)
    return int(geometry.segment_hits(Obstacles.from_maps([[o]]), *seg, radius)[0, 0])


def test_hand_cases_cylinder() -> None:
    cyl = Cylinder(0.0, 0.0, radius=0.3, height=1.0)
    r = 0.05
    assert _hit(cyl, (0.3 + r + 1e-3, 0, 0.1), (0.3 + r + 1e-3, 0, 0.9), r) == -1  # vertical, just outside
    assert _hit(cyl, (0.3 + r - 1e-3, 0, 0.1), (0.3 + r - 1e-3, 0, 0.9), r) == 0  # just inside
    low, tall = Cylinder(0.0, 0.0, 0.2, 0.1), Cylinder(0.0, 0.0, 0.2, 0.5)
    assert _hit(low, (-1, 0, 0.2), (1, 0, 0.2), r) == -1  # passes over the low one (0.2 > 0.1 + r)
    assert _hit(tall, (-1, 0, 0.2), (1, 0, 0.2), r) == 0  # and through the tall one
    assert _hit(low, (-1, 0, 0.14), (1, 0, 0.14), r) == 0  # grazes the low one's top
    # A descending segment clipped at the top: only its low end comes near the cylinder.
    assert _hit(low, (0.0, 0.0, 1.0), (0.5, 0.0, 0.0), 0.0) == -1  # reaches z 0.1 at x 0.45, beyond 0.2
    assert _hit(low, (0.0, 0.0, 1.0), (0.2, 0.0, 0.0), 0.0) == 0  # reaches z 0.1 at x 0.18, inside


def test_hand_cases_wall() -> None:
    thin = Wall(0.0, 0.0, yaw=0.0, length=2.0, thickness=0.02, height=0.5)
    assert _hit(thin, (0, -1, 0.3), (0, 1, 0.3), 0.0) == 0  # crosses between far endpoints
    assert _hit(thin, (1.05, -1, 0.3), (1.05, 1, 0.3), 0.04) == -1  # beyond the wall's end
    assert _hit(thin, (1.03, -1, 0.3), (1.03, 1, 0.3), 0.04) == 0
    # A rotated wall's corner: the 45 deg wall of length 1, thickness 0.2 has a corner at
    # c = 0.5 u + 0.1 v; points just outside and inside along the corner's diagonal direction.
    w = Wall(1.0, 2.0, yaw=math.pi / 4, length=1.0, thickness=0.2, height=1.0)
    u, v = np.array([1, 1]) / math.sqrt(2), np.array([-1, 1]) / math.sqrt(2)
    corner = np.array([1.0, 2.0]) + 0.5 * u + 0.1 * v
    out = (u + v) / math.sqrt(2)
    r = 0.05
    for d, expected in ((r + 1e-3, -1), (r - 1e-3, 0)):
        p = (*(corner + d * out), 0.5)
        assert _hit(w, p, p, r) == expected  # degenerate segments: points
        q = corner + d * out  # a segment perpendicular to the diagonal, touching at its middle
        assert _hit(w, (*(q + 0.5 * (u - v)), 0.5), (*(q - 0.5 * (u - v)), 0.5), r) == expected


def test_empty_slots_never_hit() -> None:
    obs = Obstacles.from_maps([[], [Cylinder(0, 0, 0.5, 1.0)]], slots=3)
    assert obs.kind.tolist() == [[-1, -1, -1], [0, -1, -1]]
    a = np.zeros((2, 2, 3))
    b = np.zeros((2, 2, 3))
    b[:, 1] = (5.0, 0.0, 0.5)
    np.testing.assert_array_equal(geometry.segment_hits(obs, a, b, 0.1), [[-1, -1], [0, 0]])
    np.testing.assert_array_equal(geometry.footprint_hits(obs, np.zeros((2, 1, 2)), 0.0), [[-1], [0]])
    np.testing.assert_array_equal(geometry.disc_hits(obs, np.zeros((2, 2)), 0.3, np.zeros(2)), [-1, 0])
    np.testing.assert_array_equal(geometry.clearance(obs, np.zeros((2, 1, 2))), [[np.inf], [0.0]])
    assert Obstacles.empty(3).kind.shape == (3, 1)


def test_footprint_disc_and_clearance() -> None:
    rng = np.random.default_rng(2)
    maps = [random_map(seed, density=0.3, size=6.0) for seed in range(4)]
    obs = Obstacles.from_maps(maps)
    xy = rng.uniform(-3, 3, (4, 200, 2))
    d = geometry.clearance(obs, xy)
    for w, m in enumerate(maps):  # maps.clearance is an independent per-obstacle implementation
        np.testing.assert_allclose(d[w], clearance(m, xy[w, :, 0], xy[w, :, 1]), atol=1e-12)
    margin = 0.1
    on = geometry.footprint_hits(obs, xy, margin)
    np.testing.assert_array_equal(on >= 0, d <= margin)
    for w, p in zip(*np.nonzero(on >= 0), strict=True):
        assert clearance([maps[w].obstacles[on[w, p]]], *xy[w, p]) <= margin
    # The body disc: only obstacles taller than its bottom count.
    m = Map("t", Pose2(0, 0, 0), (), (Cylinder(1.0, 0.0, 0.2, 0.1), Wall(0.0, 1.0, 0.0, 1.0, 0.1, 0.6)))
    obs = Obstacles.from_maps([m, m, m])
    centre = np.array([[0.3, 0.0], [0.3, 0.0], [0.0, 0.5]])
    bottoms = np.array([0.05, 0.2, 0.5])
    np.testing.assert_array_equal(geometry.disc_hits(obs, centre, 0.55, bottoms), [0, -1, 1])
    np.testing.assert_array_equal(geometry.disc_hits(obs, centre, 0.55, bottoms + 0.55), [-1, -1, -1])


def test_obstacles_arrays_and_copies() -> None:
    cyl, wall = Cylinder(1.0, 2.0, 0.3, 0.4), Wall(-1.0, 0.5, 0.3, 2.0, 0.1, 1.0)
    obs = Obstacles.from_maps([[cyl, wall], [wall]])
    assert obs.kind.dtype == np.int8 and obs.kind.tolist() == [[0, 1], [1, -1]]
    np.testing.assert_allclose(obs.half[0], [[0.3, 0.3], [1.0, 0.05]])
    np.testing.assert_allclose(obs.yaw[0], [0.0, 0.3])
    np.testing.assert_allclose(obs.height, [[0.4, 1.0], [1.0, 0.0]])
    np.testing.assert_allclose(obs.bound[0], [0.3, math.hypot(1.0, 0.05)])
    assert obs.source.tolist() == [[0, 1], [0, -1]]
    # near: exactly the footprints within the radius, in order, packed.
    near = obs.near(np.array([[1.0, 1.5], [5.0, 5.0]]), 0.25)
    assert near.slots == 1 and near.kind.tolist() == [[0], [-1]] and near.source.tolist() == [[0], [-1]]
    near = obs.near(np.array([[-1.0, 0.5], [5.0, 5.0]]), 0.1)
    assert near.kind.tolist() == [[1], [-1]] and near.source.tolist() == [[1], [-1]]
    assert obs.take([1]).kind.tolist() == [[1, -1]]
    grown = obs.set_world(1, [cyl, cyl, wall])
    assert grown.slots == 3 and grown.kind.tolist() == [[0, 1, -1], [0, 0, 1]]
    assert obs.kind.tolist() == [[0, 1], [1, -1]]  # the original is unchanged
    assert obs.set_world(0, Map("e", Pose2(0, 0, 0), (), ())).kind.tolist() == [[-1, -1], [1, -1]]


def test_bad_input_is_refused() -> None:
    class Box:
        kind, x, y = "box", 0.0, 0.0

    with pytest.raises(ValueError, match="kind"):
        Obstacles.from_maps([[Box()]])
    with pytest.raises(ValueError, match="slots"):
        Obstacles.from_maps([[Cylinder(0, 0, 1, 1)] * 3], slots=2)
    with pytest.raises(ValueError, match="radius"):
        bad = type("C", (), {"kind": "cylinder", "x": 0, "y": 0, "radius": -1, "height": 1})
        Obstacles.from_maps([[bad]])
    with pytest.raises(ValueError, match="center"):
        Obstacles(np.zeros((1, 2), np.int8), np.zeros((1, 3, 2)), np.zeros((1, 2)), np.ones((1, 2, 2)),
                  np.ones((1, 2)))
    obs = Obstacles.empty(2)
    with pytest.raises(ValueError, match="shape"):
        geometry.segment_hits(obs, np.zeros((2, 3, 3)), np.zeros((2, 4, 3)), 0.1)
    with pytest.raises(ValueError, match="radius"):
        geometry.segment_hits(obs, np.zeros((2, 3, 3)), np.zeros((2, 3, 3)), np.ones(4))
    with pytest.raises(ValueError, match="xy"):
        obs.near(np.zeros((3, 2)), 1.0)
