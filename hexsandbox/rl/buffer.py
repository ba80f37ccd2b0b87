"""Replay memory D: a preallocated ring of transitions, filled N worlds at a time.

Only ``terminated`` (a clash: collision, fall, unsafe state) stops the bootstrap. A truncated
episode (the step limit) is stored with ``done = 0`` and its real last observation as
``next_obs``, so the critic still bootstraps from it: the time limit is not part of the task.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class ReplaySample(NamedTuple):
    """A batch of B transitions as float32 torch tensors."""

    obs: torch.Tensor  # (B, obs_size)
    actions: torch.Tensor  # (B, act_size) in [-1, 1]
    rewards: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # (B, obs_size)
    dones: torch.Tensor  # (B,) 1.0 where the episode terminated (no bootstrap), else 0.0
    demo: torch.Tensor | None = None  # (B,) 1.0 for transitions from the demonstration memory


def mixed_sample(
    memory: ReplayBuffer, demos: ReplayBuffer, batch_size: int, demo_fraction: float, rng: np.random.Generator
) -> ReplaySample:
    """A batch with ``round(demo_fraction * batch_size)`` transitions from ``demos`` and the rest
    from ``memory`` (all from ``demos`` while ``memory`` is empty), flagged in ``demo``."""
    k = batch_size if len(memory) == 0 else round(demo_fraction * batch_size)
    parts = [demos.sample(k, rng)] + ([memory.sample(batch_size - k, rng)] if k < batch_size else [])
    flags = torch.cat([torch.ones(k), torch.zeros(batch_size - k)])
    return ReplaySample(*(torch.cat([getattr(p, f) for p in parts]) for f in ReplaySample._fields[:5]), flags)


class ReplayBuffer:
    """Ring of the ``capacity`` most recent transitions."""

    def __init__(self, capacity: int, obs_size: int, act_size: int) -> None:
        if capacity < 1 or obs_size < 1 or act_size < 1:
            raise ValueError(
                f"ReplayBuffer: capacity, obs_size, act_size must be >= 1, got "
                f"{capacity}, {obs_size}, {act_size}"
            )
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.actions = np.zeros((capacity, act_size), dtype=np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.pos = 0  # next slot to write
        self.size = 0  # filled slots

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store one vector step of N worlds.

        obs, next_obs: (N, obs_size); next_obs is the last observation of the step (the env's
        ``info["final_obs"]`` where a world was reset). actions: (N, act_size). rewards,
        terminated: (N,); ``terminated`` excludes truncation (see the module docstring).
        """
        obs = np.asarray(obs, dtype=np.float32)
        n = obs.shape[0]
        expected = {
            "obs": (n, self.obs.shape[1]),
            "next_obs": (n, self.obs.shape[1]),
            "actions": (n, self.actions.shape[1]),
            "rewards": (n,),
            "terminated": (n,),
        }
        given = {
            "obs": obs,
            "next_obs": next_obs,
            "actions": actions,
            "rewards": rewards,
            "terminated": terminated,
        }
        for key, shape in expected.items():
            if np.shape(given[key]) != shape:
                raise ValueError(
                    f"ReplayBuffer.add: {key} has shape {np.shape(given[key])}, expected {shape}"
                )
        if n > self.capacity:
            raise ValueError(f"ReplayBuffer.add: {n} transitions exceed the capacity {self.capacity}")
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.dones[idx] = np.asarray(terminated, dtype=np.float32)
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplaySample:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        idx = rng.integers(0, self.size, size=batch_size)
        return ReplaySample(
            obs=torch.from_numpy(self.obs[idx]),
            actions=torch.from_numpy(self.actions[idx]),
            rewards=torch.from_numpy(self.rewards[idx]),
            next_obs=torch.from_numpy(self.next_obs[idx]),
            dones=torch.from_numpy(self.dones[idx]),
        )
