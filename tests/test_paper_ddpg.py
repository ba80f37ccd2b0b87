"""The paper's DDPG on open ground: the ``empty`` map family it is checked on (named like the other
families, outside the suite, validation and training draws) and the ``paper-open`` preset (the
paper's numbers but for the change its docstring states)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.core.families import (
    FAMILIES,
    FIRST_TARGET_DISTANCE,
    draw_family_map,
    family_map,
    family_of,
    named_map,
)
from hexsandbox.evaluation.evaluate import evaluate, family_table, resolve_maps
from hexsandbox.evaluation.suite import held_out_maps, suite_maps
from hexsandbox.learning.config import CONFIGS, PAPER, PAPER_OPEN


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


def test_paper_open_is_the_paper_but_for_its_stated_change() -> None:
    assert CONFIGS["paper-open"] is PAPER_OPEN and CONFIGS["paper"] is PAPER
    paper, changed = PAPER.to_dict(), PAPER_OPEN.to_dict()
    differs = {(section, name): (value, changed[section][name])
               for section, fields in paper.items() if isinstance(fields, dict)
               for name, value in fields.items() if value != changed[section][name]}  # fmt: skip
    assert differs == PAPER_OPEN_CHANGES
    # The paper's own numbers stay the paper's.
    a = PAPER.algo
    assert (a.batch_size, a.buffer_size, a.actor_lr, a.critic_lr, a.gamma) == (128, 10_000, 1e-4, 1e-3, 0.99)
    assert (a.ou_theta, a.ou_sigma, a.twin_critics, a.updates_per_transition) == (0.15, 0.2, False, 1.0)


PAPER_OPEN_CHANGES = {("algo", "ou_sigma"): (0.2, 0.05), ("algo", "twin_critics"): (False, True)}
