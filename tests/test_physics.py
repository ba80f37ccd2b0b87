"""The physics world (hexsandbox.physics): the generated model, its kinematics against robot.py,
every shipped map, walking on flat ground, and episodes in physics."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hexsandbox.core.maps import builtin_map, builtin_map_names  # noqa: E402
from hexsandbox.core.robot import LEG_NAMES, body_to_leg, fk_leg, ik, load_masses, load_robot  # noqa: E402
from hexsandbox.physics.config import PhysicsConfig  # noqa: E402
from hexsandbox.physics.mjcf import robot_mjcf  # noqa: E402
from hexsandbox.physics.sim import Sim  # noqa: E402
from hexsandbox.world.step import WorldConfig  # noqa: E402


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_masses_add_up_to_the_papers(robot):
    assert load_masses().total == pytest.approx(robot.mass)
    model = mujoco.MjModel.from_xml_string(robot_mjcf(robot))
    assert model.body_mass.sum() == pytest.approx(robot.mass)


def test_initial_feet_are_the_reference_stance(robot):
    sim = Sim(robot, [], PhysicsConfig(), WorldConfig())
    mujoco.mj_forward(sim.model, sim.data)
    feet = robot.reference_feet.copy()
    feet[:, 2] = -WorldConfig().gait.hip_height
    np.testing.assert_allclose(sim.feet_body(), feet, atol=1e-6)
    np.testing.assert_allclose(sim.lengths(), robot.reference_lengths, atol=1e-4)
    # The loop closures are closed in the model's pose.
    for name in LEG_NAMES:
        for k in (2, 3):
            gap = sim.data.site(f"{name}_a{k}_end").xpos - sim.data.site(f"{name}_s{k}").xpos
            assert np.linalg.norm(gap) < 1e-6


def test_a_simulated_leg_agrees_with_forward_kinematics(robot):
    """Move one leg of the standing robot to four places in the air, smoothly (minimum jerk), and
    hold it there: once settled, every leg's simulated foot (the lifted one and the five that carry
    the body) is where robot.fk puts the foot of its simulated lengths to 0.2 mm; while the leg
    accelerates, the loop closures' give still keeps it within 0.5 mm."""
    sim = Sim(robot, [], PhysicsConfig(), WorldConfig())
    feet = robot.reference_feet.copy()
    sim.set_pose(np.array([0.0, 0.0, 0.96]), np.eye(3), feet)
    moving, settled = 0.0, 0.0
    start = feet[0].copy()
    for goal in ([0.15, 0.05, 0.12], [-0.1, 0.1, 0.15], [0.2, -0.1, 0.05], [0.0, 0.0, 0.1]):
        end = feet[0] + goal
        for tick in range(60):
            u = min(1.0, tick / 40)
            target = feet.copy()
            target[0] = start + (end - start) * u**3 * (10 - 15 * u + 6 * u**2)
            sim.advance(ik(robot, target))
            lengths, foot = sim.lengths(), body_to_leg(robot, sim.feet_body())
            fk, ok = fk_leg(robot, lengths, foot)
            assert ok.all()
            moving = max(moving, float(np.linalg.norm(fk - foot, axis=-1).max()))
        settled = max(settled, float(np.linalg.norm(fk - foot, axis=-1).max()))
        assert np.linalg.norm(sim.feet_body()[0] - end) < 2e-3  # and the foot went where it was sent
        start = end
    assert settled <= 2e-4
    assert moving <= 5e-4


@pytest.mark.parametrize("name", builtin_map_names())
def test_every_shipped_map_compiles(robot, name):
    m = builtin_map(name)
    sim = Sim(robot, m.obstacles, PhysicsConfig(), WorldConfig())
    assert sim.n_obstacles == len(m.obstacles)
    mujoco.mj_forward(sim.model, sim.data)
    for k, ob in enumerate(m.obstacles):
        size, pos = sim.model.geom(f"obstacle_{k}").size, sim.data.geom(f"obstacle_{k}").xpos
        assert pos[2] + size[1 if ob.kind == "cylinder" else 2] == pytest.approx(ob.height)  # its top
        assert pos[2] - size[1 if ob.kind == "cylinder" else 2] == pytest.approx(-PhysicsConfig().sole_radius)
        np.testing.assert_allclose(pos[:2], [ob.x, ob.y])


def _walk(robot, controller, action, steps, obstacles=()):
    """Walk ``steps`` tripod steps of the fixed ``action`` in the physics world from the start pose;
    returns the PhysicsStepInfos until the first event."""
    from hexsandbox.core.maps import Map
    from hexsandbox.core.obs import action_to_footholds
    from hexsandbox.physics.step import PhysicsWorld
    from hexsandbox.world.obstacles import Obstacles
    from hexsandbox.world.step import reset_state

    m = Map.from_dict({"format": "hexsandbox.map/1", "name": "t", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
                       "targets": [], "obstacles": list(obstacles)})  # fmt: skip
    cfg = WorldConfig()
    state = reset_state(robot, np.zeros((1, 3)), Obstacles.from_maps([m]), cfg)
    world, infos = PhysicsWorld(robot), []
    for _ in range(steps):
        footholds = action_to_footholds(robot, np.asarray(action, dtype=np.float64)[None], state.phase)
        state, info = world.step(robot, state, footholds, controller, cfg)
        infos.append(info)
        if info.event[0] is not None:
            break
    return state, infos


