"""The HLC's networks (paper §IV: 4-layer fully connected actor and critic; and the candidate-cell
actor :class:`CellActor`) and the fixed scaling of the observation they see. Networks only: the
learner that trains them is
``hexsandbox.learning.ddpg``, the policy file that stores them ``hexsandbox.controllers.learned``."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from hexsandbox.controllers.footholds import CELL_PAD, CELL_REACH, LOW_KNEE, FootholdCells
from hexsandbox.controllers.greedy import greedy_footholds
from hexsandbox.controllers.stance import APPROACH, PULL_RADIUS, stance_choice, target_pull, way_clear
from hexsandbox.controllers.stance_checks import KNEE_OBSTACLE
from hexsandbox.core.obs import (
    ACT_SIZE,
    ACTION_SCALE,
    FINE_CELLS,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
    OBS_SIZE,
    OBS_SLICES,
)
from hexsandbox.core.robot import load_robot
from hexsandbox.world.step import WorldConfig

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


def run(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)``, its layers' ``forward`` one after the other: the same operations without the
    module call's machinery (hooks, which these networks have none of), which at one robot costs
    as much as a small layer per call."""
    for layer in net:
        x = layer.forward(x)
    return x


def _im2col(source: np.ndarray, zero: int, conv: nn.Conv2d) -> tuple[np.ndarray, np.ndarray]:
    """For a convolution ``conv`` (square kernel, stride and padding) whose input values lie in a
    flat buffer at ``source (C, H, W)``, with a 0 at ``zero`` (for the padding): the positions of
    each output cell's inputs, ``(Ho Wo, C k k)`` in the order of the columns of
    ``conv.weight.reshape(out, -1)``, and where its output values lie when the output is flat, cell
    by cell (``(out, Ho, Wo)``, ``(Ho Wo, out)`` flat), with its 0 after them."""
    (k, _), (s, _), (p, _) = conv.kernel_size, conv.stride, conv.padding
    c, h, w = source.shape
    padded = np.full((c, h + 2 * p, w + 2 * p), zero)
    padded[:, p : p + h, p : p + w] = source
    ho, wo = (h + 2 * p - k) // s + 1, (w + 2 * p - k) // s + 1
    i = (s * np.arange(ho))[:, None, None, None, None] + np.arange(k)[:, None]  # (Ho, 1, 1, k, 1)
    j = (s * np.arange(wo))[None, :, None, None, None] + np.arange(k)  # (1, Wo, 1, 1, k)
    index = padded[np.arange(c)[:, None, None], i, j].reshape(ho * wo, c * k * k)
    return index, np.arange(ho * wo * conv.out_channels).reshape(ho, wo, -1).transpose(2, 0, 1)


Views = tuple[list[torch.Tensor], list[int], dict[str, np.ndarray]]  # tensors, their data_ptrs, arrays


def numpy_views(views: Views, named: Callable[[], list[tuple[str, torch.Tensor]]]) -> Views:
    """Numpy arrays sharing the memory of the tensors ``named()`` lists, by name (so they follow
    the optimiser's and ``load_state_dict``'s updates in place): ``views`` as it is while none of
    its tensors was replaced, else made again."""
    tensors, ptrs, _ = views
    if tensors and [t.data_ptr() for t in tensors] == ptrs:
        return views
    pairs = named()
    tensors = [t for _, t in pairs]
    return tensors, [t.data_ptr() for t in tensors], {n: t.detach().numpy() for n, t in pairs}


def cell_encoder() -> nn.Sequential:
    """The convolutional encoder of the padded fine height map (52 x 52 -> 32 x 7 x 7 features)."""
    return nn.Sequential(
        nn.Conv2d(1, 8, 4, stride=2, padding=1), nn.ReLU(),  # 26 x 26
        nn.Conv2d(8, 16, 3, stride=2, padding=1), nn.ReLU(),  # 13 x 13
        nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),  # 7 x 7
        nn.Flatten(),
    )  # fmt: skip


