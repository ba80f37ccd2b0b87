"""The paper's DDPG on open ground: the ``empty`` map family it is checked on (named like the other
families, outside the suite, validation and training draws) and the ``paper`` preset (the paper's
numbers, its output range among them)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.core.families import (
    FAMILIES,
    FIRST_TARGET_DISTANCE,
    draw_family_map,
    family_map,
    family_of,
    named_map,
)
from hexsandbox.core.obs import OBS_SIZE, action_to_footholds
from hexsandbox.core.robot import load_robot, swing_legs
from hexsandbox.env.nav import HexapodNavVectorEnv
from hexsandbox.evaluation.evaluate import evaluate, family_table, resolve_maps
from hexsandbox.evaluation.suite import held_out_maps, suite_maps
from hexsandbox.learning.config import CONFIGS, PAPER
from hexsandbox.learning.ddpg import Learner


def test_empty_maps_are_open_ground_with_the_first_target_3_to_6_m_away() -> None:
    maps = [family_map("empty", seed) for seed in range(40)]
    assert all(m.name == f"empty-{k}" and family_of(m) == "empty" for k, m in enumerate(maps))
    assert all(not m.obstacles and len(m.targets) == 1 for m in maps)
    distances = [math.hypot(m.targets[0].x - m.start.x, m.targets[0].y - m.start.y) for m in maps]
    assert all(FIRST_TARGET_DISTANCE[0] <= d <= FIRST_TARGET_DISTANCE[1] for d in distances)
    bearings = [math.remainder(math.atan2(m.targets[0].y, m.targets[0].x) - m.start.yaw, math.tau)
                for m in maps]  # fmt: skip
    assert min(bearings) < -2.0 and max(bearings) > 2.0  # targets behind the robot too, not only ahead
    assert family_map("empty", 7) == maps[7] and named_map("empty-7") == maps[7]
    assert resolve_maps(["empty-0..39"], None, 0, 0.0) == maps


def test_empty_maps_stay_out_of_the_suite_validation_and_training_draws() -> None:
    assert "empty" not in FAMILIES
    assert all(family_of(m) != "empty" for m in suite_maps() + held_out_maps())
    rng = np.random.default_rng(0)
    assert all(family_of(draw_family_map(rng)) in FAMILIES for _ in range(30))
    with pytest.raises(ValueError, match="unknown map family"):
        family_map("void", 0)


def test_greedy_reaches_the_first_target_on_open_ground_and_the_table_has_a_row_for_it() -> None:
    maps = [family_map("empty", seed) for seed in range(4)]
    result = evaluate(Greedy(), maps, leg_controller="exact", num_envs=4)
    assert result.metrics()["success_rate"] == 1.0 and result.metrics()["clash_rate"] == 0.0
    assert "| empty | greedy |" in family_table({"greedy": result})


def test_paper_is_the_papers_numbers() -> None:
    assert CONFIGS["paper"] is PAPER
    a = PAPER.algo
    assert (a.batch_size, a.buffer_size, a.actor_lr, a.critic_lr, a.gamma) == (128, 10_000, 1e-4, 1e-3, 0.99)
    assert (a.ou_theta, a.ou_sigma, a.twin_critics, a.updates_per_transition) == (0.15, 0.2, False, 1.0)
    assert (a.input_noise, a.output_noise, PAPER.policy.hidden) == (0.01, 0.01, (256, 256, 256))


def test_the_papers_actor_puts_its_footholds_within_a_tenth_of_a_metre_noise_and_all(tmp_path: Path) -> None:
    """§VI: "The value of output actions of the network are in range of [-0.1, 0.1]": the actor's
    tanh is scaled to ±0.1 m about the nominal footholds, the OU noise is in those units and clipped
    to them, and the policy file carries the range (an older file, without it, acts on the whole)."""
    assert PAPER.policy.action_range == 0.1
    learner = Learner(PAPER.with_fields(hidden=(16, 16, 16)))
    torch.nn.init.constant_(learner.actor.net[-1].bias, 5.0)  # a saturated actor: every output at its end
    robot = load_robot()
    obs = np.zeros((1, OBS_SIZE), np.float32)
    for explore in (False, True, True, True):
        action = learner.act(obs, explore)
        offsets = (
            action_to_footholds(robot, action, np.zeros(1, int))
            - robot.reference_feet[swing_legs(np.zeros(1, int)), :2]
        )
        assert np.abs(offsets).max() <= 0.1 + 1e-6
    assert np.abs(offsets).max() == pytest.approx(0.1, abs=1e-6)  # it reaches the range's end
    path = save_policy(tmp_path / "p.pt", learner.actor, (16, 16, 16), "paper", "paper", {})
    loaded = LearnedPolicy.load(path)
    np.testing.assert_allclose(loaded.act(obs), learner.act(obs, False), rtol=1e-6)
    whole = Learner(PAPER.with_fields(hidden=(16, 16, 16), action_range=0.0))
    assert "action_gain" not in whole.actor.state_dict()
    torch.nn.init.constant_(whole.actor.net[-1].bias, 5.0)
    assert np.abs(whole.act(obs, False)).min() > 0.99  # the env's range: 0.40 m along, 0.25 m across
    with pytest.raises(ValueError, match="action_range"):
        PAPER.with_fields(action_range=0.1, arch="cells")


def _clash_steps(action_range: float) -> list[int | None]:
    """The step at which each of 4 open-ground episodes ended on a clash under the paper's OU noise
    around a zero actor (None: it ran its 200 steps), the actor's range ``action_range`` [m]."""
    learner = Learner(PAPER.with_fields(hidden=(16, 16, 16), num_envs=4, action_range=action_range), seed=0)
    torch.nn.init.zeros_(learner.actor.net[-1].weight)
    torch.nn.init.zeros_(learner.actor.net[-1].bias)
    maps = [family_map("empty", 1000 + k) for k in range(4)]
    env = HexapodNavVectorEnv(4, maps=maps, leg_controller="exact", max_steps=200, seed=0)
    obs, _ = env.reset(seed=0)
    ended: list[int | None] = [None] * 4
    for t in range(200):
        obs, _, terminated, _, info = env.step(learner.act(obs, explore=True))
        for w in np.flatnonzero(terminated):
            ended[w] = t if ended[w] is None else ended[w]
        if all(e is not None for e in ended):
            break
    return ended


def test_under_the_papers_noise_its_own_range_keeps_episodes_going_and_the_whole_range_ends_them() -> None:
    """What stopped the paper's DDPG (issue 33): with the actor spanning the env's whole range
    (0.40 m along, 0.25 m across) the paper's OU noise (sigma 0.2) draws refused stances and ends
    every episode early; within the paper's ±0.1 m it ends none on open ground."""
    assert all(e is not None and e < 120 for e in _clash_steps(0.0))
    assert _clash_steps(0.1) == [None] * 4