def test_the_shipped_llc_walks_on_flat_ground_as_the_kinematic_world(robot):
    """The issue's bars for tripod walking on flat ground with the shipped LLC: stance slip at most
    7 mm per step, the body's height within 1 mm of the kinematic world's, foot tracking p95 under
    2 mm; and the body goes where the kinematic world says within a few millimetres per step."""
    from hexsandbox.controllers.leg import make_leg_controller

    state, infos = _walk(robot, make_leg_controller("learned", robot), [0.6, 0.0, 0.6, 0.0, 0.6, 0.0], 6)
    assert [i.event[0] for i in infos] == [None] * 6
    m = {k: np.concatenate([i.measures[k].ravel() for i in infos]) for k in infos[0].measures}
    assert m["slip"].max() <= 7e-3
    assert np.abs(m["height_error"]).max() <= 1e-3
    assert np.nanpercentile(m["tracking"], 95) < 2e-3
    assert m["body_error"].max() < 5e-3
    assert state.position[0, 0] > 0.6  # it walked: about 0.12 m a step
    assert np.all(m["peak_force"] < PhysicsConfig().force_limit)


def test_a_post_in_a_swing_foots_path_is_a_collision_named_by_part(robot):
    """A 0.3 m post between the left front foot and its foothold: the first contact ends the step,
    named as the kinematic world names it."""
    from hexsandbox.controllers.leg import ExactIK

    post = {"kind": "cylinder", "x": 0.6, "y": 0.6, "radius": 0.04, "height": 0.3}
    _, infos = _walk(robot, ExactIK(robot), [0.6, 0.0, 0.6, 0.0, 0.6, 0.0], 3, [post])
    assert len(infos) == 1
    info = infos[0]
    assert info.event[0] == "collision"
    assert info.part[0] in ("swing foot", "leg")
    assert info.obstacle[0] == 0
    assert "left_front" in info.detail[0] and "obstacle 0" in info.detail[0]
    assert 0 < info.ticks[0] < PhysicsConfig().ticks_per_waypoint * WorldConfig().gait.waypoints


def test_support_margin_is_the_distance_to_the_hull():
    from hexsandbox.physics.events import hull_edges, support_margin

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])  # one inside
    assert len(hull_edges(square)) == 4
    assert support_margin(np.array([0.5, 0.2]), square) == pytest.approx(0.2)
    assert support_margin(np.array([1.3, 0.5]), square) == pytest.approx(-0.3)
    assert support_margin(np.array([0.5, 0.5]), square[:2]) == -np.inf


def test_without_mujoco_the_error_says_how_to_install_it(monkeypatch):
    import sys

    from hexsandbox.physics import require_mujoco

    monkeypatch.setitem(sys.modules, "mujoco", None)  # what an absent package looks like to import
    with pytest.raises(ImportError, match=r"pip install 'hexsandbox\[physics\]'"):
        require_mujoco()


def test_an_evaluation_runs_in_physics_with_the_kinematic_outcomes():
    """Two short episodes of the suite in both worlds: the same outcomes, and the physics figures."""
    from hexsandbox.controllers.greedy import Greedy
    from hexsandbox.evaluation.evaluate import METRIC_KEYS, evaluate
    from hexsandbox.evaluation.physics_metrics import PHYSICS_KEYS
    from hexsandbox.evaluation.sim2sim import compare, outcome
    from hexsandbox.evaluation.suite import suite_maps

    maps = suite_maps(2)
    runs = {w: evaluate(Greedy(), maps, 2, max_steps=4, world=w, leg_controller="learned")
            for w in ("kinematic", "physics")}  # fmt: skip
    phys = runs["physics"].metrics()
    assert set(METRIC_KEYS) | set(PHYSICS_KEYS) == set(phys)
    assert set(runs["kinematic"].metrics()) == set(METRIC_KEYS)
    assert all(np.isfinite(phys[k]) for k in PHYSICS_KEYS)
    assert phys["tracking_p95_m"] < 5e-3 and phys["slip_p95_m"] < 7e-3  # issue 35: p95 < 5 mm
    assert [outcome(e) for e in runs["physics"].episodes] == [outcome(e) for e in runs["kinematic"].episodes]
    row = compare(runs["kinematic"], runs["physics"], {"kinematic": 0.01, "physics": 0.1})
    assert row["same_outcome"] == 1.0 and row["differing"] == []


