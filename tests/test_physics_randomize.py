"""Randomized physics (``hexsandbox.physics.randomize``): the draw, the model it builds, the latency."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.core.maps import Map
from hexsandbox.core.robot import load_robot
from hexsandbox.env import HexapodNavEnv, NavCore
from hexsandbox.evaluation.evaluate import evaluate
from hexsandbox.evaluation.suite import suite_maps
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.physics.randomize import (
    PhysicsRandomization,
    draw_physics,
    episode_seed,
)
from hexsandbox.physics.sim import Sim
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.step import WorldConfig, reset_state


def _inside(value: float, r: tuple[float, float]) -> bool:
    return r[0] <= value <= r[1]


def test_draw_is_deterministic_and_inside_its_ranges():
    ranges, base = PhysicsRandomization(), PhysicsConfig()
    draws = [draw_physics((0, k)) for k in range(40)]
    assert draws == [draw_physics((0, k)) for k in range(40)]
    assert draws[0] != draws[1] and draws[0] != draw_physics((1, 0))
    for d in draws:
        assert _inside(d.body_mass_scale, ranges.body_mass_scale)
        assert len(d.leg_mass_scale) == 6
        assert all(_inside(s, ranges.leg_mass_scale) for s in d.leg_mass_scale)
        assert _inside(d.config.friction, ranges.friction)
        assert _inside(d.stiffness_scale, ranges.stiffness_scale)
        assert _inside(d.damping_scale, ranges.damping_scale)
        assert _inside(d.config.force_limit, ranges.force_limit)
        assert _inside(d.config.contact_solref[0], ranges.contact_timeconst)
        assert d.latency_ticks in range(5)  # 0-40 ms in 10 ms ticks
        # Only the drawn fields differ from the base config.
        drawn = {"friction", "force_limit", "contact_solref"}
        assert all(getattr(d.config, f.name) == getattr(base, f.name)
                   for f in dataclasses.fields(base) if f.name not in drawn)  # fmt: skip
    assert {d.latency_ticks for d in draws} == set(range(5))
    assert set(draws[0].as_dict()) >= {"friction", "kp", "latency_s", "force_limit_n", "contact_timeconst_s"}


def test_episode_seed_reads_the_generator_without_drawing():
    rng = np.random.default_rng([3, 7])
    assert episode_seed(rng) == (3, 7)
    assert rng.random() == np.random.default_rng([3, 7]).random()


def _sim(draw=None) -> Sim:
    return Sim(load_robot(), [], PhysicsConfig(), WorldConfig(), draw)


def test_off_leaves_the_model_unchanged_and_a_draw_scales_it():
    nominal, again = _sim(), _sim(None)
    for field in ("body_mass", "body_inertia", "actuator_gainprm", "actuator_biasprm", "geom_friction",
                  "geom_solref", "jnt_actfrcrange", "dof_invweight0"):  # fmt: skip
        assert np.array_equal(getattr(nominal.model, field), getattr(again.model, field))
    draw = draw_physics((0, 1))
    sim = _sim(draw)
    body = sim.body
    assert sim.model.body_mass[body] == pytest.approx(nominal.model.body_mass[body] * draw.body_mass_scale)
    total = nominal.model.body_subtreemass[body]
    assert sim.model.body_subtreemass[body] != pytest.approx(total)  # derived constants recomputed
    kp = nominal.model.actuator_gainprm[sim.actuators.ravel(), 0]
    assert sim.model.actuator_gainprm[sim.actuators.ravel(), 0] == pytest.approx(kp * draw.stiffness_scale)
    kv = nominal.model.actuator_gainprm[sim.rates.ravel(), 0]
    assert sim.model.actuator_biasprm[sim.rates.ravel(), 2] == pytest.approx(-kv * draw.damping_scale)
    assert sim.model.geom_friction[sim.soles, 0] == pytest.approx(draw.config.friction)
    assert sim.model.jnt_actfrcrange[:, 1].max() == pytest.approx(draw.config.force_limit)


@pytest.mark.parametrize("k", [0, 2])
def test_latency_delays_the_applied_command_by_k_ticks(k):
    base = draw_physics((0, 0))
    # The latency alone: the drive's lag, backlash and velocity limit off.
    ideal = dataclasses.replace(base.config, servo_bandwidth=np.inf, backlash=0.0, velocity_limit=np.inf)
    draw = dataclasses.replace(base, latency_ticks=k, config=ideal)
    sim = _sim(draw)
    empty = Map.from_dict({"format": "hexsandbox.map/1", "name": "empty", "targets": [], "obstacles": [],
                           "start": {"x": 0.0, "y": 0.0, "yaw": 0.0}})  # fmt: skip
    state = reset_state(load_robot(), np.zeros((1, 3)), Obstacles.from_maps([empty]), WorldConfig())
    sim.set_pose(state.position[0], state.rotation[0], state.feet_body[0])
    start = sim.setpoints()
    commands = [start + 0.002 * (t + 1) for t in range(5)]
    applied = []
    for c in commands:
        sim.advance(c)
        applied.append(sim.setpoints())
    for t in range(5):
        expected = commands[t - k] if t >= k else start
        np.testing.assert_allclose(applied[t], expected, atol=1e-9)


def test_a_randomized_episode_runs_with_its_seed_s_draw():
    core = NavCore(2, "exact", world_kind="physics", randomize=True)
    maps = suite_maps(2)
    core.reset_worlds([0, 1], maps, [np.random.default_rng([0, k]) for k in range(2)])
    assert core.draws == [draw_physics((0, 0)), draw_physics((0, 1))]
    for _ in range(2):
        _, _, terminated, _, info = core.step(np.zeros((2, 6)))
    assert np.isfinite(core.state.position).all()
    assert [s.draw for s in core.physics.sims] == core.draws
    assert core.physics.sims[0].latency == core.draws[0].latency_ticks
    nominal = NavCore(1, "exact", world_kind="physics")
    nominal.reset_worlds([0], maps[:1], [np.random.default_rng([0, 0])])
    assert nominal.draws == [None]
    assert np.array_equal(nominal.target, core.target[:1])  # the draw takes nothing from the targets' stream
    with pytest.raises(ValueError, match="physics"):
        NavCore(1, "exact", randomize=True)


def test_the_env_and_the_evaluator_take_randomize():
    env = HexapodNavEnv(map=suite_maps(1)[0], leg_controller="exact", world="physics", randomize=True)
    _, info = env.reset(seed=5)
    assert info["physics_draw"] == env.core.draws[0].as_dict()
    _, _, _, _, step_info = env.step(np.zeros(6, dtype=np.float32))
    assert "physics" in step_info
    _, again = HexapodNavEnv(map=suite_maps(1)[0], leg_controller="exact", world="physics",
                             randomize=True).reset(seed=5)  # fmt: skip
    assert again["physics_draw"] == info["physics_draw"]
    assert "physics_draw" not in HexapodNavEnv(leg_controller="exact", world="physics").reset(seed=5)[1]
    result = evaluate(Greedy(), suite_maps(2), leg_controller="exact", max_steps=2, world="physics",
                      randomize=True)  # fmt: skip
    assert [e.steps for e in result.episodes] == [2, 2]
