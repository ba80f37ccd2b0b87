"""Tests of hexsandbox.core.maps: the file format, its validation, random maps, shipped maps, clearance."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import pickle

import numpy as np
import pytest

from hexsandbox.core import maps
from hexsandbox.core.maps import (
    LOW_HEIGHTS,
    START_CLEARANCE,
    TALL_HEIGHTS,
    TARGET_CLEARANCE,
    Cylinder,
    Map,
    MapError,
    Pose2,
    Target,
    Wall,
    builtin_map,
    builtin_map_names,
    clearance,
    load_map,
    random_map,
    save_map,
)

# the example of SPEC §3, verbatim
SPEC_EXAMPLE = {
    "format": "hexsandbox.map/1",
    "name": "demo",
    "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
    "targets": [{"x": 4.0, "y": 0.0}],
    "obstacles": [
        {"kind": "cylinder", "x": 1.5, "y": 0.3, "radius": 0.2, "height": 0.1},
        {"kind": "wall", "x": 2.5, "y": -1.0, "yaw": 0.0, "length": 2.0, "thickness": 0.15, "height": 1.0},
    ],
}
ROBOT_RADIUS = 0.8  # the robot's footprint spans about ±0.8 m around the body centre [m]
REACH = 0.5  # a target is reached within this horizontal distance [m]


def test_spec_example_round_trips(tmp_path):
    m = load_map(SPEC_EXAMPLE)
    assert m.start == Pose2(0.0, 0.0, 0.0)
    assert m.targets == (Target(4.0, 0.0),)
    assert m.obstacles == (Cylinder(1.5, 0.3, 0.2, 0.1), Wall(2.5, -1.0, 0.0, 2.0, 0.15, 1.0))
    assert [o.kind for o in m.obstacles] == ["cylinder", "wall"]
    assert m.to_dict() == SPEC_EXAMPLE
    save_map(m, tmp_path / "demo.json")
    assert load_map(tmp_path / "demo.json") == m
    assert load_map(str(tmp_path / "demo.json")) == m
    assert json.loads((tmp_path / "demo.json").read_text()) == SPEC_EXAMPLE


def _set(path, value):
    """A mutation of SPEC_EXAMPLE: set (or, with value ``...``, delete) the key at ``path``."""

    def mutate(d):
        *parents, last = path
        for p in parents:
            d = d[p]
        if value is ...:
            del d[last]
        else:
            d[last] = value

    return mutate


BAD = [
    (_set(["format"], "hexsandbox.map/2"), "format"),
    (_set(["format"], ...), "format"),
    (_set(["name"], ...), "name"),
    (_set(["name"], 7), "name"),
    (_set(["name"], ""), "name"),
    (_set(["start"], [0.0, 0.0, 0.0]), "start"),
    (_set(["start", "yaw"], ...), "start.yaw"),
    (_set(["start", "z"], 0.0), "start.z"),
    (_set(["obstacle"], []), "obstacle"),
    (_set(["targets"], {"x": 1.0, "y": 2.0}), "targets"),
    (_set(["obstacles"], None), "obstacles"),
    (_set(["targets", 0, "y"], ...), "targets[0].y"),
    (_set(["targets", 0, "x"], float("nan")), "targets[0].x"),
    (_set(["obstacles", 0], [1.5, 0.3]), "obstacles[0]"),
    (_set(["obstacles", 0, "kind"], "box"), "obstacles[0].kind"),
    (_set(["obstacles", 0, "kind"], ["cylinder"]), "obstacles[0].kind"),
    (_set(["obstacles", 0, "kind"], ...), "obstacles[0].kind"),
    (_set(["obstacles", 0, "radius"], -0.2), "obstacles[0].radius"),
    (_set(["obstacles", 0, "radius"], ...), "obstacles[0].radius"),
    (_set(["obstacles", 0, "x"], "1.5"), "obstacles[0].x"),
    (_set(["obstacles", 0, "height"], True), "obstacles[0].height"),
    (_set(["obstacles", 0, "yaw"], 0.0), "obstacles[0].yaw"),  # a cylinder has no yaw
    (_set(["obstacles", 1, "thickness"], 0.0), "obstacles[1].thickness"),
    (_set(["obstacles", 1, "length"], float("inf")), "obstacles[1].length"),
    (_set(["obstacles", 1, "height"], -1.0), "obstacles[1].height"),
    (_set(["obstacles", 1, "colour"], "red"), "obstacles[1].colour"),
]


@pytest.mark.parametrize(("mutate", "field"), BAD, ids=[f"{i}-{f}" for i, (_, f) in enumerate(BAD)])
def test_bad_map_is_refused_naming_the_field(mutate, field, tmp_path):
    d = copy.deepcopy(SPEC_EXAMPLE)
    mutate(d)
    with pytest.raises(MapError) as e:
        load_map(d)
    assert e.value.field == field
    assert field in str(e.value)
    # the same content in a file: the error names the file as well
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(MapError) as e:
        load_map(path)
    assert (e.value.field, e.value.source) == (field, str(path))
    assert str(path) in str(e.value) and field in str(e.value)


def test_bad_files_are_refused_naming_the_file(tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(MapError, match="no such file") as e:
        load_map(missing)
    assert e.value.source == str(missing)
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": "hexsandbox.map/1", ')
    with pytest.raises(MapError, match="not valid JSON") as e:
        load_map(broken)
    assert str(broken) in str(e.value)
    listing = tmp_path / "list.json"
    listing.write_text("[]")
    with pytest.raises(MapError, match="must be an object") as e:
        load_map(listing)
    assert e.value.field == ""


def test_map_error_survives_pickling():
    e = pickle.loads(pickle.dumps(MapError("obstacles[2].radius", "must be > 0, got -1.0", "m.json")))
    assert (e.field, e.problem, e.source) == ("obstacles[2].radius", "must be > 0, got -1.0", "m.json")
    assert str(e) == "m.json: obstacles[2].radius: must be > 0, got -1.0"


def test_constructors_validate():
    with pytest.raises(MapError) as e:
        Cylinder(0.0, 0.0, -0.1, 0.5)
    assert e.value.field == "radius"
    with pytest.raises(MapError, match="thickness"):
        Wall(0.0, 0.0, 0.0, 1.0, 0.0, 0.5)
    with pytest.raises(MapError, match="number"):
        Target(True, 0.0)
    with pytest.raises(MapError) as e:
        Map("m", Pose2(0, 0, 0), [Target(1, 1), (2, 2)], [])
    assert e.value.field == "targets[1]"
    m = Map("m", Pose2(0, 0, 0), [Target(1, 1)], [Cylinder(np.float64(1), 2, 0.3, 0.4)])
    assert isinstance(m.targets, tuple) and isinstance(m.obstacles, tuple)
    assert type(m.obstacles[0].x) is float  # numpy scalars become floats, so the map serialises
    assert m.with_obstacles([]).obstacles == () and m.with_obstacles([]).targets == m.targets
    assert m.with_targets([]).targets == ()
    json.dumps(m.to_dict())


# Within the format but beyond what a sandbox's map keeps to (check_limits), and the field named.
OVER_LIMITS = [
    (_set(["start", "x"], 30.5), "start.x"),
    (_set(["targets", 0, "y"], -31.0), "targets[0].y"),
    (_set(["start", "yaw"], -100.5), "start.yaw"),
    (_set(["obstacles", 1, "yaw"], 100.5), "obstacles[1].yaw"),
    (_set(["obstacles", 0, "radius"], 10.5), "obstacles[0].radius"),
    (_set(["obstacles", 0, "height"], 0.0005), "obstacles[0].height"),
    (_set(["obstacles", 1, "length"], 60.5), "obstacles[1].length"),
    (_set(["obstacles", 1, "thickness"], 10.5), "obstacles[1].thickness"),
    (_set(["name"], "x" * 101), "name"),
    (_set(["name"], "de\x7fmo"), "name"),
    (_set(["targets"], [{"x": 1.0, "y": 1.0}] * 101), "targets"),
]


def test_schema_agrees_with_the_checks():
    """map_schema() (the body of the sandbox's PUT /api/map) accepts the maps that load_map and
    check_limits accept and refuses those they refuse: every bad file of BAD that JSON can carry, and
    every map over a limit."""
    jsonschema = pytest.importorskip("jsonschema")
    jsonschema.Draft202012Validator.check_schema(maps.map_schema())
    schema = jsonschema.Draft202012Validator(maps.map_schema())
    good = [SPEC_EXAMPLE, *(builtin_map(n).to_dict() for n in builtin_map_names())]
    good += [random_map(seed, density=0.1, n_targets=3, random_yaw=True).to_dict() for seed in range(5)]
    for d in good:
        maps.check_limits(load_map(d))
        assert schema.is_valid(d), d["name"]
    for mutate, field in BAD + OVER_LIMITS:
        d = copy.deepcopy(SPEC_EXAMPLE)
        mutate(d)
        with pytest.raises(MapError) as e:
            maps.check_limits(load_map(d))
        assert e.value.field == field
        if not any(isinstance(v, float) and not math.isfinite(v) for v in _numbers(d)):  # JSON has no NaN
            assert not schema.is_valid(d), field


def _numbers(d):
    """Every value of a nested JSON object."""
    if isinstance(d, dict):
        return [v for x in d.values() for v in _numbers(x)]
    if isinstance(d, list):
        return [v for x in d for v in _numbers(x)]
    return [d]


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "m.json"
    save_map(load_map(SPEC_EXAMPLE), path)
    before = path.read_text()
    assert before.endswith("\n") and before.count("\n") > 5  # pretty, not one line

    def crash(src, dst):
        # the new content is complete in a temporary file beside the target before it is swapped in
        assert os.path.dirname(src) == os.path.dirname(str(dst)) and src != str(dst)
        assert load_map(src).name == "other"
        raise OSError("crash during replace")

    monkeypatch.setattr(maps.os, "replace", crash)
    with pytest.raises(OSError, match="crash"):
        save_map(dataclasses.replace(load_map(SPEC_EXAMPLE), name="other"), path)
    assert path.read_text() == before
    assert os.listdir(tmp_path) == ["m.json"]  # no temporary file left behind


def test_clearance_hand_computed():
    circle = [Cylinder(1.0, 2.0, 0.5, 0.3)]
    assert clearance(circle, 4.0, 6.0) == pytest.approx(4.5)  # |(3, 4)| - 0.5
    assert clearance(circle, 1.2, 2.1) == 0.0
    s = 1 / math.sqrt(2)
    wall = Map("w", Pose2(0, 0, 0), (), (Wall(0.0, 0.0, math.pi / 4, 2.0, 0.2, 1.0),))

    def world(u, v):  # wall frame (along, across) -> world, yaw 45 deg
        return s * (u - v), s * (u + v)

    assert clearance(wall, *world(1.3, 0.5)) == pytest.approx(0.5)  # off the corner (1, 0.1) by (0.3, 0.4)
    assert clearance(wall, *world(0.5, -0.35)) == pytest.approx(0.25)  # beside the long side
    assert clearance(wall, *world(-1.6, 0.0)) == pytest.approx(0.6)  # beyond the end
    assert clearance(wall, *world(0.9, 0.05)) == 0.0  # inside
    across = [Wall(0.0, 0.0, math.pi / 2, 2.0, 0.2, 1.0)]  # yaw 90 deg: the length runs along y
    assert clearance(across, 0.0, 1.5) == pytest.approx(0.5)
    assert clearance(across, 1.5, 0.0) == pytest.approx(1.4)
    assert clearance([], 0.0, 0.0) == math.inf
    grid = clearance(circle + across, np.array([4.0, 0.0, 1.5]), np.array([6.0, 1.5, 0.0]))
    np.testing.assert_allclose(grid, [4.5, 0.5, 1.4])


def test_wall_corners_follow_yaw():
    corners = Wall(1.0, 2.0, math.pi / 2, 2.0, 0.2, 1.0).corners()
    np.testing.assert_allclose(corners.min(axis=0), [0.9, 1.0])
    np.testing.assert_allclose(corners.max(axis=0), [1.1, 3.0])


def _inside(o, half):
    if isinstance(o, Wall):
        return np.abs(o.corners()).max() <= half + 1e-9
    return max(abs(o.x), abs(o.y)) + o.radius <= half + 1e-9


def test_random_map_seeded_and_valid():
    assert random_map(3, n_targets=2) == random_map(3, n_targets=2)
    assert random_map(3) != random_map(4)
    for seed in range(20):
        m = random_map(seed, n_targets=4)
        assert load_map(json.loads(m.to_json())) == m
        assert m.start == Pose2(0.0, 0.0, 0.0)
        assert clearance(m, 0.0, 0.0) >= START_CLEARANCE
        assert all(_inside(o, 6.0) for o in m.obstacles)
        for o in m.obstacles:
            assert (
                LOW_HEIGHTS[0] <= o.height <= LOW_HEIGHTS[1] or TALL_HEIGHTS[0] <= o.height <= TALL_HEIGHTS[1]
            )
            if isinstance(o, Cylinder):
                assert 0.1 <= o.radius <= 0.4
            else:
                assert 0.5 <= o.length <= 2.5 and 0.05 <= o.thickness <= 0.2
        assert len(m.targets) == 4
        prev = (0.0, 0.0)
        for t in m.targets:
            assert math.hypot(t.x, t.y) >= 2.0 and math.dist((t.x, t.y), prev) >= 2.0
            assert clearance(m, t.x, t.y) >= TARGET_CLEARANCE
            assert max(abs(t.x), abs(t.y)) <= 6.0
            prev = (t.x, t.y)


def test_random_map_density_and_mix():
    assert [len(random_map(0, density=d).obstacles) for d in (0.0, 0.04, 0.08, 0.16)] == [0, 6, 12, 23]
    assert len(random_map(0, density=0.1, size=8.0).obstacles) == 6
    for seed in range(10):
        m = random_map(seed)
        heights = [o.height for o in m.obstacles]
        assert any(h <= LOW_HEIGHTS[1] for h in heights) and any(h >= TALL_HEIGHTS[0] for h in heights)
        assert {o.kind for o in m.obstacles} == {"cylinder", "wall"}
    assert all(o.height <= LOW_HEIGHTS[1] for o in random_map(0, low_fraction=1.0).obstacles)
    assert all(o.height >= TALL_HEIGHTS[0] for o in random_map(0, low_fraction=0.0).obstacles)
    yaw = random_map(5, random_yaw=True).start.yaw
    assert yaw != 0.0 and -math.pi <= yaw <= math.pi


@pytest.mark.parametrize(
    "kwargs",
    [
        {"seed": 1.5},
        {"seed": 0, "density": -0.1},
        {"seed": 0, "size": 2.0},
        {"seed": 0, "low_fraction": 1.5},
        {"seed": 0, "n_targets": -1},
        {"seed": 0, "density": 0.0, "size": 4.0, "n_targets": 1},  # no point 2 m from the start fits
    ],
)
def test_random_map_bad_arguments(kwargs):
    with pytest.raises(ValueError, match="random_"):
        random_map(**kwargs)


def _reachable(m: Map, radius: float, cell: float = 0.1) -> list[bool]:
    """For each target: can a disc of ``radius`` slide from the start to within REACH of it,
    keeping clear of the tall obstacles? (A flood fill on a grid of ``cell`` [m].)"""
    tall = [o for o in m.obstacles if o.height > LOW_HEIGHTS[1]]
    pts = np.array(
        [(m.start.x, m.start.y)] + [(t.x, t.y) for t in m.targets] + [(o.x, o.y) for o in m.obstacles]
    )
    xs = np.arange(pts[:, 0].min() - 4, pts[:, 0].max() + 4, cell)
    ys = np.arange(pts[:, 1].min() - 4, pts[:, 1].max() + 4, cell)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    free = clearance(tall, gx, gy) >= radius
    reach = free & (np.hypot(gx - m.start.x, gy - m.start.y) <= cell)
    while True:
        grown = reach.copy()
        grown[1:] |= reach[:-1]
        grown[:-1] |= reach[1:]
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown &= free
        if (grown == reach).all():
            return [bool((reach & (np.hypot(gx - t.x, gy - t.y) <= REACH)).any()) for t in m.targets]
        reach = grown


def test_reachable_helper_sees_a_blocked_target():
    boxed = Map(
        "boxed",
        Pose2(0, 0, 0),
        (Target(5.0, 0.0),),
        tuple(
            Wall(5.0 + dx, dy, yaw, 3.0, 0.2, 1.0)
            for dx, dy, yaw in ((1.5, 0, math.pi / 2), (-1.5, 0, math.pi / 2), (0, 1.5, 0), (0, -1.5, 0))
        ),
    )
    assert _reachable(boxed, ROBOT_RADIUS) == [False]
    assert _reachable(boxed.with_obstacles(boxed.obstacles[1:]), ROBOT_RADIUS) == [True]


def test_builtin_maps():
    names = builtin_map_names()
    assert {"demo", "low_barriers", "wall_gap", "cylinder_forest", "behind_wall"} <= set(names)
    for name in names:
        m = builtin_map(name)
        assert m.name == name
        assert m.start == Pose2(0.0, 0.0, 0.0)
        assert clearance(m, 0.0, 0.0) >= START_CLEARANCE
        assert m.targets and all(clearance(m, t.x, t.y) >= TARGET_CLEARANCE for t in m.targets)
        assert all(_reachable(m, ROBOT_RADIUS)), name
    with pytest.raises(ValueError, match="unknown built-in map"):
        builtin_map("nope")


def test_builtin_maps_are_what_they_say():
    demo = builtin_map("demo")
    assert 2 <= len(demo.targets) and all(4.0 <= math.hypot(t.x, t.y) <= 8.0 for t in demo.targets)
    assert any(isinstance(o, Wall) and o.height <= LOW_HEIGHTS[1] for o in demo.obstacles)
    assert any(isinstance(o, Wall) and o.height >= TALL_HEIGHTS[0] for o in demo.obstacles)
    assert any(isinstance(o, Cylinder) and o.height <= LOW_HEIGHTS[1] for o in demo.obstacles)

    barriers = builtin_map("low_barriers")
    assert all(isinstance(o, Wall) and 0.06 <= o.height <= 0.09 for o in barriers.obstacles)
    spacing = np.diff(sorted(o.x for o in barriers.obstacles))
    assert len(spacing) >= 2 and ((spacing >= 1.2) & (spacing <= 1.5)).all()
    # the barriers are wider than the robot: it has to step over them, not round them
    assert all(o.length >= 2 * ROBOT_RADIUS + 1.0 for o in barriers.obstacles)

    gap = builtin_map("wall_gap")
    assert all(isinstance(o, Wall) and o.height == 1.0 for o in gap.obstacles)
    lo, hi = sorted(gap.obstacles, key=lambda o: o.y)
    assert lo.x == hi.x and (hi.y - hi.length / 2) - (lo.y + lo.length / 2) == pytest.approx(2.2)

    forest = builtin_map("cylinder_forest")
    assert 12 <= len(forest.obstacles) <= 18 and all(isinstance(o, Cylinder) for o in forest.obstacles)
    assert {o.height <= LOW_HEIGHTS[1] for o in forest.obstacles} == {True, False}

    behind = builtin_map("behind_wall")
    (wall,) = behind.obstacles
    (target,) = behind.targets
    assert wall.height == 1.0 and wall.length == pytest.approx(3.0) and wall.x == pytest.approx(3.0)
    # the target is straight behind the wall: the straight walk runs into it
    line = np.linspace(0.0, 1.0, 200)
    assert clearance(behind, line * target.x, line * target.y).min() == 0.0
