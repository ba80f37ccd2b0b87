"""The planner baseline: the grid search on its own, the safety filter, then the policy walking a
wall-gap map."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hexsandbox.controllers.greedy import Greedy, greedy_footholds, step_toward
from hexsandbox.controllers.planner import (
    Planner,
    PlannerConfig,
    approach_point,
    cost_grid,
    in_view,
    lookahead_point,
    named_config,
    obstacle_distance,
    plan_path,
    shortest_path,
)
from hexsandbox.controllers.policies import load_policy
from hexsandbox.core.maps import builtin_map, load_map, random_map
from hexsandbox.core.obs import OBS_SIZE, action_to_footholds
from hexsandbox.core.robot import load_robot, swing_legs
from hexsandbox.env import NavCore
from hexsandbox.evaluation.evaluate import evaluate
from hexsandbox.world import step as world
from hexsandbox.world.heightmap import height_map, split
from hexsandbox.world.obstacles import Obstacles

# One wall along world y at x = 2 from y = -2 to 2, in the padded layout of world.obstacles
# (a second, empty slot checks that padding is ignored).
WALL = dict(
    kind=np.array([1, -1]),
    center=np.array([[2.0, 0.0], [0.0, 0.0]]),
    yaw=np.array([np.pi / 2, 0.0]),
    half=np.array([[2.0, 0.1], [0.0, 0.0]]),
)


def _min_clearance(path: np.ndarray, obstacles: dict) -> float:
    dense = np.concatenate([np.linspace(a, b, 10) for a, b in itertools.pairwise(path)])
    return float(obstacle_distance(dense, **obstacles).min())


def test_obstacle_distance_matches_the_shapes() -> None:
    pts = np.array([[2.0, 0.0], [2.5, 0.0], [2.0, 3.0], [0.0, 5.0]])
    d = obstacle_distance(pts, **WALL)
    np.testing.assert_allclose(d, [0.0, 0.4, 1.0, np.hypot(1.9, 3.0)])
    cyl = dict(kind=np.array([0]), center=np.array([[1.0, 1.0]]), yaw=np.zeros(1), half=np.full((1, 2), 0.3))
    np.testing.assert_allclose(obstacle_distance(np.array([[1.0, 2.0]]), **cyl), [0.7])


def test_path_goes_round_the_wall_with_clearance() -> None:
    cfg = PlannerConfig()
    path = plan_path(**WALL, start=np.array([0.0, 0.0]), goal=np.array([4.0, 0.0]), cfg=cfg)
    assert path is not None
    np.testing.assert_allclose(path[0], [0.0, 0.0])
    np.testing.assert_allclose(path[-1], [4.0, 0.0])
    # Around an end of the wall (|y| >= 2 + clearance there), never through it.
    at_wall = path[np.abs(path[:, 0] - 2.0) < 0.15]
    assert np.all(np.abs(at_wall[:, 1]) >= 2.0 + cfg.clearance - cfg.cell)
    assert _min_clearance(path, WALL) >= cfg.clearance - cfg.cell
    # Nearly the shortest such detour, start -> wall end (+ clearance) -> goal; 8-connected grid
    # paths are up to 8 % longer than straight lines, and the corner is rounded.
    length = np.linalg.norm(np.diff(path, axis=0), axis=-1).sum()
    assert length < 2 * np.hypot(2.0, 2.0 + cfg.clearance) * 1.2


def test_narrow_gap_uses_the_soft_band_and_a_closed_gap_blocks() -> None:
    # Two walls leaving a 2.2 m gap at y = 0: narrower than 2 * clearance, wider than 2 * hard_clearance.
    gap = dict(
        kind=np.array([1, 1]),
        center=np.array([[2.0, -3.6], [2.0, 3.6]]),
        yaw=np.full(2, np.pi / 2),
        half=np.array([[2.5, 0.1], [2.5, 0.1]]),
    )
    cfg = PlannerConfig(margin=2.0)
    path = plan_path(**gap, start=np.array([0.0, 0.0]), goal=np.array([4.0, 0.0]), cfg=cfg)
    assert path is not None
    assert np.abs(path[:, 1]).max() < 0.5  # straight through the gap, not round the 5 m walls
    assert _min_clearance(path, gap) >= cfg.hard_clearance - 1e-9
    closed = dict(gap, center=np.array([[2.0, -3.0], [2.0, 3.0]]))  # 1.0 m gap: impassable
    cells = cost_grid(**closed, lo=np.array([-2.0, -2.0]), hi=np.array([6.0, 2.0]), cfg=cfg)
    start, goal = cells.to_cell(np.array([0.0, 0.0])), cells.to_cell(np.array([4.0, 0.0]))
    assert shortest_path(cells.cost, start, goal) is None


def test_start_and_goal_near_an_obstacle_are_left_and_reached() -> None:
    # Start 0.5 m from the wall (inside the impassable band), goal 0.3 m from it on the other side.
    path = plan_path(**WALL, start=np.array([1.4, 0.0]), goal=np.array([2.4, 0.0]))
    assert path is not None
    assert np.abs(path[:, 1]).max() > 2.0  # still round the wall
    enclosed = dict(  # a cylinder whose footprint holds the goal
        kind=np.array([0]), center=np.array([[3.0, 0.0]]), yaw=np.zeros(1), half=np.array([[0.5, 0.5]])
    )
    assert plan_path(**enclosed, start=np.array([0.0, 0.0]), goal=np.array([3.0, 0.0])) is None


def test_a_target_near_an_obstacle_is_approached_from_the_free_side() -> None:
    cfg = PlannerConfig()
    far = np.array([4.0, 0.0])
    np.testing.assert_allclose(approach_point(**WALL, target=far, cfg=cfg), far)  # clear: unchanged
    near = np.array([2.4, 0.0])  # 0.3 m from the wall's face
    p = approach_point(**WALL, target=near, cfg=cfg)
    assert np.linalg.norm(p - near) <= cfg.approach + 1e-9  # still within reach of the target
    assert obstacle_distance(p[None], **WALL)[0] == pytest.approx(0.3 + cfg.approach)  # straight away


def test_escape_from_the_band_does_not_follow_it_through_a_narrow_gap() -> None:
    # A 1.4 m gap (narrower than 2 * hard_clearance) at y = 0; the start 0.6 m in front of it,
    # 0.92 m from the walls' ends (in the band). Leaving the band backwards is fine; following it
    # through the gap is not.
    gap = dict(
        kind=np.array([1, 1]),
        center=np.array([[2.0, -2.2], [2.0, 2.2]]),
        yaw=np.full(2, np.pi / 2),
        half=np.array([[1.5, 0.1], [1.5, 0.1]]),
    )
    cfg = PlannerConfig(margin=6.0)
    path = plan_path(**gap, start=np.array([1.3, 0.0]), goal=np.array([4.0, 0.0]), cfg=cfg)
    assert path is not None
    assert np.abs(path[:, 1]).max() > 3.7 + cfg.hard_clearance - cfg.cell  # round a wall's end


def test_lookahead_point_walks_along_the_path() -> None:
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
    np.testing.assert_allclose(lookahead_point(path, np.array([0.1, 0.2]), 1.5), [1.0, 0.5])
    np.testing.assert_allclose(lookahead_point(path, np.array([0.9, 0.1]), 0.25), [1.0, 0.25])
    end = lookahead_point(path, np.array([1.0, 1.9]), 1.0)
    np.testing.assert_allclose(end, [1.0, 2.0])


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="hard_clearance"):
        PlannerConfig(clearance=0.5, hard_clearance=0.8)
    with pytest.raises(ValueError, match="cell"):
        PlannerConfig(cell=0.0)


def test_safety_filter_replaces_a_clashing_step() -> None:
    # A tall post 0.7 m in front of the body's centre: the stepping rule's full step forward brings
    # the body disc onto it; the filter picks a step that the world accepts.
    post = {"kind": "cylinder", "x": 0.9, "y": 0.0, "radius": 0.2, "height": 1.0}
    m = load_map({
        "format": "hexsandbox.map/1", "name": "post", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
        "targets": [{"x": 4.0, "y": 0.0}], "obstacles": [post],
    })  # fmt: skip
    core = NavCore(1, "exact")
    core.reset_worlds([0], [m], [np.random.default_rng(0)])
    planner, state, aim = Planner(), core.state, np.array([[1.0, 0.0]])
    robot = planner.greedy.robot

    def event(action: np.ndarray) -> str | None:
        footholds = action_to_footholds(robot, action, state.phase)
        return world.step(robot, state, footholds, planner.exact, world.WorldConfig())[1].event[0]

    assert event(step_toward(robot, aim, state.phase)) == "collision"
    assert event(planner._safe_actions(state, aim, state.phase)) is None
    assert planner.filtered == 1


def test_planner_no_longer_lands_two_feet_together() -> None:
    # Seed 1004: the rule alone, zig-zagging along the grid path, puts two footholds closer than
    # the minimum distance at step 18.
    m = random_map(1004, density=0.12, n_targets=1)
    rule = Planner(PlannerConfig(check=False))
    assert evaluate(rule, [m], leg_controller="exact", max_steps=25, num_envs=1).episodes[0].event == "unsafe"
    ep = evaluate(Planner(), [m], leg_controller="exact", max_steps=25, num_envs=1).episodes[0]
    assert ep.event is None and ep.steps == 25


def test_planner_goes_through_the_wall_gap_where_greedy_hits_the_wall() -> None:
    maps = [builtin_map("wall_gap")]
    greedy = evaluate(Greedy(), maps, leg_controller="exact", max_steps=40).episodes[0]
    assert greedy.event == "collision" and greedy.targets == 0
    planner = Planner()
    ep = evaluate(planner, maps, leg_controller="exact", max_steps=40).episodes[0]
    assert ep.targets >= 1 and ep.event is None
    # One plan for the map's target, one per random target after it: not one per step.
    assert planner.plans_made <= 1 + ep.targets


def test_planner_needs_the_world_state() -> None:
    with pytest.raises(ValueError, match="world state"):
        Planner().act(np.zeros((1, OBS_SIZE), dtype=np.float32), None)


def test_planner_step_crosses_the_low_barriers_the_planner_walks_round() -> None:
    maps = [builtin_map("low_barriers")]  # three low walls 3 m long across the way, target at x = 6

    def body_path(policy: Planner) -> np.ndarray:
        ep = evaluate(policy, maps, leg_controller="exact", max_steps=30, record=True)
        assert ep.episodes[0].event is None
        return ep.records[0].body_path

    over = body_path(load_policy("planner-step"))
    round_ = body_path(load_policy("planner"))
    assert over[:, 0].max() > 5.0  # over all three walls...
    assert np.abs(over[:, 1]).max() < 0.3  # ...straight, not round their ends at |y| = 1.5
    assert np.abs(round_[:, 1]).max() > 1.5


def test_planner_step_moves_a_foothold_off_a_low_obstacle() -> None:
    # A low cylinder right where the front-left nominal foothold lands after a full step forward.
    core = NavCore(1, "exact")
    planner = load_policy("planner-step")
    robot = planner.greedy.robot
    aim = np.array([[1.0, 0.0]])
    phase = core.state.phase
    rule = action_to_footholds(robot, step_toward(robot, aim, phase), phase)[0]
    x, y = rule[0]
    m = load_map({
        "format": "hexsandbox.map/1", "name": "stone", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
        "targets": [{"x": 4.0, "y": 0.0}],
        "obstacles": [{"kind": "cylinder", "x": x, "y": y, "radius": 0.1, "height": 0.05}],
    })  # fmt: skip
    core.reset_worlds([0], [m], [np.random.default_rng(0)])
    state = core.state
    moved = action_to_footholds(robot, planner._candidate_actions(state, aim, state.phase)[0, :1], phase)[0]
    shift = np.linalg.norm(moved[0] - rule[0])
    assert 0.1 + 0.08 - 1e-9 <= shift <= 0.1 + 0.08 + 0.04  # just clear of it, on the offsets' ring
    np.testing.assert_allclose(moved[1:], rule[1:])  # the other feet stay


def test_in_view_is_what_the_coarse_height_map_shows() -> None:
    # Each obstacle alone in a world of its own: in view exactly when it paints a coarse cell.
    rng = np.random.default_rng(0)
    for seed in range(6):
        ob = Obstacles.from_maps([random_map(seed, density=0.15)])
        m = ob.slots
        kind = np.where(np.eye(m, dtype=bool), ob.kind, -1).astype(np.int8)
        single = Obstacles(kind, *(np.repeat(a, m, 0) for a in (ob.center, ob.yaw, ob.half, ob.height)))
        for _ in range(10):
            xy, yaw = rng.uniform(-6, 6, 2), rng.uniform(-np.pi, np.pi)
            coarse = split(height_map(single, np.repeat(xy[None], m, 0), np.full(m, yaw)))[1]
            shown = (coarse.reshape(m, -1) > 0).any(1)
            seen = in_view(ob.kind[0], ob.center[0], ob.yaw[0], ob.half[0], xy, yaw, 2.4)
            np.testing.assert_array_equal(seen, shown & (ob.kind[0] >= 0))


def test_local_planner_ignores_what_the_height_map_does_not_show() -> None:
    cfg = named_config("planner-local")
    assert cfg.horizon == 2.4 and cfg.heading_weight > 0
    assert named_config("planner").horizon == 0 and named_config("planner-step-local").step_over > 0
    with pytest.raises(ValueError, match="unknown planner"):
        named_config("planner-far")
    # The wall 2 m ahead is in view from the start, not from 3 m further back.
    m = load_map({
        "format": "hexsandbox.map/1", "name": "wall", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
        "targets": [{"x": 6.0, "y": 0.0}],
        "obstacles": [{"kind": "wall", "x": 2.0, "y": 0.0, "yaw": float(np.pi / 2), "length": 4.0,
                       "thickness": 0.2, "height": 1.0}],
    })  # fmt: skip
    core = NavCore(1, "exact")
    core.reset_worlds([0], [m], [np.random.default_rng(0)])
    local, seeing_all = Planner(cfg), Planner()
    assert local._round(core.state, 0)[0][0] == 1 == seeing_all._round(core.state, 0)[0][0]
    far = core.state.take([0])
    far.position[0, 0] = -3.0
    assert local._round(far, 0)[0][0] == -1 and seeing_all._round(far, 0)[0][0] == 1
    # It plans afresh every step, so the same state gets the same answer whatever came before.
    obs = core.observe()
    first = local.act(obs, core.state)
    local.act(obs, far)
    np.testing.assert_array_equal(local.act(obs, core.state), first)
    assert local.plans_made == 3


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_heading_cost_keeps_the_path_on_the_side_the_body_faces(side: float) -> None:
    # A cylinder straight between start and goal: either way round costs the same, and the path
    # goes the way the body already faces.
    cyl = dict(kind=np.array([0]), center=np.array([[2.0, 0.0]]), yaw=np.zeros(1), half=np.full((1, 2), 0.4))
    cfg = PlannerConfig(heading_weight=6.0)
    path = plan_path(**cyl, start=np.zeros(2), goal=np.array([4.0, 0.0]), cfg=cfg, heading=side * 1.2)
    assert path is not None
    beside = path[np.abs(path[:, 0] - 2.0) < 0.15, 1]
    assert np.all(side * beside > 1.0)


def test_greedy_footholds_are_where_step_toward_puts_the_swing_feet() -> None:
    """The closed form and the rule's action agree, at any bearing and distance, both phases."""
    robot = load_robot()
    rng = np.random.default_rng(0)
    goal = rng.normal(size=(200, 2)) * 2.0
    phase = rng.integers(0, 2, 200)
    rule = action_to_footholds(robot, step_toward(robot, goal, phase), phase)
    assert np.abs(greedy_footholds(robot, goal, swing_legs(phase)) - rule).max() < 1e-9
