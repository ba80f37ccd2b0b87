"""The ablations of a learned cell policy and the ``rules`` baseline
(hexsandbox.controllers.ablation, ``hexsandbox eval --ablate / --no-shield``): each replaces one part
of the acting path and keeps the others."""

from __future__ import annotations

import numpy as np
import pytest

from hexsandbox.controllers.ablation import AblatedPolicy, Rules
from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.controllers.networks import _masked
from hexsandbox.controllers.policies import load_policy
from hexsandbox.core.families import family_map
from hexsandbox.env import HexapodNavVectorEnv
from hexsandbox.evaluation.evaluate import _ablated, evaluate


@pytest.fixture(scope="module")
def shipped() -> LearnedPolicy:
    """The cell policy (policies/hlc-cells.pt), whose joint reading ``rules`` is."""
    policy = load_policy("cells")
    assert isinstance(policy, LearnedPolicy)
    return policy


@pytest.fixture(scope="module")
def observations(shipped: LearnedPolicy) -> np.ndarray:
    """Observations ``(n, 1759)`` along the shipped policy's walk on maps with tall and low obstacles."""
    maps = [family_map(f, 5001) for f in ("forest", "wall_gaps", "low_field", "stepping")]
    env = HexapodNavVectorEnv(4, maps=maps, leg_controller="exact", seed=0)
    obs, _ = env.reset(seed=0)
    seen = []
    for _ in range(12):
        seen.append(obs)
        obs, *_ = env.step(shipped.act(obs))
    env.close()
    return np.concatenate(seen)


def test_rules_is_the_shipped_reading_with_every_score_zero(shipped, observations) -> None:
    zero = AblatedPolicy(shipped, "zero")
    np.testing.assert_array_equal(Rules().act(observations), zero.act(observations))
    assert load_policy("rules").name == "rules"
    # The network decides something: its actions are not the rules'.
    assert not np.array_equal(shipped.act(observations), zero.act(observations))


def test_random_scores_are_seeded(shipped, observations) -> None:
    a, b = AblatedPolicy(shipped, "random", seed=3), AblatedPolicy(shipped, "random", seed=3)
    np.testing.assert_array_equal(a.act(observations), b.act(observations))
    other = AblatedPolicy(shipped, "random", seed=4).act(observations)
    assert not np.array_equal(a.act(observations), other)


def test_no_joint_reading_is_each_leg_s_best_allowed_candidate(shipped, observations) -> None:
    actor = shipped.actor
    o = observations
    ph = actor.cells.geometry.phase_numpy(o)
    allowed, _ = actor.cells.mask_numpy(o, ph)
    per_leg = actor._per_leg(ph, _masked(actor.scores_numpy(o, ph), allowed))
    expected = actor.cells.to_action_numpy(per_leg, ph)
    # (the same operations; float32 rounding differs in the last bit on one thread)
    np.testing.assert_allclose(AblatedPolicy(shipped, joint=False).act(o), expected, rtol=0, atol=1e-6)
    assert AblatedPolicy(shipped, joint=False).name.endswith("[no joint reading]")


def test_ablations_refuse_what_they_cannot_ablate(shipped) -> None:
    with pytest.raises(ValueError, match="cell or stance policy"):
        AblatedPolicy(load_policy("greedy"), "zero")
    with pytest.raises(ValueError, match="ablate must be"):
        AblatedPolicy(shipped, "ones")
    with pytest.raises(ValueError, match="needs a learned cell or stance policy"):
        _ablated(["planner"], [load_policy("planner")], "zero", True, 0)
    names, policies = _ablated(["planner", "cells"], [load_policy("planner"), shipped], None, False, 0)
    assert names == ["planner", "cells --no-shield"] and isinstance(policies[1], AblatedPolicy)


def test_rules_walk_without_clashing() -> None:
    result = evaluate(Rules(), [family_map("open", 5002)], 1, leg_controller="exact", max_steps=40,
                      record=True)  # fmt: skip
    assert result.metrics()["clash_rate"] == 0.0
    path = result.records[0].body_path
    assert np.linalg.norm(path[-1, :2] - path[0, :2]) > 0.5  # it walks: the rules choose steps
