"""The toy world's rules (SPEC §2): the greedy walk, each kind of clash, a fall, stepping over low
obstacles and failing at tall ones."""

import numpy as np
import pytest

from hexsandbox.controllers.greedy import step_toward
from hexsandbox.controllers.leg import ExactIK
from hexsandbox.core.maps import Cylinder, Map, Pose2, Wall
from hexsandbox.core.obs import action_to_footholds
from hexsandbox.core.robot import body_to_leg, feasible_leg, ik_leg, load_robot
from hexsandbox.world import geometry
from hexsandbox.world.gait import fit_planar, fit_rigid, rot_z, stability_margin
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.step import WorldConfig, reset_state, robot_hits, step

CFG = WorldConfig()


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def make(robot, obstacles=(), start=(0.0, 0.0, 0.0)):
    m = Map("test", Pose2(*start), (), tuple(obstacles))
    return reset_state(robot, np.array([start]), Obstacles.from_maps([m]), CFG)


def goal_in_body(state, goal_xy):
    rel = np.asarray(goal_xy) - state.position[:, :2]
    yaw = np.arctan2(state.rotation[:, 1, 0], state.rotation[:, 0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)


def greedy_footholds(robot, state, goal_xy, max_advance=0.25):
    action = step_toward(robot, goal_in_body(state, goal_xy), state.phase, max_advance)
    return action_to_footholds(robot, action, state.phase)


def walk(robot, state, goal_xy, steps, choose=None):
    """Greedy steps toward goal_xy; stops at the first event. Returns the state, the infos."""
    ctrl = ExactIK(robot)
    infos = []
    for _ in range(steps):
        footholds = (choose or greedy_footholds)(robot, state, goal_xy)
        state, info = step(robot, state, footholds, ctrl, CFG, record=True)
        infos.append(info)
        if info.event[0] is not None:
            break
    return state, infos


def test_fits_recover_known_poses(robot):
    rng = np.random.default_rng(0)
    pattern = robot.reference_feet[:, :2]
    yaw = rng.uniform(-np.pi, np.pi, 5)
    t = rng.normal(size=(5, 2))
    pts = np.einsum("nij,pj->npi", rot_z(yaw)[:, :2, :2], pattern) + t[:, None]
    t_fit, yaw_fit = fit_planar(pattern, pts)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)
    np.testing.assert_allclose(np.cos(yaw_fit - yaw), 1.0, atol=1e-12)
    body = rng.normal(size=(5, 3, 3))
    r = rot_z(yaw) @ rot_z(0.3 * yaw).transpose(0, 2, 1)[:, [0, 2, 1]][:, :, [0, 2, 1]]
    world = np.einsum("nij,npj->npi", r, body) + 1.0
    _, r3, res = fit_rigid(body, world)
    np.testing.assert_allclose(r3, r, atol=1e-9)
    assert res.max() < 1e-9


def test_stability_margin_sign(robot):
    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]] * 2)
    margin = stability_margin(np.array([[0.2, 0.2], [1.0, 1.0]]), tri)
    assert margin[0] == pytest.approx(0.2)
    assert margin[1] < 0
    # Winding does not matter.
    assert stability_margin(np.array([[0.2, 0.2]]), tri[:1, ::-1])[0] == pytest.approx(0.2)


def test_greedy_walk_on_empty_map(robot):
    """The issue's bar: 50 greedy steps move the body >= 8 m toward the target, no clash, foot slip
    < 1 mm, every configuration feasible."""
    state = make(robot)
    goal = np.array([[30.0, 0.0]])
    state, infos = walk(robot, state, goal, 50)
    assert len(infos) == 50 and all(i.event[0] is None for i in infos)
    assert state.position[0, 0] >= 8.0
    assert max(i.foot_slip[0] for i in infos) < 1e-3
    for info in infos:
        feet = info.trajectory["feet_body"][:, 0]
        assert feasible_leg(robot, ik_leg(robot, body_to_leg(robot, feet))).all()
    # Stance feet stay put in the world between the steps they swing in.
    assert abs(state.position[0, 2] - CFG.gait.hip_height) < 1e-6


def test_walk_turns_toward_a_target_behind(robot):
    state = make(robot)
    state, infos = walk(robot, state, np.array([[-3.0, 2.0]]), 40)
    assert all(i.event[0] is None for i in infos)
    assert np.hypot(state.position[0, 0] + 3.0, state.position[0, 1] - 2.0) < 0.3


def test_tall_cylinder_in_the_way_is_a_collision(robot):
    # On the body's path, between the left and right feet: no foothold lands on it.
    state = make(robot, [Cylinder(2.5, 0.0, 0.3, 1.0)])
    state, infos = walk(robot, state, np.array([[10.0, 0.0]]), 30)
    assert infos[-1].event[0] == "collision"
    assert "touched obstacle 0" in infos[-1].detail[0]


