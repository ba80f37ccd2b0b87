"""Gymnasium wrappers of the navigation env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from hexsandbox.controllers.safety import FootholdCorrection, FootholdCorrectionConfig


class FootholdCorrectionWrapper(gym.ActionWrapper):
    """The foothold correction (``hexsandbox.controllers.safety``) as an ``ActionWrapper``: every
    action's swing footholds are corrected on the observation the agent acted on (the last one
    this wrapper returned), so any agent, e.g. one of Stable-Baselines3, runs inside the same safety
    layer as the shipped policy."""

    def __init__(self, env: gym.Env, config: FootholdCorrectionConfig | None = None) -> None:
        super().__init__(env)
        self.correction = FootholdCorrection(config)
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = np.asarray(obs, dtype=np.float32)
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        self._obs = np.asarray(obs, dtype=np.float32)
        return obs, reward, terminated, truncated, info

    def action(self, action: np.ndarray) -> np.ndarray:
        if self._obs is None:
            raise RuntimeError("FootholdCorrectionWrapper: call reset() before the first action")
        return self.correction.correct(self._obs[None], np.asarray(action, dtype=np.float32)[None])[0]
