"""The HLC's rewards as named terms (paper §IV-D eq. 1 and §VI-C eq. 2-3; SPEC §4).

Both rewards are computed every step, whichever one trains the policy, so that any policy can be
scored under both (the paper's Fig. 7 comparison).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """The paper's reward constants, named as the paper names them."""

    alpha_to: float = 2.0  # weight of progress beyond the best distance so far (eq. 1)
    alpha_off: float = 1.0  # weight of moving away from the target (eq. 1)
    r_collide: float = -20.0  # clash penalty P (eq. 1)
    v_hat: float = 0.2  # desired advance toward the target per step [m] (eq. 3)


REWARDS = ("paper", "deeploco")


def reward_terms(
    d_prev: np.ndarray,
    d_new: np.ndarray,
    d_best: np.ndarray,
    clash: np.ndarray,
    displacement: np.ndarray,
    toward: np.ndarray,
    cfg: RewardConfig,
) -> dict[str, np.ndarray]:
    """All terms ``(N,)`` for one step.

    ``d_prev``, ``d_new``: horizontal body-target distance before and after the step [m];
    ``d_best``: the smallest distance so far for this target, before this step's update [m];
    ``clash`` (N,) bool; ``displacement`` (N, 2) the body's planar motion [m]; ``toward`` (N, 2)
    the unit vector from the body to the target at the step's start.
    """
    approach = cfg.alpha_to * np.maximum(0.0, d_best - d_new)
    retreat = cfg.alpha_off * np.minimum(0.0, d_prev - d_new)
    collide = np.where(clash, cfg.r_collide, 0.0)
    shortfall = np.minimum(0.0, np.einsum("ni,ni->n", toward, displacement) - cfg.v_hat)
    return {
        "approach": approach,
        "retreat": retreat,
        "clash": collide,
        "paper": approach + retreat + collide,
        "deeploco": np.exp(-(shortfall**2)),
    }
