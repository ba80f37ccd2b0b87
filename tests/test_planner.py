"""The planner baseline: the grid search on its own, then the policy walking a wall-gap map."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hexsandbox.controllers.policies import Greedy
from hexsandbox.maps import builtin_map
from hexsandbox.obs import OBS_SIZE
from hexsandbox.rl.evaluate import evaluate
from hexsandbox.rl.planner import (
    Planner,
    PlannerConfig,
    astar,
    cost_grid,
    lookahead_point,
    obstacle_distance,
    plan_path,
)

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
    assert astar(cells.cost, cells.to_cell(np.array([0.0, 0.0])), cells.to_cell(np.array([4.0, 0.0]))) is None


def test_start_and_goal_near_an_obstacle_are_left_and_reached() -> None:
    # Start 0.5 m from the wall (inside the impassable band), goal 0.3 m from it on the other side.
    path = plan_path(**WALL, start=np.array([1.4, 0.0]), goal=np.array([2.4, 0.0]))
    assert path is not None
    assert np.abs(path[:, 1]).max() > 2.0  # still round the wall
    enclosed = dict(  # a cylinder whose footprint holds the goal
        kind=np.array([0]), center=np.array([[3.0, 0.0]]), yaw=np.zeros(1), half=np.array([[0.5, 0.5]])
    )
    assert plan_path(**enclosed, start=np.array([0.0, 0.0]), goal=np.array([3.0, 0.0])) is None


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
