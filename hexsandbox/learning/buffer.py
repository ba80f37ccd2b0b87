"""Replay memory D: a preallocated ring of transitions, filled N worlds at a time.

Only ``terminated`` (a clash: collision, fall, unsafe state) stops the bootstrap. A truncated
episode (the step limit) is stored with ``done = 0`` and its real last observation as
``next_obs``, so the critic still bootstraps from it: the time limit is not part of the task.

A transition may carry a *teacher's action* for its observation (what the planner would have done
there): the behaviour-cloning target of the actor (``hexsandbox.learning.ddpg``). Demonstrations carry
their own action; the learner's transitions carry one when the run asks the teacher to label them
(DAgger, Ross et al. 2011: the teacher is asked about the states the learner itself visits).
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
    teacher: torch.Tensor  # (B, act_size) the teacher's action for obs (meaningless where not taught)
    taught: torch.Tensor  # (B,) 1.0 where the transition carries a teacher's action, else 0.0


def mixed_sample(
    memory: ReplayBuffer, demos: ReplayBuffer, batch_size: int, demo_fraction: float, rng: np.random.Generator
) -> ReplaySample:
    """A batch with ``round(demo_fraction * batch_size)`` transitions from ``demos`` first and the
    rest from ``memory`` (all from ``demos`` while ``memory`` is empty)."""
    k = batch_size if len(memory) == 0 else round(demo_fraction * batch_size)
    parts = [demos.sample(k, rng)] + ([memory.sample(batch_size - k, rng)] if k < batch_size else [])
    return ReplaySample(*(torch.cat([getattr(p, f) for p in parts]) for f in ReplaySample._fields))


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
        self.teacher = np.zeros((capacity, act_size), dtype=np.float32)
        self.taught = np.zeros(capacity, dtype=np.float32)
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
        teacher: np.ndarray | None = None,
    ) -> None:
        """Store one vector step of N worlds.

        obs, next_obs: (N, obs_size); next_obs is the last observation of the step (the env's
        ``info["final_obs"]`` where a world was reset). actions: (N, act_size). rewards,
        terminated: (N,); ``terminated`` excludes truncation (see the module docstring).
        teacher: (N, act_size) the teacher's actions for ``obs``, or None (not taught).
        """
        obs = np.asarray(obs, dtype=np.float32)
        n = obs.shape[0]
        expected = {
            "obs": (n, self.obs.shape[1]),
            "next_obs": (n, self.obs.shape[1]),
            "actions": (n, self.actions.shape[1]),
            "rewards": (n,),
            "terminated": (n,),
            "teacher": (n, self.actions.shape[1]),
        }
        given = {
            "obs": obs,
            "next_obs": next_obs,
            "actions": actions,
            "rewards": rewards,
            "terminated": terminated,
            "teacher": teacher,
        }
        for key, shape in expected.items():
            if given[key] is not None and np.shape(given[key]) != shape:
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
        self.taught[idx] = teacher is not None
        if teacher is not None:
            self.teacher[idx] = teacher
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
            teacher=torch.from_numpy(self.teacher[idx]),
            taught=torch.from_numpy(self.taught[idx]),
        )
