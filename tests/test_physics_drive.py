"""The physics world's drive and sensing model (issue 35): a realistic reflected inertia held still by
the learned LLC, the velocity limit, the backlash and the encoders, and true falls told apart from
support-margin warnings."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hexsandbox.controllers.leg import make_leg_controller
from hexsandbox.core.maps import Map
from hexsandbox.core.obs import action_to_footholds
from hexsandbox.core.robot import body_to_leg, fk_leg, load_robot
from hexsandbox.physics import events
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.physics.sim import Sim
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.step import WorldConfig, reset_state


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _standing(robot, cfg: PhysicsConfig) -> tuple[Sim, np.ndarray]:
    """A sim of ``cfg`` standing in the reference stance, and its feet in BCS ``(6, 3)``."""
    sim = Sim(robot, [], cfg, WorldConfig())
    feet = robot.reference_feet.copy()
    feet[:, 2] = -WorldConfig().gait.hip_height
    sim.set_pose(np.array([0.0, 0.0, WorldConfig().gait.hip_height]), np.eye(3), feet)
    return sim, feet


def _hold_lifted(robot, cfg: PhysicsConfig, ticks: int = 200) -> tuple[float, float]:
    """Lift one tripod 0.1 m and hold it there with the learned LLC, fed as the step feeds it (the
    encoders and its own FK, or the simulated lengths and feet); returns the lifted feet's largest
    error [m] and the slides' largest speed [m/s] over the last 50 ticks."""
    sim, feet = _standing(robot, cfg)
    llc = make_leg_controller("learned", robot)
    target = body_to_leg(robot, feet)
    target[[0, 2, 4]] = body_to_leg(robot, feet + np.array([0.0, 0.0, 0.1]))[[0, 2, 4]]
    estimate = target.copy()
    error, speed = 0.0, 0.0
    for t in range(ticks):
        if cfg.sense_encoders:
            lengths = sim.encoders()
            estimate = fk_leg(robot, lengths, estimate)[0]
        else:
            lengths, estimate = sim.lengths(), body_to_leg(robot, sim.feet_body())
        sim.advance(np.clip(llc.tick(lengths, estimate, target), robot.home, robot.home + robot.stroke))
        assert not sim.diverged()
        if t >= ticks - 50:
            miss = np.linalg.norm(body_to_leg(robot, sim.feet_body()) - target, axis=-1)[[0, 2, 4]]
            error = max(error, float(miss.max()))
            speed = max(speed, float(np.abs(sim.data.qvel[sim.slide_dof]).max()))
    return error, speed


def test_the_learned_llc_holds_still_at_a_realistic_reflected_inertia(robot):
    """At the default 20 kg, fed its encoders and its own forward kinematics, the learned LLC holds a
    lifted tripod still within a few millimetres; fed the simulated feet instead (the model before),
    it rings: it puts the loop closures' give back into the set-point."""
    cfg = PhysicsConfig()
    assert cfg.armature <= 20.0 and cfg.sense_encoders
    error, speed = _hold_lifted(robot, cfg)
    assert error < 3e-3 and speed < 0.01
    ringing, speed = _hold_lifted(robot, dataclasses.replace(cfg, sense_encoders=False))
    assert ringing > 5e-3 and speed > 0.1


def test_stepping_in_place_tracks_and_settles(robot):
    """Three tripod steps in place with the default drive model and the learned LLC: no event, the
    feet tracked to p95 < 5 mm (the issue's bar), and the robot still at the end."""
    from hexsandbox.physics.step import PhysicsWorld

    empty = Map.from_dict({"format": "hexsandbox.map/1", "name": "t", "targets": [], "obstacles": [],
                           "start": {"x": 0.0, "y": 0.0, "yaw": 0.0}})  # fmt: skip
    cfg = WorldConfig()
    state = reset_state(robot, np.zeros((1, 3)), Obstacles.from_maps([empty]), cfg)
    world, llc, tracking = PhysicsWorld(robot), make_leg_controller("learned", robot), []
    for _ in range(3):  # action 0: the reference stance's footholds, where the feet stand
        footholds = action_to_footholds(robot, np.zeros((1, 6)), state.phase)
        state, info = world.step(robot, state, footholds, llc, cfg)
        assert info.event[0] is None
        tracking.append(info.measures["tracking"].ravel())
    assert np.nanpercentile(np.concatenate(tracking), 95) < 5e-3
    sim = world.sims[0]
    assert np.abs(sim.data.qvel[sim.slide_dof]).max() < 0.01


