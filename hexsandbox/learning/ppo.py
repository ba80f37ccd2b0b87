"""PPO (Schulman et al. 2017) on the stance network's masked categorical: reinforcement learning
from a cloned start on the paper's reward (eq. 1).

The action is one of the stance network's choice set (``hexsandbox.controllers.stance_net``: its
best-scoring stances that pass the shield), so the policy is a categorical whose refused entries
are masked, as in SafeSteps and ``sb3-contrib``'s MaskablePPO. It is the project's own learner
rather than MaskablePPO's: the choice set is built afresh each step from the network's own per-leg
proposals and the shield, a variable structure (stored per sample with the features that score
it) that a fixed ``gymnasium.spaces.Discrete`` with a mask cannot carry, and the learner must fit
:class:`hexsandbox.learning.learner.HLCLearner` so that the one training loop, its callbacks,
validation, checkpoints and the sandbox's runs serve it unchanged.

Each rollout is ``ppo.rollout`` vector steps of every world; then ``ppo.epochs`` passes over it in
minibatches of ``ppo.minibatch``: the clipped surrogate on GAE(lambda) advantages, an entropy
bonus, a value loss (a critic of its own, :class:`ValueNet`) and ``ppo.shield_coef`` times the
shield's refusals taught (minus the log of the probability the network's scores give, over its whole
choice set, refused stances included, to the stances the shield allows: so that the network's own
choice, without the shield, is one the shield would allow), stopping a rollout's epochs early
once the approximate KL to the rollout's policy passes ``ppo.target_kl``. The first
``ppo.value_warmup`` rollouts train the critic alone, so that the cloned policy is not moved by the
advantages of an untrained critic. A truncated episode (out of steps) is bootstrapped with the
critic's value of its last observation; a terminated one (a clash) is not. Steps where the shield
refused every stance (the robot stepped in place) train the critic only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from hexsandbox.controllers.footholds import CELL_PAD, FootholdCells
from hexsandbox.controllers.networks import (
    ENCODED,
    _scaling_buffers,
    cell_encoder,
    mlp,
    obs_scaling,
    run,
    scaled,
)
from hexsandbox.core.obs import FINE_CELLS, FINE_SIZE, OBS_SIZE
from hexsandbox.learning.buffer import ReplaySample
from hexsandbox.learning.clone import actor_param_groups, refused_nll, stance_actor
from hexsandbox.learning.config import TrainConfig
from hexsandbox.learning.learner import require_networks


class ValueNet(nn.Module):
    """The critic: the state's value ``(B,)`` from raw observations ``(B, 1759)``, with the stance
    network's encoder shape (the fine map padded and convolved) and a fully connected head."""

    def __init__(self, hidden: tuple[int, ...], obs_offset: np.ndarray, obs_scale: np.ndarray,
                 low_gain: float = 0.0) -> None:  # fmt: skip
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.encoder = cell_encoder()
        self.head = mlp(ENCODED + OBS_SIZE - FINE_SIZE, hidden, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = scaled(self, obs)
        size = FINE_CELLS + 2 * CELL_PAD
        fine = FootholdCells.padded(x).reshape(-1, 1, size, size)
        return run(self.head, torch.cat([run(self.encoder, fine), x[:, FINE_SIZE:]], -1))[:, 0]


@dataclass
class _Step:
    """One vector step of a rollout, what the update reads again."""

    obs: np.ndarray
    phase: np.ndarray
    cells: np.ndarray
    combos: np.ndarray
    features: np.ndarray
    offered: np.ndarray
    allowed: np.ndarray
    choice: np.ndarray
    logp: np.ndarray
    value: np.ndarray
    reward: np.ndarray | None = None
    done: np.ndarray | None = None


class PPOLearner:
    """A :class:`StanceActor`, its critic, their optimisers, the rollout and the PPO update."""

    def __init__(self, config: TrainConfig, seed: int = 0) -> None:
        self.config = config
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.actor = stance_actor(config)
        p, a = config.policy, config.algo
        self.critic = ValueNet(p.hidden, *obs_scaling(), low_gain=p.low_gain)
        self.actor_opt = torch.optim.Adam(actor_param_groups(self.actor, a), betas=a.adam_betas)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=a.critic_lr, betas=a.adam_betas)
        self.correction = None
        self.updates = 0  # gradient steps of the actor
        self.rollouts = 0
        self._steps: list[_Step] = []
        self._pending: _Step | None = None

    # --- acting -----------------------------------------------------------------------------------

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actions ``(N, 6)``: with ``explore`` a stance drawn from the policy's masked categorical
        (recorded for the update), else its most likely one."""
        o = np.asarray(obs, dtype=np.float32)
        actor = self.actor
        with torch.no_grad():
            props = actor.propose(o)
            if not explore:
                choice = actor.choose(o, props)
            else:
                rows, k = np.nonzero(props.shielded)
                ok = actor.robot_ok(o, props, rows, k)
                allowed = np.zeros_like(props.shielded)
                allowed[rows[ok], k[ok]] = True
                logits = np.where(allowed, props.logits.astype(np.float64), -np.inf)
                some = allowed.any(-1)
                top = np.where(some, logits.max(-1), 0.0)[:, None]
                logz = np.log(np.maximum(np.exp(logits - top).sum(-1), 1e-300)) + top[:, 0]
                gumbel = -np.log(-np.log(self.rng.random(logits.shape)))
                choice = np.where(some, np.argmax(logits + gumbel, -1), -1)
                logp = np.where(some, logits[np.arange(len(o)), np.maximum(choice, 0)] - logz, 0.0)
                value = self.critic(torch.from_numpy(o)).numpy()
                self._pending = _Step(o.copy(), props.phase, props.cells, props.combos, props.features,
                                      props.offered, allowed, choice, logp, value)  # fmt: skip
            chosen = actor.footholds_of(o, props, choice)
        return actor.legs.cells.to_action_numpy(chosen, props.phase)

    def reset_exploration(self, done: np.ndarray) -> None:
        """Nothing to reset (the categorical's draws are independent)."""

    def decay_lr(self, used: float) -> None:
        """Constant learning rates."""

    def update(self, batch: ReplaySample) -> dict[str, float]:
        """Not used: PPO learns from its own rollouts (:meth:`observe`), not the replay memory."""
        raise RuntimeError("PPOLearner learns on its rollouts: algo.updates_per_transition must be 0")

    def observe(
        self, next_obs: np.ndarray, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
        final_obs: np.ndarray,
    ) -> list[dict[str, float]]:  # fmt: skip
        """The outcome of the last :meth:`act` with ``explore``; a full rollout is learned from at
        once. Returns the update's logged figures (one dict), or nothing."""
        step, self._pending = self._pending, None
        if step is None:
            return []
        r = np.asarray(reward, dtype=np.float64).copy()
        cut = np.asarray(truncated) & ~np.asarray(terminated)
        if cut.any():  # out of steps: the return goes on past the cut
            with torch.no_grad():
                v = self.critic(torch.from_numpy(np.asarray(final_obs[cut], dtype=np.float32))).numpy()
            r[cut] += self.config.algo.gamma * v
        step.reward, step.done = r, np.asarray(terminated) | np.asarray(truncated)
        self._steps.append(step)
        if len(self._steps) < self.config.ppo.rollout:
            return []
        with torch.no_grad():
            last = self.critic(torch.from_numpy(np.asarray(next_obs, dtype=np.float32))).numpy()
        logs = self._learn(last)
        self._steps = []
        return [logs]

    # --- learning ---------------------------------------------------------------------------------

    def _advantages(self, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GAE(lambda) advantages and the value targets, ``(T, N)`` each."""
        a, g = self.config.ppo, self.config.algo.gamma
        values = np.stack([s.value for s in self._steps] + [last])
        adv = np.zeros(values[:-1].shape)
        running = np.zeros(values.shape[1])
        for t in range(len(self._steps) - 1, -1, -1):
            s = self._steps[t]
            live = 1.0 - s.done
            delta = s.reward + g * live * values[t + 1] - values[t]
            running = delta + g * a.gae_lambda * live * running
            adv[t] = running
        return adv, adv + values[:-1]

    def _learn(self, last: np.ndarray) -> dict[str, float]:
        """The PPO update on the rollout; its figures."""
        p = self.config.ppo
        adv, ret = self._advantages(last)
        cat = {name: np.concatenate([getattr(s, name) for s in self._steps]) for name in
               ("obs", "phase", "cells", "combos", "features", "offered", "allowed", "choice",
                "logp")}  # fmt: skip
        adv, ret = adv.reshape(-1), ret.reshape(-1)
        chose = cat["choice"] >= 0
        if chose.sum() > 1:
            adv = (adv - adv[chose].mean()) / (adv[chose].std() + 1e-8)
        t = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in cat.items()}
        adv_t, ret_t = torch.from_numpy(adv).float(), torch.from_numpy(ret).float()
        policy = self.rollouts >= p.value_warmup
        n, figures, stop = len(adv), [], False
        for _ in range(p.epochs):
            for mb in np.array_split(self.rng.permutation(n), max(1, n // p.minibatch)):
                figures.append(self._minibatch(t, adv_t, ret_t, torch.from_numpy(mb), policy))
                if policy and figures[-1]["approx_kl"] > 1.5 * p.target_kl:
                    stop = True
                    break
            if stop:
                break
        self.rollouts += 1
        out = {k: float(np.mean([f[k] for f in figures])) for k in figures[0]}
        returns = ret.mean()
        return {**out, "value_target": float(returns), "epochs_stopped_early": float(stop),
                "stepped_in_place": float(1.0 - chose.mean())}  # fmt: skip

    def _minibatch(self, t: dict[str, torch.Tensor], adv: torch.Tensor, ret: torch.Tensor,
                   mb: torch.Tensor, policy: bool) -> dict[str, float]:  # fmt: skip
        p = self.config.ppo
        obs = t["obs"][mb].float()
        value_loss = (self.critic(obs) - ret[mb]).square().mean()
        self.critic_opt.zero_grad(set_to_none=True)
        (p.value_coef * value_loss).backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), p.max_grad_norm)
        self.critic_opt.step()
        out = {"value_loss": value_loss.item(), "policy_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0,
               "clip_fraction": 0.0}  # fmt: skip
        chose = t["choice"][mb] >= 0
        if not policy or not bool(chose.any()):
            return out
        rows = mb[chose]
        allowed = t["allowed"][rows]
        logits = self.actor.logits(obs[chose], t["cells"][rows], t["combos"][rows], t["features"][rows],
                                   t["phase"][rows])  # fmt: skip
        logp_all = torch.log_softmax(logits.masked_fill(~allowed, -1e9), -1)
        logp = logp_all.gather(1, t["choice"][rows][:, None])[:, 0]
        ratio = torch.exp(logp - t["logp"][rows].float())
        advantage = adv[rows]
        surrogate = torch.min(ratio * advantage, ratio.clamp(1 - p.clip_range, 1 + p.clip_range) * advantage)
        entropy = -(logp_all.exp() * logp_all).masked_fill(~allowed, 0.0).sum(-1).mean()
        # the shield's refusals taught: the probability the scores give, over the whole set, to what it allows
        offered = t["offered"][rows]
        refused = refused_nll(logits, offered, allowed).mean()
        loss = -surrogate.mean() - p.entropy_coef * entropy + p.shield_coef * refused
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), p.max_grad_norm)
        self.actor_opt.step()
        self.updates += 1
        with torch.no_grad():
            log_ratio = logp - t["logp"][rows].float()
            kl = ((ratio - 1) - log_ratio).mean().item()
            clipped = ((ratio - 1).abs() > p.clip_range).float().mean().item()
        return {**out, "policy_loss": loss.item(), "entropy": entropy.item(), "approx_kl": kl,
                "clip_fraction": clipped, "refused_nll": refused.item()}  # fmt: skip

    # --- saving -----------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume (networks, optimizers, counters, rng); a rollout under way
        is not kept (the resumed run starts a new one)."""
        nets = {f"actor.{k}": v for k, v in self.actor.state_dict().items()}
        nets.update({f"critic.{k}": v for k, v in self.critic.state_dict().items()})
        return {
            "networks": nets,
            "optimizers": {"actor": self.actor_opt.state_dict(), "critic": self.critic_opt.state_dict()},
            "counters": {"updates": self.updates, "rollouts": self.rollouts},
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; other networks are refused by name."""
        require_networks(self.state_dict()["networks"], state["networks"])
        nets = state["networks"]
        self.actor.load_state_dict({k[6:]: v for k, v in nets.items() if k.startswith("actor.")})
        self.critic.load_state_dict({k[7:]: v for k, v in nets.items() if k.startswith("critic.")})
        self.actor_opt.load_state_dict(state["optimizers"]["actor"])
        self.critic_opt.load_state_dict(state["optimizers"]["critic"])
        self.updates = int(state["counters"]["updates"])
        self.rollouts = int(state["counters"].get("rollouts", 0))
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
