"""``hexsandbox robustness``: its conditions are what they say, and a row is an evaluation."""

from __future__ import annotations

import dataclasses
import json

import pytest

from hexsandbox import cli
from hexsandbox.evaluation import robustness
from hexsandbox.world.perception import PerceptionConfig


def test_each_physics_row_moves_one_parameter_to_one_end() -> None:
    from hexsandbox.physics.config import PhysicsConfig
    from hexsandbox.physics.randomize import PhysicsRandomization, draw_physics

    conds = robustness.physics_conditions()
    assert conds[0].name == "nominal" and conds[0].randomize is None
    assert conds[-1].randomize == PhysicsRandomization()  # all at once: the whole ranges
    base, nominal = PhysicsConfig(), draw_physics(0, PhysicsRandomization(**robustness._nominal_ranges()))
    assert nominal.config == base  # the nominal values drawn give the nominal world
    assert (nominal.body_mass_scale, nominal.stiffness_scale, nominal.damping_scale) == (1.0, 1.0, 1.0)
    assert nominal.latency_ticks == base.latency_ticks and set(nominal.leg_mass_scale) == {1.0}
    seen = set()
    for c in conds[1:-1]:
        moved = [f.name for f in dataclasses.fields(c.randomize)
                 if getattr(c.randomize, f.name) != robustness._nominal_ranges()[f.name]]  # fmt: skip
        assert len(moved) == 1 and c.name.startswith(moved[0])
        lo, hi = getattr(c.randomize, moved[0])
        assert lo == hi and lo in getattr(PhysicsRandomization(), moved[0])
        seen.add(moved[0])
    assert seen == {f.name for f in dataclasses.fields(PhysicsRandomization)}
    drawn = draw_physics(3, next(c.randomize for c in conds if c.name.startswith("friction low")))
    assert drawn.config.friction == 0.4 and drawn.config.force_limit == base.force_limit


def test_each_perception_row_turns_on_one_part() -> None:
    conds = robustness.perception_conditions()
    assert conds[0].perception == "exact" and conds[-1].perception == PerceptionConfig()
    full = PerceptionConfig()
    for c in conds[1:-1]:
        cfg = c.perception
        on = [cfg.pose_sd_xy > 0, cfg.depth_sd_2m > 0, cfg.occlusion, cfg.hfov < 6.28]
        assert sum(on) == 1, c.name
        assert cfg.memory == ("no memory" not in c.name)
    fov = next(c.perception for c in conds if c.name.startswith("field of view"))
    assert fov.hfov == full.hfov


def test_the_nominal_ranges_give_the_nominal_world_episode_for_episode() -> None:
    """A row is ``evaluate`` with its ranges: the nominal values as ranges reproduce the nominal row."""
    pytest.importorskip("mujoco")
    from hexsandbox.physics.randomize import PhysicsRandomization

    plain = robustness.Condition("physics", "nominal", "physics")
    same = robustness.Condition(
        "physics", "as ranges", "physics", PhysicsRandomization(**robustness._nominal_ranges())
    )
    a, b = (robustness._run_one("greedy", c, 2, 4, 0, "exact") for c in (plain, same))
    for k in ("success_rate", "targets_per_episode", "clash_rate", "reward_paper", "mean_steps"):
        assert a[k] == b[k], k
    soft = PhysicsRandomization(**{**robustness._nominal_ranges(), "stiffness_scale": (0.3, 0.3)})
    low = robustness.Condition("physics", "stiffness", "physics", soft)
    assert robustness._run_one("greedy", low, 2, 4, 0, "exact")["reward_paper"] != a["reward_paper"]


def test_the_command_prints_tables_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["robustness", "--policies", "greedy", "--groups", "perception", "--episodes", "2",
            "--max-steps", "3", "--leg-controller", "exact", "--no-progress"]  # fmt: skip
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "| field of view (87 deg) |" in out and "greedy" in out
    assert cli.main([*args, "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    rows = result["policies"]["greedy"]["perception"]
    assert next(iter(rows)) == "exact" and len(rows) == 7
    assert all(set(robustness.KEYS) <= set(r) for r in rows.values())


def test_the_command_refuses_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["robustness", "--groups", "weather"]) == 2
    assert "--groups takes physics, perception" in capsys.readouterr().err
    assert cli.main(["robustness", "--policies", "no-such-policy", "--groups", "perception"]) == 2
    assert "no-such-policy" in capsys.readouterr().err