def test_the_velocity_limit_holds_friction_opposes_and_the_backlash_is_lost_motion(robot):
    cfg = dataclasses.replace(PhysicsConfig(), latency_ticks=0, servo_bandwidth=np.inf, encoder_noise=0.0)
    sim, feet = _standing(robot, cfg)
    # The robot in the air without gravity: the thigh's motion is the drive's alone.
    sim.model.opt.gravity[:] = 0.0
    sim.set_pose(np.array([0.0, 0.0, 1.5]), np.eye(3), feet)
    far = sim.lengths()
    far[0, 0] += 0.1  # 0.1 m out in one tick: 10 m/s asked
    fastest, rates = 0.0, []
    for _ in range(20):
        before = sim.setpoints()[0, 0]
        sim.advance(far)
        rates.append((sim.setpoints()[0, 0] - before) / cfg.control_period)
        if rates[-1] > 0.1:  # moving out: the nut's friction pulls back
            assert sim.data.qfrc_applied[sim.slide_dof[0, 0]] == pytest.approx(-cfg.friction_loss, rel=1e-3)
        fastest = max(fastest, float(np.abs(sim.data.qvel[sim.slide_dof[0, 0]])))
    # The set-point moves at the limit, no faster, until it is there; the rod, its force saturated at
    # the start, overshoots that speed briefly as it catches up.
    assert max(rates) == pytest.approx(cfg.velocity_limit)
    assert sim.setpoints()[0, 0] == pytest.approx(far[0, 0] - cfg.backlash / 2)  # the play taken up
    assert cfg.velocity_limit * 0.9 < fastest <= cfg.velocity_limit * 1.25
    # Back by the play: the motor turns across it, the rod's set-point does not move; the encoder
    # (on the motor) reads the motor's side, half the play short of the rod's.
    held = sim.setpoints()[0, 0]
    back = far.copy()
    back[0, 0] -= cfg.backlash
    for _ in range(5):
        sim.advance(back)
    assert sim.setpoints()[0, 0] == pytest.approx(held, abs=1e-9)
    assert sim.encoders()[0, 0] - sim.lengths()[0, 0] == pytest.approx(-0.5 * cfg.backlash, abs=1e-6)


def test_a_margin_warning_is_not_a_fall_but_the_body_on_the_ground_is(robot, monkeypatch):
    """The centre of mass near the support polygon's edge is a warning by default (a fall with
    ``margin_falls``, the rule before); the body's disc on the ground is a true fall."""
    sim, _ = _standing(robot, PhysicsConfig())
    pos, rot = sim.pose()
    feet = sim.feet_world()
    monkeypatch.setattr(events, "support_feet", lambda sim, cfg: np.array([1, 0, 1, 0, 1, 0], dtype=bool))
    near_edge = pos.copy()
    near_edge[0] = feet[[0, 2, 4], 0].max() - 0.02  # 2 cm inside the front of the tripod, or out
    check = events.FallCheck(PhysicsConfig(), WorldConfig().gait.hip_height, margin=0.05)
    assert check(sim, pos, rot, feet) is None and not check.warned  # upright, deep inside
    assert check(sim, near_edge, rot, feet) is None and check.warned and check.least_margin < 0.05
    strict = events.FallCheck(PhysicsConfig().ideal_drives(), WorldConfig().gait.hip_height, margin=0.05)
    assert strict(sim, near_edge, rot, feet).event == "fall"
    assert events.ground_touch(sim, PhysicsConfig()) is None  # standing: no part on the ground
    sim.data.qpos[sim.root_qpos + 2] = 0.08  # the body let down onto the ground
    sim.mj.mj_kinematics(sim.model, sim.data)
    assert events.ground_touch(sim, PhysicsConfig()) == "the body"
    fall = check(sim, *sim.pose(), sim.feet_world())
    assert fall is not None and fall.event == "fall" and "body" in fall.detail


def test_the_compliant_stance_softens_the_legs_on_the_ground_only(robot):
    cfg = dataclasses.replace(PhysicsConfig(), stance_stiffness=0.3, stance_damping=2.0)
    sim, _ = _standing(robot, cfg)
    built = _standing(robot, PhysicsConfig())[0].model
    kp, kv = built.actuator_gainprm[sim.actuators, 0], built.actuator_gainprm[sim.rates, 0]
    sim.set_stance(np.array([0, 1, 0, 1, 0, 1], dtype=bool))  # tripod A in the air
    gain = sim.model.actuator_gainprm
    np.testing.assert_allclose(gain[sim.actuators[[1, 3, 5]], 0], 0.3 * kp[[1, 3, 5]])
    np.testing.assert_allclose(gain[sim.rates[[1, 3, 5]], 0], 2.0 * np.sqrt(0.3) * kv[[1, 3, 5]])
    np.testing.assert_allclose(gain[sim.actuators[[0, 2, 4]], 0], kp[[0, 2, 4]])
    np.testing.assert_allclose(sim.model.actuator_biasprm[sim.actuators, 1], -gain[sim.actuators, 0])