@pytest.mark.filterwarnings("ignore:.*infinity.*")  # check_env on the unbounded observation, as test_gym_api
def test_the_env_takes_world_physics_with_the_same_spaces():
    from hexsandbox.core.maps import builtin_map
    from hexsandbox.env import HexapodNavEnv

    demo = builtin_map("demo")
    kin, phys = HexapodNavEnv(map=demo), HexapodNavEnv(map=demo, world="physics")
    assert phys.observation_space == kin.observation_space and phys.action_space == kin.action_space
    obs_k, _ = kin.reset(seed=3)
    obs_p, _ = phys.reset(seed=3)
    np.testing.assert_array_equal(obs_p, obs_k)  # the same start: the robot stands in the reference stance
    action = np.array([0.5, 0.0, 0.5, 0.0, 0.5, 0.0], dtype=np.float32)
    obs_p, _, terminated, _, info = phys.step(action)
    obs_k, *_ = kin.step(action)
    assert phys.observation_space.contains(obs_p) and not terminated
    assert set(info["physics"]) >= {"slip", "tracking", "body_error", "peak_force"}
    # One step later the two worlds' bodies are within a few millimetres of each other.
    assert np.linalg.norm(info["body_pose"][:3] - kin.state.position[0]) < 5e-3
    from gymnasium.utils.env_checker import check_env

    check_env(HexapodNavEnv(map=demo, world="physics"), skip_render_check=True)  # seeded: the same info


def test_the_plan_checks_are_the_kinematic_worlds(robot):
    """A foothold on an obstacle ends the step before any leg moves, in both worlds alike."""
    from hexsandbox.controllers.leg import ExactIK
    from hexsandbox.core.maps import Map
    from hexsandbox.core.obs import action_to_footholds
    from hexsandbox.physics.step import PhysicsWorld
    from hexsandbox.world.obstacles import Obstacles
    from hexsandbox.world.step import reset_state, step

    block = {"kind": "cylinder", "x": 0.72, "y": 0.6, "radius": 0.1, "height": 0.05}  # under left_front's
    m = Map.from_dict({"format": "hexsandbox.map/1", "name": "t", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
                       "targets": [], "obstacles": [block]})  # fmt: skip
    cfg = WorldConfig()
    state = reset_state(robot, np.zeros((1, 3)), Obstacles.from_maps([m]), cfg)
    footholds = action_to_footholds(robot, np.array([[0.6, 0.0, 0.6, 0.0, 0.6, 0.0]]), state.phase)
    _, kin = step(robot, state, footholds, ExactIK(robot), cfg)
    after, phys = PhysicsWorld(robot).step(robot, state, footholds, ExactIK(robot), cfg)
    for name in ("event", "part", "obstacle", "detail", "ticks"):
        assert getattr(phys, name)[0] == getattr(kin, name)[0], name
    assert phys.event[0] == "collision" and phys.part[0] == "foothold" and phys.ticks[0] == 0
    np.testing.assert_allclose(after.position, state.position, atol=1e-3)  # it stood still
    # Recorded tick by tick (as the sandbox records), no tick ran: arrays of no ticks, shaped as the
    # kinematic world's (which the env slices to the ticks run; a list of none made them 1-D).
    _, kin = step(robot, state, footholds, ExactIK(robot), cfg, record=True)
    _, phys = PhysicsWorld(robot).step(robot, state, footholds, ExactIK(robot), cfg, record=True)
    for name, ticks in phys.trajectory.items():
        assert ticks.shape == (0, *kin.trajectory[name].shape[1:]), name


def test_a_simulation_that_goes_unstable_is_noticed(robot, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT here
    sim = Sim(robot, [], PhysicsConfig(), WorldConfig())
    sim.set_pose(np.array([0.0, 0.0, 0.96]), np.eye(3), robot.reference_feet)
    sim.advance(sim.lengths())
    assert not sim.diverged()
    sim.model.opt.timestep = 0.05  # far beyond what the servos stand
    assert any(sim.advance(sim.lengths() + 0.05) or sim.diverged() for _ in range(20))


def test_the_fall_check_works_out_the_hull_again_where_the_feet_down_have_moved(monkeypatch):
    """The six feet down at the end of a step are not those of its start: a hull kept from the start
    (one foot a corner then, inside the hull now) put an edge through the stance and counted a fall
    on flat ground (open-5022 of the validation maps, step 15)."""
    from hexsandbox.physics import events

    monkeypatch.setattr(events, "support_feet", lambda sim, cfg: np.ones(6, dtype=bool))  # all down
    start = np.array([[1.74, 0.97], [0.86, 1.05], [0.79, 0.80], [2.02, -0.04], [1.14, -0.61], [1.07, -0.35]])
    end = np.array([[1.95, 0.94], [0.86, 1.05], [0.99, 0.88], [2.02, -0.04], [1.57, -0.47], [1.07, -0.35]])
    body = np.array([1.39, 0.33, 0.96])
    assert events.support_margin(body[:2], end) > 0.3  # deep inside the stance at the step's end
    check = events.FallCheck(PhysicsConfig(), hip_height=0.96, margin=0.05)
    for feet in (start, end):
        assert check(None, body, np.eye(3), np.concatenate([feet, np.zeros((6, 1))], 1)) is None