ENCODED = 32 * 7 * 7  # features of cell_encoder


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
    carry it with the weights. So is the output's range: with ``action_gain`` ``(act_size,)`` (a
    buffer), the network's tanh output ``u`` in [-1, 1] becomes the action ``u * action_gain``, a part
    of the env's range (the paper's ±0.1 m footholds: :func:`action_gain`). In training mode the
    paper's Gaussian noise is added to input and output (the output's in ``u``'s units). Rules
    applied to its actions afterwards (the foothold correction) are not part of it: see
    ``hexsandbox.controllers.safety``.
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
        action_gain: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.net = mlp(obs_size, hidden, act_size)
        self.input_noise = input_noise
        self.output_noise = output_noise
        if action_gain is None:  # only a buffer when set, so that files from before the option load unchanged
            self.action_gain: torch.Tensor | None = None
        else:
            gain = torch.as_tensor(np.asarray(action_gain), dtype=torch.float32)
            if gain.shape != (act_size,) or not bool(((gain > 0) & (gain <= 1)).all()):
                raise ValueError(f"Actor: action_gain must be {act_size} values in (0, 1], got {action_gain}")
            self.register_buffer("action_gain", gain)

    def act_numpy(self, obs: np.ndarray) -> np.ndarray:
        """The actions ``(B, 6)`` float32 of observations ``(B, 1759)`` float32, in numpy."""
        return self(torch.from_numpy(obs)).numpy()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.training and self.input_noise > 0.0:
            obs = obs + self.input_noise * torch.randn_like(obs)
        action = torch.tanh(self.net(scaled(self, obs)))
        if self.training and self.output_noise > 0.0:
            action = (action + self.output_noise * torch.randn_like(action)).clamp(-1.0, 1.0)
        return action if self.action_gain is None else action * self.action_gain

    def limit(self) -> torch.Tensor:
        """The largest action ``(act_size,)`` this actor outputs, per dimension (1: the env's whole
        range): exploration noise is added in these units and clipped to them."""
        return torch.ones(self.net[-1].out_features) if self.action_gain is None else self.action_gain


