"""The HLC learner: DDPG (paper §IV, §VI) and TD3 on one code path.

``LearnerConfig`` flags pick the algorithm: DDPG is one critic, an actor update after every critic
update and no target smoothing; TD3 adds a twin critic (the target takes the smaller value), delayed
actor/target updates and clipped Gaussian noise on the target action. Reads top to bottom:
observation scaling, networks, exploration noise, the learner (act, update, state).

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
from scipy import ndimage
from torch import nn

from hexsandbox.core.obs import ACT_SIZE, ACTION_SCALE, OBS_SIZE, OBS_SLICES, mirror_layout
from hexsandbox.core.robot import load_robot, swing_legs
from hexsandbox.learning.buffer import ReplaySample
from hexsandbox.learning.config import LearnerConfig
from hexsandbox.world.gait import stability_margin
from hexsandbox.world.heightmap import (
    COARSE_CELLS,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
    cell_centers,
)

# Fixed observation scaling, so that the networks see values of order 1: the scale of each slice
# [1/unit]. Heights: low obstacles 0.1 m -> 0.2, tall ones 0.5-1.5 m -> 1-3. Feet: the reference
# stance reaches 0.8 m sideways -> 1. Goal: targets are up to ~8 m away -> 2. Phase 0/1 -> -1/+1.
OBS_SCALE_BY_SLICE: dict[str, tuple[float, float]] = {  # name -> (offset, scale)
    "height_map": (0.0, 1.0 / 0.5),
    "feet": (0.0, 1.0 / 0.8),
    "phase": (0.5, 2.0),
    "goal": (0.0, 1.0 / 4.0),
}


def obs_scaling() -> tuple[np.ndarray, np.ndarray]:
    """``(offset, scale)``, each ``(OBS_SIZE,)`` float32: the network sees ``(obs - offset) * scale``."""
    if set(OBS_SCALE_BY_SLICE) != set(OBS_SLICES):
        raise RuntimeError(
            f"obs scaling covers {sorted(OBS_SCALE_BY_SLICE)}, OBS_SLICES has {sorted(OBS_SLICES)}"
        )
    offset = np.zeros(OBS_SIZE, dtype=np.float32)
    scale = np.ones(OBS_SIZE, dtype=np.float32)
    for name, sl in OBS_SLICES.items():
        offset[sl], scale[sl] = OBS_SCALE_BY_SLICE[name]
    return offset, scale


LOW_KNEE = 0.1  # [m] the tallest low obstacle (hexsandbox.core.maps.LOW_HEIGHTS): the knee of ``low_gain``


def _scaling_buffers(module: nn.Module, offset: np.ndarray, scale: np.ndarray, low_gain: float) -> None:
    module.register_buffer("obs_offset", torch.as_tensor(offset, dtype=torch.float32))
    module.register_buffer("obs_scale", torch.as_tensor(scale, dtype=torch.float32))
    if low_gain > 0.0:  # only then, so that files from before the option load unchanged
        module.register_buffer("low_gain", torch.tensor(float(low_gain)))


def scaled(module: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """What the network of ``module`` sees of raw observations: with a ``low_gain`` buffer ``g``,
    each height-map cell ``h`` first becomes ``h + g min(h, LOW_KNEE)``; then ``(x - offset) * scale``."""
    low_gain = getattr(module, "low_gain", None)
    if low_gain is not None:
        hm = obs[:, OBS_SLICES["height_map"]]
        obs = torch.cat([hm + low_gain * hm.clamp(max=LOW_KNEE), obs[:, HEIGHT_MAP_SIZE:]], -1)
    return (obs - module.obs_offset) * module.obs_scale


def mlp(in_size: int, hidden: tuple[int, ...], out_size: int) -> nn.Sequential:
    """Fully connected ReLU network with ``len(hidden) + 1`` linear layers."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_size, width), nn.ReLU()]
        in_size = width
    layers.append(nn.Linear(in_size, out_size))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy: raw observation ``(B, obs_size)`` -> action ``(B, act_size)`` in [-1, 1].

    The observation scaling is a fixed (non-learned) part of the network, kept as buffers
    (``obs_offset``, ``obs_scale`` and, if set, ``low_gain``: see :func:`scaled`) so that checkpoints
    carry it with the weights; so is, if set, the foothold correction that ends it (buffer
    ``correction``: margin, tall margin, spacing [m]; :class:`FootholdCorrection`). In training mode
    the paper's Gaussian noise is added to input and output.
    """

    def __init__(
        self,
        obs_size: int,
        act_size: int,
        hidden: tuple[int, ...],
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        input_noise: float = 0.0,
        output_noise: float = 0.0,
        low_gain: float = 0.0,
        correction: tuple[float, float, float] | None = None,
    ) -> None:
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.net = mlp(obs_size, hidden, act_size)
        self.input_noise = input_noise
        self.output_noise = output_noise
        self.corrector = None
        if correction is not None:  # only then, so that files from before the option load unchanged
            self.register_buffer("correction", torch.tensor(correction, dtype=torch.float32))
            margin, tall_margin, spacing = correction
            self.corrector = FootholdCorrection(margin, spacing, tall_margin)

    def propose(self, obs: torch.Tensor) -> torch.Tensor:
        """The network's own action, before :meth:`correct`."""
        if self.training and self.input_noise > 0.0:
            obs = obs + self.input_noise * torch.randn_like(obs)
        action = torch.tanh(self.net(scaled(self, obs)))
        if self.training and self.output_noise > 0.0:
            action = (action + self.output_noise * torch.randn_like(action)).clamp(-1.0, 1.0)
        return action

    def correct(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``action`` with its footholds corrected (:class:`FootholdCorrection`), if the actor has a
        ``correction``; else unchanged."""
        return action if self.corrector is None else self.corrector(obs, action)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.correct(obs, self.propose(obs))


class Critic(nn.Module):
    """Action value: ``Q(obs (B, obs_size), action (B, act_size)) -> (B,)``."""

    def __init__(
        self,
        obs_size: int,
        act_size: int,
        hidden: tuple[int, ...],
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        low_gain: float = 0.0,
    ) -> None:
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.net = mlp(obs_size + act_size, hidden, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([scaled(self, obs), action], dim=-1)
        return self.net(x).squeeze(-1)


class FootholdTerm:
    """How far the swing footholds of actions lie inside ``margin`` of an obstacle, from the
    observation alone. The world's clash test puts a foothold on an obstacle when the foot's disc
    meets its footprint, and the fine height map marks every cell a footprint overlaps, so the
    clearance of a foothold is its distance to the nearest marked cell's centre (or, in a marked
    cell, minus the distance to the nearest bare one's, down to ``-REACH``). A disc of the foot's
    0.03 m radius meets a marked cell only within 0.03 + 0.025 sqrt(2) = 0.065 m of its centre.
    The term is differentiable in the action, with a gradient of unit length pointing off the
    obstacle. Only the cells within ``REACH`` of the foothold's cell are looked at (cells off the
    fine map count as bare)."""

    REACH = 6  # cells each way round the foothold's cell: 0.3 m

    def __init__(self, margin: float, spacing: float) -> None:
        self.margin, self.spacing = margin, spacing
        robot = load_robot()
        groups = [swing_legs(np.array([p]))[0] for p in (0, 1)]
        self.nominal = torch.as_tensor(np.stack([robot.reference_feet[g, :2] for g in groups]),
                                       dtype=torch.float32)  # (phase, 3, 2) fmt: skip
        self.stance = torch.as_tensor(np.stack([groups[1], groups[0]]))  # (phase, 3) the legs that stay
        fine, coarse = (torch.as_tensor(c.reshape(-1, 2), dtype=torch.float32) for c in cell_centers())
        self.grids = ((slice(0, FINE_SIZE), fine, FINE_RES / 2),
                      (slice(FINE_SIZE, HEIGHT_MAP_SIZE), coarse, COARSE_RES / 2))  # fmt: skip
        self.scale = torch.as_tensor(ACTION_SCALE, dtype=torch.float32)
        k = torch.arange(-self.REACH, self.REACH + 1)
        self.window = torch.stack(torch.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)  # (W, 2)

    @staticmethod
    def phase(obs: torch.Tensor) -> torch.Tensor:
        """``(B,)`` long: the tripod group that swings next (0: A, 1: B)."""
        return obs[:, OBS_SLICES["phase"]].round().long().clamp(0, 1)[:, 0]

    def stance_feet(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, 3, 2)`` [m]: the feet that stand during the next step, where they are (BCS)."""
        feet = obs[:, OBS_SLICES["feet"]].reshape(-1, 6, 2)
        return feet.gather(1, self.stance[self.phase(obs)][..., None].expand(-1, -1, 2))

    def footholds(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The swing footholds ``(B, 3, 2)`` in BCS [m] (as ``hexsandbox.core.obs.action_to_footholds``)."""
        return self.nominal[self.phase(obs)] + action.clamp(-1.0, 1.0).reshape(-1, 3, 2) * self.scale

    def clearance(self, obs: torch.Tensor, footholds: torch.Tensor, above: float = 0.0) -> torch.Tensor:
        """``(B, K)`` [m]: each of the footholds ``(B, K, 2)``' signed distance to the obstacles
        taller than ``above`` [m] of the fine map, ``inf`` where none is within reach."""
        half = FINE_CELLS * FINE_RES / 2
        cell = torch.floor((footholds.detach() + half) / FINE_RES).long()  # (B, 3, 2) the foothold's [i, j]
        ij = cell[:, :, None, :] + self.window  # (B, 3, W, 2)
        on_map = ((ij >= 0) & (ij < FINE_CELLS)).all(-1)
        flat = (ij[..., 0] * FINE_CELLS + ij[..., 1]).clamp(0, FINE_SIZE - 1)
        heights = obs[:, :FINE_SIZE].gather(1, flat.reshape(len(obs), -1)).reshape(flat.shape)
        marked = on_map & (heights > above)
        centres = -half + FINE_RES * (ij + 0.5)
        d = ((footholds[:, :, None, :] - centres) ** 2).sum(-1).add(1e-12).sqrt()  # (B, 3, W)
        to_marked = d.masked_fill(~marked, float("inf")).min(-1).values
        to_bare = d.masked_fill(marked, float("inf")).min(-1).values.clamp_max(self.REACH * FINE_RES)
        return torch.where(to_marked > to_bare, to_marked, -to_bare)

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(B,)`` [m]: the sum over the three swing feet of ``max(0, margin - clearance)``, plus,
        for every pair of a swing foothold and another foot (the stance feet stay where they are),
        ``max(0, spacing - distance)``."""
        footholds = self.footholds(obs, action)
        on = torch.relu(self.margin - self.clearance(obs, footholds)).sum(-1)
        others = torch.cat([footholds, self.stance_feet(obs)], 1)  # (B, 6, 2): swing footholds first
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
        centre = self.footholds(obs, action.detach())[torch.arange(b), pick]
        centre = centre + torch.from_numpy(rng.uniform(-0.1, 0.1, (b, 2))).float()
        half = torch.from_numpy(rng.uniform(0.05, 0.2, (b, 2))).float()
        height = torch.from_numpy(rng.uniform(0.05, 0.6, (b, 1))).float()
        out = obs.clone()
        for sl, centres, cell_half in self.grids:
            covered = ((centres - centre[:, None]).abs() <= half[:, None] + cell_half).all(-1)  # (B, cells)
            out[:, sl] = torch.where(covered, torch.maximum(out[:, sl], height), out[:, sl])
        return out


class FootholdCorrection:
    """The last stage of a policy trained with ``foothold_correction``: each swing foothold of an
    action that lies within ``margin`` of an obstacle of the observation's fine height map
    (:meth:`FootholdTerm.clearance`), within ``tall_margin`` of a tall one (> ``LOW_KNEE``), or
    within ``spacing`` of another foot, moves to the nearest fine-map cell centre that keeps all
    three, that the action can ask for, and that keeps the body's target inside both support
    triangles (:meth:`_stable`); where no cell does, the foothold stays. It reads the observation
    alone, as a robot would correct its footholds on its own height map. The feet are taken one
    after another, each against the others as corrected so far.

    The cells' clearances come from a Euclidean distance transform of the fine map (cell centre to
    the nearest marked cell's centre, as :meth:`FootholdTerm.clearance` measures). Near the fine
    map's edge and beyond, the coarse cells under the foothold's square of +-``tall_margin`` must be
    bare too. The result carries the gradient of the uncorrected action (straight through), so
    that the critic's gradient still reaches the actor where a foot was moved."""

    STABLE = 0.06  # the world's stability margin (0.04 m) and 0.02 m to spare [m]
    MAX_MARGIN = FootholdTerm.REACH * FINE_RES  # the clearance's reach: 0.3 m

    def __init__(self, margin: float, spacing: float, tall_margin: float) -> None:
        # float32 slack: policy files store the margins as float32
        if not all(0.0 < m <= self.MAX_MARGIN + 1e-6 for m in (margin, tall_margin)):
            raise ValueError(
                f"FootholdCorrection: margins must be in (0, {self.MAX_MARGIN:g}] m (the reach of the "
                f"clearance), got margin {margin}, tall margin {tall_margin}"
            )
        self.margin, self.spacing, self.tall_margin = margin, spacing, tall_margin
        self.term = FootholdTerm(margin, spacing)
        self.cells = self.term.grids[0][1]  # (1600, 2) the fine cells' centres, BCS [m]
        # Per phase and swing foot, the cells an action can ask for (padded with -1 to one length).
        reach = [[((self.cells - self.term.nominal[p, k]).abs() <= self.term.scale).all(-1).nonzero()[:, 0]
                  for k in range(3)] for p in range(2)]  # fmt: skip
        width = max(len(r) for row in reach for r in row)
        self.reach = torch.full((2, 3, width), -1, dtype=torch.long)
        for p in range(2):
            for k in range(3):
                self.reach[p, k, : len(reach[p][k])] = reach[p][k]
        self.stance_mean = torch.as_tensor(load_robot().reference_feet[:, :2].mean(0), dtype=torch.float32)
        self.corners = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])

    def _stable(self, tries: torch.Tensor, swing: torch.Tensor, stance: torch.Tensor) -> torch.Tensor:
        """``(P, G)``: whether the body's target (where the nominal stance fits the six footholds:
        their mean, less the stance's own) lies ``STABLE`` inside both the stance triangle and the
        triangle of the new footholds, for each foothold ``tries`` ``(P, G, 2)`` of the foot being
        moved with the other swing feet ``swing`` ``(P, 2, 2)`` and ``stance`` ``(P, 3, 2)``."""
        p, g = tries.shape[:2]
        rest = swing.sum(1) + stance.sum(1)  # (P, 2)
        centre = ((rest[:, None] + tries) / 6 - self.stance_mean).reshape(-1, 2).numpy()
        new = torch.cat([swing[:, None].expand(-1, g, -1, -1), tries[:, :, None]], 2)  # (P, G, 3, 2)
        old = stance[:, None].expand(-1, g, -1, -1)
        ok = [stability_margin(centre, tri.reshape(-1, 3, 2).numpy()) >= self.STABLE for tri in (new, old)]
        return torch.from_numpy(ok[0] & ok[1]).reshape(p, g)

    def _coarse_ok(self, obs: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: for points ``(B, K, 2)``, whether the corners of their squares of +-``margin``
        and +-``tall_margin`` that lie beyond the fine map fall in coarse cells free of obstacles
        (of tall ones, for ``tall_margin``): the fine map shows the rest."""
        ok = torch.ones(points.shape[:2], dtype=torch.bool)
        half, edge = COARSE_CELLS * COARSE_RES / 2, FINE_CELLS * FINE_RES / 2
        if not (points.abs() > edge - max(self.margin, self.tall_margin)).any():
            return ok
        for above, margin in ((0.0, self.margin), (LOW_KNEE, self.tall_margin)):
            for corner in self.corners:
                pts = points + corner * margin
                off = (pts.abs() > edge).any(-1)
                if not off.any():
                    continue
                ij = torch.floor((pts + half) / COARSE_RES).long().clamp(0, COARSE_CELLS - 1)
                flat = (ij * torch.tensor([COARSE_CELLS, 1])).sum(-1)
                coarse = obs[:, FINE_SIZE:HEIGHT_MAP_SIZE].gather(1, flat.reshape(len(obs), -1))
                ok &= ~off | (coarse.reshape(flat.shape) <= above)
        return ok

    def _clear(self, obs: torch.Tensor, footholds: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: whether each of the footholds ``(B, K, 2)`` keeps both margins."""
        term = self.term
        low = term.clearance(obs, footholds) >= self.margin
        clear = low & (term.clearance(obs, footholds, above=LOW_KNEE) >= self.tall_margin)
        return clear & self._coarse_ok(obs, footholds)

    def _clear_cells(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, 1600)``: whether each fine cell's centre keeps both margins."""
        fine = obs[:, :FINE_SIZE].reshape(-1, FINE_CELLS, FINE_CELLS).numpy()
        out = np.ones((len(fine), FINE_SIZE), dtype=bool)
        for i, hm in enumerate(fine):
            for above, margin in ((0.0, self.margin), (LOW_KNEE, self.tall_margin)):
                bare = hm <= above
                if not bare.all():
                    out[i] &= (ndimage.distance_transform_edt(bare) * FINE_RES >= margin - 1e-6).ravel()
        return torch.from_numpy(out) & self._coarse_ok(obs, self.cells.expand(len(obs), -1, -1))

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        term = self.term
        with torch.no_grad():
            fh = term.footholds(obs, action)  # (B, 3, 2)
            phase = term.phase(obs)
            nominal = term.nominal[phase]
            stance = term.stance_feet(obs)
            near = torch.cdist(fh, torch.cat([fh, stance], 1)) + torch.eye(3, 6) * 1e3
            need = ~self._clear(obs, fh) | (near.min(-1).values < self.spacing)
            if not need.any():
                return action
            moved = torch.zeros_like(need)
            some = need.any(1).nonzero()[:, 0]  # the samples with a foot to move
            clear = torch.zeros(len(obs), FINE_SIZE, dtype=torch.bool)
            clear[some] = self._clear_cells(obs[some])
            for k in range(3):
                rows = need[:, k].nonzero()[:, 0]
                if len(rows) == 0:
                    continue
                idx = self.reach[phase[rows], k]  # (P, R) the cells within the action's range
                cells = self.cells[idx.clamp_min(0)]  # (P, R, 2)
                swing = fh[rows][:, [j for j in range(3) if j != k]]  # (P, 2, 2) the other swing feet
                good = (idx >= 0) & clear[rows].gather(1, idx.clamp_min(0))
                good &= torch.cdist(cells, torch.cat([swing, stance[rows]], 1)).min(-1).values >= self.spacing
                good &= self._stable(cells, swing, stance[rows])
                dist = (cells - fh[rows, k][:, None]).norm(dim=-1).masked_fill(~good, float("inf"))
                best = dist.argmin(-1)
                found = good.any(-1)
                fh[rows[found], k] = cells[found, best[found]]
                moved[rows[found], k] = True
            corrected = action.detach().clone().reshape(-1, 3, 2)
            corrected[moved] = ((fh - nominal) / term.scale).clamp(-1.0, 1.0)[moved]
        return action + (corrected.reshape(-1, 6) - action).detach()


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
    """Actor, critic(s), their targets and optimisers, and the exploration noise of N worlds."""

    def __init__(
        self, config: LearnerConfig, seed: int = 0, obs_size: int = OBS_SIZE, act_size: int = ACT_SIZE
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
        if c.low_gain > 0.0 and obs_size != OBS_SIZE:
            raise ValueError("LearnerConfig.low_gain needs the HLC's observation layout")
        if c.foothold_correction > 0.0 and (obs_size, act_size) != (OBS_SIZE, ACT_SIZE):
            raise ValueError("LearnerConfig.foothold_correction needs the HLC's observation and actions")
        correction = None
        if c.foothold_correction > 0.0:
            correction = (c.foothold_correction, c.foothold_correction_tall, c.foothold_spacing)
        self.actor = Actor(obs_size, act_size, c.hidden, *scaling, c.input_noise, c.output_noise, c.low_gain,
                           correction)  # fmt: skip
        self.actor_target = copy.deepcopy(self.actor).eval()
        self.critics = nn.ModuleList(
            Critic(obs_size, act_size, c.hidden, *scaling, c.low_gain)
            for _ in range(2 if c.twin_critics else 1)
        )
        self.critic_targets = copy.deepcopy(self.critics).eval()
        for p in [*self.actor_target.parameters(), *self.critic_targets.parameters()]:
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, betas=c.adam_betas)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=c.critic_lr, betas=c.adam_betas)
        self.ou = OUNoise(c.num_envs, act_size, c.ou_mu, c.ou_theta, c.ou_sigma, self.rng)
        self.updates = 0  # critic updates so far
        self.actor_updates = 0
        if c.mirror and (obs_size, act_size) != (OBS_SIZE, ACT_SIZE):
            raise ValueError("LearnerConfig.mirror needs the HLC's observation and action layout")
        self.mirror = tuple(torch.as_tensor(m) for m in mirror_layout()) if c.mirror else None
        if c.foothold_weight > 0.0 and (obs_size, act_size) != (OBS_SIZE, ACT_SIZE):
            raise ValueError("LearnerConfig.foothold_weight needs the HLC's observation and action layout")
        self.foothold = None
        if c.foothold_weight > 0.0:
            self.foothold = FootholdTerm(c.foothold_margin, c.foothold_spacing)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actions ``(N, act_size)`` in [-1, 1] for observations ``(N, obs_size)``. With ``explore``
        the actor runs in training mode (input/output noise) and OU noise is added; N must then be
        ``config.num_envs``."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        self.actor.train(explore)
        with torch.no_grad():
            action = self.actor.propose(obs_t)
            if explore:
                if action.shape != self.ou.x.shape:
                    raise ValueError(
                        f"Learner.act: {action.shape[0]} observations, but OU noise is for "
                        f"{self.ou.x.shape[0]} worlds"
                    )
                action = (action + torch.from_numpy(self.ou.sample()).float()).clamp(-1.0, 1.0)
            action = self.actor.correct(obs_t, action)  # the noisy action's footholds too
        self.actor.train(True)
        return action.numpy().astype(np.float32)

    def update(self, batch: ReplaySample) -> dict[str, float]:
        """One critic update, and every ``policy_delay``-th call an actor update plus soft target
        updates. Returns the losses of this call: ``critic_loss``, ``q_mean`` and, when the actor
        was updated, ``actor_loss``."""
        c = self.config
        if self.mirror is not None:
            batch = self._mirrored(batch)
        with torch.no_grad():
            next_action = self.actor_target.propose(batch.next_obs)
            if c.target_noise > 0.0:
                noise = (c.target_noise * torch.randn_like(next_action)).clamp(
                    -c.target_noise_clip, c.target_noise_clip
                )
                next_action = (next_action + noise).clamp(-1.0, 1.0)
            next_action = self.actor_target.correct(batch.next_obs, next_action)
            next_q = (
                torch.stack([q(batch.next_obs, next_action) for q in self.critic_targets]).min(dim=0).values
            )
            target_q = batch.rewards + c.gamma * (1.0 - batch.dones) * next_q
        qs = [q(batch.obs, batch.actions) for q in self.critics]
        critic_loss = sum(nn.functional.mse_loss(q, target_q) for q in qs)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        out = {"critic_loss": critic_loss.item() / len(qs), "q_mean": qs[0].mean().item()}

        if self.updates % c.policy_delay == 0:
            # The critic judges the action the world gets (corrected, if the actor corrects), the
            # cloning and the foothold terms the network's own.
            own = self.actor.propose(batch.obs)
            q = self.critics[0](batch.obs, self.actor.correct(batch.obs, own))
            if c.bc_weight > 0.0 and bool(batch.taught.any()):
                # TD3+BC: the Q term normalised by the batch's mean |Q|, plus cloning of the
                # teacher's actions where the batch has them.
                clone = ((own - batch.teacher) ** 2).sum(-1)
                bc = (clone * batch.taught).sum() / batch.taught.sum()
                actor_loss = -q.mean() / q.abs().mean().detach().clamp_min(1e-6) + c.bc_weight * bc
                out["bc_loss"] = bc.item()
            else:
                actor_loss = -q.mean()
            if self.foothold is not None:
                foothold = self.foothold(batch.obs, own).mean()
                if c.foothold_probes:
                    probes = self.foothold.probes(batch.obs, own, self.rng)
                    foothold = foothold + self.foothold(probes, self.actor.propose(probes)).mean()
                actor_loss = actor_loss + c.foothold_weight * foothold
                out["foothold_loss"] = foothold.item()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.actor_updates += 1
            soft_update(self.actor_target, self.actor, c.tau)
            soft_update(self.critic_targets, self.critics, c.tau)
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
        if set(theirs) != set(mine):
            raise ValueError(
                f"learner state networks differ: missing {sorted(set(mine) - set(theirs))}, "
                f"unexpected {sorted(set(theirs) - set(mine))}"
            )
        for k, v in mine.items():
            if theirs[k].shape != v.shape:
                raise ValueError(
                    f"learner state tensor {k} has shape {tuple(theirs[k].shape)}, expected {tuple(v.shape)}"
                )
        for k in ("actor.obs_offset", "actor.obs_scale", "actor.low_gain", "actor.correction"):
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
