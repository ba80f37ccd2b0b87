"""What a learner is to the training loop (SB3's algorithm half of ``learn``): the interface
:class:`hexsandbox.learning.train.Trainer` drives and its callbacks read.

Three learners implement it: :class:`hexsandbox.learning.ddpg.Learner` (DDPG / TD3, the paper's),
:class:`hexsandbox.learning.clone.CloneLearner` (DAgger over candidate footholds), both off-policy,
and :class:`hexsandbox.learning.ppo.PPOLearner` (on-policy, on its own rollouts). A third
algorithm is a third class with these methods, not a branch inside the loop.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np
import torch

from hexsandbox.controllers.safety import FootholdCorrection
from hexsandbox.learning.buffer import ReplaySample
from hexsandbox.learning.config import TrainConfig


class HLCLearner(Protocol):
    """A high-level controller's learner: acts in N worlds, learns from batches of the replay
    memory, and saves and restores everything a resumed run needs."""

    config: TrainConfig
    rng: np.random.Generator  # draws the batches (and the learner's own noise)
    actor: torch.nn.Module  # the policy's network, saved as the run's policies
    actor_opt: torch.optim.Optimizer  # its learning rate is logged
    correction: FootholdCorrection | None  # the safety layer the actor is trained inside, if any
    updates: int  # gradient updates so far

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actions ``(N, act_size)`` in [-1, 1] for observations ``(N, obs_size)``; ``explore``
        adds the learner's exploration, if it has any."""
        ...

    def reset_exploration(self, done: np.ndarray) -> None:
        """Restart the exploration of the worlds where ``done`` ``(N,)`` (their episodes ended)."""
        ...

    def decay_lr(self, used: float) -> None:
        """Set the learning rates for a share ``used`` in [0, 1] of the session's budget."""
        ...

    def update(self, batch: ReplaySample) -> dict[str, float]:
        """One gradient update on ``batch``; the losses it logs, by name."""
        ...

    def observe(
        self, next_obs: np.ndarray, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
        final_obs: np.ndarray,
    ) -> list[dict[str, float]]:
        """The outcome of the last exploring :meth:`act` (an on-policy learner keeps its rollout,
        and learns from it when full); the figures of any update that ran. Off-policy learners
        learn from the replay memory (:meth:`update`) and return nothing here."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: ``networks`` (flat tensors), ``optimizers``, ``counters``, ``rng``."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (a mismatch of networks raises ``ValueError``)."""
        ...


def require_networks(mine: Iterable[str], theirs: Iterable[str]) -> None:
    """Refuse a saved learner state whose networks' tensor names are not this learner's, naming
    the missing and the unexpected ones (``ValueError``)."""
    ours, saved = set(mine), set(theirs)
    if ours != saved:
        raise ValueError(
            f"learner state networks differ: missing {sorted(ours - saved)}, "
            f"unexpected {sorted(saved - ours)}"
        )
