"""The Gymnasium environments: spaces, check_env, determinism, info, targets, rewards, autoreset."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hexsandbox.env  # registers the env id
from hexsandbox.controllers.greedy import Greedy
from hexsandbox.core.families import family_map
from hexsandbox.core.maps import Cylinder, Map, MapError, Pose2, Target, builtin_map
from hexsandbox.core.obs import OBS_SIZE, OBS_SLICES
from hexsandbox.env import HexapodNavEnv, HexapodNavVectorEnv, NavCore
from hexsandbox.world.rewards import RewardConfig, reward_terms

INFO_KEYS = {"body_pose", "feet_body", "feet_world", "actuator_lengths", "targets_reached", "event",
             "reward_terms", "llc_error", "foot_slip"}  # fmt: skip


def straight_map(target_x=3.0, obstacles=()):
    return Map("straight", Pose2(0, 0, 0), (Target(target_x, 0.0),), tuple(obstacles))


def test_slices_cover_the_observation_once():
    covered = np.zeros(OBS_SIZE, int)
    for s in OBS_SLICES.values():
        covered[s] += 1
    assert OBS_SIZE == 1759 and (covered == 1).all()
    assert [k for k in OBS_SLICES] == ["height_map", "feet", "phase", "goal"]


def test_check_env_passes():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(gym.make("hexsandbox/HexapodNav-v0", leg_controller="exact").unwrapped)


def test_spaces_and_info():
    env = HexapodNavEnv(leg_controller="exact")
    assert env.observation_space.shape == (1759,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (6,) and (env.action_space.low == -1).all()
    obs, _ = env.reset(seed=0, options={"map": straight_map()})
    assert obs.dtype == np.float32
    np.testing.assert_allclose(obs[OBS_SLICES["goal"]], [3.0, 0.0], atol=1e-6)
    assert obs[OBS_SLICES["phase"]][0] == 0
    obs, reward, term, trunc, info = env.step(np.zeros(6, np.float32))
    assert INFO_KEYS <= set(info)
    assert info["body_pose"].shape == (6,) and info["feet_world"].shape == (6, 3)
    assert info["actuator_lengths"].shape == (6, 3) and info["feet_body"].shape == (6, 3)
    assert {"paper", "deeploco", "approach", "retreat", "clash"} <= set(info["reward_terms"])
    assert reward == info["reward_terms"]["paper"]
    assert obs[OBS_SLICES["phase"]][0] == 1


def test_same_seed_same_episode():
    def rollout(seed):
        env = HexapodNavEnv(leg_controller="exact")
        obs, _ = env.reset(seed=seed)
        policy, out = Greedy(), [obs]
        for _ in range(15):
            obs, r, term, trunc, info = env.step(policy.act(obs)[0])
            out.append(obs)
            if term or trunc:
                break
        return np.array(out)

    a, b, c = rollout(5), rollout(5), rollout(6)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_targets_respawn_and_d_best_restarts():
    env = HexapodNavEnv(leg_controller="exact", map=straight_map(1.2))
    obs, _ = env.reset(seed=1)
    policy = Greedy()
    events = []
    for _ in range(30):
        obs, r, term, trunc, info = env.step(policy.act(obs)[0])
        events.append(info["event"])
        if info["event"] == "target":
            # A new random target appears, at least 2.5 m away, and the best distance restarts.
            assert np.linalg.norm(info["target"] - info["body_pose"][:2]) >= 2.5
            assert env.core.d_best[0] == pytest.approx(np.linalg.norm(info["target"] - info["body_pose"][:2]))
            break
    assert "target" in events and not term
    assert info["targets_reached"] == 1


def test_clash_ends_the_episode_with_the_penalty():
    wall_map = straight_map(5.0, [Cylinder(2.0, 0.0, 0.3, 1.0)])
    env = HexapodNavEnv(leg_controller="exact", map=wall_map)
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, r, term, trunc, info = env.step(Greedy().act(obs)[0])
        if term:
            break
    assert term and info["event"] == "collision"
    assert info["reward_terms"]["clash"] == -20.0


def test_truncation_at_the_step_limit():
    env = gym.make("hexsandbox/HexapodNav-v0", leg_controller="exact", map=straight_map(30.0))
    env.unwrapped.core.config = hexsandbox.env.EnvConfig(max_steps=4)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, r, term, trunc, info = env.step(np.zeros(6, np.float32))
        assert not (term or trunc)
    obs, r, term, trunc, info = env.step(np.zeros(6, np.float32))
    assert trunc and not term


def test_paper_reward_terms():
    cfg = RewardConfig()
    t = reward_terms(
        d_prev=np.array([3.0, 3.0, 3.0]),
        d_new=np.array([2.5, 3.2, 2.9]),
        d_best=np.array([2.8, 2.8, 2.8]),
        clash=np.array([False, False, True]),
        displacement=np.array([[0.5, 0.0], [-0.2, 0.0], [0.3, 0.0]]),
        toward=np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]),
        cfg=cfg,
    )
    np.testing.assert_allclose(t["approach"], [2 * 0.3, 0.0, 0.0])
    np.testing.assert_allclose(t["retreat"], [0.0, -0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(t["paper"], [0.6, -0.2, -20.0], atol=1e-12)
    np.testing.assert_allclose(t["deeploco"], [1.0, np.exp(-0.16), 1.0])


def test_vector_env_autoresets_in_the_same_step():
    blocked = straight_map(5.0, [Cylinder(2.0, 0.0, 0.3, 1.0)])
    env = HexapodNavVectorEnv(3, maps=[blocked], leg_controller="exact", max_steps=40, seed=0)
    obs, _ = env.reset(seed=0)
    policy = Greedy()
    for _ in range(40):
        obs, r, term, trunc, info = env.step(policy.act(obs))
        if term.any():
            break
    assert term.all()  # the same map and policy: all clash together
    assert info["_final_obs"].all()
    # The returned observation is the new episode's first: the robot is back at the start.
    np.testing.assert_allclose(env.state.position[:, :2], 0.0, atol=1e-12)
    assert not np.array_equal(info["final_obs"], obs)


def test_vector_env_matches_single_env():
    m = builtin_map("demo")
    single = HexapodNavEnv(leg_controller="exact", map=m)
    vec = HexapodNavVectorEnv(1, maps=[m], leg_controller="exact", seed=0)
    o1, _ = single.reset(seed=0)
    o2, _ = vec.reset(seed=0)
    np.testing.assert_array_equal(o1[OBS_SLICES["height_map"]], o2[0, OBS_SLICES["height_map"]])
    for _ in range(5):
        a = Greedy().act(o1)
        o1, r1, *_ = single.step(a[0])
        o2, r2, *_ = vec.step(a)
        np.testing.assert_allclose(o1[:1757], o2[0, :1757])


def test_live_map_edit_keeps_the_robot():
    env = HexapodNavEnv(leg_controller="exact", map=straight_map(4.0))
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(Greedy().act(obs)[0])
    before = env.state.position.copy()
    edited = straight_map(4.0, [Cylinder(float(before[0, 0]) + 1.0, 0.0, 0.2, 0.08)])
    env.set_map(edited)
    np.testing.assert_array_equal(env.state.position, before)
    # The policy's next observation sees the new cylinder ahead in its height map.
    obs = env.core.observe()[0]
    assert obs[OBS_SLICES["height_map"]].max() == pytest.approx(0.08)


def test_an_edit_that_leaves_the_targets_keeps_the_current_target():
    two = Map("two", Pose2(0, 0, 0), (Target(1.0, 0.0), Target(1.0, 3.0)), ())
    env = HexapodNavEnv(leg_controller="exact", map=two)
    obs, _ = env.reset(seed=0)
    info = {"targets_reached": 0}
    while info["targets_reached"] == 0:
        obs, _, terminated, truncated, info = env.step(Greedy().act(obs)[0])
        assert not (terminated or truncated)
    target, d_best = env.core.target.copy(), env.core.d_best.copy()
    np.testing.assert_array_equal(target[0], (1.0, 3.0))
    env.set_map(two.with_obstacles([Cylinder(25.0, 0.0, 0.3, 1.0)]))  # far away: the targets stay
    np.testing.assert_array_equal(env.core.target, target)
    np.testing.assert_array_equal(env.core.d_best, d_best)
    # Changing the targets starts their list again from the first.
    env.set_map(two.with_targets([Target(-2.0, 0.0), Target(1.0, 3.0)]))
    np.testing.assert_array_equal(env.core.target[0], (-2.0, 0.0))


def test_the_map_option_takes_the_names_eval_takes(tmp_path):
    env = HexapodNavEnv(leg_controller="exact")
    env.reset(seed=0, options={"map": "demo"})
    assert env.world_map == builtin_map("demo")
    env.reset(seed=0, options={"map": "forest-30012"})
    assert env.world_map == family_map("forest", 30012)
    named = HexapodNavEnv(leg_controller="exact", map="wall_gap")
    named.reset(seed=0)
    assert named.world_map == builtin_map("wall_gap")
    vec = HexapodNavVectorEnv(1, maps=["demo"], leg_controller="exact")
    vec.reset(seed=0)
    assert vec.core.maps[0] == builtin_map("demo")
    # Anything else is still a path: a file is read, a missing one named.
    path = tmp_path / "m.json"
    path.write_text(builtin_map("behind_wall").to_json())
    env.reset(seed=0, options={"map": str(path)})
    assert env.world_map == builtin_map("behind_wall")
    with pytest.raises(MapError, match="no such file"):
        env.reset(options={"map": "no_such_map"})
    with pytest.raises(MapError, match="no such file"):
        env.reset(options={"map": "nofamily-3"})


def test_bad_reset_options_are_refused():
    env = HexapodNavEnv(leg_controller="exact")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"mpa": "x"})
    with pytest.raises(ValueError, match="reward must be one of"):
        env.reset(options={"reward": "fast"})


def test_observing_some_worlds_equals_observing_all():
    env = HexapodNavVectorEnv(4, leg_controller="exact", seed=3)
    env.reset(seed=3)
    idx = np.array([1, 3])
    np.testing.assert_array_equal(env.core.observe(idx), env.core.observe()[idx])


def test_the_mirrored_world_gives_the_mirrored_observation_and_the_same_reward() -> None:
    from hexsandbox.core.maps import load_map
    from hexsandbox.core.obs import mirror_layout

    def world(side: float):  # a map and its mirror image in the x axis
        return load_map({
            "format": "hexsandbox.map/1", "name": "m", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
            "targets": [{"x": 3.0, "y": side * 1.2}],
            "obstacles": [
                {"kind": "cylinder", "x": 1.0, "y": side * 0.7, "radius": 0.2, "height": 0.05},
                {"kind": "wall", "x": 0.2, "y": -side * 1.5, "yaw": side * 0.4, "length": 2.0,
                 "thickness": 0.2, "height": 1.0},
            ],
        })  # fmt: skip

    core = NavCore(2, "exact")
    core.reset_worlds([0, 1], [world(1.0), world(-1.0)], [np.random.default_rng(0)] * 2)
    core.state.phase[1] = 1  # the mirror of group A swinging is group B swinging
    perm, sign, shift, act_sign = mirror_layout()
    obs = core.observe()
    rng = np.random.default_rng(1)
    for _ in range(4):
        np.testing.assert_allclose(obs[0, perm] * sign + shift, obs[1], atol=1e-5)
        a = rng.uniform(-0.6, 0.6, 6).astype(np.float32)
        obs, reward, terminated, _, _ = core.step(np.stack([a, a * act_sign]))
        assert not terminated.any()
        np.testing.assert_allclose(reward[0], reward[1], atol=1e-6)
