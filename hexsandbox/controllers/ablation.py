"""Ablations of a learned cell or stance policy, and the ``rules`` baseline: what the network adds
to the path round it.

A stance policy (``policy.arch = stance``, :class:`hexsandbox.controllers.stance_net.StanceActor`)
acts in two parts, the network and the shield: ``ablate="zero"`` scores everything 0 (what is left
is the shield, which does not navigate), ``"random"`` draws the scores, and ``joint=False``
(``--no-shield``) takes the network's best-scoring stance among all its choice set, the ones the
shield refuses included (only the per-foothold mask stays).

A cell policy (``policy.arch = cells``, :class:`hexsandbox.controllers.networks.CellActor`) acts in
three parts: the network scores every candidate foothold, the mask refuses the candidates the
observation shows on or against an obstacle, and the *joint reading* chooses the three swing legs
together from the allowed ones (the world's stance rules, a check of the legs and body against the
tall obstacles, and hand-written preferences: nearing the target, the pull toward a target in
sight, the greedy stride, clearance and depth). An ablation replaces one part and keeps the others:

- ``ablate="zero"``: every candidate scored 0 (no network): what the mask and the joint reading do
  alone. This is the ``rules`` baseline (:class:`Rules`), which needs no trained file;
- ``ablate="random"``: random scores (standard normal, seeded), the same reading;
- ``joint=False`` (``hexsandbox eval --no-shield``): the network's own choice, each leg's best
  allowed candidate, without the joint reading's checks and preferences.
"""

from __future__ import annotations

import numpy as np
import torch

from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.controllers.networks import CellActor
from hexsandbox.controllers.stance_net import StanceActor
from hexsandbox.core.obs import OBS_SIZE
from hexsandbox.core.threads import one_thread
from hexsandbox.world.step import WorldState

ABLATIONS = ("zero", "random")


def ablatable(policy: object) -> bool:
    """Whether ``policy`` is a learned cell or stance policy, the kinds an :class:`AblatedPolicy` takes."""
    return isinstance(getattr(policy, "actor", None), (CellActor, StanceActor))


class AblatedPolicy:
    """A learned cell policy with its scores replaced (``ablate``: ``"zero"`` or ``"random"``, drawn
    from ``seed``) and/or without its joint reading (``joint=False``); its ``name`` says which."""

    def __init__(
        self, policy: LearnedPolicy, ablate: str | None = None, joint: bool = True, seed: int = 0
    ) -> None:
        if not ablatable(policy):
            raise ValueError(
                f"{policy.name}: ablations need a cell or stance policy (policy.arch = cells or stance)"
            )
        if ablate is not None and ablate not in ABLATIONS:
            raise ValueError(f"ablate must be one of {ABLATIONS}, got {ablate!r}")
        self.policy, self.ablate, self.joint = policy, ablate, joint
        self.rng = np.random.default_rng(seed)
        parts = ([f"{ablate} scores"] if ablate else []) + ([] if joint else ["no joint reading"])
        self.name = f"{policy.name} [{', '.join(parts)}]" if parts else policy.name

    def act(self, obs: np.ndarray, state: WorldState | None = None) -> np.ndarray:
        """Actions ``(N, 6)`` in [-1, 1] for observations ``(N, 1759)``."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != OBS_SIZE:
            raise ValueError(f"{self.name}: observations must be (N, {OBS_SIZE}), got {obs.shape}")
        with one_thread(), torch.inference_mode():
            return self.policy.actor.act_numpy(obs, self.ablate, self.joint, self.rng)


class Rules(AblatedPolicy):
    """The ``rules`` baseline: the shipped cell policy's mask and joint reading with every score 0,
    so hand-written rules choose every foothold; no network and no trained file. Its arguments are
    the mask's margins (``FootholdCells``), by default those of the shipped policy."""

    def __init__(self, margin_cells: int = 1, tall_cells: int = 3, spacing: float = 0.18) -> None:
        scaling = np.zeros(OBS_SIZE, np.float32), np.ones(OBS_SIZE, np.float32)  # unused: no scores
        actor = CellActor((8,), *scaling, margin_cells=margin_cells, tall_cells=tall_cells, spacing=spacing)
        super().__init__(LearnedPolicy(actor, "rules", "rules", "paper", {}), "zero")
        self.name = "rules"
