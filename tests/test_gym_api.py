"""Gymnasium's conventions: ``import hexsandbox`` registers the id, ``gym.make`` and ``gym.make_vec``
(native vector entry point and the sync wrapper, same keyword arguments) build the envs,
``check_env`` passes, and Stable-Baselines3 trains on the env (``examples/sb3_td3.py``, slow)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hexsandbox
from hexsandbox.core.maps import Map, Pose2, Target

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "hexsandbox/HexapodNav-v0"


def straight_map(target_x: float = 30.0) -> Map:
    return Map("straight", Pose2(0, 0, 0), (Target(target_x, 0.0),), ())


def run_python(code: str, cwd: Path, timeout: float = 120) -> str:
    """Run ``code`` in a fresh interpreter in ``cwd``; return its stdout (fail with its stderr)."""
    argv = [sys.executable, "-c", textwrap.dedent(code)]
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_import_hexsandbox_alone_registers_the_env_and_make_works_outside_the_repo(tmp_path):
    # a fresh interpreter, away from the repository, so that nothing else has imported hexsandbox.env
    out = run_python(
        """
        import sys
        import gymnasium as gym
        import hexsandbox

        assert hexsandbox.ENV_ID == "hexsandbox/HexapodNav-v0" and hexsandbox.ENV_ID in gym.registry
        assert "hexsandbox.env" not in sys.modules  # the entry points are strings
        spec = gym.spec(hexsandbox.ENV_ID)
        assert spec.vector_entry_point == "hexsandbox.env.nav:HexapodNavVectorEnv"
        env = gym.make(hexsandbox.ENV_ID)  # the spec's defaults: the shipped learned LLC
        obs, _ = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        print(type(env.unwrapped).__name__, type(env.unwrapped.core.controller).__name__, obs.shape)
        """,
        cwd=tmp_path,
    )
    assert out.split() == ["HexapodNavEnv", "LearnedLLC", "(1759,)"]


def test_make_vec_with_the_vector_entry_point_gives_the_native_vector_env():
    from hexsandbox.env import HexapodNavVectorEnv

    env = gym.make_vec(ENV_ID, num_envs=64, vectorization_mode="vector_entry_point", leg_controller="exact")
    assert type(env) is HexapodNavVectorEnv and env.num_envs == 64
    assert env.spec.id == ENV_ID and env.spec.kwargs["num_envs"] == 64
    assert env.single_observation_space == gym.spaces.Box(-np.inf, np.inf, (1759,), np.float32)
    assert env.single_action_space == gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    assert env.observation_space.shape == (64, 1759) and env.action_space.shape == (64, 6)
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 1759) and obs.dtype == np.float32 and info["target"].shape == (64, 2)
    env.action_space.seed(0)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (64, 1759) and reward.shape == terminated.shape == truncated.shape == (64,)
    assert terminated.dtype == truncated.dtype == bool and np.isfinite(reward).all()
    assert info["event"].shape == (64,) and info["final_obs"].shape == (64, 1759)
    # the default mode is the vector entry point
    assert type(gym.make_vec(ENV_ID, num_envs=2, leg_controller="exact")) is HexapodNavVectorEnv


def test_make_vec_takes_the_same_keyword_arguments_in_every_mode():
    kwargs = dict(map=straight_map(), reward="deeploco", leg_controller="exact", render_mode=None,
                  max_episode_steps=3)  # fmt: skip
    envs = {
        mode: gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, **kwargs)
        for mode in ("vector_entry_point", "sync")
    }
    assert type(envs["sync"]) is gym.vector.SyncVectorEnv
    runs = {}
    for mode, env in envs.items():
        obs, _ = env.reset(seed=0)
        steps = [obs]
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(np.full((2, 6), 0.5, np.float32))
            steps.append((obs, reward, terminated, truncated))
        runs[mode] = steps
        assert truncated.all() and not terminated.any()  # max_episode_steps=3 in both modes
    native, sync = runs["vector_entry_point"], runs["sync"]
    np.testing.assert_allclose(native[0], sync[0], atol=1e-6)
    for a, b in zip(native[1:-1], sync[1:-1], strict=True):  # the last obs differ by design: autoreset
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-6)
    assert (native[1][1] > 0).all()  # deeploco's reward, walking toward the target


def test_vector_env_refuses_conflicting_arguments():
    from hexsandbox.env import HexapodNavVectorEnv

    with pytest.raises(ValueError, match="map"):
        HexapodNavVectorEnv(2, maps=[straight_map()], map=straight_map(), leg_controller="exact")
    with pytest.raises(ValueError, match="max_steps"):
        HexapodNavVectorEnv(2, max_steps=10, max_episode_steps=20, leg_controller="exact")
    with pytest.raises(ValueError, match="render"):
        HexapodNavVectorEnv(2, render_mode="rgb_array", leg_controller="exact")
    with pytest.raises(ValueError, match="render"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's own warning: rgb_array is not in render_modes
        gym.make(ENV_ID, render_mode="rgb_array", leg_controller="exact")


def test_check_env_on_gym_make():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any other complaint of the checker fails the test
        warnings.filterwarnings("ignore", message=".*infinity.*")  # the observation is unbounded
        warnings.filterwarnings("ignore", message=".*different from the unwrapped.*")
        check_env(gym.make(ENV_ID, leg_controller="exact"))
    assert hexsandbox.ENV_ID == ENV_ID


@pytest.mark.slow
def test_sb3_td3_example_trains_and_evaluates(tmp_path):
    script = ROOT / "examples" / "sb3_td3.py"
    help_text = subprocess.run([sys.executable, script, "--help"], capture_output=True, text=True, timeout=60)
    assert help_text.returncode == 0 and "--timesteps" in help_text.stdout and "--save" in help_text.stdout
    model = tmp_path / "td3.zip"
    done = subprocess.run(
        [sys.executable, script, "--timesteps", "300", "--eval-episodes", "2", "--leg-controller", "exact",
         "--save", str(model)],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert any(line.startswith("trained TD3 for 300 steps") for line in lines), done.stdout
    for name in ("random actions", "TD3"):
        line = next((line for line in lines if line.startswith(f"{name}: mean return ")), None)
        assert line is not None, done.stdout
        assert "targets reached" in line and "clash rate" in line and "over 2 episodes" in line
    from stable_baselines3 import TD3

    loaded = TD3.load(model, device="cpu")
    action, _ = loaded.predict(np.zeros(1759, np.float32), deterministic=True)
    assert action.shape == (6,) and (np.abs(action) <= 1).all()
