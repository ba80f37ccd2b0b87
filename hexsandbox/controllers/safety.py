"""Safety layers: fixed rules applied to a policy's actions, outside any network (SPEC §4 leaves the
network the paper's; these make it safe to run).

:class:`FootholdCorrection` moves swing footholds that the observation's fine height map shows on
or near an obstacle, or too close to another foot, to the nearest clear point that keeps the body
inside both support triangles. It reads the observation alone, as a robot would correct its
footholds on its own height map. :class:`SafePolicy` wraps any policy (learned, greedy, planner)
with it; ``hexsandbox.env.wrappers.FootholdCorrectionWrapper`` is the same rule as a Gymnasium
``ActionWrapper``. A policy file names the layer it was trained with
(``hexsandbox.controllers.learned``), and ``load_policy`` puts it back round the network.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.footholds import LOW_KNEE, FootholdGeometry
from hexsandbox.core.obs import (
    COARSE_CELLS,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
    OBS_SLICES,
)
from hexsandbox.world.gait import stability_margin
from hexsandbox.world.step import WorldState

MAX_MARGIN = FootholdGeometry.REACH * FINE_RES  # the clearance's reach: 0.3 m


@dataclass(frozen=True)
class FootholdCorrectionConfig:
    """The foothold correction's margins. The defaults are those the shipped policy was trained with."""

    margin: float = 0.12
    """clearance [m] from the centre of any obstacle cell of the fine map: 0.08 m from the obstacle's
    edge (as the stepping planner keeps) and a cell's half-diagonal"""
    tall_margin: float = 0.25
    """clearance [m] from a tall obstacle's cells (taller than the low ones, 0.1 m): the legs slope
    up toward the body and touch a tall obstacle long before the foot does"""
    spacing: float = 0.18
    """distance [m] a swing foothold keeps from every other foot: the world's minimum of 0.15 m and
    0.03 m to spare"""

    def __post_init__(self) -> None:
        for name in ("margin", "tall_margin"):
            value = getattr(self, name)
            # float32 slack: policy files written before the named settings stored float32 margins
            if not 0.0 < value <= MAX_MARGIN + 1e-6:
                raise ValueError(
                    f"FootholdCorrectionConfig.{name} must be in (0, {MAX_MARGIN:g}] m (the reach of the "
                    f"clearance), got {value}"
                )
        if not 0.0 <= self.spacing <= 1.0:
            raise ValueError(f"FootholdCorrectionConfig.spacing must be in [0, 1] m, got {self.spacing}")

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Any) -> FootholdCorrectionConfig:
        """Inverse of :meth:`to_dict`: every field by name, numbers only; anything else is refused
        with the field named."""
        names = [f.name for f in dataclasses.fields(cls)]
        if not isinstance(data, dict) or set(data) != set(names):
            raise ValueError(f"foothold correction settings must be {{{', '.join(names)}}}, got {data!r}")
        for name in names:
            if isinstance(data[name], bool) or not isinstance(data[name], int | float):
                raise ValueError(f"foothold correction setting {name!r} must be a number, got {data[name]!r}")
        return cls(**{name: float(data[name]) for name in names})


