"""The candidate-cell actor (controllers.networks.CellActor), its mask (controllers.footholds.FootholdCells),
its stance choice and the checks under it (controllers.stance, controllers.stance_checks) and its learner
(learning.clone)."""

from __future__ import annotations

import copy
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from hexsandbox.app.runs import RunError, RunRequest
from hexsandbox.controllers.footholds import FootholdCells
from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from hexsandbox.core.obs import FINE_CELLS, FINE_RES, OBS_SIZE, OBS_SLICES
from hexsandbox.core.robot import load_robot, swing_legs
from hexsandbox.learning.buffer import ReplayBuffer, ReplaySample
from hexsandbox.learning.clone import CloneLearner
from hexsandbox.learning.config import CONFIGS
from hexsandbox.learning.train import train

CELLS = CONFIGS["cells"]


def standing_obs(n: int = 1, phase: int = 0, goal: tuple[float, float] = (3.0, 0.0)) -> torch.Tensor:
    """Observations of a robot in its reference stance on bare ground, the target at ``goal`` (BCS;
    3 m ahead)."""
    robot = load_robot()
    obs = torch.zeros(n, OBS_SIZE)
    obs[:, OBS_SLICES["feet"]] = torch.as_tensor(robot.reference_feet[:, :2].ravel(), dtype=torch.float32)
    obs[:, OBS_SLICES["phase"]] = float(phase)
    obs[:, OBS_SLICES["goal"]] = torch.tensor(goal)
    return obs


def paint(obs: torch.Tensor, xy: tuple[float, float], height: float) -> None:
    """Mark the fine cell under the BCS point ``xy`` with an obstacle of ``height``."""
    i, j = (int(np.floor((v + FINE_CELLS * FINE_RES / 2) / FINE_RES)) for v in xy)
    obs[:, i * FINE_CELLS + j] = height


def paint_coarse(obs: torch.Tensor, xy: tuple[float, float], height: float = 0.8) -> None:
    """Mark the coarse cell under the BCS point ``xy`` with an obstacle of ``height``."""
    from hexsandbox.core.obs import COARSE_CELLS, COARSE_RES, FINE_SIZE

    i, j = (int(np.floor((v + COARSE_CELLS * COARSE_RES / 2) / COARSE_RES)) for v in xy)
    obs[:, FINE_SIZE + i * COARSE_CELLS + j] = height


def paint_slab(obs: torch.Tensor, cells: FootholdCells) -> torch.Tensor:
    """Lay a low slab (0.05 m) over all of the first swing leg's range (phase 0) but its last row,
    the one farthest back; returns which of the leg's candidates lie in that row."""
    points = cells.points[0, 0]
    last = points[:, 0] <= points[:, 0].min() + 1e-6
    for x, y in points[~last].tolist():
        paint(obs, (x, y), 0.05)
    return last


def test_candidates_cover_the_action_range_round_each_nominal_foothold() -> None:
    cells = FootholdCells(1, 3, 0.18)
    robot = load_robot()
    for phase in (0, 1):
        nominal = robot.reference_feet[swing_legs(np.array([phase]))[0], :2]
        points = cells.points[phase].numpy()  # (3, K, 2)
        assert points.shape == (3, 187, 2)
        off = points - nominal[:, None, :]
        # the block spans the whole range (within half a cell of +-0.40 / +-0.25 m)
        assert np.all(np.abs(off.min(1) + np.array([0.40, 0.25])) <= 0.025 + 1e-6)
        assert np.all(np.abs(off.max(1) - [0.40, 0.25]) <= 0.025 + 1e-6)


def test_the_mask_refuses_candidates_near_obstacles_and_feet_and_never_empties() -> None:
    cells = FootholdCells(1, 3, 0.18)
    obs = standing_obs()
    assert (
        cells.feasible(obs)[0, :, :].float().mean() > 0.6
    )  # bare ground: only cells near the standing feet go
    foot = cells.points[0, 0, 93].tolist()  # the first swing leg's centre candidate
    low, tall = obs.clone(), obs.clone()
    paint(low, foot, 0.05)
    paint(tall, (foot[0] + 0.15, foot[1]), 0.8)  # three cells ahead of it
    ok_low, ok_tall = cells.feasible(low)[0, 0], cells.feasible(tall)[0, 0]
    d = (cells.points[0, 0] - torch.tensor(foot)).abs().max(-1).values  # Chebyshev distance [m]
    assert not ok_low[d < 0.075].any() and ok_low[(d > 0.075) & ok_tall].any()
    assert not ok_tall[93] and ok_tall[(cells.points[0, 0, :, 0] < foot[0] - 0.01)].any()
    flooded = obs.clone()
    flooded[:, : FINE_CELLS * FINE_CELLS] = 0.05  # a low obstacle everywhere: nothing left but the fallback
    ok = cells.feasible(flooded)
    assert ok.any(-1).all()
    # A low slab over all of a leg's range but its last row: no candidate is clear of it by a cell,
    # and the leg lands off it rather than on it (a foothold on any obstacle ends the episode).
    slab = obs.clone()
    last = paint_slab(slab, cells)  # the row farthest back
    ok = cells.feasible(slab)[0, 0]
    assert ok.any() and not ok[~last].any() and ok[last].any()


def test_the_actor_lands_only_on_candidates_it_allows() -> None:
    torch.manual_seed(0)
    actor = CloneLearner(CELLS).actor.eval()
    rng = np.random.default_rng(0)
    obs = standing_obs(64, phase=1)
    obs[:, : FINE_CELLS * FINE_CELLS] = torch.as_tensor(rng.random((64, FINE_CELLS**2)) < 0.04) * 0.06
    with torch.no_grad():
        ok = actor.feasible(obs)
        action = actor(obs)
    assert action.shape == (64, 6) and action.abs().max() <= 1.0
    footholds = actor.cells.geometry.footholds(obs, action)  # (64, 3, 2)
    d = (footholds[:, :, None, :] - actor.cells.points[1][None]).norm(dim=-1)  # to every candidate
    nearest_allowed = d.masked_fill(~ok, float("inf")).min(-1).values
    assert nearest_allowed.max() <= FINE_RES * np.sqrt(2) / 2 + 1e-6  # refined near an allowed cell