def test_tall_wall_cannot_be_stepped_over(robot):
    """However the steps are shortened, a tall wall across the way ends in a collision."""
    wall = Wall(2.5, 0.0, 0.0 + np.pi / 2, 4.0, 0.1, 1.0)
    state = make(robot, [wall])
    state, infos = walk(robot, state, np.array([[10.0, 0.0]]), 40, choose=_careful(wall))
    assert infos[-1].event[0] == "collision"
    assert state.position[0, 0] < 2.5


def _careful(obstacle, clearance=0.12):
    """Greedy, but shortens its step until no foothold lands within ``clearance`` of the obstacle —
    the paper's robot learns the same before a low barrier."""
    obs = Obstacles.from_maps([[obstacle]])

    def choose(robot, state, goal_xy):
        for advance in (0.25, 0.2, 0.15, 0.1, 0.05, 0.3):
            fh = greedy_footholds(robot, state, goal_xy, advance)
            c, s = state.rotation[0, 0, 0], state.rotation[0, 1, 0]
            world = state.position[0, :2] + fh[0] @ np.array([[c, s], [-s, c]])
            if (geometry.footprint_hits(obs, world[None], clearance) < 0).all():
                return fh
        return fh

    return choose


def test_step_over_low_barrier(robot):
    """A low wall across the way (below the swing lift) is stepped over by every leg: no clash."""
    barrier = Wall(2.0, 0.0, np.pi / 2, 4.0, 0.05, 0.08)
    state = make(robot, [barrier])
    state, infos = walk(robot, state, np.array([[6.0, 0.0]]), 30, choose=_careful(barrier))
    assert all(i.event[0] is None for i in infos), [i.detail[0] for i in infos]
    assert (state.feet_world[0, :, 0] > 2.1).all()  # every foot is beyond it


def test_body_passes_above_a_low_cylinder(robot):
    state = make(robot, [Cylinder(1.5, 0.0, 0.15, 0.09)])
    state, infos = walk(robot, state, np.array([[5.0, 0.0]]), 20)
    assert all(i.event[0] is None for i in infos)
    assert state.position[0, 0] > 2.5


def test_foothold_on_an_obstacle_is_a_collision(robot):
    state = make(robot)
    fh = greedy_footholds(robot, state, np.array([[10.0, 0.0]]))
    c = fh[0, 0]  # the first swing foot's foothold, in BCS == world at the start pose
    state = make(robot, [Cylinder(float(c[0]), float(c[1]), 0.05, 0.05)])
    _, info = step(robot, state, fh, ExactIK(robot), CFG)
    assert info.event[0] == "collision" and "foothold" in info.detail[0]
    assert info.part[0] == "foothold" and info.obstacle[0] == 0


def test_swing_foot_path_is_tested(robot):
    """A post just under the swing rectangle's top, between a foot and its foothold: only the swing
    path (not the stance robot, not the footholds) can touch it."""
    state = make(robot)
    fh = greedy_footholds(robot, state, np.array([[10.0, 0.0]]))
    start = state.feet_world[0, 0, :2]  # left_front swings first (group A)
    mid = (start + fh[0, 0]) / 2
    post = Cylinder(float(mid[0]), float(mid[1]), 0.03, CFG.gait.swing_lift - 0.01)
    state = make(robot, [post])
    assert (
        robot_hits(robot, state.position, state.rotation, state.feet_body, state.obstacles, CFG)[0][0] == -1
    )
    _, info = step(robot, state, fh, ExactIK(robot), CFG)
    assert info.event[0] == "collision"
    assert "swing foot" in info.detail[0] or "foot touched" in info.detail[0]
    assert info.part[0] in ("swing foot", "leg") and info.obstacle[0] == 0


def test_body_clash(robot):
    # A tall block under the body centre, between the legs, reaching the body's bottom.
    state = make(robot, [Cylinder(0.0, 0.0, 0.1, 0.9)])
    hit, what, why = robot_hits(robot, state.position, state.rotation, state.feet_body, state.obstacles, CFG)
    assert hit[0] == 0 and what[0] == "the body" and why[0] == "the body touched obstacle 0"


def test_fall(robot):
    """Swing feet thrown far forward-left drag the body over the edge right_front-left_middle of
    its stance triangle (group A swings first; B = right_front, left_middle, right_rear stands)."""
    state = make(robot)
    fh = action_to_footholds(robot, np.zeros((1, 6)), state.phase) + np.array(
        [(0.5, 0.3), (0.4, 0.4), (0.3, 0.0)]
    )
    _, info = step(robot, state, fh, ExactIK(robot), CFG)
    assert info.event[0] == "fall" and info.part[0] == "fall" and info.obstacle[0] == -1, info.detail[0]
    # The same swing, a little shorter, keeps the margin and walks on.
    _, info = step(robot, state, fh - 0.15, ExactIK(robot), CFG)
    assert info.event[0] is None


