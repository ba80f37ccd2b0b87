"""Noisy perception (hexsandbox.world.perception): off is the exact observation bit for bit, noisy is
seeded, a tall wall hides what lies behind it, and the pose error is a random walk that a SLAM
correction sets back to zero."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hexsandbox.core.maps import Map, Pose2, Wall, random_map
from hexsandbox.core.obs import build_obs
from hexsandbox.env import HexapodNavVectorEnv, NavCore
from hexsandbox.world.heightmap import cell_centers, height_map, split
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.perception import PerceptionConfig, drift, perceive, perception_config

UNKNOWN = -1.0  # an unseen cell's reading in these tests, unlike any height


def _exact_obs(core: NavCore) -> np.ndarray:
    """The observation as NavCore built it before perception existed."""
    s = core.state
    yaw = np.arctan2(s.rotation[:, 1, 0], s.rotation[:, 0, 0])
    hm = height_map(s.obstacles, s.position[:, :2], yaw)
    rel = np.concatenate([core.target - s.position[:, :2], -s.position[:, 2:]], -1)
    goal = np.matmul(rel[:, None], s.rotation)[:, 0, :2]
    return build_obs(hm, s.feet_body, s.phase, goal)


def _run(perception: str, seed: int, steps: int = 6) -> list[np.ndarray]:
    env = HexapodNavVectorEnv(3, maps=[random_map(s, density=0.15) for s in (1, 2, 3)],
                              leg_controller="exact", seed=seed, perception=perception)  # fmt: skip
    obs, _ = env.reset(seed=seed)
    out = [obs]
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (steps, 3, 6))
    for a in actions:
        out.append(env.step(a)[0])
    return out


def test_exact_is_the_observation_of_old_bit_for_bit() -> None:
    env = HexapodNavVectorEnv(3, maps=[random_map(s, density=0.15) for s in (1, 2, 3)],
                              leg_controller="exact", seed=4)  # fmt: skip
    obs, _ = env.reset(seed=4)
    assert env.core.perception is None
    np.testing.assert_array_equal(obs, _exact_obs(env.core))
    for a in np.random.default_rng(1).uniform(-0.3, 0.3, (5, 3, 6)):
        obs = env.step(a)[0]
        np.testing.assert_array_equal(obs, _exact_obs(env.core))
    for a, b in zip(_run("exact", 4), _run("exact", 4), strict=True):
        np.testing.assert_array_equal(a, b)


def test_noisy_is_deterministic_per_seed() -> None:
    a, b, c, exact = _run("noisy", 5), _run("noisy", 5), _run("noisy", 6), _run("exact", 5)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    assert any(not np.array_equal(x, y) for x, y in zip(a, exact, strict=True))


def test_perception_option_names() -> None:
    assert perception_config("exact") is None and perception_config(None) is None
    assert perception_config("noisy") == PerceptionConfig()
    with pytest.raises(ValueError, match="perception must be one of"):
        perception_config("blurry")


def _perceive(cfg: PerceptionConfig, walls: list[Wall]) -> tuple[np.ndarray, np.ndarray]:
    """The fine grids ``(40, 40)`` seen and true round a robot at the origin facing +x."""
    obstacles = Obstacles.from_maps([walls])
    xy, yaw = np.zeros((1, 2)), np.zeros(1)
    seen = perceive(cfg, obstacles, xy, yaw, np.zeros(1, dtype=int), [(0,)])
    return split(seen)[0][0], split(height_map(obstacles, xy, yaw))[0][0]


def test_cells_behind_a_tall_wall_and_outside_the_view_are_unknown() -> None:
    cfg = PerceptionConfig(depth_sd_2m=0.0, unknown_height=UNKNOWN)
    wall = Wall(0.6, 0.0, np.pi / 2, 0.6, 0.05, 1.2)  # across the view, taller than the camera
    seen, true = _perceive(cfg, [wall])
    centers = cell_centers()[0]
    x, y = centers[..., 0], centers[..., 1]
    # The wall's row of cells nearest the camera, inside the field of view.
    face = (true > 0) & (x < x[true > 0].min() + 0.01) & (np.abs(y) < 0.2)
    assert face.any() and np.all(seen[face] == true[face])  # its face is seen
    behind = (x > 0.7) & (np.abs(y) < 0.1)
    assert behind.any() and np.all(seen[behind] == UNKNOWN)
    ahead = (x > 0.4) & (x < 0.5) & (np.abs(y) < 0.1)  # bare ground between camera and wall
    assert ahead.any() and np.all(seen[ahead] == 0.0)
    assert np.all(seen[x < 0.0] == UNKNOWN)  # behind the body: outside the field of view
    # A low wall hides nothing beyond its own foot: the camera looks down over it.
    low, _ = _perceive(cfg, [replace(wall, height=0.05)])
    assert np.all(low[(x > 0.8) & (np.abs(y) < 0.1)] == 0.0)


def test_height_noise_grows_with_range_and_spares_bare_ground() -> None:
    cfg = PerceptionConfig(hfov=2 * np.pi, occlusion=False)  # the noise alone
    walls = [Wall(x, 0.0, np.pi / 2, 1.9, 0.1, 0.5) for x in (0.5, -0.8)]  # one near the camera, one far
    seen, true = _perceive(replace(cfg, depth_sd_2m=0.0), walls)
    assert np.all(seen == true)  # no noise, nothing hidden: the true map
    seen, true = _perceive(cfg, walls)
    assert np.all(seen[true == 0] == 0.0)  # bare ground is the ground plane's fit: exact
    x = cell_centers()[0][..., 0]
    error = np.abs(seen - true)
    assert error[(true > 0) & (x < 0)].mean() > 1.3 * error[(true > 0) & (x > 0)].mean()  # r² ratio ~1.7


def test_pose_error_grows_between_corrections_and_resets_at_one() -> None:
    cfg = PerceptionConfig()
    seeds = [(s,) for s in range(400)]
    error = np.zeros((len(seeds), 3))
    spread = []
    for k in range(1, 2 * cfg.correction_steps + 1):
        error = drift(cfg, error, np.full(len(seeds), k), seeds)
        if k % cfg.correction_steps == 0:
            assert np.all(error == 0.0)
        spread.append(error[:, 0].std())
    grow = np.array(spread[: cfg.correction_steps - 1])
    assert np.all(np.diff(grow[::4]) > 0)  # a random walk's sd grows as sqrt(k)
    expected = cfg.pose_sd_xy * np.sqrt(cfg.correction_steps - 1)
    assert grow[-1] == pytest.approx(expected, rel=0.15)
    assert spread[cfg.correction_steps] == pytest.approx(cfg.pose_sd_xy, rel=0.15)  # a step after


def test_the_world_checks_use_the_true_pose() -> None:
    m = Map(name="t", start=Pose2(0.0, 0.0, 0.0), targets=(), obstacles=())
    cores = [NavCore(1, "exact", perception=p) for p in ("exact", "noisy")]
    actions = np.random.default_rng(2).uniform(-0.5, 0.5, (8, 1, 6))
    for core in cores:
        core.reset_worlds([0], [m], [np.random.default_rng([0, 0])])
        for a in actions:
            core.step(a)
    np.testing.assert_array_equal(cores[0].state.position, cores[1].state.position)
    assert np.any(cores[1].pose_error != 0.0)


def test_memory_keeps_what_the_camera_saw_and_forgets_at_a_new_episode() -> None:
    """A low wall seen ahead stays known once the robot has turned its back on it (memory), and is
    unknown without memory or after a reset."""
    from hexsandbox.world.perception import SeenMemory

    cfg = PerceptionConfig(depth_sd_2m=0.0, pose_sd_xy=0.0, pose_sd_yaw=0.0, unknown_height=UNKNOWN)
    obstacles = Obstacles.from_maps([[Wall(0.6, 0.0, np.pi / 2, 0.6, 0.1, 0.08)]])
    memory = SeenMemory(1)
    memory.reset(np.array([0]), np.zeros((1, 2)))
    xy, steps, seeds = np.zeros((1, 2)), np.zeros(1, dtype=int), [(0,)]

    def look(yaw: float, mem: SeenMemory | None) -> tuple[np.ndarray, np.ndarray]:
        seen = perceive(cfg, obstacles, xy, np.array([yaw]), steps, seeds, mem)
        return split(seen)[0][0], split(height_map(obstacles, xy, np.array([yaw])))[0][0]

    ahead, true = look(0.0, memory)
    assert np.all(ahead[true > 0] == true[true > 0])  # seen: the camera faces it
    back, true = look(np.pi, None)
    assert np.all(back[true > 0] == UNKNOWN)  # a single frame: behind the body is unknown
    back, true = look(np.pi, memory)
    assert (true > 0).any() and np.all(back[true > 0] == true[true > 0])  # remembered
    x = cell_centers()[0][..., 0]
    assert np.all(back[(x < -1.5) & (true == 0)] == UNKNOWN)  # what was never seen stays unknown
    memory.reset(np.array([0]), np.zeros((1, 2)))
    back, true = look(np.pi, memory)
    assert np.all(back[true > 0] == UNKNOWN)


def test_a_noisy_episode_remembers_by_default() -> None:
    from hexsandbox.world.perception import MEMORY_SIDE

    core = NavCore(2, "exact", perception="noisy")
    assert core.memory is not None
    assert NavCore(1, "exact", perception=PerceptionConfig(memory=False)).memory is None
    m = Map(name="t", start=Pose2(1.0, 2.0, 0.0), targets=(), obstacles=())
    core.reset_worlds([0, 1], [m, m], [np.random.default_rng([0, k]) for k in range(2)])
    core.observe()
    assert core.memory.grid[0].any() and core.memory.grid[1].any()
    np.testing.assert_allclose(core.memory.origin[0], np.array([1.0, 2.0]) - MEMORY_SIDE / 2)
    core.reset_worlds([1], [m], [np.random.default_rng([0, 5])])
    assert not core.memory.grid[1].any() and core.memory.grid[0].any()


def test_memory_recalls_every_cell_seen_now() -> None:
    """With nothing hidden (a 360° view, no occlusion), memory changes no reading, at any pose: every
    cell seen now is recalled, the coarse ones too (they mark the raster under points across them)."""
    from hexsandbox.world.perception import SeenMemory

    cfg = PerceptionConfig(pose_sd_xy=0.0, pose_sd_yaw=0.0, hfov=2 * np.pi, occlusion=False)
    obstacles = Obstacles.from_maps([random_map(s, density=0.15).obstacles for s in range(4)])
    memory = SeenMemory(4)
    memory.reset(np.arange(4), np.zeros((4, 2)))
    rng = np.random.default_rng(0)
    for t in range(10):
        xy, yaw = rng.uniform(-4.0, 4.0, (4, 2)), rng.uniform(-np.pi, np.pi, 4)  # among the obstacles
        steps, seeds = np.full(4, t), [(k,) for k in range(4)]
        np.testing.assert_array_equal(perceive(cfg, obstacles, xy, yaw, steps, seeds),
                                      perceive(cfg, obstacles, xy, yaw, steps, seeds, memory))  # fmt: skip