def action_gain(action_range: float) -> np.ndarray | None:
    """The :class:`Actor`'s ``action_gain`` ``(6,)`` for footholds within ``action_range`` [m] of the
    nominal stance along each axis (the paper, §VI: "in range of [-0.1, 0.1]"), as a fraction of the
    env's ``ACTION_SCALE``; None for 0 or a range at least the env's (its whole range)."""
    if action_range <= 0.0 or bool((action_range >= ACTION_SCALE).all()):
        return None
    return np.tile(np.minimum(action_range, ACTION_SCALE) / ACTION_SCALE, ACT_SIZE // 2).astype(np.float32)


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


class CellActor(nn.Module):
    """A policy that places the feet itself: it scores candidate footholds and takes the best one it
    may land on.

    For each swing leg the candidates are the fine-map cells of its action range
    (``hexsandbox.controllers.footholds.FootholdCells``: 187 per leg). A convolutional encoder reads
    the fine height map (padded, 52 x 52 cells), a fully connected head (``hidden``) reads its
    features with the coarse map, the feet, the phase and the goal and gives each candidate a score:
    a free score per candidate plus a Gaussian round a foothold it aims at (six outputs, as the
    fully connected actor's action; the Gaussian's width is learned), so that the nearer a
    candidate lies to the aim the better, which is quick to learn, while the free scores can prefer
    other places (one side of an obstacle or the other); a local term adds a score read off the
    5 x 5 cells round the candidate, so that what lies right at and round a foothold counts at the
    map's resolution. Candidates the
    observation refuses (on or near an obstacle, or too close to a standing foot:
    :meth:`FootholdCells.feasible`) are masked out; a candidate's foothold is refined to the
    score-weighted mean of it and its allowed neighbours (a 3 x 3 block), so footholds are not
    restricted to cell centres. The three legs are then read together
    (:meth:`stable_footholds`): of each leg's top candidates (and stepping in place, and near the
    target a step onto it), the combination the robot can stand on and walk through without its
    legs or body meeting the tall obstacles the map shows, best-scoring first. Masking is part of
    the network, in training as in use: it is how the network places its feet, not a rule applied
    afterwards; the joint reading is fixed geometry, used only in acting.

    ``scores`` and ``feasible`` serve training (cross-entropy against the teacher's footholds);
    ``forward`` gives actions ``(B, 6)`` in [-1, 1] like :class:`Actor`, and :meth:`act_numpy` the
    same in numpy, which is how a policy acts: the scores read with :meth:`scores_numpy` (the same
    network in numpy, cheaper at one robot; nothing differentiates through acting).
    """

    def __init__(
        self,
        hidden: tuple[int, ...],
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        low_gain: float = 0.0,
        margin_cells: int = 1,
        tall_cells: int = 3,
        spacing: float = 0.18,
        leg_check: bool = False,
    ) -> None:
        super().__init__()
        _scaling_buffers(self, obs_offset, obs_scale, low_gain)
        self.cells = FootholdCells(margin_cells, tall_cells, spacing, leg_check)
        self.robot, self.world = load_robot(), WorldConfig()  # the stance reading's robot and world
        k = self.cells.index.shape[-1]
        self.encoder = cell_encoder()
        rest = OBS_SIZE - FINE_SIZE
        self.head = mlp(ENCODED + rest, hidden, 3 * k + 6)
        self.local = mlp(PATCH, (16,), 1)  # the 5 x 5 cells round a candidate -> its local score
        self.log_width = nn.Parameter(torch.tensor(float(np.log(0.1))))  # of the aim's score [m]
        self._gathers, self._patches = self._numpy_plan()
        self._layers = ([i for i, layer in enumerate(self.encoder) if isinstance(layer, nn.Conv2d)],
                        [i for i, layer in enumerate(self.head) if isinstance(layer, nn.Linear)])  # fmt: skip
        geometry = self.cells.geometry
        points = np.ascontiguousarray(self.cells.points.numpy().transpose(0, 1, 3, 2))  # (phase, 3, x y, K)
        self._aim = geometry.nominal.numpy(), geometry.scale.numpy(), points
        self._views: Views = ([], [], {})

    def _numpy_plan(self) -> tuple[list[np.ndarray], np.ndarray]:
        """The gathers of :meth:`scores_numpy`, fixed by the architecture: for each convolution the
        positions of its inputs in the flat output of the layer before (the fine map for the first),
        each buffer followed by a 0 for the padding; and each candidate's 5 x 5 patch in the fine
        map, ``(phase, 3 K 25)``."""
        # Each cell of the padded map in the fine map, or the 0 after it (the bare border).
        padded = np.full((self.cells.size,) * 2, FINE_SIZE)
        padded[CELL_PAD:-CELL_PAD, CELL_PAD:-CELL_PAD] = np.arange(FINE_SIZE).reshape(FINE_CELLS, FINE_CELLS)
        source, zero, gathers = padded[None], FINE_SIZE, []
        for conv in self.encoder:
            if isinstance(conv, nn.Conv2d):
                index, source = _im2col(source, zero, conv)
                gathers.append(index)
                zero = source.size
        return gathers, padded.ravel()[self.cells.patches.numpy()].reshape(2, -1)

    def scores(
        self, obs: torch.Tensor, phase: torch.Tensor | None = None, hidden: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, K)``: each swing leg's score of each candidate (before masking). ``phase``: the
        observations' (``FootholdGeometry.phase``), if at hand (so for the other methods). With
        ``hidden``, also the head's last hidden layer ``(B, hidden[-1])``, what the stance network
        reads of the observation (``hexsandbox.controllers.stance_net``)."""
        phase = self.cells.geometry.phase(obs) if phase is None else phase
        x = scaled(self, obs)
        b, size = len(obs), self.cells.size
        fine = self.cells.padded(x)  # (B, 52 * 52)
        features = run(self.encoder, fine.reshape(b, 1, size, size))
        last = run(self.head[:-1], torch.cat([features, x[:, FINE_SIZE:]], -1))
        out = self.head[-1].forward(last)
        free, aim = out[:, :-6].reshape(b, 3, -1), torch.tanh(out[:, -6:])
        target = self.cells.geometry.footholds(obs, aim, phase)  # (B, 3, 2) where the head aims each foot
        d2 = (self.cells.points.index_select(0, phase) - target[:, :, None, :]).square().sum(-1)
        patches = self.cells.patches.index_select(0, phase)  # (B, 3, K, 25)
        local = run(self.local, fine.gather(1, patches.reshape(b, -1)).reshape(*patches.shape))[..., 0]
        out = free + local - d2 / (2 * torch.exp(2 * self.log_width))
        return (out, last) if hidden else out

    def _numpy_weights(self) -> dict[str, np.ndarray]:
        """The parameters and buffers as numpy arrays (:func:`numpy_views`)."""
        self._views = numpy_views(self._views, lambda: [*self.named_parameters(), *self.named_buffers()])
        return self._views[2]

    def scores_numpy(
        self, obs: np.ndarray, phase: np.ndarray, hidden: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """:meth:`scores` in numpy, for acting, where nothing is differentiated: the same network
        and weights, equal up to float32 rounding (about 1e-5 on scores of order 10 to 50); at one robot
        it costs less than half as much (a torch call costs several times a numpy one, and the
        network makes a few dozen), batched about the same. The convolutions are gathers of their
        inputs (:meth:`_numpy_plan`) and products. ``obs (B, 1759)`` float32, ``phase (B,)``;
        ``hidden`` as for :meth:`scores`."""
        w = self._numpy_weights()
        b = len(obs)
        if "low_gain" in w:
            hm = obs[:, :HEIGHT_MAP_SIZE]
            low = hm + w["low_gain"] * np.minimum(hm, LOW_KNEE)
            obs = np.concatenate([low, obs[:, HEIGHT_MAP_SIZE:]], -1)
        x = (obs - w["obs_offset"]) * w["obs_scale"]
        fine = np.concatenate([x[:, :FINE_SIZE], np.zeros((b, 1), np.float32)], -1)  # and the padding's 0
        out = fine
        convs, linear = self._layers
        for i, index in zip(convs, self._gathers, strict=True):
            weight = w[f"encoder.{i}.weight"]
            y = out.take(index, 1).reshape(b * len(index), -1) @ weight.reshape(len(weight), -1).T
            y += w[f"encoder.{i}.bias"]
            np.maximum(y, 0.0, out=y)
            out = np.concatenate([y.reshape(b, -1), np.zeros((b, 1), np.float32)], -1)
        features = y.reshape(b, len(index), -1).transpose(0, 2, 1).reshape(b, -1)  # (C, H, W) as torch's
        h = np.concatenate([features, x[:, FINE_SIZE:]], -1)
        for i in linear:
            last = h
            h = h @ w[f"head.{i}.weight"].T + w[f"head.{i}.bias"]
            if i != linear[-1]:
                np.maximum(h, 0.0, out=h)
        free, aim = h[:, :-6].reshape(b, 3, -1), np.tanh(h[:, -6:])
        nominal, scale, points = self._aim
        target = nominal[phase] + np.clip(aim, -1.0, 1.0).reshape(b, 3, 2) * scale  # where the head aims
        d = points[phase] - target[..., None]  # (B, 3, x y, K)
        d2 = d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1]
        z = np.empty((b, self._patches.shape[-1]), np.float32)
        for v, index in enumerate(self._patches):  # a gather per phase: cheaper than one index per row
            rows = phase == v
            if rows.any():
                z[rows] = fine[rows].take(index, 1)
        z = z.reshape(-1, PATCH)
        z = z @ w["local.0.weight"].T + w["local.0.bias"]
        np.maximum(z, 0.0, out=z)
        local = (z @ w["local.2.weight"].T + w["local.2.bias"]).reshape(free.shape)
        out = free + local - d2 / (2 * np.exp(2 * w["log_width"]))
        return (out, last) if hidden else out

    def feasible(self, obs: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, 3, K)`` bool: the candidates the observation allows (:meth:`FootholdCells.feasible`)."""
        return self.cells.feasible(obs, phase)

    def footholds(
        self,
        obs: torch.Tensor,
        scores: torch.Tensor,
        feasible: torch.Tensor,
        phase: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(B, 3, 2)`` [m]: the best allowed candidate of each leg, refined over its allowed
        neighbours (not differentiable: a figure for training, not a loss)."""
        phase = self.cells.geometry.phase(obs) if phase is None else phase
        masked = _masked(scores.detach().numpy(), feasible.numpy())
        return torch.from_numpy(self._per_leg(phase.numpy(), masked))

    def _per_leg(self, phase: np.ndarray, masked: np.ndarray) -> np.ndarray:
        """:meth:`footholds` on numpy arrays (``masked``: :func:`_masked` scores)."""
        return self._refined(phase, masked, masked.argmax(-1)[..., None])[:, :, 0]

    def _refined(self, phase: np.ndarray, masked: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """``(B, 3, T, 2)`` [m]: the candidates ``idx (B, 3, T)`` of each leg, each refined to the
        score-weighted mean of it and its neighbours (``masked (B, 3, K)``: the scores, refused ones
        -1e9, which gives them weight 0). The gathers in numpy, the softmax and the mean in torch
        (its rounding, as the network was trained with)."""
        block = self.cells.neighbours_np[idx]  # (B, 3, T, 9)
        rows, legs = np.arange(len(idx))[:, None, None, None], np.arange(3)[:, None, None]
        weights = torch.softmax(torch.from_numpy(masked[rows, legs, block]), -1)
        chosen = torch.from_numpy(self.cells.points_np[phase[:, None, None, None], legs, block])  # (.., 9, 2)
        return (weights[..., None] * chosen).sum(3).numpy()

    def _spread(
        self, phase: np.ndarray, masked: np.ndarray, tried: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each leg's best allowed candidate in each of the :data:`SPREAD` blocks of its range that
        holds none of the candidates ``tried (B, 3, T)`` (refined as in :meth:`footholds`):
        footholds ``(B, 3, 9, 2)`` and their scores ``(B, 3, 9)`` (below -1e8 where a block is left
        out or allows none), for ``masked (B, 3, K)`` scores."""
        per_block = np.where(SPREAD, masked[:, :, None, :], np.float32(-1e9))  # (B, 3, 9, K)
        top, idx = per_block.max(-1), per_block.argmax(-1)
        used = np.zeros(top.shape, dtype=bool)
        used[np.arange(len(tried))[:, None, None], np.arange(3)[:, None], BLOCK_OF[tried]] = True
        return self._refined(phase, masked, idx), np.where(used, -1e9, top.astype(np.float64))

    def stable_footholds(
        self,
        obs: torch.Tensor,
        scores: torch.Tensor,
        feasible: torch.Tensor,
        phase: torch.Tensor | None = None,
        clear: np.ndarray | None = None,
    ) -> torch.Tensor:
        """``(B, 3, 2)`` [m]: the three legs' footholds chosen together, so that the robot stands.

        Each leg offers its :data:`TOP` best allowed candidates (refined as in :meth:`footholds`) and
        two more: within :data:`~hexsandbox.controllers.stance.APPROACH` of the target, or
        within ``PULL_RADIUS`` where it is in sight (``stance.target_pull``), the allowed
        candidate nearest to where the foot would land if the body moved straight onto the target;
        and stepping in place (where the foot stands, or, where it stands past the action's range,
        the nearest point of the range if the mask allows its cell), which counts only when no
        combination of the others passes.
        The combination is then picked by the world's stance rules, a check of the legs and body
        against the map's tall obstacles, near the target the body's end nearest to it, and
        farther a pull toward a target in sight
        (:func:`hexsandbox.controllers.stance.stance_choice`, ``robot_contacts``). Stepping in
        place keeps the last step's stance, whose body target the
        last step checked against both support triangles, so some combination passes whenever the
        last step's did. Where all three would step in place (and so again next time, in the same
        stance), the legs offer instead their best allowed candidate in each of the 9 blocks of
        their range (:data:`SPREAD`) that held none of the candidates just tried, and the same
        rules choose among those. With none passing, the
        per-leg best (:meth:`footholds`). A leg whose
        allowed candidates are all the mask's fallback (``clear`` False, from
        :meth:`FootholdCells.mask`: none clear of the obstacles) steps in place where the others'
        step lets it: its candidates rank below stepping in place, since they lie on or against an
        obstacle. Training fits the per-leg scores; this is how they are read."""
        phase = self.cells.geometry.phase(obs) if phase is None else phase
        o, s = obs.detach().numpy(), scores.detach().numpy()
        return torch.from_numpy(self._stable(o, s, feasible.numpy(), phase.numpy(), clear))

    def _stable(
        self, o: np.ndarray, scores: np.ndarray, allowed: np.ndarray, ph: np.ndarray, clear: np.ndarray | None
    ) -> np.ndarray:
        """:meth:`stable_footholds` on numpy arrays (observations ``(B, 1759)``, scores ``(B, 3,
        K)`` float32, ``allowed (B, 3, K)``, phases ``(B,)``): at one robot a step is a few hundred
        small operations, and numpy's cost less than torch's (float32 as the network's, float64 for
        the stance rules)."""
        b, cells = len(o), self.cells
        masked = _masked(scores, allowed)
        top, idx = (t.numpy() for t in torch.from_numpy(masked).topk(TOP, -1))  # (B, 3, T)
        best = self._refined(ph, masked, idx)  # (B, 3, T, 2)
        rows = np.arange(b)[:, None]
        feet = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2)
        swing = cells.swing[ph]  # (B, 3)
        standing = feet[rows, swing]  # (B, 3, 2) the swing feet now
        # Stepping in place: where the foot stands, or where the action's range ends nearest to it
        # where it stands past that range (after a turn or a long stride the body leaves a foot
        # behind; the action, clipped, would put it there, off the spot the stance rules assumed:
        # traced on validation maps, low_field-5026, 4-10 cm, onto a low obstacle). Such a spot is
        # taken only where the mask allows every candidate round it (those whose centres lie less
        # than a cell from it each way: one where it is a cell's centre, up to four where it lies
        # between them), whose margins together keep it as far from the obstacles as a
        # candidate's centre; with only its nearest one, a spot half a cell off it kept 0.05 m
        # where the mask keeps 0.075 m (as ``FootholdCells`` does for the cells past the range).
        reach_lo, reach_hi = cells.reach_lo[ph], cells.reach_hi[ph]
        in_place, place_ok = cells.in_place(standing, ph, allowed)
        in_place_score = np.where(place_ok, IN_PLACE, -np.inf)
        # Toward the target, within APPROACH of it or within PULL_RADIUS and in sight: each leg's
        # allowed candidate nearest to where the foot would go if the body moved straight onto the
        # target (the swing feet move twice the body), scored 0 (the approach and the pull choose
        # it). Farther, where the target lies more than GREEDY_BEARING off the heading and the
        # robot's way to it is clear (``target_pull``, ``stance.way_clear``): the allowed
        # candidate nearest to the greedy rule's foothold (a stride toward the target, turning to
        # face it), scored as the leg's best candidate, so that the stance rules and the pull
        # choose between the network's step and that one. The network alone turns about half as
        # much per step as its teacher and strides in wide arcs round a target it sees (traced on
        # fresh forest maps: 0.63 of its steps' length brought it nearer, the teacher's 0.73).
        goal = o[:, OBS_SLICES["goal"]]
        pull = target_pull(o)
        dist = np.linalg.norm(goal, axis=-1)
        near_goal = (dist <= APPROACH) | ((dist <= PULL_RADIUS) & (pull > 0))
        far_goal = ~near_goal & (pull > 0) & (np.abs(np.arctan2(goal[:, 1], goal[:, 0])) > GREEDY_BEARING)
        if far_goal.any():
            far_goal[far_goal] = way_clear(o[far_goal])
        toward = standing  # elsewhere any point: its score is -inf, so it is never taken
        top_scores = top.astype(np.float64)
        toward_score = np.where(near_goal, 0.0, -np.inf)[:, None].repeat(3, 1)  # (B, 3)
        aimed = near_goal | far_goal
        if aimed.any():
            aim = standing + 2.0 * goal[:, None]  # (B, 3, 2)
            if far_goal.any():
                far = np.nonzero(far_goal)[0]
                aim[far] = greedy_footholds(self.robot, goal[far].astype(np.float64), swing[far])
                toward_score[far] = top_scores[far, :, 0]
                # The network's last candidate gives way to it (a leg's best candidates are mostly
                # neighbouring cells), so that the joint reading weighs as many combinations as
                # without it: it costs the same per step.
                top_scores[far, :, -1] = -np.inf
            aim_xy = aim.transpose(0, 2, 1)[..., None]  # (B, x y, 3, 1)
            d2 = np.square(cells.points_xy[ph].reshape(b, 2, 3, -1) - aim_xy).sum(1)  # (B, 3, K)
            nearest = np.where(allowed, d2, np.inf).argmin(-1)  # (B, 3)
            toward = cells.points_np[ph[:, None], np.arange(3), nearest]  # (B, 3, 2)
        tall = o[:, :FINE_SIZE].reshape(b, FINE_CELLS, FINE_CELLS) > LOW_KNEE
        guarded = cells.guarded(o).reshape(b, cells.size, cells.size)
        tall_height = np.where(guarded > KNEE_OBSTACLE, guarded, 0.0)  # and the low ones a knee can touch

        def choose(f: slice | np.ndarray, offered: np.ndarray, offered_scores: np.ndarray):
            """``stance_choice`` in the worlds ``f`` among each leg's ``offered (F, 3, n, 2)``
            candidates, scored ``offered_scores (F, 3, n)`` (below -1e8: refused), and stepping in place."""
            # (a cell past the action's range: where the action lands the foot, see FootholdCells)
            offered = np.clip(offered, reach_lo[f][:, :, None], reach_hi[f][:, :, None])
            candidates = np.concatenate([offered, in_place[f][:, :, None]], 2)  # (F, 3, n + 1, 2)
            total = np.concatenate([np.where(offered_scores < -1e8, -np.inf, offered_scores),
                                    in_place_score[f][..., None]], -1)  # fmt: skip
            if clear is not None and not clear[f].all():
                total[~clear[f], :-1] += 2.0 * IN_PLACE  # below stepping in place, still above refused
            return stance_choice(feet[f].astype(np.float64), swing[f], candidates.astype(np.float64), total,
                                 tall[f], self.robot, tall_height[f], self.world, goal[f].astype(np.float64),
                                 pull[f])  # fmt: skip

        chosen, ok = choose(slice(None), np.concatenate([best, toward[:, :, None]], 2),
                            np.concatenate([top_scores, toward_score[..., None]], -1))  # fmt: skip
        # All three stepping in place leaves the same stance, so the same observation and the same
        # choice next time: the robot would freeze (traced on validation maps: up to 139 steps).
        # There the legs offer instead their best allowed candidate in each ninth of their range
        # that held none of the candidates just tried.
        frozen = ok & (np.abs(chosen - standing).max((-1, -2)) < 1e-9)
        if frozen.any():
            f = np.nonzero(frozen)[0]
            # (stepping in place again where nothing else passes)
            chosen[f], _ = choose(f, *self._spread(ph[f], masked[f], idx[f]))
        stable = chosen.astype(np.float32)
        if ok.all():
            return stable
        return np.where(ok[:, None, None], stable, self._per_leg(ph, masked))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Actions ``(B, 6)``: the footholds of :meth:`stable_footholds` (:meth:`act_numpy`)."""
        return torch.from_numpy(self.act_numpy(obs.detach().numpy()))

    def act_numpy(
        self,
        o: np.ndarray,
        ablate: str | None = None,
        joint: bool = True,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """The actions ``(B, 6)`` float32 of observations ``o (B, 1759)`` float32, all in numpy (but
        for the two small torch operations of :meth:`_stable`): the mask, the scores, the
        footholds read together and their actions.

        The ablations (``hexsandbox.controllers.ablation``) change one part and keep the rest:
        ``ablate`` ``"zero"`` scores every candidate 0 and ``"random"`` draws each score from
        ``rng`` (standard normal), in place of the network's; ``joint`` False takes each leg's best
        allowed candidate (:meth:`footholds`) instead of the joint reading."""
        ph = self.cells.geometry.phase_numpy(o)
        allowed, clear = self.cells.mask_numpy(o, ph)
        if ablate is None:
            scores = self.scores_numpy(o, ph)
        elif ablate == "zero":
            scores = np.zeros(allowed.shape, np.float32)
        elif ablate == "random" and rng is not None:
            scores = rng.standard_normal(allowed.shape).astype(np.float32)
        else:
            raise ValueError(f"ablate must be None, 'zero' or 'random' (with an rng), got {ablate!r}")
        if joint:
            chosen = self._stable(o, scores, allowed, ph, clear)
        else:
            chosen = self._per_leg(ph, _masked(scores, allowed))
        return self.cells.to_action_numpy(chosen, ph)


def _masked(scores: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """``scores (B, 3, K)`` float32 with the candidates ``allowed`` refuses at -1e9 (weight 0 in a
    refinement's softmax, below any score)."""
    return np.where(allowed, scores, np.float32(-1e9))


PATCH = 25  # the cells round a candidate that its local score reads (5 x 5)
TOP = 4  # candidates per leg that CellActor.stable_footholds combines, besides two more
# [rad] beyond this bearing of a far target in sight, a leg's last candidate gives way to the greedy
# rule's (CellActor.stable_footholds): its turning step; nearer the heading the network's own strides
# go about as straight. Validation maps: 4.24 targets per episode against 3.96 without that
# candidate; offered at every bearing, 4.41, but at a per-step compute over the bar (README).
GREEDY_BEARING = 0.15
IN_PLACE = -2e6  # the score of stepping in place: far below any candidate's (only when none passes)


def _spread_blocks() -> np.ndarray:
    """``(9, K)`` bool: a leg's candidates (x-major, :data:`~hexsandbox.controllers.footholds.CELL_REACH`)
    split into 3 x 3 blocks of its range, back to front and right to left."""
    nx, ny = (2 * r + 1 for r in CELL_REACH)
    i, j = np.divmod(np.arange(nx * ny), ny)
    bi, bj = i * 3 // nx, j * 3 // ny
    return np.stack([(bi == a) & (bj == c) for a in range(3) for c in range(3)])


SPREAD = _spread_blocks()  # where the robot would freeze, each leg's best candidate of each block
BLOCK_OF = SPREAD.argmax(0)  # (K,) each candidate's block
