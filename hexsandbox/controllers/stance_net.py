"""The stance network: a policy that chooses whole tripod stances, and the shield that refuses what
the world would (``hexsandbox.controllers.shield``); nothing else decides.

Why a score over stances. The per-leg scores of :class:`~hexsandbox.controllers.networks.CellActor`
rank each leg's footholds alone, and cannot say anything about the stance as a whole: whether
the body target lies deep in both support triangles, how far the three footholds together move
and turn the body, whether they bring it toward the target. Those are properties of the
combination. An autoregressive head (each leg conditioned on the ones before) can express them
too, but the shield's checks are checks of whole stances (stability, spacing, crossing, the
robot's parts at every waypoint), so a leg chosen first can leave the later legs nothing the
shield allows; scoring the combinations lets the shield mask exactly the action space the
network samples from. So:

1. each swing leg proposes the :data:`TOP` peaks of its per-leg scores (:func:`_proposals`,
   refined as ``CellActor``'s), and stepping in place (a learned score, ``in_place``), among those
   the shield's
   foothold rule allows;
2. of the ``(TOP + 1) ** 3`` combinations, those the shield's stance rules pass get a score: the
   three legs' scores plus a learned term ``combo`` read off the stance (the body's move and turn,
   the target as seen from the body's end pose, the depth of the stance, the legs' strides, the
   body's clearance from the tall obstacles, whether the target is in sight: :func:`stance_features`)
   and of the observation (the per-leg head's last hidden layer); all three legs stepping in place
   is not offered (it leaves the observation as it was, so a network that chose it once would
   choose it for ever);
3. the policy is the softmax over the :data:`CHOICES` best-scoring of them that the shield's robot
   check passes; acting takes its most likely stance. Where the shield refuses every one, the robot
   steps in place.

Everything that decides is a network output or the shield; the candidate lists are the network's
own top choices. Training: ``hexsandbox.learning.ppo`` (PPO on the masked categorical, from a
cloned start).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn

from hexsandbox.controllers.footholds import CELL_REACH, LOW_KNEE
from hexsandbox.controllers.networks import CellActor, Views, _masked, mlp, numpy_views
from hexsandbox.controllers.shield import Shield, ShieldConfig
from hexsandbox.controllers.stance import tall_distance, target_pull
from hexsandbox.controllers.stance_checks import combinations
from hexsandbox.core.obs import FINE_CELLS, FINE_SIZE, OBS_SLICES
from hexsandbox.world.gait import rotate2

TOP = 4  # candidates per leg by its own score (and stepping in place)
CHOICES = 16  # stances the policy chooses among, the best-scoring ones that pass the stance rules
REFUSED = 8  # and the best-scoring ones they refuse, which training teaches the network to rank lower
FEATURES = 15  # stance_features per stance
CONTEXT = 16  # what the stance score reads of the observation (from the per-leg head)


def stance_features(
    goal: np.ndarray, standing: np.ndarray, new: np.ndarray, t1: np.ndarray, yaw1: np.ndarray,
    margin: np.ndarray, in_place: np.ndarray, clearance: np.ndarray, sight: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``(P, FEATURES)`` float32: what a stance does, of order 1, for the stance score. For ``P``
    stances: ``goal (P, 2)`` the target (BCS now), ``standing (P, 3, 2)`` the swing feet now,
    ``new (P, 3, 2)`` their footholds, ``t1 (P, 2)``, ``yaw1 (P,)`` the body's end pose, ``margin
    (P,)`` the stance's depth [m], ``in_place (P,)`` how many legs step in place, ``clearance (P,)``
    [m] from the end pose to the nearest tall cell of the fine map, ``sight (P,)`` whether the
    straight line to the target crosses no tall cell of the coarse map. The features: the body's
    move (2) and turn (1), the target from the end pose (2, /4 m), its bearing there (/pi), the
    progress toward it (1), the depth (1), the legs in place (/3), each leg's stride (3), the
    distance to the target from the end pose (up to 2 m, /2 m: fine near it), the clearance (up to
    1.5 m, /1.5 m) and the sight (1)."""
    ahead = rotate2(goal - t1, -yaw1)
    left = np.linalg.norm(goal - t1, axis=-1)
    progress = np.linalg.norm(goal, axis=-1) - left
    stride = np.linalg.norm(new - standing, axis=-1)
    out = np.concatenate([
        t1 / 0.3, yaw1[:, None] / 0.3, ahead / 4.0, np.arctan2(ahead[:, 1], ahead[:, 0])[:, None] / np.pi,
        progress[:, None] / 0.3, np.clip(margin, 0.0, 0.2)[:, None] * 10.0, in_place[:, None] / 3.0,
        stride / 0.3, np.minimum(left, 2.0)[:, None] / 2.0, np.minimum(clearance, 1.5)[:, None] / 1.5,
        sight[:, None].astype(np.float64),
    ], -1)  # fmt: skip
    return out.astype(np.float32)


