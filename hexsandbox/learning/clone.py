"""The candidate-cell learner: DAgger (Ross et al. 2011) with a cross-entropy loss over the
footholds of a :class:`hexsandbox.controllers.networks.CellActor`.

The teacher (``teacher.name``, e.g. ``planner-step-local``, which sees only what the height map
shows) is asked what it would do in every state the learner visits (``teacher.label_every``), and
in a share ``teacher.mix`` of the steps its answer is what the world gets (DAgger's beta), so that
the memory holds the teacher's own paths as well as the learner's mistakes. Each update fits the
network's scores of each swing leg's candidate footholds, masked as in use (the candidates the
observation refuses never count), to the teacher's foothold: the target is a Gaussian of sd
``algo.clone_sigma`` [m] round the teacher's foothold over the allowed candidates, so that the best
allowed candidate and its allowed neighbours share the target and the refinement of
:meth:`CellActor.footholds` recovers a foothold between cell centres. Where the teacher's foothold
is refused (it stands closer to an obstacle than the mask allows), the target moves to the allowed
candidates nearest to it. With ``algo.turn_weight``, a sample counts the more the farther its
target lies off the heading (where the network, read alone, turned less than its teacher).

No critic: the policy is what the teacher would do, in the states the policy itself reaches. The
teacher is local and heuristic; the mask and the network's own reading of the map are what let the
student do better than copy it.

A :class:`hexsandbox.learning.learner.HLCLearner`, as :class:`hexsandbox.learning.ddpg.Learner` is:
the training loop drives both alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from hexsandbox.controllers.networks import CellActor, obs_scaling
from hexsandbox.controllers.safety import FootholdCorrection
from hexsandbox.controllers.shield import ShieldConfig
from hexsandbox.controllers.stance_net import StanceActor
from hexsandbox.core.obs import OBS_SLICES
from hexsandbox.learning.buffer import ReplaySample
from hexsandbox.learning.config import AlgoConfig, TrainConfig
from hexsandbox.learning.learner import require_networks


def cell_actor(config: TrainConfig) -> CellActor:
    """A fresh candidate-cell actor as ``config.policy`` describes it."""
    p = config.policy
    return CellActor(p.hidden, *obs_scaling(), low_gain=p.low_gain, margin_cells=p.cell_margin,
                     tall_cells=p.cell_margin_tall, spacing=p.cell_spacing,
                     leg_check=p.cell_leg_check)  # fmt: skip


def stance_actor(config: TrainConfig) -> StanceActor:
    """A fresh stance network as ``config.policy`` describes it (its shield's foothold margins from
    ``cell_margin``, ``cell_margin_tall``, ``cell_spacing``)."""
    p = config.policy
    shield = ShieldConfig(p.cell_margin, p.cell_margin_tall, p.cell_spacing)
    return StanceActor(p.hidden, *obs_scaling(), low_gain=p.low_gain, shield=shield)


def _near(d2: torch.Tensor, allowed: torch.Tensor, sigma: float) -> torch.Tensor:
    """The cloning target over the last axis: a Gaussian of sd ``sigma`` [m] in the squared
    distances ``d2`` to the teacher's choice, over the ``allowed`` entries only (shifted by the
    nearest allowed one's, so that a teacher far from all of them still gives a target)."""
    d2 = d2.masked_fill(~allowed, float("inf"))
    return torch.softmax(-(d2 - d2.min(-1, keepdim=True).values) / (2 * sigma**2), -1)