class FootholdCorrection:
    """Each swing foothold of an action that lies within ``margin`` of an obstacle of the
    observation's fine height map (:meth:`FootholdGeometry.clearance`), within ``tall_margin`` of a
    tall one, or within ``spacing`` of another foot, moves to the nearest fine-map cell centre that
    keeps all three, that the action can ask for, and that keeps the body's target inside both
    support triangles (:meth:`_stable`); where no cell does, the foothold stays. The feet are taken
    one after another, each against the others as corrected so far.

    The cells' clearances are Euclidean distances on the fine map (cell centre to the nearest marked
    cell's centre, as the clearance measures): a cell is clear when no marked cell lies in the disc
    of offsets closer than the margin, looked up only for the cells a moved foot can ask for. Near
    the fine map's edge and beyond, the coarse cells under the foothold's square of
    +-``tall_margin`` must be bare too. The result carries the gradient of the uncorrected action
    (straight through), so that a critic's gradient still reaches an actor whose foot was moved.

    The per-step work runs on numpy arrays with the same float32 arithmetic as the torch
    geometry (``FootholdGeometry``, :meth:`clear`), so that its answers are those of the
    reference code bit for bit; what does not depend on the observation (the cells' coarse
    squares, the discs of offsets) is worked out once, here."""

    STABLE = 0.06  # the world's stability margin (0.04 m) and 0.02 m to spare [m]

    def __init__(self, config: FootholdCorrectionConfig | None = None) -> None:
        self.config = c = config or FootholdCorrectionConfig()
        self.geometry = geo = FootholdGeometry()
        self.cells = geo.grids[0][1]  # (1600, 2) the fine cells' centres, BCS [m]
        # Per phase and swing foot, the cells an action can ask for (padded with -1 to one length).
        reach = [[((self.cells - geo.nominal[p, k]).abs() <= geo.scale).all(-1).nonzero()[:, 0]
                  for k in range(3)] for p in range(2)]  # fmt: skip
        width = max(len(r) for row in reach for r in row)
        self.reach = torch.full((2, 3, width), -1, dtype=torch.long)
        for p in range(2):
            for k in range(3):
                self.reach[p, k, : len(reach[p][k])] = reach[p][k]
        self.corners = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
        # numpy copies of the geometry's constants (float32, as the torch code computes)
        self._nominal = geo.nominal.numpy()  # (phase, 3, 2)
        self._scale = geo.scale.numpy()  # (2,)
        self._stance = geo.stance.numpy()  # (phase, 3)
        self._window = geo.window.numpy()  # (W, 2) the clearance's window of cells
        self._margins = ((0.0, c.margin), (LOW_KNEE, c.tall_margin))
        # The combinations of (above, margin) and square corner of :meth:`_coarse_ok`, in its order.
        self._corner_margin = np.stack([self.corners.numpy() * np.float32(m) for _, m in self._margins])
        self._corner_above = np.repeat(np.array([a for a, _ in self._margins], dtype=np.float32), 4)
        # The fine map padded with bare cells: a cell's disc of offsets closer than a margin, as
        # flat offsets (the distance transform's sqrt(di^2 + dj^2) on the same float64 terms).
        pad = int(np.ceil(MAX_MARGIN / FINE_RES)) + 1
        side = FINE_CELLS + 2 * pad
        i, j = np.divmod(np.arange(FINE_SIZE), FINE_CELLS)
        self._pad, self._side = pad, side
        self._padded = (i + pad) * side + (j + pad)  # (1600,) the fine cells in the padded map
        k = np.arange(-pad, pad + 1)
        di, dj = (a.ravel() for a in np.meshgrid(k, k, indexing="ij"))
        dist = np.sqrt((di * di + dj * dj).astype(np.float64)) * FINE_RES
        self._discs = tuple((di * side + dj)[dist < m - 1e-6] for _, m in self._margins)
        # Each fine cell's square corners of :meth:`_coarse_ok` (8 = 2 margins x 4 corners): off the
        # fine map or not, and the coarse cell under them.
        off, flat = self._corner_cells(self.cells[None].numpy())
        self._cell_off, self._cell_flat = off[:, 0], flat[:, 0]  # (8, 1600)

    def _stable(self, tries: torch.Tensor, swing: torch.Tensor, stance: torch.Tensor) -> torch.Tensor:
        """``(P, G)``: whether the body's target (where the nominal stance fits the six footholds:
        their mean, less the stance's own) lies ``STABLE`` inside both the stance triangle and the
        triangle of the new footholds, for each foothold ``tries`` ``(P, G, 2)`` of the foot being
        moved with the other swing feet ``swing`` ``(P, 2, 2)`` and ``stance`` ``(P, 3, 2)``."""
        p, g = tries.shape[:2]
        rest = swing.sum(1) + stance.sum(1)  # (P, 2)
        centre = ((rest[:, None] + tries) / 6 - self.geometry.stance_mean).reshape(-1, 2).numpy()
        new = torch.cat([swing[:, None].expand(-1, g, -1, -1), tries[:, :, None]], 2)  # (P, G, 3, 2)
        old = stance[:, None].expand(-1, g, -1, -1)
        ok = [stability_margin(centre, tri.reshape(-1, 3, 2).numpy()) >= self.STABLE for tri in (new, old)]
        return torch.from_numpy(ok[0] & ok[1]).reshape(p, g)

    def _corner_cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For points ``(B, K, 2)`` float32, per combination of :attr:`_corner_margin` ``(8, B, K)``:
        whether the square's corner lies beyond the fine map, and the flat index of the coarse cell
        under it."""
        half, edge = COARSE_CELLS * COARSE_RES / 2, FINE_CELLS * FINE_RES / 2
        pts = points[None] + self._corner_margin.reshape(8, 1, 1, 2)  # (8, B, K, 2)
        off = (np.abs(pts) > edge).any(-1)
        ij = np.floor((pts + half) / COARSE_RES).astype(np.int64).clip(0, COARSE_CELLS - 1)
        return off, ij[..., 0] * COARSE_CELLS + ij[..., 1]

    def _coarse_ok(self, obs: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: for points ``(B, K, 2)``, whether the corners of their squares of +-``margin``
        and +-``tall_margin`` that lie beyond the fine map fall in coarse cells free of obstacles
        (of tall ones, for ``tall_margin``): the fine map shows the rest."""
        return torch.from_numpy(self._coarse_ok_np(obs.detach().numpy(), points.detach().numpy()))

    def _coarse_ok_np(self, obs: np.ndarray, points: np.ndarray) -> np.ndarray:
        c = self.config
        if not (np.abs(points) > FINE_CELLS * FINE_RES / 2 - max(c.margin, c.tall_margin)).any():
            return np.ones(points.shape[:2], dtype=bool)
        off, flat = self._corner_cells(points)  # (8, B, K)
        b = len(obs)
        coarse = obs[:, FINE_SIZE:HEIGHT_MAP_SIZE][np.arange(b)[None, :, None], flat]
        return (~off | (coarse <= self._corner_above[:, None, None])).all(0)

    def _clear_np(self, obs: np.ndarray, footholds: np.ndarray) -> np.ndarray:
        """:meth:`clear` on numpy: observations ``(B, 1759)``, footholds ``(B, K, 2)``, both float32.
        The clearances are :meth:`FootholdGeometry.clearance`'s, the same operations in the same
        order, with what the two heights (any obstacle, tall ones) share worked out once."""
        fine, half = obs[:, :FINE_SIZE], FINE_CELLS * FINE_RES / 2
        cell = np.floor((footholds + half) / FINE_RES).astype(np.int64)  # (B, K, 2)
        ij = cell[:, :, None, :] + self._window  # (B, K, W, 2)
        on_map = ((ij >= 0) & (ij < FINE_CELLS)).all(-1)
        flat = (ij[..., 0] * FINE_CELLS + ij[..., 1]).clip(0, FINE_SIZE - 1)
        heights = np.take_along_axis(fine, flat.reshape(len(fine), -1), 1).reshape(flat.shape)
        centres = -half + FINE_RES * (ij.astype(np.float32) + 0.5)
        diff = footholds[:, :, None, :] - centres
        d = np.sqrt((diff * diff).sum(-1) + 1e-12)  # (B, K, W)
        clear = self._coarse_ok_np(obs, footholds)
        for above, margin in self._margins:
            marked = on_map & (heights > above)
            to_marked = np.where(marked, d, np.inf).min(-1)
            to_bare = np.minimum(np.where(marked, np.inf, d).min(-1), FootholdGeometry.REACH * FINE_RES)
            clear &= np.where(to_marked > to_bare, to_marked, -to_bare) >= margin
        return clear

    def clear(self, obs: torch.Tensor, footholds: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: whether each of the footholds ``(B, K, 2)`` keeps both obstacle margins."""
        c, geo = self.config, self.geometry
        low = geo.clearance(obs, footholds) >= c.margin
        clear = low & (geo.clearance(obs, footholds, above=LOW_KNEE) >= c.tall_margin)
        return clear & self._coarse_ok(obs, footholds)

    def _clear_cells(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """``(P, R)``: whether each fine cell ``idx`` ``(P, R)`` of each observation ``(P, 1759)``
        keeps both margins: no cell of its disc is marked, and the coarse cells under its square's
        corners beyond the fine map are bare."""
        p, pad, side = len(obs), self._pad, self._side
        fine = obs[:, :FINE_SIZE].reshape(p, FINE_CELLS, FINE_CELLS)
        rows = np.arange(p)[:, None, None]
        centre = self._padded[idx][:, :, None]  # (P, R, 1)
        ok = np.ones(idx.shape, dtype=bool)
        marked = np.zeros((p, side, side), dtype=bool)
        for (above, _), disc in zip(self._margins, self._discs, strict=True):
            marked[:, pad : pad + FINE_CELLS, pad : pad + FINE_CELLS] = ~(fine <= above)
            ok &= ~marked.reshape(p, -1)[rows, centre + disc].any(-1)
        coarse = obs[:, FINE_SIZE:HEIGHT_MAP_SIZE][np.arange(p)[None, :, None], self._cell_flat[:, idx]]
        return ok & (~self._cell_off[:, idx] | (coarse <= self._corner_above[:, None, None])).all(0)

    def _moved(self, obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The corrected actions ``(B, 6)`` and which feet moved ``(B, 3)``, or None where none did,
        for float32 observations ``(B, 1759)`` and actions ``(B, 6)``."""
        spacing, b = self.config.spacing, len(obs)
        phase = np.round(obs[:, OBS_SLICES["phase"]]).astype(np.int64).clip(0, 1)[:, 0]
        fh = self._nominal[phase] + np.clip(action, -1.0, 1.0).reshape(-1, 3, 2) * self._scale  # (B, 3, 2)
        feet = obs[:, OBS_SLICES["feet"]].reshape(-1, 6, 2)
        stance = feet[np.arange(b)[:, None], self._stance[phase]]  # (B, 3, 2)
        diff = fh[:, :, None] - np.concatenate([fh, stance], 1)[:, None]
        near = np.sqrt((diff * diff).sum(-1)) + np.eye(3, 6, dtype=np.float32) * 1e3
        need = ~self._clear_np(obs, fh) | (near.min(-1) < spacing)
        if not need.any():
            return None
        # The feet one after another (torch, as the reference: torch.cdist's rounding decides ties).
        fh_t, stance_t, phase_t = torch.from_numpy(fh), torch.from_numpy(stance), torch.from_numpy(phase)
        moved = np.zeros_like(need)
        for k in range(3):
            rows = need[:, k].nonzero()[0]
            if len(rows) == 0:
                continue
            idx = self.reach[phase_t[rows], k]  # (P, R) the cells within the action's range
            cells = self.cells[idx.clamp_min(0)]  # (P, R, 2)
            rows_t = torch.from_numpy(rows)
            swing = fh_t[rows_t][:, [j for j in range(3) if j != k]]  # (P, 2, 2) the other swing feet
            good = (idx >= 0) & torch.from_numpy(self._clear_cells(obs[rows], idx.clamp_min(0).numpy()))
            good &= torch.cdist(cells, torch.cat([swing, stance_t[rows_t]], 1)).min(-1).values >= spacing
            good &= self._stable(cells, swing, stance_t[rows_t])
            dist = (cells - fh_t[rows_t, k][:, None]).norm(dim=-1).masked_fill(~good, float("inf"))
            best = dist.argmin(-1)
            found = good.any(-1)
            fh_t[rows_t[found], k] = cells[found, best[found]]
            moved[rows[found.numpy()], k] = True
        if not moved.any():
            return None
        corrected = action.copy().reshape(-1, 3, 2)
        to_action = np.clip((fh - self._nominal[phase]) / self._scale, -1.0, 1.0)  # (B, 3, 2)
        corrected[moved] = to_action[moved]
        return corrected.reshape(-1, 6), moved

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Corrected actions ``(B, 6)`` for observations ``(B, 1759)`` and actions ``(B, 6)``."""
        with torch.no_grad():
            obs_np = obs.detach().cpu().numpy().astype(np.float32, copy=False)
            out = self._moved(obs_np, action.detach().cpu().numpy().astype(np.float32))
        if out is None:
            return action
        corrected = torch.from_numpy(out[0]).to(action)
        return action + (corrected - action).detach()

    def correct(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """:meth:`__call__` on numpy arrays: observations ``(N, 1759)``, actions ``(N, 6)`` float32."""
        obs = np.asarray(obs, dtype=np.float32)
        action = np.array(action, dtype=np.float32)  # a copy: the result never shares the input
        out = self._moved(obs, action)
        return action if out is None else action + (out[0] - action)


class SafePolicy:
    """A policy whose actions pass through the foothold correction. ``policy`` is the one inside
    (the network alone, for a learned policy)."""

    def __init__(self, policy: Policy, correction: FootholdCorrection) -> None:
        self.policy = policy
        self.correction = correction
        self.name = policy.name

    def act(self, obs: np.ndarray, state: WorldState | None = None) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        return self.correction.correct(obs, self.policy.act(obs, state))