def _combo_numpy(wt: dict[str, np.ndarray], feats: np.ndarray, ctx: np.ndarray) -> np.ndarray:
    """``(P,)``: the stance score ``combo`` of ``feats (P, FEATURES)`` and ``ctx (P, CONTEXT)`` in
    numpy, with the weights ``wt`` (:meth:`StanceActor._weights`)."""
    z = np.concatenate([feats, ctx], -1) @ wt["combo.0.weight"].T + wt["combo.0.bias"]
    np.maximum(z, 0.0, out=z)
    return (z @ wt["combo.2.weight"].T + wt["combo.2.bias"])[:, 0]


def _separation() -> np.ndarray:
    """``(K, K)`` bool: which candidates of a leg (its block of cells, x-major) lie within
    :data:`SEPARATION` cells of each other each way."""
    nx, ny = (2 * r + 1 for r in CELL_REACH)
    i, j = np.divmod(np.arange(nx * ny), ny)
    return (np.abs(i[:, None] - i) <= SEPARATION) & (np.abs(j[:, None] - j) <= SEPARATION)


SEPARATION = 2  # cells: a leg's proposals lie further apart than this each way (0.1 m)
_NEAR = _separation()


def _best(logit: np.ndarray, n: int) -> np.ndarray:
    """``(B, n)``: the indices of the ``n`` largest of ``logit (B, C)`` (``-inf``: not offered),
    largest first."""
    return np.argsort(-logit, -1, kind="stable")[:, :n]


