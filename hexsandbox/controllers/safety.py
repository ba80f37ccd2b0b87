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
from scipy import ndimage

from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.footholds import FootholdGeometry
from hexsandbox.controllers.networks import LOW_KNEE
from hexsandbox.core.obs import COARSE_CELLS, COARSE_RES, FINE_CELLS, FINE_RES, FINE_SIZE, HEIGHT_MAP_SIZE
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

    The cells' clearances come from a Euclidean distance transform of the fine map (cell centre to
    the nearest marked cell's centre, as the clearance measures). Near the fine map's edge and
    beyond, the coarse cells under the foothold's square of +-``tall_margin`` must be bare too. The
    result carries the gradient of the uncorrected action (straight through), so that a critic's
    gradient still reaches an actor whose foot was moved."""

    STABLE = 0.06  # the world's stability margin (0.04 m) and 0.02 m to spare [m]

    def __init__(self, config: FootholdCorrectionConfig | None = None) -> None:
        self.config = config or FootholdCorrectionConfig()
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

    def _coarse_ok(self, obs: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: for points ``(B, K, 2)``, whether the corners of their squares of +-``margin``
        and +-``tall_margin`` that lie beyond the fine map fall in coarse cells free of obstacles
        (of tall ones, for ``tall_margin``): the fine map shows the rest."""
        c = self.config
        ok = torch.ones(points.shape[:2], dtype=torch.bool)
        half, edge = COARSE_CELLS * COARSE_RES / 2, FINE_CELLS * FINE_RES / 2
        if not (points.abs() > edge - max(c.margin, c.tall_margin)).any():
            return ok
        for above, margin in ((0.0, c.margin), (LOW_KNEE, c.tall_margin)):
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

    def clear(self, obs: torch.Tensor, footholds: torch.Tensor) -> torch.Tensor:
        """``(B, K)``: whether each of the footholds ``(B, K, 2)`` keeps both obstacle margins."""
        c, geo = self.config, self.geometry
        low = geo.clearance(obs, footholds) >= c.margin
        clear = low & (geo.clearance(obs, footholds, above=LOW_KNEE) >= c.tall_margin)
        return clear & self._coarse_ok(obs, footholds)

    def _clear_cells(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, 1600)``: whether each fine cell's centre keeps both margins."""
        c = self.config
        fine = obs[:, :FINE_SIZE].reshape(-1, FINE_CELLS, FINE_CELLS).numpy()
        out = np.ones((len(fine), FINE_SIZE), dtype=bool)
        for i, hm in enumerate(fine):
            for above, margin in ((0.0, c.margin), (LOW_KNEE, c.tall_margin)):
                bare = hm <= above
                if not bare.all():
                    out[i] &= (ndimage.distance_transform_edt(bare) * FINE_RES >= margin - 1e-6).ravel()
        return torch.from_numpy(out) & self._coarse_ok(obs, self.cells.expand(len(obs), -1, -1))

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Corrected actions ``(B, 6)`` for observations ``(B, 1759)`` and actions ``(B, 6)``."""
        geo, spacing = self.geometry, self.config.spacing
        with torch.no_grad():
            fh = geo.footholds(obs, action)  # (B, 3, 2)
            phase = geo.phase(obs)
            stance = geo.stance_feet(obs)
            near = torch.cdist(fh, torch.cat([fh, stance], 1)) + torch.eye(3, 6) * 1e3
            need = ~self.clear(obs, fh) | (near.min(-1).values < spacing)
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
                good &= torch.cdist(cells, torch.cat([swing, stance[rows]], 1)).min(-1).values >= spacing
                good &= self._stable(cells, swing, stance[rows])
                dist = (cells - fh[rows, k][:, None]).norm(dim=-1).masked_fill(~good, float("inf"))
                best = dist.argmin(-1)
                found = good.any(-1)
                fh[rows[found], k] = cells[found, best[found]]
                moved[rows[found], k] = True
            corrected = action.detach().clone().reshape(-1, 3, 2)
            corrected[moved] = geo.to_action(obs, fh).reshape(-1, 3, 2)[moved]
        return action + (corrected.reshape(-1, 6) - action).detach()

    def correct(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """:meth:`__call__` on numpy arrays: observations ``(N, 1759)``, actions ``(N, 6)`` float32."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        act_t = torch.as_tensor(np.asarray(action, dtype=np.float32))
        return self(obs_t, act_t).numpy()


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
