"""Policy improvement by lookahead: reinforcement learning on eq. 1 as classification.

The teacher ``lookahead`` (``--set teacher=lookahead``) is the learner's own stance network looked
ahead in the world: in each state the network is in, each of its :attr:`TeacherConfig.lookahead_candidates`
best-scoring stances the shield allows is tried in a copy of the world, and the network itself
then acts greedily for the rest of :attr:`TeacherConfig.lookahead_horizon` steps; the stance whose
branch earns the most of eq. 1 (discounted by ``algo.gamma``) is the label. So the label is the
greedy improvement of the current policy over a short horizon (the rollout algorithm, Bertsekas
& Tsitsiklis 1996; classification-based policy iteration, Lagoudakis & Parr 2003, Lazaric et al.
2010), and cloning it (``hexsandbox.learning.clone``) is a policy iteration step: learning from
the reward, with nothing hand-written deciding. The kinematic world is deterministic, so every
branch's return is exact for its state, and the comparison among stances of one state has no
sampling noise, which is what makes it cheap on a CPU next to policy gradients (PPO's advantages
are single noisy returns).

Shaping, stated: a branch that reaches its target before the horizon ends is credited, for each
step left, its own mean reward per step so far (it would walk on to the next target at that pace;
eq. 1 alone would pay nothing once the target is reached, and so prefer a slow approach that
reaches it on the horizon's last step). A stance replaces the network's own choice only if its
branch earns more by ``lookahead_margin`` (ties keep the network's choice, so that the labels
move the policy only where the reward says so). With an ``anchor`` (``teacher.lookahead_anchor``,
a policy by name), the label where no stance beat the network's own is the anchor's answer
instead: the lookahead's improvements on top of a teacher's labels, which keep the cloning update
from narrowing onto the network's own choices.

The branches' world steps are counted in :attr:`Lookahead.steps` (the run logs them: they are the
run's simulated experience besides its env steps). Perception is exact in the branches.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.stance_net import Proposals, StanceActor
from hexsandbox.core.obs import action_to_footholds
from hexsandbox.env.nav import NavCore, exact_observation, step_rewards
from hexsandbox.world.step import CLASH_EVENTS, WorldState


class Lookahead:
    """The lookahead teacher of ``actor`` (the learner's own network, so it improves as it learns)
    in the worlds of ``core`` (the training env's: their targets and best distances so far):
    :meth:`act` ``(obs, state)`` as a baseline policy's, the labels."""

    name = "lookahead"

    def __init__(self, actor: StanceActor, core: NavCore, candidates: int, horizon: int, margin: float,
                 gamma: float, anchor: Policy | None = None) -> None:  # fmt: skip
        if not isinstance(actor, StanceActor):
            raise ValueError("teacher lookahead needs a stance network (policy.arch = stance)")
        if core.world_kind != "kinematic" or core.perception is not None:
            raise ValueError("teacher lookahead needs the kinematic world with exact perception")
        self.actor, self.core, self.anchor = actor, core, anchor
        self.candidates, self.horizon, self.margin, self.gamma = candidates, horizon, margin, gamma
        self.steps = 0  # world steps of the branches, all calls
        self.switched = 0  # labels that differ from the network's own choice
        self.labelled = 0

    def act(self, obs: np.ndarray, state: WorldState) -> np.ndarray:
        """Actions ``(N, 6)``: in each world the stance whose branch earned most (the network's own
        choice where no other earned ``margin`` more; stepping in place where the shield refuses
        every stance)."""
        o = np.asarray(obs, dtype=np.float32)
        actor, n = self.actor, len(o)
        with torch.no_grad():
            props = actor.propose(o)
            tried = actor.best_allowed(o, props, self.candidates)  # (N, K), the network's own first; -1: none
            rows, slot = np.nonzero(tried >= 0)
            first = actor.footholds_of(o[rows], _subset(props, rows), tried[rows, slot])
            value = self._branches(state.take(rows), rows, actor.legs.cells.to_action_numpy(
                first, props.phase[rows]))  # fmt: skip
        earned = np.full(tried.shape, -np.inf)
        earned[rows, slot] = value
        best = earned.argmax(-1)
        keep = earned[np.arange(n), best] < earned[:, 0] + self.margin  # the network's own, unless beaten
        best = np.where(keep, 0, best)
        choice = np.where(tried[:, 0] >= 0, tried[np.arange(n), best], -1)
        self.labelled += int((tried[:, 0] >= 0).sum())
        self.switched += int((best > 0).sum())
        chosen = actor.footholds_of(o, props, choice)
        out = actor.legs.cells.to_action_numpy(chosen, props.phase)
        if self.anchor is not None and keep.any():  # where no stance beat the network's own: the anchor's
            out[keep] = np.asarray(self.anchor.act(o, state), dtype=np.float32)[keep]
        return out

    def _branches(self, state: WorldState, rows: np.ndarray, first: np.ndarray) -> np.ndarray:
        """``(B,)``: the discounted eq. 1 return of each branch (a copy of world ``rows[b]`` in
        ``state``), its first action ``first (B, 6)``, then the network's greedy choices."""
        core, cfg = self.core, self.core.config
        target, d_best = core.target[rows], core.d_best[rows].copy()
        b = len(rows)
        value, earned = np.zeros(b), np.zeros(b)
        live = np.arange(b)
        action = first
        for t in range(self.horizon):
            s0 = state
            footholds = action_to_footholds(core.robot, np.asarray(action, dtype=np.float64), s0.phase)
            state, info = core.world(core.robot, s0, footholds, core.controller, cfg.world, False)
            self.steps += len(live)
            clash = np.isin(info.event, CLASH_EVENTS)
            terms, d_new = step_rewards(target[live], s0, state, d_best[live], clash, cfg.rewards)
            r = terms[core.reward]
            value[live] += self.gamma**t * r
            earned[live] += r
            d_best[live] = np.minimum(d_best[live], d_new)
            reached = ~clash & (d_new < cfg.target_radius)
            if reached.any():  # on at its own pace (the module docstring's shaping)
                pace = earned[live[reached]] / (t + 1)
                left = self.gamma ** np.arange(t + 1, self.horizon)
                value[live[reached]] += pace * left.sum()
            going = ~clash & ~reached
            if t == self.horizon - 1 or not going.any():
                break
            live, state = live[going], state.take(np.flatnonzero(going))
            obs = exact_observation(state, target[live])
            action = self.actor.act_numpy(obs)
        return value


def _subset(props: Proposals, rows: np.ndarray) -> Proposals:
    """The proposals of observations ``rows`` only (what ``footholds_of`` reads)."""
    return dataclasses.replace(props, footholds=props.footholds[rows], combos=props.combos[rows],
                               phase=props.phase[rows])  # fmt: skip