def _proposals(masked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each leg's :data:`TOP` proposals from its ``masked (B, 3, K)`` scores (refused: -1e9): the
    best candidate, then the best one further than :data:`SEPARATION` cells from those taken, and so
    on (non-maximum suppression), so that they are the peaks of the scores and not one peak's
    neighbouring cells. Returns their indices ``(B, 3, TOP)`` and scores (below -1e8: none left)."""
    left = masked.copy()
    idx = np.empty((*masked.shape[:2], TOP), np.int64)
    top = np.empty(idx.shape, np.float32)
    for t in range(TOP):
        idx[..., t] = left.argmax(-1)
        top[..., t] = np.take_along_axis(left, idx[..., t, None], -1)[..., 0]  # -1e9: none left
        left = np.where(_NEAR[idx[..., t]], np.float32(-1e9), left)
    return idx, top


@dataclasses.dataclass
class Proposals:
    """What :meth:`StanceActor.propose` offers for a batch of ``B`` observations: the choice set of
    each (``M`` = :data:`CHOICES` stances) and what scores them again in training."""

    phase: np.ndarray  # (B,)
    cells: np.ndarray  # (B, 3, TOP) int: each leg's proposed candidate cells
    leg_ok: np.ndarray  # (B, 3, TOP + 1) bool: which proposals the foothold rule allows (last: in place)
    footholds: np.ndarray  # (B, 3, TOP + 1, 2) float64 [m]
    combos: np.ndarray  # (B, M, 3) int: each stance's proposal of each leg (M = CHOICES + REFUSED)
    features: np.ndarray  # (B, M, FEATURES) float32
    offered: np.ndarray  # (B, M) bool: in the set (False: padding, where fewer stances are offered)
    shielded: np.ndarray  # (B, M) bool: passes the shield's stance rules (the first CHOICES entries)
    logits: np.ndarray  # (B, M) float32: the network's scores now
    fits: tuple[np.ndarray, np.ndarray]  # (B, M, 2), (B, M): the body's end pose of each

    def new(self, rows: np.ndarray, k: np.ndarray) -> np.ndarray:
        """``(P, 3, 2)``: the footholds of stances ``k`` of observations ``rows``."""
        legs = np.arange(3)
        return self.footholds[rows[:, None], legs, self.combos[rows, k]]


class StanceActor(nn.Module):
    """The stance network (see the module docstring): the per-leg scorer ``legs`` (a
    :class:`CellActor`, whose own joint reading is not used), the score of stepping in place, and
    the stance score ``combo`` over :func:`stance_features` and a ``context`` of the observation.
    ``shield``: its margins (:class:`ShieldConfig`), stored in the policy file."""

    def __init__(
        self, hidden: tuple[int, ...], obs_offset: np.ndarray, obs_scale: np.ndarray, low_gain: float = 0.0,
        shield: ShieldConfig | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.shield = Shield(shield)
        s = self.shield.config
        self.legs = CellActor(
            hidden, obs_offset, obs_scale, low_gain, s.margin_cells, s.tall_cells, s.spacing
        )
        self.in_place = nn.Parameter(torch.tensor(0.0))  # a leg's score of stepping in place
        self.context = nn.Linear(hidden[-1], CONTEXT)
        self.combo = mlp(FEATURES + CONTEXT, (128,), 1)
        nn.init.zeros_(self.combo[-1].weight)  # the stance score starts at 0: the per-leg scores alone
        nn.init.zeros_(self.combo[-1].bias)
        self._views: Views = ([], [], {})

    # --- the choice set, in numpy -----------------------------------------------------------------

    def propose(
        self, o: np.ndarray, ablate: str | None = None, rng: np.random.Generator | None = None
    ) -> Proposals:  # fmt: skip
        """The choice set of observations ``o (B, 1759)`` float32 and the network's scores of it
        (before the robot check: :meth:`choose`): the :data:`CHOICES` best-scoring stances that pass
        the shield's stance rules and the :data:`REFUSED` best-scoring ones they refuse (which only
        training and the ``--no-shield`` ablation read). The ablations
        (``hexsandbox.controllers.ablation``): ``ablate`` ``"zero"`` scores everything 0 and
        ``"random"`` draws every score from ``rng`` (standard normal) in place of the network's."""
        sh, legs = self.shield, self.legs
        b, p = len(o), TOP + 1
        ph = legs.cells.geometry.phase_numpy(o)
        allowed = sh.footholds(o, ph)
        scores, last = legs.scores_numpy(o, ph, hidden=True)
        wt = self._weights()
        place = np.broadcast_to(wt["in_place"], (b, 3, 1)).astype(np.float32)
        if ablate == "zero":
            scores, place = np.zeros_like(scores), np.zeros_like(place)
        elif ablate == "random" and rng is not None:
            scores = rng.standard_normal(scores.shape).astype(np.float32)
            place = rng.standard_normal(place.shape).astype(np.float32)
        elif ablate is not None:
            raise ValueError(f"ablate must be None, 'zero' or 'random' (with an rng), got {ablate!r}")
        masked = _masked(scores, allowed)
        idx, top = _proposals(masked)  # (B, 3, T)
        spot, spot_ok = sh.in_place(o, ph, allowed)
        footholds = np.concatenate([legs._refined(ph, masked, idx), spot[:, :, None]], 2).astype(np.float64)
        cells = sh.cells
        footholds = np.clip(footholds, cells.reach_lo[ph][:, :, None], cells.reach_hi[ph][:, :, None])
        leg_ok = np.concatenate([top > -1e8, spot_ok[..., None]], -1)
        leg_scores = np.concatenate([top, place], -1)
        combo, ar = combinations(p), np.arange(3)
        new = footholds[:, ar, combo]  # (B, C, 3, 2)
        offered = leg_ok[:, ar, combo].all(-1)  # (B, C)
        # Not offered: all three legs in place, which leaves the observation as it was, so that a policy
        # that reads only the observation would take it again at every step after (it is what the robot
        # does where the shield refuses everything else).
        offered[:, -1] = False
        margin, w, k, t1, yaw1, passes = sh.stances(o, ph, new, offered)
        passing = np.zeros(offered.shape, dtype=bool)
        passing[w[passes], k[passes]] = True
        goal = o[:, OBS_SLICES["goal"]].astype(np.float64)
        feet = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2).astype(np.float64)
        standing = feet[np.arange(b)[:, None], cells.swing[ph]]
        tall = o[:, :FINE_SIZE].reshape(b, FINE_CELLS, FINE_CELLS) > LOW_KNEE
        feats = stance_features(
            goal[w], standing[w], new[w, k], t1, yaw1, margin[w, k], (combo == p - 1).sum(-1)[k],
            tall_distance(tall, w, t1), (target_pull(o) > 0.0)[w],
        )
        if ablate is None:
            ctx = last @ wt["context.weight"].T + wt["context.bias"]
            stance_score = _combo_numpy(wt, feats, ctx[w])
        else:
            stance_score = np.zeros(len(w), np.float32) if ablate == "zero" else rng.standard_normal(len(w))
        logit = np.full(offered.shape, -np.inf, np.float32)
        logit[w, k] = leg_scores[w[:, None], ar, combo[k]].sum(-1) + stance_score
        groups = np.where(passing, logit, -np.inf), np.where(passing, -np.inf, logit)
        first, second = _best(groups[0], CHOICES), _best(groups[1], REFUSED)
        order = np.concatenate([first, second], -1)
        rows = np.arange(b)[:, None]
        chosen = logit[rows, order]
        # (where a group has fewer stances than its places, the rest is padding, out of the set)
        in_set = np.concatenate(
            [np.isfinite(groups[0][rows, first]), np.isfinite(groups[1][rows, second])], -1
        )
        table = (
            np.zeros((b, len(combo), FEATURES), np.float32),
            np.zeros((b, len(combo), 2)),
            np.zeros((b, len(combo))),
        )
        table[0][w, k], table[1][w, k], table[2][w, k] = feats, t1, yaw1
        return Proposals(ph, idx, leg_ok, footholds, combo[order], table[0][rows, order], in_set,
                         in_set & passing[rows, order], np.where(in_set, chosen, 0.0),
                         (table[1][rows, order], table[2][rows, order]))  # fmt: skip

    def _weights(self) -> dict[str, np.ndarray]:
        """The stance score's parameters as numpy arrays, by name (``networks.numpy_views``)."""
        views = numpy_views(self._views, self.stance_parameters)
        if views is not self._views:  # (a module attribute: set only when the tensors were replaced)
            self._views = views
        return views[2]

    def stance_parameters(self) -> list[tuple[str, nn.Parameter]]:
        """The parameters besides the per-leg scorer's, by name: the stance score's and stepping in
        place's (trained at ``algo.stance_lr``)."""
        return [(n, t) for n, t in self.named_parameters() if not n.startswith("legs.")]

    def robot_ok(self, o: np.ndarray, props: Proposals, rows: np.ndarray, k: np.ndarray) -> np.ndarray:
        """``(P,)`` bool: the shield's robot check of stances ``k`` of observations ``rows``."""
        fit = props.fits[0][rows, k], props.fits[1][rows, k]
        return self.shield.robot_clear(o, props.phase, rows, props.new(rows, k), fit)

    def choose(self, o: np.ndarray, props: Proposals, robot: bool = True) -> np.ndarray:
        """``(B,)`` int: each observation's most likely stance the shield allows, ``-1`` where it
        allows none (:meth:`best_allowed`; ``robot`` False: the best-scoring stance offered,
        unchecked)."""
        if not robot:  # the network's own choice among all it was offered, refused ones too
            b = len(props.offered)
            first = np.where(props.offered, props.logits, -np.inf).argmax(-1)
            return np.where(props.offered[np.arange(b), first], first, -1)
        return self.best_allowed(o, props, 1)[:, 0]

    def best_allowed(
        self, o: np.ndarray, props: Proposals, n: int, refused: np.ndarray | None = None
    ) -> np.ndarray:
        """``(B, n)`` int: each observation's ``n`` most likely stances the shield allows, best
        first, ``-1`` past the last: the robot check of the best-scoring stances that pass the stance
        rules in turn, until ``n`` pass or none is left. ``refused`` ``(B, M)`` bool, if given, is
        set where the robot check refused a stance on the way (those that would have been taken,
        had the shield no robot check)."""
        b, m = props.offered.shape
        out = np.full((b, n), -1)
        taken = np.zeros(b, dtype=np.int64)
        order = np.argsort(-np.where(props.shielded, props.logits, -np.inf), -1, kind="stable")
        todo = np.arange(b)
        heights = self.shield.obstacle_heights(o)
        for r in range(m):
            k = order[todo, r]
            live = props.shielded[todo, k]
            todo, k = todo[live], k[live]
            if not len(todo):
                break
            fit = props.fits[0][todo, k], props.fits[1][todo, k]
            ok = self.shield.robot_clear(o, props.phase, todo, props.new(todo, k), fit, heights)
            if refused is not None:
                refused[todo[~ok], k[~ok]] = True
            passed = todo[ok]
            out[passed, taken[passed]] = k[ok]
            taken[passed] += 1
            todo = todo[taken[todo] < n]
        return out

    def footholds_of(self, o: np.ndarray, props: Proposals, choice: np.ndarray) -> np.ndarray:
        """``(B, 3, 2)`` float32: the chosen stances' footholds; stepping in place where ``choice``
        is -1."""
        b = len(o)
        rows = np.arange(b)
        out = props.footholds[rows, :, -1].copy()  # (B, 3, 2) in place
        some = choice >= 0
        if some.any():
            out[some] = props.new(rows[some], choice[some])
        return out.astype(np.float32)

    def act_numpy(
        self, o: np.ndarray, ablate: str | None = None, joint: bool = True,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:  # fmt: skip
        """Actions ``(B, 6)`` float32 of observations ``o (B, 1759)`` float32: the most likely stance
        the shield allows. ``ablate``, ``rng``: as for :meth:`propose`; ``joint`` False acts without
        the shield's stance and robot checks (its foothold rule, the mask, stays: ``--no-shield``)."""
        props = self.propose(o, ablate, rng)
        chosen = self.footholds_of(o, props, self.choose(o, props, joint))
        return self.legs.cells.to_action_numpy(chosen, props.phase)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.act_numpy(obs.detach().numpy()))

    # --- the same scores in torch, for training ----------------------------------------------------

    def logits(self, obs: torch.Tensor, cells: torch.Tensor, combos: torch.Tensor,
               features: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """``(B, M)``: the scores of stored choice sets under the current weights (``cells (B, 3,
        TOP)``, ``combos (B, M, 3)``, ``features (B, M, FEATURES)`` of :class:`Proposals`)."""
        scores, last = self.legs.scores(obs, phase, hidden=True)
        top = scores.gather(2, cells)  # (B, 3, T)
        leg = torch.cat([top, self.in_place.expand(len(obs), 3, 1)], -1)  # (B, 3, T + 1)
        per = leg.gather(2, combos.transpose(1, 2))  # (B, 3, M)
        ctx = self.context(last)[:, None].expand(-1, combos.shape[1], -1)
        return per.sum(1) + self.combo(torch.cat([features, ctx], -1))[..., 0]