@pytest.mark.parametrize("low_gain", [0.0, 5.0])
def test_the_numpy_reading_of_the_scores_is_the_networks_and_follows_its_training(low_gain: float) -> None:
    torch.manual_seed(1)
    actor = CloneLearner(CELLS.with_fields(hidden=(48, 32), low_gain=low_gain)).actor
    rng = np.random.default_rng(2)
    obs = standing_obs(7).numpy()
    obs[:, OBS_SLICES["phase"]] = np.array([0, 1, 1, 0, 1, 0, 0])[:, None]
    obs[:, OBS_SLICES["height_map"]] = (rng.random((7, 1744)) < 0.05) * rng.choice([0.06, 0.8], (7, 1744))
    obs[:, OBS_SLICES["goal"]] = rng.uniform(-3, 3, (7, 2))
    x = torch.from_numpy(obs)
    phase = actor.cells.geometry.phase(x)

    def agree(net: torch.nn.Module = actor) -> None:
        with torch.no_grad():
            ref = net.scores(x, phase).numpy()
        for rows in (slice(None), slice(1, 2), slice(0, 1)):  # a batch, and one robot of each phase
            mine = net.scores_numpy(obs[rows], phase[rows].numpy())
            assert mine.shape == ref[rows].shape == (len(obs[rows]), 3, 187)
            np.testing.assert_allclose(mine, ref[rows], rtol=0, atol=1e-4 * np.abs(ref).max())

    agree()
    # It reads the weights in place: after a training step and after loading other weights alike.
    optimiser = torch.optim.SGD(actor.parameters(), lr=0.1)
    actor.scores(x, phase).square().mean().backward()
    optimiser.step()
    agree()
    copied = copy.deepcopy(actor)  # as training's validation copies it: the copy reads its own weights
    with torch.no_grad():
        actor.log_width += 1.0
    agree(copied)
    agree()
    other = CloneLearner(CELLS.with_fields(hidden=(48, 32), low_gain=low_gain), seed=5).actor
    actor.load_state_dict(other.state_dict())
    agree()
    with torch.no_grad():  # acting reads them so
        np.testing.assert_allclose(actor(x).numpy(), other(x).numpy(), atol=1e-5)


def test_a_learned_policy_acts_on_one_thread_then_restores_the_count(monkeypatch: pytest.MonkeyPatch) -> None:
    from threadpoolctl import threadpool_info

    def blas_threads() -> int:
        return max(lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas")

    actor = CloneLearner(CELLS.with_fields(hidden=(32,))).actor.eval()
    policy = LearnedPolicy(actor, "test", "cells", "paper", {})
    seen = []
    act = actor.act_numpy
    monkeypatch.setattr(actor, "act_numpy", lambda obs: seen.append((torch.get_num_threads(), blas_threads()))
                        or act(obs))  # fmt: skip
    before = torch.get_num_threads(), blas_threads()
    torch.set_num_threads(2)
    try:
        policy.act(standing_obs(2).numpy())
        assert seen == [(1, 1)] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before[0])
    assert blas_threads() == before[1]


def test_cloning_fits_the_teachers_footholds() -> None:
    learner = CloneLearner(CELLS.with_fields(hidden=(64,)), seed=0)
    rng = np.random.default_rng(1)
    obs = standing_obs(64).numpy()
    obs[:, OBS_SLICES["goal"]] = rng.uniform(-3, 3, (64, 2))
    teacher = np.clip(np.tile(obs[:, OBS_SLICES["goal"]] / 3.0, (1, 3)), -1, 1) * 0.6
    memory = ReplayBuffer(64, OBS_SIZE, 6)
    memory.add(obs, teacher, np.zeros(64), obs, np.zeros(64, bool), teacher=teacher.astype(np.float32))
    errors = [learner.update(memory.sample(64, rng))["foothold_error"] for _ in range(150)]
    assert errors[-1] < 0.5 * errors[0] and errors[-1] < 0.06


def test_the_turn_weight_counts_samples_by_their_targets_bearing() -> None:
    def first_loss(goals: np.ndarray, turn_weight: float) -> float:
        learner = CloneLearner(CELLS.with_fields(hidden=(32,), turn_weight=turn_weight), seed=0)
        n = len(goals)
        obs = standing_obs(n)
        obs[:, OBS_SLICES["goal"]] = torch.as_tensor(goals, dtype=torch.float32)
        teacher = torch.tensor([0.3, -0.2] * 3).repeat(n, 1)
        batch = ReplaySample(obs, teacher, torch.zeros(n), obs, torch.zeros(n), teacher, torch.ones(n))
        return learner.update(batch)["clone_loss"]

    ahead, behind = np.array([[3.0, 0.0]] * 4), np.array([[-3.0, 0.1]] * 4)
    mixed = np.concatenate([ahead, behind])
    # Alike bearings: the weights cancel (a weighted mean); mixed ones: those behind count 4 times.
    assert first_loss(ahead, 3.0) == pytest.approx(first_loss(ahead, 0.0), rel=1e-6)
    assert first_loss(behind, 3.0) == pytest.approx(first_loss(behind, 0.0), rel=1e-6)
    a, b = first_loss(ahead, 0.0), first_loss(behind, 0.0)
    w = 1.0 + 3.0 * np.arctan2(0.1, -3.0) / np.pi
    assert first_loss(mixed, 0.0) == pytest.approx((a + b) / 2, rel=1e-5)
    assert first_loss(mixed, 3.0) == pytest.approx((a + w * b) / (1 + w), rel=1e-5)
    with pytest.raises(ValueError, match="turn_weight"):
        CELLS.with_fields(turn_weight=-1.0)


def test_a_cell_policy_file_round_trips_and_a_bad_arch_is_refused(tmp_path: Path) -> None:
    learner = CloneLearner(CELLS.with_fields(hidden=(32,)), seed=3)
    path = save_policy(tmp_path / "cells.pt", learner.actor, (32,), "cells", "paper", {"seed": 3})
    policy = LearnedPolicy.load(path)
    obs = standing_obs(4).numpy()
    np.testing.assert_allclose(policy.act(obs), learner.act(obs, explore=False), atol=1e-6)
    ckpt = load_checkpoint(path, "hlc", version=1)
    ckpt["meta"]["arch"] = {"name": "cells", "margin_cells": 4, "tall_cells": 2, "spacing": 0.18}
    save_checkpoint(tmp_path / "bad.pt", "hlc", ckpt["state_dict"], ckpt["meta"], version=1)
    with pytest.raises(CheckpointError, match="arch"):
        LearnedPolicy.load(tmp_path / "bad.pt")


def test_cells_config_checks_its_method_and_teacher() -> None:
    with pytest.raises(ValueError, match="arch"):
        CELLS.with_fields(method="ddpg")
    with pytest.raises(ValueError, match="mix needs label_every"):
        CELLS.with_fields(label_every=2)
    with pytest.raises(ValueError, match="needs a teacher"):
        CELLS.with_fields(label_every=0, mix=0.0, demo_transitions=0)