def refused_nll(logits: torch.Tensor, offered: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """``(B,)``: the shield's refusals taught, minus the log of the probability that the scores
    ``logits (B, M)`` give, over the stances ``offered``, to those the shield ``allowed``: in
    cloning (``algo.shield_weight``) and in PPO (``ppo.shield_coef``)."""
    return (torch.logsumexp(logits.masked_fill(~offered, -1e9), -1)
            - torch.logsumexp(logits.masked_fill(~allowed, -1e9), -1))  # fmt: skip


def actor_param_groups(actor: CellActor | StanceActor, algo: AlgoConfig) -> list[dict[str, Any]]:
    """The actor's parameters for Adam, by learning rate: all at ``algo.actor_lr``, but a stance
    network's own (the stance score and stepping in place's) at ``algo.stance_lr``."""
    if not isinstance(actor, StanceActor):
        return [{"params": list(actor.parameters()), "lr": algo.actor_lr}]
    return [{"params": list(actor.legs.parameters()), "lr": algo.actor_lr},
            {"params": [t for _, t in actor.stance_parameters()], "lr": algo.stance_lr}]  # fmt: skip


class CloneLearner:
    """A :class:`CellActor` (or a :class:`StanceActor`, ``policy.arch = stance``), its optimiser,
    and the cloning update."""

    def __init__(self, config: TrainConfig, seed: int = 0) -> None:
        self.config = config
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        a = config.algo
        if config.policy.arch == "stance":
            self.actor: CellActor | StanceActor = stance_actor(config)
            self.cells_net = self.actor.legs
        else:
            self.actor = self.cells_net = cell_actor(config)
        self.actor_opt = torch.optim.Adam(actor_param_groups(self.actor, a), betas=a.adam_betas)
        self.correction = (
            None if config.policy.correction is None else FootholdCorrection(config.policy.correction)
        )
        self.updates = 0

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actions ``(N, 6)`` of the network (through the safety layer, if the config has one).
        ``explore`` changes nothing: DAgger explores by the learner's own mistakes and the teacher's mix."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        self.actor.eval()
        with torch.no_grad():
            action = self.actor(obs_t)
            if self.correction is not None:
                action = self.correction(obs_t, action)
            share = self.config.algo.unshielded
            if share > 0.0 and isinstance(self.actor, StanceActor):  # as --no-shield acts, in some worlds
                own = self.rng.random(len(obs_t)) < share
                if own.any():
                    o = obs_t.numpy()[own]
                    action[torch.from_numpy(own)] = torch.from_numpy(self.actor.act_numpy(o, joint=False))
        self.actor.train()
        return action.numpy().astype(np.float32)

    def decay_lr(self, used: float) -> None:
        """Set the actor's learning rate for a share ``used`` in [0, 1] of the run's budget: from
        ``algo.actor_lr`` down to ``algo.actor_lr_final`` along a half cosine (a constant
        ``actor_lr`` where that is negative). A high rate finds the footholds fast; a falling one
        then settles the scores instead of leaving them as noisy as the last batches."""
        a = self.config.algo
        if a.actor_lr_final < 0.0:
            return
        share = min(max(used, 0.0), 1.0)
        lr = a.actor_lr_final + (a.actor_lr - a.actor_lr_final) * 0.5 * (1.0 + np.cos(np.pi * share))
        for group in self.actor_opt.param_groups:
            group["lr"] = lr

    def reset_exploration(self, done: np.ndarray) -> None:
        """Nothing to reset (no exploration noise)."""

    def update(self, batch: ReplaySample) -> dict[str, float]:
        """One Adam step on the cross-entropy of the batch's taught samples. Returns ``clone_loss``
        and ``foothold_error`` (mean distance [m] of the network's footholds from the teacher's)."""
        taught = batch.taught > 0.5
        if not bool(taught.any()):
            return {}
        obs, teacher = batch.obs[taught], batch.teacher[taught]
        net = self.cells_net
        cells = net.cells
        with torch.no_grad():
            feasible = net.feasible(obs)
            target = cells.geometry.footholds(obs, teacher)  # (B, 3, 2)
            points = cells.points[cells.geometry.phase(obs)]  # (B, 3, K, 2)
            d2 = (points - target[:, :, None, :]).square().sum(-1)
            q = _near(d2, feasible, self.config.algo.clone_sigma)
        scores = net.scores(obs)
        logp = torch.log_softmax(scores.masked_fill(~feasible, -1e9), -1)
        per_leg = -(q * logp).sum(-1)  # (B, 3)
        if self.config.algo.turn_weight > 0.0:  # the samples whose target lies off the heading count more
            goal = obs[:, OBS_SLICES["goal"]]
            weight = 1.0 + self.config.algo.turn_weight * torch.atan2(goal[:, 1], goal[:, 0]).abs() / np.pi
            loss = (weight[:, None] * per_leg).sum() / (3.0 * weight.sum())
        else:
            loss = per_leg.mean()
        figures = {}
        if isinstance(self.actor, StanceActor):
            stance_loss, figures = self._stance_loss(obs, target)
            loss = loss + stance_loss
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        self.updates += 1
        with torch.no_grad():
            error = (net.footholds(obs, scores.detach(), feasible) - target).norm(dim=-1).mean()
        return {"clone_loss": loss.item(), "foothold_error": error.item(), **figures}

    def _stance_loss(self, obs: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """The stance network's choice cloned: the cross-entropy of its scores over its whole choice
        set (refused stances included, so that it learns to rank them lower) against a Gaussian of
        sd ``algo.clone_sigma`` per leg round the teacher's stance ``target (B, 3, 2)`` over the
        stances the shield's stance rules pass, plus ``algo.shield_weight`` times the shield's
        refusals taught (minus the log of the probability the scores give to the stances it passes;
        with ``algo.shield_robot`` its robot check's too, of the stances ranked above the best one it
        passes, which acting checks anyway: the robot check of every stance offered costs ~50 ms a
        sample);
        and the share of samples whose best-scoring passing stance is the one nearest to the
        teacher's."""
        o = obs.numpy()
        with torch.no_grad():
            props = self.actor.propose(o)
            rows = np.arange(len(o))[:, None, None]
            legs = np.arange(3)[:, None]
            chosen = props.footholds[rows, legs, props.combos.transpose(0, 2, 1)]  # (B, 3, M, 2)
            d2 = torch.from_numpy((chosen - target.numpy()[:, :, None].astype(np.float64)) ** 2).sum((1, 3))
            allowed = props.shielded
            if self.config.algo.shield_robot:  # the robot check's refusals ranked above its first pass
                refused = np.zeros_like(allowed)
                self.actor.best_allowed(o, props, 1, refused)
                allowed = allowed & ~refused
            offered, shielded = torch.from_numpy(props.offered), torch.from_numpy(allowed)
            some = shielded.any(-1)
            # A sample where nothing passes (the robot steps in place) has no target: 0, not the NaN
            # that would reach every weight through the backward pass of the masked mean below.
            q = torch.where(some[:, None], _near(d2, shielded, self.config.algo.clone_sigma), 0.0).float()
        parts = (props.cells, props.combos, props.features, props.phase)
        logits = self.actor.logits(obs, *(torch.from_numpy(a) for a in parts))
        logp = torch.log_softmax(logits.masked_fill(~offered, -1e9), -1)
        loss = -(q * logp.masked_fill(~offered, 0.0)).sum(-1)[some].mean()
        agree = (logits.detach().masked_fill(~shielded, -1e9).argmax(-1) == q.argmax(-1))[some].float().mean()
        refused = refused_nll(logits, offered, shielded)[some].mean()
        figures = {"stance_loss": loss.item(), "stance_agreement": agree.item(),
                   "refused_nll": refused.item()}  # fmt: skip
        return loss + self.config.algo.shield_weight * refused, figures

    def observe(self, *outcome: np.ndarray) -> list[dict[str, float]]:
        """Nothing: this learner learns from the replay memory (:meth:`update`)."""
        return []

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume (the :class:`Learner` layout: networks, optimizers, counters, rng)."""
        return {
            "networks": {f"actor.{k}": v for k, v in self.actor.state_dict().items()},
            "optimizers": {"actor": self.actor_opt.state_dict()},
            "counters": {"updates": self.updates},
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; other networks are refused by name."""
        require_networks((f"actor.{k}" for k in self.actor.state_dict()), state["networks"])
        self.actor.load_state_dict({k[len("actor.") :]: v for k, v in state["networks"].items()})
        self.actor_opt.load_state_dict(state["optimizers"]["actor"])
        self.updates = int(state["counters"]["updates"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
