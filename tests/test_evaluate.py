"""``hexsandbox eval``: the metrics, exact episode counting, the CLI's JSON and table, the top view,
and the standard suite. Runs use the exact leg controller and short step limits to stay fast."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hexsandbox.cli import main
from hexsandbox.controllers.greedy import Greedy
from hexsandbox.core.families import FAMILIES
from hexsandbox.core.maps import Map, builtin_map, load_map
from hexsandbox.evaluation.evaluate import evaluate, metrics_table
from hexsandbox.evaluation.suite import HANDMADE, SUITE_SEEDS, suite_maps
from hexsandbox.evaluation.topview import plot_topview

JSON_KEYS = {
    "episodes", "success_rate", "targets_per_episode", "clash_rate", "fall_rate", "mean_steps",
    "reward_paper", "reward_deeploco", "llc_error_mean", "families",
}  # fmt: skip


def _open_map(name: str, target_x: float) -> Map:
    return load_map({"format": "hexsandbox.map/1", "name": name, "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
                     "targets": [{"x": target_x, "y": 0.0}], "obstacles": []})  # fmt: skip


def test_each_episode_is_counted_once_in_map_order() -> None:
    # Greedy clashes on wall_gap after a few steps and walks the open maps to the step limit, so
    # worlds end at different times and get re-assigned while others are still running.
    maps = [builtin_map("wall_gap"), _open_map("near", 1.5), _open_map("far", 30.0)]
    small = evaluate(Greedy(), maps, episodes=5, leg_controller="exact", max_steps=12, num_envs=2)
    names = [e.map_name for e in small.episodes]
    assert names == ["wall_gap", "near", "far", "wall_gap", "near"]
    m = small.metrics()
    assert m["episodes"] == 5
    walls = [e for e in small.episodes if e.map_name == "wall_gap"]
    assert all(e.event == "collision" and e.steps < 12 for e in walls)
    far = small.episodes[2]
    assert far.event is None and far.steps == 12 and far.targets == 0
    near = small.episodes[1]
    assert near.targets >= 1  # 1.5 m straight ahead: reached, then random targets follow
    assert m["clash_rate"] == pytest.approx(2 / 5)
    assert m["success_rate"] == pytest.approx(np.mean([e.targets >= 1 for e in small.episodes]))
    assert m["mean_steps"] == pytest.approx(np.mean([e.steps for e in small.episodes]))
    # How they went: both wall_gap episodes hit its tall wall, far ran out of steps.
    out = small.outcomes()
    assert out["first target reached"] == 2
    assert out["step limit before the first target, farther than 1.5 m of it"] == 1
    walls = [k for k in out if k.startswith("clash before the first target:")]
    assert sum(out[k] for k in walls) == 2 and all(k.endswith("a tall obstacle") for k in walls)
    # The batch size does not change any episode (each has its own seeded targets).
    wide = evaluate(Greedy(), maps, episodes=5, leg_controller="exact", max_steps=12, num_envs=5)
    assert wide.episodes == small.episodes


def test_eval_json_has_exactly_the_keys(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["eval", "--policy", "greedy", "--maps", "wall_gap", "behind_wall", "--episodes", "3",
               "--leg-controller", "exact", "--max-steps", "15", "--json"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == JSON_KEYS
    assert out["episodes"] == 3
    handmade = {"episodes": 3, "success_rate": 0.0, "targets_per_episode": 0.0, "clash_rate": 1.0,
                "fall_rate": 0.0, "stall_rate": 0.0, "shuffle_rate": 0.0}  # fmt: skip
    assert out["families"] == {"handmade": handmade}
    assert out["clash_rate"] == 1.0  # greedy walks into both walls
    assert out["success_rate"] == 0.0
    assert out["reward_paper"] < 0  # the clash penalty outweighs the approach


def test_compare_prints_a_markdown_table(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["eval", "--compare", "greedy,planner", "--maps", "wall_gap", "--leg-controller", "exact",
               "--max-steps", "5"])  # fmt: skip
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[4] == "" and lines[5] == "how the 1 episodes of greedy went:"  # after the table
    assert lines[0].startswith("| policy | episodes | success")
    assert lines[2].startswith("| greedy | 1 |") and lines[3].startswith("| planner | 1 |")


def test_clash_causes_name_the_part_and_the_obstacle_kind() -> None:
    from hexsandbox.evaluation.episodes import clash_cause
    from hexsandbox.world.step import CLASH_PARTS

    assert clash_cause("foothold", 0.06) == "foothold on a low obstacle"
    assert clash_cause("foothold", 0.6) == "foothold on a tall obstacle"
    assert clash_cause("leg", 1.0) == "leg touched a tall obstacle"
    assert clash_cause("body", 0.1) == "body touched a low obstacle"
    assert clash_cause("swing foot", 0.1) == "swing foot touched a low obstacle"
    assert clash_cause("footholds too close", None) == "footholds too close"
    assert clash_cause("fall", None) == "fall"
    assert clash_cause("workspace", None) == "out of the workspace"
    assert len({clash_cause(p, 0.05) for p in CLASH_PARTS}) == len(CLASH_PARTS)  # each its own


def test_metrics_table_formats_rates_as_percent() -> None:
    m = dict.fromkeys(JSON_KEYS, 0.5) | {"episodes": 4}
    assert "| x | 4 | 50% | 0.50 | 50% | 50% | 0.5 |" in metrics_table({"x": m})


def test_bad_maps_are_refused(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    assert main(["eval", "--policy", "greedy", "--maps", "random", "wall_gap"]) == 2
    assert "stand alone" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "hexsandbox.map/1", "name": "x"}')
    assert main(["eval", "--policy", "greedy", "--maps", str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err


def test_plot_writes_a_png_of_the_recorded_episodes(tmp_path) -> None:
    maps = [builtin_map("wall_gap"), _open_map("open", 30.0)]
    result = evaluate(Greedy(), maps, leg_controller="exact", max_steps=12, record=True)
    wall, open_ = result.records
    assert wall.event == "collision" and wall.clash_xy is not None
    assert open_.event is None and open_.clash_xy is None
    for rec, ep in zip(result.records, result.episodes, strict=True):
        assert rec.body_path.shape == (ep.steps + 1, 3)
        # Six feet at the start, then three per completed step (none for the step that clashed).
        completed = ep.steps - (ep.event is not None)
        assert len(rec.contact_xy) == len(rec.contact_leg) == 6 + 3 * completed
    assert open_.body_path[-1, 0] > 1.0  # it walked forward
    path = plot_topview(result.records, tmp_path / "top.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["eval", "--policy", "greedy", "--maps", "behind_wall", "--leg-controller", "exact",
                 "--max-steps", "4", "--plot", str(tmp_path / "cli.png")]) == 0  # fmt: skip
    assert (tmp_path / "cli.png").stat().st_size > 10_000


def test_suite_is_fixed_and_starts_with_the_handmade_maps() -> None:
    full = suite_maps()
    assert len(full) == len(HANDMADE) + len(FAMILIES) * len(SUITE_SEEDS)
    assert [m.name for m in full[: len(HANDMADE)]] == list(HANDMADE)
    assert all(len(m.targets) >= 1 for m in full)
    assert [m.to_dict() for m in suite_maps(6)] == [m.to_dict() for m in full[:6]]
    assert suite_maps(len(full) + 1)[-1] == full[0]
    with pytest.raises(ValueError, match="episodes"):
        suite_maps(0)


def test_crossings_count_the_low_obstacles_the_body_passed_over() -> None:
    from hexsandbox.core.maps import Map, Pose2, Wall
    from hexsandbox.evaluation.episodes import _crossed
    from hexsandbox.world.obstacles import Obstacles

    walls = [Wall(1.0, 0.0, 1.5708, 3.0, 0.08, 0.06), Wall(3.0, 0.0, 1.5708, 3.0, 0.08, 0.8)]
    obstacles = Obstacles.from_maps([Map("m", Pose2(0, 0, 0), [], walls)] * 4)
    before = np.array([[0.8, 0.0, 0.5], [0.5, 0.0, 0.5], [2.8, 0.0, 0.5], [0.9, 2.0, 0.5]])
    after = np.array([[1.1, 0.1, 0.5], [0.9, 0.0, 0.5], [3.1, 0.0, 0.5], [1.1, 2.0, 0.5]])
    # across the low wall; short of it; across the tall one (not a step over); past its end
    assert _crossed(obstacles, before, after).tolist() == [0, -1, -1, -1]


def test_longest_stay_counts_shuffling_in_place_not_walking() -> None:
    from hexsandbox.evaluation.episodes import longest_stay

    none = np.zeros(11, dtype=int)
    assert longest_stay(np.zeros((11, 2)), none) == 10  # 10 steps without moving
    walk = np.c_[np.arange(11) * 0.2, np.zeros(11)]
    assert longest_stay(walk, none) == 1  # 0.2 m a step: out of a 0.3 m disc after one step
    to_and_fro = np.c_[0.25 * (np.arange(11) % 2), np.zeros(11)]
    assert longest_stay(to_and_fro, none) == 10
    away_and_back = np.c_[[0.0, 0.25, 0.6, 1.0, 0.6, 0.25, 0.0], np.zeros(7)]
    assert longest_stay(away_and_back, np.zeros(7, dtype=int)) == 1  # a walk out and back is no stay
    # A target reached ends the stretch: 5 steps toward the first, 4 toward the next.
    assert longest_stay(np.zeros((11, 2)), np.array([0] * 6 + [1] * 5)) == 5
    assert longest_stay(np.zeros((1, 2)), np.zeros(1, dtype=int)) == 0


class _StandStill:
    """Steps in place: every swing foot back where it stood (the rest pose's action)."""

    name = "stand-still"

    def act(self, obs: np.ndarray, state: object = None) -> np.ndarray:
        return np.zeros((len(obs), 6))


def test_an_episode_that_steps_in_place_is_counted_as_shuffling() -> None:
    from hexsandbox.evaluation.episodes import SHUFFLE_STEPS
    from hexsandbox.evaluation.evaluate import outcomes_text

    maps = [_open_map("far", 30.0)]
    steps = SHUFFLE_STEPS + 5
    still = evaluate(_StandStill(), maps, leg_controller="exact", max_steps=steps)
    assert still.episodes[0].stay == steps
    assert still.family_metrics()["other"]["shuffle_rate"] == 1.0
    assert f"in 1 of the 1 episodes; its longest stay: {steps} steps" in outcomes_text(still)
    walking = evaluate(Greedy(), maps, leg_controller="exact", max_steps=steps)
    assert walking.episodes[0].stay < 5
    assert walking.family_metrics()["other"]["shuffle_rate"] == 0.0


def test_held_out_maps_are_family_maps_neither_the_suite_nor_training_validation_holds() -> None:
    from hexsandbox.core.families import family_of
    from hexsandbox.evaluation.evaluate import resolve_maps
    from hexsandbox.evaluation.suite import HELD_OUT_EPISODES, HELD_OUT_SKIP, held_out_maps, validation_maps

    held = held_out_maps()
    names = [m.name for m in held]
    assert len(held) == HELD_OUT_EPISODES and len(set(names)) == len(names)
    assert {family_of(m) for m in held} == set(FAMILIES)
    assert not set(names) & {m.name for m in suite_maps()}
    assert not set(names) & {m.name for m in validation_maps(HELD_OUT_SKIP)}  # what runs validate on
    assert [m.name for m in resolve_maps(["held-out"], None, 0, 0.08)] == names
    with pytest.raises(ValueError, match="stand alone"):
        resolve_maps(["held-out", "wall_gap"], None, 0, 0.08)


def test_family_maps_are_named_on_the_command_line_one_by_one_or_by_a_range_of_seeds() -> None:
    from hexsandbox.core.families import family_map
    from hexsandbox.core.maps import builtin_map
    from hexsandbox.evaluation.evaluate import resolve_maps

    maps = resolve_maps(["forest-30012", "open-5..7", "behind_wall"], None, 0, 0.08)
    assert [m.name for m in maps] == ["forest-30012", "open-5", "open-6", "open-7", "behind_wall"]
    assert maps[0].to_dict() == family_map("forest", 30012).to_dict()
    assert maps[-1].to_dict() == builtin_map("behind_wall").to_dict()  # the built-in map, not the family
    with pytest.raises(ValueError, match="comes before"):
        resolve_maps(["open-7..5"], None, 0, 0.08)
    with pytest.raises(ValueError, match="lava-3"):  # not a family: read as a map file, which is missing
        resolve_maps(["lava-3"], None, 0, 0.08)