def test_train_with_the_cells_preset_writes_a_policy_that_loads(tmp_path: Path) -> None:
    config = CELLS.with_fields(num_envs=2, buffer_size=256, batch_size=16, hidden=(16,), demo_transitions=16,
                               pretrain_updates=2, log_every_s=0.0, updates_per_transition=0.5,
                               eval_every_s=0.0)  # fmt: skip
    lines: list[dict] = []
    train(config, "paper", seed=0, out=tmp_path, episodes=2, leg_controller="exact", max_steps=8,
          on_metrics=lines.append, progress=False)  # fmt: skip
    logs = [line for line in lines if line["type"] == "train"]
    assert logs and all(line["taught"] == 1.0 for line in logs) and "clone_loss" in logs[-1]
    policy = LearnedPolicy.load(tmp_path / "best.pt")
    assert policy.config == "cells" and policy.act(standing_obs(2).numpy()).shape == (2, 6)


def test_the_cloning_rate_decays_along_a_half_cosine_over_the_budget(tmp_path: Path) -> None:
    learner = CloneLearner(CELLS.with_fields(hidden=(16,), actor_lr=3e-3, actor_lr_final=3e-4), seed=0)
    rates = []
    for used in (0.0, 0.5, 1.0, 1.5):
        learner.decay_lr(used)
        rates.append(learner.actor_opt.param_groups[0]["lr"])
    assert rates == pytest.approx([3e-3, 1.65e-3, 3e-4, 3e-4])
    constant = CloneLearner(CELLS.with_fields(hidden=(16,)), seed=0)
    constant.decay_lr(0.9)
    assert constant.actor_opt.param_groups[0]["lr"] == CELLS.algo.actor_lr
    with pytest.raises(ValueError, match="only decays"):
        CELLS.with_fields(actor_lr_final=1.0)
    with pytest.raises(ValueError, match="method clone only"):
        CONFIGS["fast"].with_fields(actor_lr_final=1e-5)
    # In a run the rate falls with the episodes done (the budget here), as its log shows.
    config = CELLS.with_fields(num_envs=2, buffer_size=256, batch_size=16, hidden=(16,), demo_transitions=16,
                               pretrain_updates=2, log_every_s=0.0, updates_per_transition=0.5,
                               eval_every_s=0.0, actor_lr_final=1e-4)  # fmt: skip
    lines: list[dict] = []
    train(config, "paper", seed=0, out=tmp_path, episodes=4, leg_controller="exact", max_steps=8,
          on_metrics=lines.append, progress=False)  # fmt: skip
    logged = [line["actor_lr"] for line in lines if line["type"] == "train"]
    assert logged[0] == pytest.approx(3e-3) and logged[-1] < 2e-3
    assert all(a >= b for a, b in itertools.pairwise(logged))


def test_the_mask_reads_past_the_fine_map_from_the_coarse_one() -> None:
    """A tall obstacle just past the fine map's side edge (where the middle legs reach) refuses the
    candidates there, though the fine map shows bare ground."""
    from hexsandbox.core.obs import COARSE_CELLS, COARSE_RES, FINE_SIZE

    cells = FootholdCells(1, 3, 0.18)
    obs = standing_obs()
    points = cells.points[0, 1]  # phase 0's middle leg (right_middle): y < 0
    beyond = (points[:, 1] < -1.0) & torch.as_tensor(cells.in_range[0, 1])  # past the fine map's edge
    assert beyond.any()
    bare = cells.feasible(obs)[0, 1]
    ci = np.floor((0.0 + COARSE_CELLS * COARSE_RES / 2) / COARSE_RES).astype(int)
    cj = np.floor((-1.2 + COARSE_CELLS * COARSE_RES / 2) / COARSE_RES).astype(int)
    walled = obs.clone()
    walled[:, FINE_SIZE + ci * COARSE_CELLS + cj] = 0.8  # the coarse cell x 0..0.4, y -1.2..-0.8
    ok = cells.feasible(walled)[0, 1]
    inside = (points[:, 0] > 0.05) & (points[:, 0] < 0.35)  # inside that coarse cell's x range
    assert bare[beyond & inside].all() and not ok[beyond & inside].any()
    assert ok[points[:, 1] > -0.75].any()  # the tall margin reaches 3 cells, not the whole block


def test_the_stance_choice_steps_in_place_rather_than_fall() -> None:
    """When every candidate would put the body target outside a support triangle, the swing feet
    go back where they stand (their score is far below the others, but it is the one that passes)."""
    from hexsandbox.controllers.stance import stance_choice

    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    ahead = feet[0, swing[0]] + np.array([2.0, 0.0])  # so far ahead that even one leaves the triangle
    candidates = np.stack([ahead, feet[0, swing[0]]], 1)[None]  # (1, 3, 2, 2)
    scores = np.array([[[0.0, -2e6]] * 3])
    tall = np.zeros((1, FINE_CELLS, FINE_CELLS), dtype=bool)
    chosen, ok = stance_choice(feet, swing, candidates, scores, tall, robot)
    assert ok[0] and np.allclose(chosen[0], feet[0, swing[0]])
    near = feet[0, swing[0]] + np.array([0.15, 0.0])  # a short step passes, and wins on score
    chosen, ok = stance_choice(feet, swing, np.stack([near, feet[0, swing[0]]], 1)[None], scores, tall, robot)
    assert ok[0] and np.allclose(chosen[0], near)


def test_a_leg_left_only_the_masks_fallback_steps_in_place(monkeypatch: pytest.MonkeyPatch) -> None:
    """A low slab over all of the first swing leg's range but its last row: the mask keeps that row
    (against the slab), and the reading has the leg step in place rather than land there, while
    the other two legs step as they would have (without the pull toward the target, which would
    weigh their steps against the first leg's)."""
    from hexsandbox.controllers import stance
    from hexsandbox.learning.clone import cell_actor

    monkeypatch.setattr(stance, "FAR_PULL_WEIGHT", 0.0)

    torch.manual_seed(0)
    actor = cell_actor(CELLS.with_fields(hidden=(16,))).eval()
    cells = actor.cells
    obs = standing_obs()
    paint_slab(obs, cells)
    allowed, clear = cells.mask(obs)
    assert allowed[0, 0].any() and clear.tolist() == [[False, True, True]]
    with torch.no_grad():
        scores = actor.scores(obs)
        chosen = actor.stable_footholds(obs, scores, allowed, None, clear)[0]
        before = actor.stable_footholds(obs, scores, allowed)[0]  # without it: onto the row by the slab
    feet = obs[0, OBS_SLICES["feet"]].reshape(6, 2)
    swing = cells.geometry.swing[0]
    assert torch.allclose(chosen[0], feet[swing[0]]) and not torch.allclose(before[0], feet[swing[0]])
    assert torch.allclose(chosen[1:], before[1:])