def test_unsafe_states(robot):
    ctrl = ExactIK(robot)
    state = make(robot)
    nominal = action_to_footholds(robot, np.zeros((1, 6)), state.phase)
    close = nominal.copy()
    close[0, 2] = close[0, 0] + [0.05, 0.05]  # left_rear's foothold next to left_front's
    _, info = step(robot, state, close, ctrl, CFG)
    assert info.event[0] == "unsafe" and "closer" in info.detail[0] and info.part[0] == "footholds too close"
    crossing = nominal.copy()
    crossing[0, 0, 0] = -1.0  # left_front steps behind left_middle
    crossing[0, 0, 1] = 0.95
    _, info = step(robot, state, crossing, ctrl, CFG)
    assert info.event[0] == "unsafe" and "cross" in info.detail[0] and info.part[0] == "legs crossing"
    far = nominal.copy()
    far[0, 1, 1] -= 0.9  # right_middle out of reach
    _, info = step(robot, state, far, ctrl, CFG)
    assert info.event[0] == "unsafe" and "workspace" in info.detail[0] and info.part[0] == "workspace"


def test_batched_step_equals_single_steps(robot):
    """N worlds stepped together give exactly what each gives alone."""
    maps = [
        Map("a", Pose2(0, 0, 0), (), (Cylinder(2.0, 0.6, 0.25, 1.0),)),
        Map("b", Pose2(1, 1, 0.5), (), ()),
        Map("c", Pose2(-1, 0, -1.0), (), (Wall(0, 2.5, 0, 3, 0.1, 0.08),)),
    ]
    starts = np.array([[m.start.x, m.start.y, m.start.yaw] for m in maps])
    both = reset_state(robot, starts, Obstacles.from_maps(maps), CFG)
    ctrl = ExactIK(robot)
    goal = np.array([[6.0, 0.0], [1.0, 6.0], [-1.0, 5.0]])
    singles = [both.take(np.array([i])) for i in range(3)]
    for _ in range(12):
        fh = greedy_footholds(robot, both, goal)
        both, info = step(robot, both, fh, ctrl, CFG)
        for i in range(3):
            if singles[i] is None:
                continue
            singles[i], inf1 = step(robot, singles[i], fh[i : i + 1], ctrl, CFG)
            np.testing.assert_allclose(singles[i].position, both.position[i : i + 1], atol=1e-12)
            assert inf1.event[0] == info.event[i]


def test_exact_controller_fast_path_equals_the_generic_closed_loop(robot):
    """ExactIK.track (all waypoints at once) gives what the tick-by-tick loop gives with it."""
    from hexsandbox.world.track import track

    rng = np.random.default_rng(4)
    state = make(robot)
    feet = body_to_leg(robot, state.feet_body).reshape(-1, 3)
    waypoints = feet[None] + rng.uniform(-0.08, 0.08, (5, 6, 3)).cumsum(0)
    waypoints[3, 2] += [0.6, 0.0, 0.0]  # along the leg, beyond the stroke: clipped
    ctrl = ExactIK(robot)
    fast = ctrl.track(robot, state.lengths.reshape(-1, 3), feet, waypoints)
    slow = track(ctrl, robot, state.lengths.reshape(-1, 3), feet, waypoints)
    np.testing.assert_allclose(fast.lengths, slow.lengths, atol=1e-12)
    # The loop's FK stops at a micrometre in the lengths; a foot moves up to a few times that.
    np.testing.assert_allclose(ik_leg(robot, slow.feet).lengths, slow.lengths, atol=1e-6)
    np.testing.assert_allclose(fast.feet, slow.feet, atol=1e-5)
    np.testing.assert_allclose(fast.error, slow.error, atol=1e-5)
    assert (fast.waypoint == slow.waypoint).all() and fast.ik is None  # clipped: no reusable IK
    ok = ctrl.track(robot, state.lengths.reshape(-1, 3), feet, waypoints[:3])
    np.testing.assert_allclose(ok.ik.lengths, ok.lengths, atol=1e-12)


def test_greedy_walk_with_the_learned_llc(robot):
    """The world issue's walk with the shipped LLC in the leg-controller slot: >= 8 m in 50 steps,
    no clash, foot slip reported and < 1 mm, LLC error within the LLC issue's bar."""
    from hexsandbox.controllers.leg import make_leg_controller

    llc = make_leg_controller("learned", robot)
    state = make(robot)
    goal = np.array([[30.0, 0.0]])
    infos = []
    for _ in range(50):
        state, info = step(robot, state, greedy_footholds(robot, state, goal), llc, CFG)
        infos.append(info)
        assert info.event[0] is None, info.detail[0]
    assert state.position[0, 0] >= 8.0
    slips = [i.foot_slip[0] for i in infos]
    assert max(slips) < 1e-3 and max(slips) > 0.0  # measured, and not the exact controller's zero
    assert np.mean([i.llc_error[0] for i in infos]) <= 0.005
