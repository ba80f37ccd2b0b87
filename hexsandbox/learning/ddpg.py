"""The HLC learner: DDPG (paper §IV, §VI) and TD3 on one code path.

``TrainConfig`` flags pick the algorithm: DDPG is one critic, an actor update after every critic
update and no target smoothing; TD3 adds a twin critic (the target takes the smaller value), delayed
actor/target updates and clipped Gaussian noise on the target action. Reads top to bottom: the
foothold term, exploration noise, the learner (act, update, state). The networks are
``hexsandbox.controllers.networks``; a safety layer the actor is trained inside (the foothold
correction) is ``hexsandbox.controllers.safety``.

Noise (paper §VI): exploration adds Ornstein-Uhlenbeck noise to the action, one process per world.
Besides, while training, the actor adds Gaussian noise (sd 0.01) to its input, in raw observation
units (metres), and to its output, for robustness; a deterministic ``act`` (evaluation, playing a
policy) adds none.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from torch import nn

from hexsandbox.controllers.footholds import FootholdGeometry
from hexsandbox.controllers.networks import Actor, Critic, action_gain, obs_scaling
from hexsandbox.controllers.safety import FootholdCorrection
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE, mirror_layout
from hexsandbox.learning.buffer import ReplaySample
from hexsandbox.learning.config import TrainConfig
from hexsandbox.learning.learner import require_networks


class FootholdTerm:
    """The actor's foothold loss: how far the swing footholds of actions lie inside ``margin`` of an
    obstacle of the observation's fine height map, or inside ``spacing`` of another foot
    (``hexsandbox.controllers.footholds.FootholdGeometry``: differentiable in the action)."""

    def __init__(self, margin: float, spacing: float) -> None:
        self.margin, self.spacing = margin, spacing
        self.geometry = FootholdGeometry()

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(B,)`` [m]: the sum over the three swing feet of ``max(0, margin - clearance)``, plus,
        for every pair of a swing foothold and another foot (the stance feet stay where they are),
        ``max(0, spacing - distance)``."""
        geo = self.geometry
        footholds = geo.footholds(obs, action)
        on = torch.relu(self.margin - geo.clearance(obs, footholds)).sum(-1)
        others = torch.cat([footholds, geo.stance_feet(obs)], 1)  # (B, 6, 2): swing footholds first
        d = ((footholds[:, :, None] - others[:, None]) ** 2).sum(-1).add(1e-12).sqrt()  # (B, 3, 6)
        pairs = torch.ones(3, 6, dtype=torch.bool).triu(1)  # each swing-swing pair once, no self
        close = torch.relu(self.spacing - d).masked_fill(~pairs, 0.0).sum((1, 2))
        return on + close

    def probes(self, obs: torch.Tensor, action: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        """``obs`` with a random block (0.1-0.4 m sides, 0.05-0.6 m tall) painted into the fine and
        coarse height maps within 0.1 m of one of ``action``'s swing footholds per sample, as the
        world would rasterise it: the states in which that foot would land on an obstacle, which
        the replay memory rarely holds and where the actor must learn to move the foot."""
        b = len(obs)
        pick = torch.from_numpy(rng.integers(0, 3, b))
        centre = self.geometry.footholds(obs, action.detach())[torch.arange(b), pick]
        centre = centre + torch.from_numpy(rng.uniform(-0.1, 0.1, (b, 2))).float()
        half = torch.from_numpy(rng.uniform(0.05, 0.2, (b, 2))).float()
        height = torch.from_numpy(rng.uniform(0.05, 0.6, (b, 1))).float()
        out = obs.clone()
        for sl, centres, cell_half in self.geometry.grids:
            covered = ((centres - centre[:, None]).abs() <= half[:, None] + cell_half).all(-1)  # (B, cells)
            out[:, sl] = torch.where(covered, torch.maximum(out[:, sl], height), out[:, sl])
        return out


class OUNoise:
    """Ornstein-Uhlenbeck processes, one per world and action dimension, discretised with one HLC
    step as the time unit: ``x <- x + theta (mu - x) + sigma eps``, ``eps ~ N(0, 1)``. Stationary sd
    ``sigma / sqrt(1 - (1 - theta)^2)`` (0.38 for the paper's 0.15 / 0.2), lag-1 correlation
    ``1 - theta``; a world's process restarts at ``mu`` when its episode ends."""

    def __init__(
        self, num_envs: int, act_size: int, mu: float, theta: float, sigma: float, rng: np.random.Generator
    ) -> None:
        self.mu, self.theta, self.sigma = mu, theta, sigma
        self.rng = rng
        self.x = np.full((num_envs, act_size), mu, dtype=np.float64)

    def sample(self) -> np.ndarray:
        """Advance every process one step; the new values ``(num_envs, act_size)``."""
        self.x += self.theta * (self.mu - self.x) + self.sigma * self.rng.standard_normal(self.x.shape)
        return self.x.copy()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restart the processes of the worlds where ``mask`` ``(num_envs,)`` is true (all if None)."""
        if mask is None:
            self.x[:] = self.mu
        else:
            self.x[np.asarray(mask, dtype=bool)] = self.mu


def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak averaging ``target <- tau online + (1 - tau) target``."""
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.lerp_(o, tau)


class Learner:
    """Actor, critic(s), their targets and optimisers, and the exploration noise of N worlds
    (a :class:`hexsandbox.learning.learner.HLCLearner`)."""

    def __init__(
        self, config: TrainConfig, seed: int = 0, obs_size: int = OBS_SIZE, act_size: int = ACT_SIZE
    ) -> None:
        self.config = config
        self.obs_size, self.act_size = obs_size, act_size
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        if obs_size == OBS_SIZE:
            self.obs_offset, self.obs_scale = obs_scaling()
        else:  # unit tests on small problems: no scaling
            self.obs_offset, self.obs_scale = np.zeros(obs_size, np.float32), np.ones(obs_size, np.float32)
        c = config
        scaling = (self.obs_offset, self.obs_scale)
        if c.policy.low_gain > 0.0 and obs_size != OBS_SIZE:
            raise ValueError("policy.low_gain needs the HLC's observation layout")
        if c.policy.foothold_correction > 0.0 and (obs_size, act_size) != (OBS_SIZE, ACT_SIZE):
            raise ValueError("policy.foothold_correction needs the HLC's observation and actions")
        self.correction = None  # the safety layer the actor is trained inside, if any
        if c.policy.correction is not None:
            self.correction = FootholdCorrection(c.policy.correction)
        a = c.algo
        gain = action_gain(c.policy.action_range)
        if gain is not None and act_size != ACT_SIZE:
            raise ValueError("policy.action_range needs the HLC's action layout")
        self.actor = Actor(obs_size, act_size, c.policy.hidden, *scaling, a.input_noise, a.output_noise,
                           c.policy.low_gain, gain)  # fmt: skip
        self.limit = self.actor.limit()  # (act_size,) the actor's largest action: noise is clipped to it
        self.actor_target = copy.deepcopy(self.actor).eval()
        self.critics = nn.ModuleList(
            Critic(obs_size, act_size, c.policy.hidden, *scaling, c.policy.low_gain)
            for _ in range(2 if c.algo.twin_critics else 1)
        )
        self.critic_targets = copy.deepcopy(self.critics).eval()
        for p in [*self.actor_target.parameters(), *self.critic_targets.parameters()]:
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=a.actor_lr, betas=a.adam_betas)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=a.critic_lr, betas=a.adam_betas)
        self.ou = OUNoise(c.runner.num_envs, act_size, a.ou_mu, a.ou_theta, a.ou_sigma, self.rng)
        self.updates = 0  # critic updates so far
        self.actor_updates = 0
        if c.algo.mirror and (obs_size, act_size) != (OBS_SIZE, ACT_SIZE):
            raise ValueError("algo.mirror needs the HLC's observation and action layout")
        self.mirror = tuple(torch.as_tensor(m) for m in mirror_layout()) if c.algo.mirror else None
        if c.shaping.foothold_weight > 0.0 and (obs_size, act_size) != (OBS_SIZE, ACT_SIZE):
            raise ValueError("shaping.foothold_weight needs the HLC's observation and action layout")
        self.foothold = None
        if c.shaping.foothold_weight > 0.0:
            self.foothold = FootholdTerm(c.shaping.foothold_margin, c.shaping.foothold_spacing)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actions ``(N, act_size)`` in [-1, 1] for observations ``(N, obs_size)``. With ``explore``
        the actor runs in training mode (input/output noise) and OU noise is added; N must then be
        ``config.runner.num_envs``."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        self.actor.train(explore)
        with torch.no_grad():
            action = self.actor(obs_t)
            if explore:
                if action.shape != self.ou.x.shape:
                    raise ValueError(
                        f"Learner.act: {action.shape[0]} observations, but OU noise is for "
                        f"{self.ou.x.shape[0]} worlds"
                    )
                # OU noise in the actor's own units (its output range), clipped to that range
                noise = torch.from_numpy(self.ou.sample()).float() * self.limit
                action = torch.clamp(action + noise, -self.limit, self.limit)
            action = self.correct(obs_t, action)  # the noisy action's footholds too
        self.actor.train(True)
        return action.numpy().astype(np.float32)

    def reset_exploration(self, done: np.ndarray) -> None:
        """Restart the OU noise of the worlds where ``done``."""
        self.ou.reset(done)

    def decay_lr(self, used: float) -> None:
        """Nothing: DDPG / TD3 keep the config's rates (``algo.actor_lr_final`` is for ``clone`` only)."""

    def correct(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``action`` through the safety layer the actor is trained inside, if any (straight-through
        gradient); else unchanged."""
        return action if self.correction is None else self.correction(obs, action)

    def update(self, batch: ReplaySample) -> dict[str, float]:
        """One critic update, and every ``policy_delay``-th call an actor update plus soft target
        updates. Returns the losses of this call: ``critic_loss``, ``q_mean`` and, when the actor
        was updated, ``actor_loss``."""
        c = self.config
        if self.mirror is not None:
            batch = self._mirrored(batch)
        with torch.no_grad():
            next_action = self.actor_target(batch.next_obs)
            if c.algo.target_noise > 0.0:
                noise = (c.algo.target_noise * torch.randn_like(next_action)).clamp(
                    -c.algo.target_noise_clip, c.algo.target_noise_clip
                )
                next_action = torch.clamp(next_action + noise * self.limit, -self.limit, self.limit)
            next_action = self.correct(batch.next_obs, next_action)
            next_q = (
                torch.stack([q(batch.next_obs, next_action) for q in self.critic_targets]).min(dim=0).values
            )
            target_q = batch.rewards + c.algo.gamma * (1.0 - batch.dones) * next_q
        qs = [q(batch.obs, batch.actions) for q in self.critics]
        critic_loss = sum(nn.functional.mse_loss(q, target_q) for q in qs)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        out = {"critic_loss": critic_loss.item() / len(qs), "q_mean": qs[0].mean().item()}

        if self.updates % c.algo.policy_delay == 0:
            # The critic judges the action the world gets (corrected, if the actor corrects), the
            # cloning and the foothold terms the network's own.
            own = self.actor(batch.obs)
            q = self.critics[0](batch.obs, self.correct(batch.obs, own))
            if c.algo.bc_weight > 0.0 and bool(batch.taught.any()):
                # TD3+BC: the Q term normalised by the batch's mean |Q|, plus cloning of the
                # teacher's actions where the batch has them.
                clone = ((own - batch.teacher) ** 2).sum(-1)
                bc = (clone * batch.taught).sum() / batch.taught.sum()
                actor_loss = -q.mean() / q.abs().mean().detach().clamp_min(1e-6) + c.algo.bc_weight * bc
                out["bc_loss"] = bc.item()
            else:
                actor_loss = -q.mean()
            if self.foothold is not None:
                foothold = self.foothold(batch.obs, own).mean()
                if c.shaping.foothold_probes:
                    probes = self.foothold.probes(batch.obs, own, self.rng)
                    foothold = foothold + self.foothold(probes, self.actor(probes)).mean()
                actor_loss = actor_loss + c.shaping.foothold_weight * foothold
                out["foothold_loss"] = foothold.item()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.actor_updates += 1
            soft_update(self.actor_target, self.actor, c.algo.tau)
            soft_update(self.critic_targets, self.critics, c.algo.tau)
            out["actor_loss"] = actor_loss.item()
        return out

    def _mirrored(self, batch: ReplaySample) -> ReplaySample:
        """``batch`` with a random half of its samples replaced by their mirror images."""
        perm, sign, shift, act_sign = self.mirror
        flip = torch.from_numpy(self.rng.random(len(batch.rewards)) < 0.5)[:, None]

        def obs(x: torch.Tensor) -> torch.Tensor:
            return torch.where(flip, x[:, perm] * sign + shift, x)

        def act(x: torch.Tensor) -> torch.Tensor:
            return torch.where(flip, x * act_sign, x)

        return batch._replace(obs=obs(batch.obs), next_obs=obs(batch.next_obs), actions=act(batch.actions),
                              teacher=act(batch.teacher))  # fmt: skip

    def networks(self) -> dict[str, torch.Tensor]:
        """All network tensors in one flat dict: ``actor.*``, ``actor_target.*``, ``critics.*``,
        ``critic_targets.*``."""
        return {
            f"{m}.{k}": v for m, module in self._modules().items() for k, v in module.state_dict().items()
        }

    def _modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "actor_target": self.actor_target,
            "critics": self.critics,
            "critic_targets": self.critic_targets,
        }

    def observe(self, *outcome: np.ndarray) -> list[dict[str, float]]:
        """Nothing: this learner learns from the replay memory (:meth:`update`)."""
        return []

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: ``networks`` (flat tensors), ``optimizers``, ``counters``,
        ``rng`` (numpy, torch, OU state). Tensors, plain containers and numbers only, so that
        ``torch.load(weights_only=True)`` reads it back."""
        return {
            "networks": self.networks(),
            "optimizers": {"actor": self.actor_opt.state_dict(), "critic": self.critic_opt.state_dict()},
            "counters": {"updates": self.updates, "actor_updates": self.actor_updates},
            "rng": {
                "numpy": self.rng.bit_generator.state,
                "torch": torch.get_rng_state(),
                "ou_x": torch.from_numpy(self.ou.x.copy()),
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()`` output of a learner with the same networks and observation
        scaling (a mismatch raises ``ValueError`` naming it). The OU state is restored when the
        number of worlds matches, else restarted."""
        mine = self.networks()
        theirs = state["networks"]
        require_networks(mine, theirs)
        for k, v in mine.items():
            if theirs[k].shape != v.shape:
                raise ValueError(
                    f"learner state tensor {k} has shape {tuple(theirs[k].shape)}, expected {tuple(v.shape)}"
                )
        for k in ("actor.obs_offset", "actor.obs_scale", "actor.low_gain"):
            if k in mine and not torch.equal(theirs[k], mine[k]):
                raise ValueError("learner state was trained with a different observation scaling")
        for m, module in self._modules().items():
            module.load_state_dict({k[len(m) + 1 :]: v for k, v in theirs.items() if k.startswith(m + ".")})
        self.actor_opt.load_state_dict(state["optimizers"]["actor"])
        self.critic_opt.load_state_dict(state["optimizers"]["critic"])
        self.updates = int(state["counters"]["updates"])
        self.actor_updates = int(state["counters"]["actor_updates"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
        ou_x = state["rng"]["ou_x"].numpy()
        if ou_x.shape == self.ou.x.shape:
            self.ou.x[:] = ou_x
        else:
            self.ou.reset()
