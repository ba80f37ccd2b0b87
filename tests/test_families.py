"""Map families (hexsandbox.core.families): valid, deterministic, passable maps of every family; the
suite and validation maps built from them; the env drawing them; per-family metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hexsandbox.core.families import (
    FAMILIES,
    FIRST_TARGET_DISTANCE,
    PASSAGE_HALF_WIDTH,
    check_family_map,
    draw_family_map,
    family_map,
    family_of,
    is_tall,
    reachable,
)
from hexsandbox.core.maps import (
    LOW_HEIGHTS,
    START_CLEARANCE,
    TARGET_CLEARANCE,
    Cylinder,
    Map,
    Pose2,
    Target,
    Wall,
    builtin_map,
    clearance,
    load_map,
)
from hexsandbox.evaluation.suite import (
    HANDMADE,
    SUITE_PER_FAMILY,
    SUITE_SEEDS,
    VALIDATION_SEED,
    suite_maps,
    validation_maps,
)

SEEDS = range(30)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_draws_valid_passable_maps(family: str) -> None:
    for seed in SEEDS:
        m = family_map(family, seed)
        assert m.name == f"{family}-{seed}" and family_of(m) == family
        assert load_map(json.loads(m.to_json())) == m  # a valid hexsandbox.map/1 file
        assert m.targets and m.obstacles
        assert clearance(m, m.start.x, m.start.y) >= START_CLEARANCE
        xy = np.array([(t.x, t.y) for t in m.targets])
        assert np.all(clearance(m, xy[:, 0], xy[:, 1]) >= TARGET_CLEARANCE)
        d = np.hypot(xy[0, 0] - m.start.x, xy[0, 1] - m.start.y)
        assert FIRST_TARGET_DISTANCE[0] <= d <= FIRST_TARGET_DISTANCE[1]
        assert reachable(m).all()
        # Tall ones are really tall, low ones steppable.
        for o in m.obstacles:
            assert is_tall(o) == (o.height > LOW_HEIGHTS[1]) and o.height >= LOW_HEIGHTS[0]
        assert check_family_map(m) is None


@pytest.mark.parametrize("family", FAMILIES)
def test_family_maps_are_deterministic_and_vary(family: str) -> None:
    assert family_map(family, 7) == family_map(family, 7)
    assert len({family_map(family, s).to_json().split("\n", 3)[3] for s in range(5)}) == 5


def test_families_hold_what_they_claim() -> None:
    """A few structural facts per family over the seeds."""
    for seed in SEEDS:
        low_field = family_map("low_field", seed)
        assert all(not is_tall(o) for o in low_field.obstacles)
        assert sum(isinstance(o, Wall) and o.length >= 3.0 for o in low_field.obstacles) >= 2
        stepping = family_map("stepping", seed)
        assert all(not is_tall(o) for o in stepping.obstacles) and len(stepping.obstacles) >= 10
        for k, o in enumerate(stepping.obstacles):  # clear gaps of at least 0.25 m between stones
            others = stepping.obstacles[:k] + stepping.obstacles[k + 1 :]
            if isinstance(o, Cylinder):
                assert clearance(others, o.x, o.y) >= o.radius + 0.25 - 1e-3
        forest = family_map("forest", seed)
        tall = [o for o in forest.obstacles if is_tall(o)]
        assert len(tall) >= 6 and all(isinstance(o, Cylinder) for o in tall)
        for k, o in enumerate(tall):  # passages of at least 1.8 m between tall trees
            assert clearance(tall[:k] + tall[k + 1 :], o.x, o.y) >= o.radius + 1.8
        for family in ("corridor", "dead_end", "wall_gaps", "behind_wall"):
            assert any(is_tall(o) and isinstance(o, Wall) for o in family_map(family, seed).obstacles)


def test_reachability_check_sees_walled_in_and_narrow_gaps() -> None:
    box = [Wall(3.0, 0.0, np.pi / 2, 4.0, 0.2, 1.0), Wall(5.0, 0.0, np.pi / 2, 4.0, 0.2, 1.0),
           Wall(4.0, 2.0, 0.0, 2.2, 0.2, 1.0), Wall(4.0, -2.0, 0.0, 2.2, 0.2, 1.0)]  # fmt: skip
    inside = Map("box", Pose2(0, 0, 0), (Target(4.0, 0.0),), tuple(box))
    assert not reachable(inside).any()
    low_box = inside.with_obstacles([Wall(o.x, o.y, o.yaw, o.length, o.thickness, 0.08) for o in box])
    assert reachable(low_box).all()  # low walls are stepped over
    for gap, ok in ((1.6, False), (2.3, True)):  # a wall across the way, 30 m each side of a gap at 0
        walls = [Wall(2.5, s * (gap / 2 + 15.0), np.pi / 2, 30.0, 0.2, 1.0) for s in (-1, 1)]
        m = Map("gap", Pose2(0, 0, 0), (Target(5.0, 0.0),), tuple(walls))
        assert bool(reachable(m)[0]) == ok, gap
    assert 2 * PASSAGE_HALF_WIDTH > 1.6  # the robot's width


def test_family_errors_and_draws() -> None:
    with pytest.raises(ValueError, match="corridor"):
        family_map("maze", 0)
    rng = np.random.default_rng(3)
    drawn = [family_of(draw_family_map(rng)) for _ in range(60)]
    assert set(drawn) == set(FAMILIES)
    a = [draw_family_map(np.random.default_rng(1)).name for _ in range(2)]
    assert a[0] == a[1]
    assert {family_of(draw_family_map(rng, ["forest"])) for _ in range(3)} == {"forest"}
    assert family_of(builtin_map("wall_gap")) == "handmade"
    assert family_of("random-12") == "random" and family_of("my map") == "other"


def test_suite_and_validation_cover_every_family_with_disjoint_seeds() -> None:
    full = suite_maps()
    assert len(full) >= 100 and len(full) == len(HANDMADE) + len(FAMILIES) * len(SUITE_SEEDS)
    counts = {f: sum(family_of(m) == f for m in full) for f in FAMILIES}
    assert all(n >= 12 for n in counts.values()) and SUITE_PER_FAMILY >= 12
    # A short run sees every hand-made map and every family.
    short = suite_maps(len(HANDMADE) + len(FAMILIES))
    assert [family_of(m) for m in short] == ["handmade"] * len(HANDMADE) + list(FAMILIES)
    validation = validation_maps(2 * len(FAMILIES))
    assert [family_of(m) for m in validation] == list(FAMILIES) * 2
    assert validation[0].name == f"{FAMILIES[0]}-{VALIDATION_SEED}"
    assert {m.name for m in validation}.isdisjoint(m.name for m in full)
    assert VALIDATION_SEED > max(SUITE_SEEDS)


def test_env_draws_family_maps() -> None:
    from hexsandbox.env import HexapodNavVectorEnv
    from hexsandbox.env.nav import HexapodNavEnv

    env = HexapodNavVectorEnv(2, maps="families", leg_controller="exact", seed=4, max_steps=3)
    obs, _ = env.reset(seed=4)
    names = [m.name for m in env.core.maps]
    assert all(family_of(n) in FAMILIES for n in names)
    for _ in range(4):  # past the step limit: fresh family maps
        obs, reward, term, trunc, info = env.step(np.zeros((2, 6)))
        assert obs.shape == (2, 1759) and np.isfinite(obs).all()
    assert all(family_of(m) in FAMILIES for m in env.core.maps) and env.core.maps != names
    env2 = HexapodNavVectorEnv(2, maps="families", leg_controller="exact", seed=4, max_steps=3)
    env2.reset(seed=4)
    assert [m.name for m in env2.core.maps] == names  # same seed, same maps
    random_env = HexapodNavVectorEnv(1, maps="random", leg_controller="exact", seed=0)
    random_env.reset(seed=0)
    assert family_of(random_env.core.maps[0]) == "random"
    single = HexapodNavEnv(maps="families", leg_controller="exact")
    single.reset(seed=1)
    assert family_of(single.world_map) in FAMILIES
    single.step(np.zeros(6))
    with pytest.raises(ValueError, match="families"):
        HexapodNavVectorEnv(1, maps="maze")


def test_per_family_metrics_in_the_eval(capsys) -> None:
    from hexsandbox.cli import main
    from hexsandbox.evaluation.evaluate import FAMILY_KEYS, METRIC_KEYS

    n = len(HANDMADE) + 2
    main(["eval", "--compare", "greedy,planner", "--maps", "suite", "--episodes", str(n), "--max-steps", "3",
          "--leg-controller", "exact", "--json"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    for policy in ("greedy", "planner"):
        assert set(METRIC_KEYS) <= set(out[policy])
        fam = out[policy]["families"]
        assert list(fam) == ["handmade", FAMILIES[0], FAMILIES[1]]
        assert all(set(v) == set(FAMILY_KEYS) for v in fam.values())
        assert fam["handmade"]["episodes"] == len(HANDMADE)
    main(["eval", "--compare", "greedy,planner", "--maps", "suite", "--episodes", str(n), "--max-steps", "3",
          "--leg-controller", "exact"])  # fmt: skip
    text = capsys.readouterr().out
    assert "by map family" in text and f"| {FAMILIES[1]} | planner |" in text