def _steps_ahead(long: float, short: float) -> tuple:
    """The reference stance, tripod A swinging, each swing leg offered a step ``long`` or ``short``
    [m] straight ahead or stepping in place: robot, feet ``(1, 6, 2)``, swing, the all-long and
    all-short footholds ``(3, 2)``, candidates ``(1, 3, 3, 2)``, a bare map, and the depth of a
    step's body target (the least of its margins in both triangles)."""
    from hexsandbox.world.gait import stability_margin

    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    standing = feet[0, np.setdiff1d(np.arange(6), swing[0])]
    far, near = (feet[0, swing[0]] + np.array([dx, 0.0]) for dx in (long, short))
    candidates = np.stack([far, near, feet[0, swing[0]]], 1)[None]  # (1, 3 legs, 3 candidates, 2)
    tall = np.zeros((1, FINE_CELLS, FINE_CELLS), dtype=bool)

    def depth(new: np.ndarray) -> float:
        centre = (standing.sum(0) + new.sum(0)) / 6.0
        return min(float(stability_margin(centre[None], t[None])[0]) for t in (standing, new))

    return robot, feet, swing, far, near, candidates, tall, depth


def test_the_stance_choice_prefers_a_deeper_stance_to_a_slightly_better_score(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The best-scoring step puts the body target 7 cm inside the stance triangle, shallower than
    DEEP_MARGIN; steps of a little less score lie deeper, and one of those is taken. Without the
    depth's weight the score decides."""
    from hexsandbox.controllers import stance

    robot, feet, swing, long, _, candidates, tall, depth = _steps_ahead(0.40, 0.35)  # all long: 0.070 deep
    scores = np.array([[[2.0, 0.0, -2e6]] * 3])  # all long scores 6 more than all short
    chosen, ok = stance.stance_choice(feet, swing, candidates, scores, tall, robot)
    assert ok[0] and not np.allclose(chosen[0], long) and depth(chosen[0]) > depth(long) + 0.005
    monkeypatch.setattr(stance, "DEPTH_WEIGHT", 0.0)
    chosen, ok = stance.stance_choice(feet, swing, candidates, scores, tall, robot)
    assert ok[0] and np.allclose(chosen[0], long)


def test_near_the_target_the_stance_choice_keeps_some_depth(monkeypatch: pytest.MonkeyPatch) -> None:
    """The target 0.6 m ahead: the longest step brings the body target nearest to it but only 6 cm
    inside both triangles, shallower than NEAR_DEEP_MARGIN; near the target a deeper step is taken
    (in physics a stance that shallow lets the body fall as the swing tripod lifts), and without
    NEAR_DEPTH_WEIGHT the approach takes the longest."""
    from hexsandbox.controllers import stance, stance_checks

    robot, feet, swing, long, _, candidates, tall, depth = _steps_ahead(0.42, 0.30)  # all long: 0.061 deep
    scores = np.array([[[0.0, 0.0, -2e6]] * 3])
    goal = np.array([[0.6, 0.0]])
    assert stance_checks.STABILITY_MARGIN < depth(long) < stance.NEAR_DEEP_MARGIN
    chosen, ok = stance.stance_choice(feet, swing, candidates, scores, tall, robot, goal=goal)
    assert ok[0] and depth(chosen[0]) >= stance.NEAR_DEEP_MARGIN
    monkeypatch.setattr(stance, "NEAR_DEPTH_WEIGHT", 0.0)
    chosen, ok = stance.stance_choice(feet, swing, candidates, scores, tall, robot, goal=goal)
    assert ok[0] and np.allclose(chosen[0], long)


def test_the_robot_check_counts_contacts_with_tall_obstacles_on_the_swing_path() -> None:
    from hexsandbox.controllers.stance_checks import robot_contacts
    from hexsandbox.world.step import WorldConfig

    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    new = feet[:, swing[0]] + np.array([0.3, 0.0])
    cells = FootholdCells(1, 3, 0.18)
    height = np.zeros((1, cells.size, cells.size))
    assert robot_contacts(feet, swing, new, height, robot, WorldConfig())[0] == 0
    # a 0.6 m post under the first swing foot's path, halfway
    x, y = feet[0, swing[0, 0]] + np.array([0.15, 0.0])
    first = -(cells.size / 2 - 0.5) * FINE_RES
    i, j = (round((v - first) / FINE_RES) for v in (x, y))
    height[0, i - 1 : i + 2, j - 1 : j + 2] = 0.6
    assert robot_contacts(feet, swing, new, height, robot, WorldConfig())[0] > 0


def test_a_swing_foot_passes_over_the_tallest_low_obstacle_as_the_map_holds_it() -> None:
    """A block of the tallest low obstacle (LOW_KNEE, 0.1 m) under the first swing foot's path,
    halfway, in the height map's float32: the swing rectangle (0.14 m up) clears it and the check
    counts nothing; a tall block there counts."""
    from hexsandbox.controllers.footholds import LOW_KNEE
    from hexsandbox.controllers.stance_checks import robot_contacts
    from hexsandbox.world.step import WorldConfig

    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    new = feet[:, swing[0]] + np.array([0.3, 0.0])
    cells = FootholdCells(1, 3, 0.18)
    x, y = feet[0, swing[0, 0]] + np.array([0.15, 0.0])
    first = -(cells.size / 2 - 0.5) * FINE_RES
    i, j = (round((v - first) / FINE_RES) for v in (x, y))
    for top, touches in ((LOW_KNEE, False), (0.3, True)):
        height = np.zeros((1, cells.size, cells.size), np.float32)
        height[0, i - 1 : i + 2, j - 1 : j + 2] = top
        assert (robot_contacts(feet, swing, new, height, robot, WorldConfig())[0] > 0) == touches


def test_the_robot_check_counts_coming_nearer_to_a_tall_obstacle_beside_the_robot() -> None:
    """Beside the robot's parts the grid cannot tell a near miss from a touch: a point that comes
    within NEAR_DISTANCE of a tall cell counts where it comes nearer than it stands now, and not
    where it keeps its distance."""
    from hexsandbox.controllers.stance_checks import NEAR_DISTANCE, robot_contacts
    from hexsandbox.world.step import WorldConfig

    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    cells = FootholdCells(1, 3, 0.18)
    first = -(cells.size / 2 - 0.5) * FINE_RES
    foot = feet[0, swing[0, 0]]
    height = np.zeros((1, cells.size, cells.size))
    # a tall column of cells just ahead of the first swing foot: its nearest cell centre 0.075 m
    # ahead of the foot, within NEAR_DISTANCE, but the foot's own cell bare
    i, j = (round((v - first) / FINE_RES) for v in foot)
    centre_i = first + FINE_RES * i
    gap = centre_i + 2 * FINE_RES - foot[0]  # from the foot to the centre of the cell two ahead
    assert FINE_RES < gap < NEAR_DISTANCE + FINE_RES
    height[0, i + 2 :, j - 1 : j + 2] = 0.8
    stay = feet[:, swing[0]].copy()  # stepping in place: nothing comes nearer than now
    assert robot_contacts(feet, swing, stay, height, robot, WorldConfig())[0] == 0
    ahead = stay.copy()
    ahead[0, 0, 0] += 0.03  # the first swing foot 3 cm nearer, still in a bare cell
    assert robot_contacts(feet, swing, ahead, height, robot, WorldConfig())[0] > 0
    back = stay.copy()
    back[0, 0, 0] -= 0.03  # 3 cm away from it
    assert robot_contacts(feet, swing, back, height, robot, WorldConfig())[0] == 0
    # The body a fraction of a millimetre off the fit of its stance, toward the column: stepping in
    # place it moves that much, which is no coming nearer.
    drift = feet + np.array([0.0003, 0.0])
    assert robot_contacts(drift, swing, stay + np.array([0.0003, 0.0]), height, robot, WorldConfig())[0] == 0


def test_the_robot_check_counts_a_part_passing_just_above_a_tall_obstacles_top() -> None:
    """A tall block ahead of the body, under its rim's path: a top 3 cm below the rim's lowest
    reach counts (within TOP_SLACK: the check's points lie 0.1 m apart in height along the steep
    actuators, and a touch of the top edge between two of them went unseen), 6 cm below does not."""
    from hexsandbox.controllers.stance_checks import TOP_SLACK, robot_contacts
    from hexsandbox.world.step import WorldConfig

    assert 0.03 < TOP_SLACK < 0.06
    cfg = WorldConfig()
    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    new = feet[:, swing[0]] + np.array([0.3, 0.0])
    cells = FootholdCells(1, 3, 0.18)
    first = -(cells.size / 2 - 0.5) * FINE_RES
    i, j = (round((v - first) / FINE_RES) for v in (cfg.body_radius + 0.05, 0.0))
    reach = cfg.gait.hip_height - cfg.body_below_hips - cfg.actuator_radius  # the rim's lowest
    for below, touches in ((0.03, True), (0.06, False)):
        height = np.zeros((1, cells.size, cells.size))
        height[0, i : i + 4, j - 1 : j + 2] = reach - below
        assert (robot_contacts(feet, swing, new, height, robot, cfg)[0] > 0) == touches


def test_the_robot_check_counts_a_knee_lowered_onto_a_low_obstacle(monkeypatch: pytest.MonkeyPatch) -> None:
    """The rear legs lean back (their feet 0.3 m behind the nominal stance), which lowers their
    knees to a reach under LOW_KNEE: a low block round a rear stance foot just taller than its
    knee's reach counts, one 1 cm lower does not, and neither counts without the knees in the check
    (the feet's points see only the tall obstacles)."""
    from hexsandbox.controllers import footholds, stance_checks
    from hexsandbox.core.robot import leg_points
    from hexsandbox.world.step import WorldConfig

    cfg = WorldConfig()
    robot = load_robot()
    feet = robot.reference_feet[None, :, :2] + np.array([-0.3, 0.0])
    swing = swing_legs(np.array([0]))
    leg = 5  # right_rear, standing
    assert leg not in swing[0]
    feet_body = np.concatenate([feet, np.full((1, 6, 1), -cfg.gait.hip_height)], -1)
    knee = leg_points(robot, feet_body)["knee"][0, leg]
    reach = knee[2] + cfg.gait.hip_height - cfg.actuator_radius
    assert 0.08 < reach < footholds.LOW_KNEE - 0.002
    cells = FootholdCells(1, 3, 0.18)
    first = -(cells.size / 2 - 0.5) * FINE_RES
    i, j = (round((v - first) / FINE_RES) for v in knee[:2])
    stay = feet[:, swing[0]].copy()

    def contacts(height: float) -> int:
        grid = np.zeros((1, cells.size, cells.size))
        grid[0, i - 1 : i + 2, j - 1 : j + 2] = height  # the knee's cell and those round it, the foot's too
        return int(stance_checks.robot_contacts(feet, swing, stay, grid, robot, cfg)[0])

    assert contacts(reach + 0.002) > 0 and contacts(reach - 0.01) == 0
    monkeypatch.setattr(stance_checks, "_KNEES", np.array([], dtype=int))
    assert contacts(reach + 0.002) == 0


def test_the_robot_check_keeps_the_legs_a_margin_inside_their_workspace(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Strides ever longer straight on: the longest the check finds clear is shorter with
    WORKSPACE_MARGIN than without, and the strides between count a leg out of its workspace."""
    from hexsandbox.controllers import stance_checks
    from hexsandbox.world.step import WorldConfig

    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    strides = np.arange(0.6, 1.0, 0.0025)  # [m] beyond the action range, where the legs run out of reach
    cells = FootholdCells(1, 3, 0.18)
    bare = np.zeros((1, cells.size, cells.size))

    def counts() -> np.ndarray:
        new = feet[:, swing[0]] + np.stack([strides, np.zeros_like(strides)], -1)[:, None]  # (S, 3, 2)
        n = len(strides)
        return stance_checks.robot_contacts(feet.repeat(n, 0), swing.repeat(n, 0), new, bare.repeat(n, 0),
                                            robot, WorldConfig())  # fmt: skip

    assert stance_checks.WORKSPACE_MARGIN > 0
    with_margin = counts()
    monkeypatch.setattr(stance_checks, "WORKSPACE_MARGIN", 0.0)
    without = counts()
    assert without[0] == 0 and without[-1] > 0
    longest = [strides[np.flatnonzero(c == 0).max()] for c in (with_margin, without)]
    assert longest[0] < longest[1]
    between = (strides > longest[0]) & (strides <= longest[1])
    assert (with_margin[between] > 0).all() and (with_margin % stance_checks.CLEAR_SAMPLES == 0).all()


def test_the_robot_check_counts_a_stance_the_next_step_cannot_lift_a_foot_from() -> None:
    """A stance (found by a random search of stances) where the swing legs step in place clear of
    every limit, but at the step's end pose the right front leg, standing, cannot lift its foot for
    the next step: the check counts it, and does not with a gait that lifts no foot."""
    import dataclasses

    from hexsandbox.controllers.stance_checks import robot_contacts
    from hexsandbox.core.robot import feasible
    from hexsandbox.world.gait import fit_planar, rotate2
    from hexsandbox.world.step import WorldConfig

    cfg = WorldConfig()
    flat = dataclasses.replace(cfg, gait=dataclasses.replace(cfg.gait, swing_lift=0.0))
    robot = load_robot()
    feet = np.array([[[0.74, 0.49], [-0.11, 0.52], [-0.36, 0.36],
                      [0.21, -0.51], [0.28, -1.06], [-0.32, -0.76]]])  # fmt: skip
    swing = swing_legs(np.array([0]))
    leg = 3  # right_front, standing
    assert leg not in swing[0]
    t1, yaw1 = fit_planar(robot.reference_feet[:, :2], feet)
    end = np.concatenate([rotate2(feet[0] - t1, -yaw1), np.full((6, 1), -cfg.gait.hip_height)], -1)
    lifted = end.copy()
    lifted[leg, 2] += cfg.gait.swing_lift
    assert feasible(robot, end[None])[0, leg] and not feasible(robot, lifted[None])[0, leg]
    cells = FootholdCells(1, 3, 0.18)
    args = (feet, swing, feet[:, swing[0]], np.zeros((1, cells.size, cells.size)), robot)
    assert robot_contacts(*args, cfg)[0] > 0 and robot_contacts(*args, flat)[0] == 0


def test_the_robot_check_never_prefers_a_stance_it_did_not_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where every checked stance touches, the one with the fewest contacts is taken, never one the
    check did not look at (which would have no contacts counted against it)."""
    from hexsandbox.controllers import stance

    p = 3
    combo = np.stack(np.meshgrid(*(np.arange(p),) * 3, indexing="ij"), -1).reshape(-1, 3)
    passed = np.linspace(100.0, 0.0, len(combo))[None].copy()  # the first combination scores best
    looked: list[np.ndarray] = []

    def contacts(feet: np.ndarray, swing: np.ndarray, new: np.ndarray, *rest: object) -> np.ndarray:
        looked.append(new[:, 0, 0].copy())
        return np.where(new[:, 0, 0] == 6.0, 1, 2)  # combination 6 touches least

    monkeypatch.setattr(stance, "robot_contacts", contacts)
    new = np.zeros((1, len(combo), 3, 2))
    new[0, :, 0, 0] = np.arange(len(combo))  # combination k's first foothold x = k
    stance._check_robot(passed, combo, p, np.zeros((1, 6, 2)), np.zeros((1, 3), int), new,
                           np.zeros((1, 8, 8)), load_robot(), None)  # fmt: skip
    # The 4 best (0-3) touch; then the best one's variants with legs in place (candidate 2): 0, 2,
    # 6, 8, 18, 20, 24, 26. Combinations 4 and 5 score higher than 6 but were never checked.
    assert sorted(set(np.concatenate(looked).astype(int))) == [0, 1, 2, 3, 6, 8, 18, 20, 24, 26]
    assert int(passed[0].argmax()) == 6
    assert np.isinf(passed[0, [4, 5, 7]]).all()


def test_the_onpolicy_preset_continues_a_cells_policy_and_refuses_to_start_without(tmp_path: Path) -> None:
    small = dict(num_envs=2, buffer_size=256, batch_size=16, hidden=(16,), demo_transitions=16,
                 log_every_s=0.0, updates_per_transition=0.5, eval_every_s=0.0)  # fmt: skip
    onpolicy = CONFIGS["cells-onpolicy"].with_fields(**small)
    assert onpolicy.teacher.mix == 0.0 and onpolicy.algo.actor_lr < CELLS.algo.actor_lr
    with pytest.raises(ValueError, match="continues a trained policy: give --init-from"):
        train(onpolicy, "paper", seed=0, out=tmp_path / "none", episodes=1, progress=False)
    with pytest.raises(RunError, match="continues a trained policy"):
        RunRequest("cells-onpolicy", "paper", 1.0).check()
    train(CELLS.with_fields(**small, pretrain_updates=2), "paper", seed=0, out=tmp_path / "first", episodes=2,
          leg_controller="exact", max_steps=8, progress=False)  # fmt: skip
    lines: list[dict] = []
    train(onpolicy, "paper", seed=1, out=tmp_path / "second", episodes=2, leg_controller="exact", max_steps=8,
          on_metrics=lines.append, progress=False, init_from=tmp_path / "first" / "best.pt")  # fmt: skip
    assert lines[0]["init_from"] == str(tmp_path / "first" / "best.pt")
    logs = [line for line in lines if line["type"] == "train"]
    assert logs and "clone_loss" in logs[-1]
    assert LearnedPolicy.load(tmp_path / "second" / "best.pt").config == "cells-onpolicy"


def test_the_pull_toward_the_target_needs_it_in_sight() -> None:
    """Within PULL_RADIUS the pull is strong, beyond it weak; a tall coarse cell on the straight
    line to the target takes it away, one by the target itself (a target beside a wall) does not."""
    from hexsandbox.controllers import stance

    def pull(goal: tuple[float, float], tall_at: tuple[float, float] | None = None) -> float:
        obs = standing_obs(goal=goal)
        if tall_at is not None:
            paint_coarse(obs, tall_at)
        return float(stance.target_pull(obs.numpy())[0])

    assert pull((1.6, 0.0)) == stance.PULL_WEIGHT and pull((0.0, -1.9)) == stance.PULL_WEIGHT
    assert pull((3.0, 0.0)) == stance.FAR_PULL_WEIGHT < stance.PULL_WEIGHT
    assert pull((1.6, 0.0), tall_at=(1.0, 0.1)) == 0.0  # a tree between
    assert pull((3.0, 0.0), tall_at=(1.0, 0.1)) == 0.0
    assert pull((1.6, 0.0), tall_at=(1.0, 1.0)) == stance.PULL_WEIGHT  # off the line
    assert pull((1.6, 0.0), tall_at=(1.7, 0.1)) == stance.PULL_WEIGHT  # by the target


def _ahead_or_left() -> tuple:
    """A stance choice between the swing legs' step ahead (scored 1 each) and to the left (0), 15 cm
    each, and stepping in place, on bare ground: robot, feet, swing, ahead, left, candidates,
    scores, tall."""
    robot = load_robot()
    feet = robot.reference_feet[None, :, :2].astype(np.float64)
    swing = swing_legs(np.array([0]))
    ahead, left = (feet[0, swing[0]] + np.array(d) for d in ((0.15, 0.0), (0.0, 0.15)))
    candidates = np.stack([ahead, left, feet[0, swing[0]]], 1)[None]  # (1, 3 legs, 3 candidates, 2)
    scores = np.array([[[1.0, 0.0, -2e6]] * 3])
    tall = np.zeros((1, FINE_CELLS, FINE_CELLS), dtype=bool)
    return robot, feet, swing, ahead, left, candidates, scores, tall


def test_the_pull_turns_the_robot_toward_a_target_beside_it() -> None:
    """A target 1.8 m to the left: the step ahead scores a little better, the step toward the
    target is taken with the pull and not without it."""
    from hexsandbox.controllers.stance import PULL_WEIGHT, stance_choice

    robot, feet, swing, ahead, left, candidates, scores, tall = _ahead_or_left()
    goal = np.array([[0.0, 1.8]])
    chosen, ok = stance_choice(feet, swing, candidates, scores, tall, robot, goal=goal)
    assert ok[0] and np.allclose(chosen[0], ahead)
    pull = np.array([PULL_WEIGHT])
    chosen, ok = stance_choice(feet, swing, candidates, scores, tall, robot, goal=goal, pull=pull)
    assert ok[0] and np.allclose(chosen[0], left)


def test_near_the_target_the_robot_steps_round_a_tree_rather_than_in_beside_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The target 0.9 m ahead, a tree at the front right: the step straight on brings the body
    target nearer the target and within HARD_CLEARANCE of the tree, the step to the left keeps it
    clear; a step that keeps it clear is taken (some legs to the left), and without the hard
    clearance the approach takes the step straight on."""
    from hexsandbox.controllers import stance

    robot, feet, swing, ahead, left, candidates, scores, tall = _ahead_or_left()
    tree = np.array([0.5, -0.65])  # BCS [m]: 0.78 m from the body target straight on, 0.88 m to the left
    i, j = np.floor((tree + FINE_CELLS * FINE_RES / 2) / FINE_RES).astype(int)
    tall[0, i - 1 : i + 2, j - 1 : j + 2] = True
    goal = np.array([[0.9, 0.0]])
    standing = feet[0, np.setdiff1d(np.arange(6), swing[0])]

    def clearance(new: np.ndarray) -> float:  # the body target's, from the tree's cells
        centre = (standing.sum(0) + new.sum(0))[None] / 6
        return float(stance.tall_distance(tall, np.array([0]), centre)[0])

    assert clearance(ahead) < stance.HARD_CLEARANCE < clearance(left)
    chosen, ok = stance.stance_choice(feet, swing, candidates, scores, tall, robot, goal=goal)
    assert ok[0] and clearance(chosen[0]) >= stance.HARD_CLEARANCE and not np.allclose(chosen[0], ahead)
    monkeypatch.setattr(stance, "HARD_CLEARANCE", 0.0)
    chosen, ok = stance.stance_choice(feet, swing, candidates, scores, tall, robot, goal=goal)
    assert ok[0] and np.allclose(chosen[0], ahead)


def test_where_all_three_legs_would_step_in_place_they_try_each_block_of_their_range(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The scores favour the front of every leg's range, where (by a stand-in robot check) every
    step touches: the joint reading of the best candidates steps in place with all three legs,
    which would repeat forever. The legs then offer each block's best, and step to the middle."""
    from hexsandbox.controllers import networks, stance
    from hexsandbox.learning.clone import cell_actor

    def touches(feet, swing, new, *args, **kwargs):  # a step more than 0.3 m ahead touches
        now = feet[np.arange(len(feet))[:, None], swing]
        return ((new[..., 0] - now[..., 0]) > 0.3).any(-1).astype(int)

    monkeypatch.setattr(stance, "robot_contacts", touches)
    calls = []

    def spy(*args, **kwargs):
        chosen, ok = stance.stance_choice(*args, **kwargs)
        calls.append(chosen.copy())
        return chosen, ok

    monkeypatch.setattr(networks, "stance_choice", spy)
    actor = cell_actor(CELLS.with_fields(hidden=(16,))).eval()
    obs = standing_obs()
    feet = obs[0, OBS_SLICES["feet"]].reshape(6, 2)
    swing = actor.cells.geometry.swing[0]
    ahead = actor.cells.points[0, :, :, 0] - feet[swing, 0, None]  # (3, K) how far ahead of the foot
    # The front row's best in each of the three front blocks a little above the rest of the row,
    # so that the best candidates tried cover all of them.
    scores = 10.0 * ahead.masked_fill(~torch.as_tensor(actor.cells.in_range[0]), -1.0)
    for block in networks.SPREAD[6:]:
        best = scores.masked_fill(~torch.as_tensor(block), -1e9).argmax(-1)  # (3,)
        scores[torch.arange(3), best] += 0.1
    monkeypatch.setattr(actor, "scores", lambda obs, phase=None: scores[None])
    allowed, clear = actor.cells.mask(obs)
    with torch.no_grad():
        chosen = actor.stable_footholds(obs, actor.scores(obs), allowed, None, clear)[0]
    assert len(calls) == 2 and np.allclose(calls[0][0], feet[swing].numpy())  # the first froze
    step = (chosen - feet[swing])[:, 0]
    assert (step > 0.05).all() and (step < 0.3).all()  # the middle blocks' front, clear of "touching"


def test_stepping_in_place_from_past_the_action_range_lands_where_the_action_can_reach(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The first swing leg stands 0.1 m behind the end of its action range (the body walked on
    without it), and a slab covers all of its candidates but the block's last row, which lies
    5 mm past the range: stepping in place (the range's end nearest to the foot, 0.02 m from the
    slab) is refused, so the leg takes the mask's fallback, that row, and its foothold is where
    the action puts it (the range's end), not 5 mm off it."""
    from hexsandbox.controllers import stance
    from hexsandbox.learning.clone import cell_actor

    monkeypatch.setattr(stance, "FAR_PULL_WEIGHT", 0.0)
    torch.manual_seed(0)
    actor = cell_actor(CELLS.with_fields(hidden=(16,))).eval()
    cells, geometry = actor.cells, actor.cells.geometry
    obs = standing_obs()
    swing = geometry.swing[0]
    nominal = geometry.nominal[0, 0]
    behind = nominal - torch.tensor([geometry.scale[0] + 0.1, 0.0])
    obs[0, OBS_SLICES["feet"].start + 2 * swing[0] : OBS_SLICES["feet"].start + 2 * swing[0] + 2] = behind
    last = paint_slab(obs, cells)
    assert not cells.in_range[0, 0][last.numpy()].any()  # the last row lies past the range
    allowed, clear = cells.mask(obs)
    assert clear.tolist() == [[False, True, True]] and allowed[0, 0, last].any()
    with torch.no_grad():
        chosen = actor.stable_footholds(obs, actor.scores(obs), allowed, None, clear)[0]
    assert chosen[0, 0] == pytest.approx(float(nominal[0] - geometry.scale[0]), abs=1e-6)
    reached = geometry.footholds(obs, geometry.to_action(obs, chosen[None]))[0]
    assert torch.allclose(reached, chosen, atol=1e-6)


def test_stepping_in_place_between_two_cells_needs_both_allowed(monkeypatch: pytest.MonkeyPatch) -> None:
    """The first swing leg stands behind its range, level with the line between two rows of
    candidates: stepping in place lands at the range's end, between four candidate cells (two
    rows, and the block's last row past the range and the first within it). A low obstacle two
    cells beside two of them refuses them (their margin), and stepping in place is then refused
    too, though the nearest of the four is allowed; three cells off, it is offered."""
    from hexsandbox.controllers import networks, stance
    from hexsandbox.learning.clone import cell_actor

    offered = []

    def spy(feet, swing, candidates, scores, *args, **kwargs):
        offered.append((candidates.copy(), scores.copy()))
        return stance.stance_choice(feet, swing, candidates, scores, *args, **kwargs)

    monkeypatch.setattr(networks, "stance_choice", spy)
    torch.manual_seed(0)
    actor = cell_actor(CELLS.with_fields(hidden=(16,))).eval()
    cells, geometry = actor.cells, actor.cells.geometry
    swing = geometry.swing[0]
    lo = geometry.nominal[0, 0] - geometry.scale  # the range's back end, (x, y)
    foot = torch.tensor([float(lo[0]) - 0.1, 0.6])  # 0.6: between the candidates at 0.575 and 0.625
    for beside, refused in ((0.675, True), (0.725, False)):
        obs = standing_obs()
        obs[0, OBS_SLICES["feet"].start + 2 * swing[0] : OBS_SLICES["feet"].start + 2 * swing[0] + 2] = foot
        paint(obs, (float(lo[0]), beside), 0.05)
        allowed, clear = cells.mask(obs)
        offered.clear()
        with torch.no_grad():
            actor.stable_footholds(obs, actor.scores(obs), allowed, None, clear)
        candidates, scores = offered[0]
        assert np.allclose(candidates[0, 0, -1], [lo[0], 0.6], atol=1e-6)  # stepping in place, last
        assert np.isneginf(scores[0, 0, -1]) == refused


def test_the_way_to_the_target_is_clear_only_without_a_tall_cell_beside_the_line() -> None:
    """A tall coarse cell within the feet's half-width of the straight line to the target blocks
    the way; one farther aside, behind the robot or by the target itself does not."""
    from hexsandbox.controllers import stance

    def clear(goal: tuple[float, float], tall_at: tuple[float, float] | None = None) -> bool:
        obs = standing_obs(goal=goal)
        if tall_at is not None:
            paint_coarse(obs, tall_at)
        return bool(stance.way_clear(obs.numpy())[0])

    assert clear((3.0, 0.0))
    assert not clear((3.0, 0.0), tall_at=(1.0, 0.7))  # beside the line: the straight line misses it
    assert not clear((3.0, 0.0), tall_at=(1.0, -0.7))
    assert clear((3.0, 0.0), tall_at=(1.0, 1.5))  # farther aside
    assert clear((3.0, 0.0), tall_at=(-1.0, 0.1))  # behind
    assert clear((1.5, 0.0), tall_at=(1.3, 0.1))  # by the target


def test_a_far_target_off_the_heading_offers_the_greedy_rules_stride(monkeypatch: pytest.MonkeyPatch) -> None:
    """A target 3 m away and 1 rad to the left, in the open: each leg's candidates include the
    allowed cell nearest to the greedy rule's foothold, scored as the leg's best, in place of the
    network's last one. Nearly straight ahead, or with a tree beside the way (not on the line),
    they do not."""
    from hexsandbox.controllers import networks, stance
    from hexsandbox.controllers.greedy import greedy_footholds
    from hexsandbox.learning.clone import cell_actor

    calls = []

    def spy(feet, swing, candidates, scores, *args):
        calls.append((candidates.copy(), scores.copy()))
        return stance.stance_choice(feet, swing, candidates, scores, *args)

    monkeypatch.setattr(networks, "stance_choice", spy)
    torch.manual_seed(0)
    actor = cell_actor(CELLS.with_fields(hidden=(16,))).eval()
    swing = actor.cells.geometry.swing[0].numpy()
    top = networks.TOP

    def offered(goal: tuple[float, float], tree: tuple[float, float] | None = None):
        calls.clear()
        obs = standing_obs(goal=goal)
        if tree is not None:
            paint_coarse(obs, tree)
            assert stance.target_pull(obs.numpy())[0] > 0  # the straight line is in sight
        allowed, clear = actor.cells.mask(obs)
        with torch.no_grad():
            actor.stable_footholds(obs, actor.scores(obs), allowed, None, clear)
        return calls[0][0][0], calls[0][1][0], allowed[0].numpy()  # (3, n, 2), (3, n), (3, K)

    goal = (3.0 * np.cos(1.0), 3.0 * np.sin(1.0))
    candidates, scores, allowed = offered(goal)
    assert np.array_equal(scores[:, top], scores[:, 0]) and np.isneginf(scores[:, top - 1]).all()
    aim = greedy_footholds(load_robot(), np.array([goal]), swing[None])[0]  # (3, 2)
    points = actor.cells.points[0].numpy()  # (3, K, 2)
    d2 = np.where(allowed, np.square(points - aim[:, None]).sum(-1), np.inf)
    assert np.allclose(candidates[:, top], points[np.arange(3), d2.argmin(-1)])
    _, scores, _ = offered((3.0, 0.1))  # 0.03 rad off the heading
    assert np.isneginf(scores[:, top]).all() and np.isfinite(scores[:, top - 1]).all()
    _, scores, _ = offered(goal, tree=(0.23, 1.28))  # 0.5 m beside the way, 1.2 m along it
    assert np.isneginf(scores[:, top]).all()


def test_with_noisy_perception_the_teacher_sees_the_true_observation(tmp_path: Path, monkeypatch) -> None:
    """Teacher-student training for the sim-to-real gap: the learner acts on the noisy observation,
    the teacher labels from the true one (``NavCore.true_observation``)."""
    from hexsandbox.controllers import planner
    from hexsandbox.env.nav import NavCore

    seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    original = planner.Planner.act

    def act(self, obs, state=None):
        core = active[0]
        seen.append((obs.copy(), core.true_observation(), core.observe()))
        return original(self, obs, state)

    active: list[NavCore] = []
    init = NavCore.__init__

    def keep(self, *args, **kwargs):
        init(self, *args, **kwargs)
        active.insert(0, self)

    monkeypatch.setattr(planner.Planner, "act", act)
    monkeypatch.setattr(NavCore, "__init__", keep)
    config = CELLS.with_fields(num_envs=2, buffer_size=256, batch_size=16, hidden=(16,), demo_transitions=0,
                               demo_fraction=0.0, pretrain_updates=0, log_every_s=0.0,
                               updates_per_transition=0.5, eval_every_s=0.0, perception="noisy")  # fmt: skip
    train(config, "paper", seed=0, out=tmp_path, episodes=2, leg_controller="exact", max_steps=8,
          progress=False)  # fmt: skip
    assert seen
    for given, true, _ in seen:
        np.testing.assert_array_equal(given, true)
    assert any(not np.array_equal(true, noisy) for _, true, noisy in seen)  # the learner's differed
