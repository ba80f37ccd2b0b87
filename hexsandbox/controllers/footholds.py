"""What an observation says about swing footholds: where an action puts them, which feet stand
during the step, and how far each foothold is from the obstacles its fine height map shows.

Shared by the foothold correction (``hexsandbox.controllers.safety``) and the learner's foothold
term (``hexsandbox.learning.ddpg.FootholdTerm``). Torch tensors, batched over observations ``(B, 1759)``.
"""

from __future__ import annotations

import numpy as np
import torch

from hexsandbox.core.maps import LOW_HEIGHTS
from hexsandbox.core.obs import (
    ACTION_SCALE,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
    OBS_SLICES,
)
from hexsandbox.core.robot import Robot, load_robot, swing_legs
from hexsandbox.world.heightmap import cell_centers

LOW_KNEE = LOW_HEIGHTS[1]  # [m] the tallest low obstacle (stepped over); taller ones are walked round


class FootholdGeometry:
    """The footholds of actions and their clearance from the observation alone. The world's clash
    test puts a foothold on an obstacle when the foot's disc meets its footprint, and the fine
    height map marks every cell a footprint overlaps, so the clearance of a foothold is its distance
    to the nearest marked cell's centre (or, in a marked cell, minus the distance to the nearest
    bare one's, down to ``-REACH`` cells). A disc of the foot's 0.03 m radius meets a marked cell
    only within 0.03 + 0.025 sqrt(2) = 0.065 m of its centre. The clearance is differentiable in the
    foothold, with a gradient of unit length pointing off the obstacle. Only the cells within
    ``REACH`` of the foothold's cell are looked at (cells off the fine map count as bare)."""

    REACH = 6  # cells each way round the foothold's cell: 0.3 m

    def __init__(self, robot: Robot | None = None) -> None:
        robot = robot or load_robot()
        groups = [swing_legs(np.array([p]))[0] for p in (0, 1)]
        self.nominal = torch.as_tensor(np.stack([robot.reference_feet[g, :2] for g in groups]),
                                       dtype=torch.float32)  # (phase, 3, 2) fmt: skip
        self.swing = torch.as_tensor(np.stack(groups))  # (phase, 3) the legs that swing
        self.stance = torch.as_tensor(np.stack([groups[1], groups[0]]))  # (phase, 3) the legs that stay
        self.stance_mean = torch.as_tensor(robot.reference_feet[:, :2].mean(0), dtype=torch.float32)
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

    def to_action(self, obs: torch.Tensor, footholds: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`footholds`: actions ``(B, 6)``, clipped to [-1, 1]."""
        return ((footholds - self.nominal[self.phase(obs)]) / self.scale).clamp(-1.0, 1.0).reshape(-1, 6)

    def clearance(self, obs: torch.Tensor, footholds: torch.Tensor, above: float = 0.0) -> torch.Tensor:
        """``(B, K)`` [m]: each of the footholds ``(B, K, 2)``' signed distance to the obstacles
        taller than ``above`` [m] of the fine map, ``inf`` where none is within reach."""
        half = FINE_CELLS * FINE_RES / 2
        cell = torch.floor((footholds.detach() + half) / FINE_RES).long()  # (B, K, 2) the foothold's [i, j]
        ij = cell[:, :, None, :] + self.window  # (B, K, W, 2)
        on_map = ((ij >= 0) & (ij < FINE_CELLS)).all(-1)
        flat = (ij[..., 0] * FINE_CELLS + ij[..., 1]).clamp(0, FINE_SIZE - 1)
        heights = obs[:, :FINE_SIZE].gather(1, flat.reshape(len(obs), -1)).reshape(flat.shape)
        marked = on_map & (heights > above)
        centres = -half + FINE_RES * (ij + 0.5)
        d = ((footholds[:, :, None, :] - centres) ** 2).sum(-1).add(1e-12).sqrt()  # (B, K, W)
        to_marked = d.masked_fill(~marked, float("inf")).min(-1).values
        to_bare = d.masked_fill(marked, float("inf")).min(-1).values.clamp_max(self.REACH * FINE_RES)
        return torch.where(to_marked > to_bare, to_marked, -to_bare)


# --- candidate footholds -----------------------------------------------------------------------

CELL_REACH = (8, 5)  # candidate cells each way of a nominal foothold along x, y: +-0.40, +-0.25 m
CELL_PAD = 6  # bare cells round the fine map, so that every candidate cell and its margins fit
# Where a leg's hip-to-foot line is checked against tall obstacles: fractions of the way from the
# hip (0.96 m up) to the foot, the line's part below 0.55 m (tall obstacles are 0.5 m or more).
LEG_SAMPLES = np.linspace(0.45, 0.9, 6)


class FootholdCells:
    """Candidate footholds and which of them an observation allows.

    The candidates of a swing leg are the centres of a block of 17 x 11 fine-map cells (0.05 m)
    round its nominal foothold, the whole action range; the block is fixed by the leg and the phase
    (K = 187 candidates per leg, x-major). The fine map is padded with :data:`CELL_PAD` bare cells
    each side, since the middle legs reach past its edge. A candidate is refused (``False`` in
    :meth:`feasible`) when a cell holding any obstacle lies within ``margin_cells`` cells of the
    candidate's cell (a square block: 1 cell keeps every foothold at least 0.05 m + a cell from a
    marked cell's edge), a cell of a tall obstacle (taller than ``LOW_KNEE``) within
    ``tall_cells``, or a standing foot closer than ``spacing`` [m]; and, with ``leg_check``, when the
    leg's line from its hip to the candidate passes over a tall obstacle's cell or its neighbours
    (:data:`LEG_SAMPLES` points of the line's lower part, below the tall obstacles' least height,
    where the actuators of a leg standing there would meet them). The blocks are max-pool dilations
    of the map, so a check is a few pools and gathers per candidate."""

    def __init__(
        self, margin_cells: int, tall_cells: int, spacing: float, leg_check: bool = False,
        robot: Robot | None = None,
    ) -> None:  # fmt: skip
        if not 0 <= margin_cells <= tall_cells <= CELL_PAD:
            raise ValueError(
                f"FootholdCells: need 0 <= margin_cells <= tall_cells <= {CELL_PAD}, "
                f"got {margin_cells}, {tall_cells}"
            )
        self.margin_cells, self.tall_cells, self.spacing = margin_cells, tall_cells, spacing
        self.leg_check = leg_check
        robot = robot or load_robot()
        self.geometry = FootholdGeometry(robot)
        self.size = FINE_CELLS + 2 * CELL_PAD  # cells per side of the padded map
        first = -(self.size / 2 - 0.5) * FINE_RES  # centre of padded cell 0 [m]
        nominal = self.geometry.nominal.double().numpy()  # (phase, 3, 2)
        reach = np.array(CELL_REACH)
        start = np.rint((nominal - reach * FINE_RES - first) / FINE_RES).astype(int)  # (phase, 3, 2)
        di, dj = np.meshgrid(np.arange(2 * reach[0] + 1), np.arange(2 * reach[1] + 1), indexing="ij")
        ii = start[..., 0, None] + di.ravel()  # (phase, 3, K)
        jj = start[..., 1, None] + dj.ravel()
        self.index = torch.as_tensor(ii * self.size + jj, dtype=torch.long)  # into the padded map
        points = first + FINE_RES * np.stack([ii, jj], -1)  # (phase, 3, K, 2) [m]
        self.points = torch.as_tensor(points, dtype=torch.float32)
        p = np.arange(-2, 3)  # each candidate's 5 x 5 patch of cells, for the networks' local score
        patch = (ii[..., None] + np.repeat(p, 5)) * self.size + (jj[..., None] + np.tile(p, 5))
        self.patches = torch.as_tensor(patch, dtype=torch.long)  # (phase, 3, K, 25)
        self.neighbours = self._neighbours(2 * reach + 1)
        hips = robot.hips[self.geometry.swing.numpy(), :2][:, :, None, :]  # (phase, 3, 1, 2)
        along = hips[..., None, :] + LEG_SAMPLES[:, None] * (points - hips)[..., None, :]  # (p, 3, K, S, 2)
        cell = np.clip(np.rint((along - first) / FINE_RES).astype(int), 0, self.size - 1)
        self.leg_line = torch.as_tensor(cell[..., 0] * self.size + cell[..., 1], dtype=torch.long)

    @staticmethod
    def _neighbours(shape: np.ndarray) -> torch.Tensor:
        """``(K, 9)`` long: each candidate's 3 x 3 neighbourhood in its block (itself where the
        block ends)."""
        nx, ny = (int(v) for v in shape)
        i, j = np.divmod(np.arange(nx * ny), ny)
        out = []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                ok = (a >= 0) & (a < nx) & (b >= 0) & (b < ny)
                out.append(np.where(ok, a * ny + b, i * ny + j))
        return torch.as_tensor(np.stack(out, -1), dtype=torch.long)

    def padded(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, 52 * 52)``: the fine height maps of ``obs`` with the bare border, flattened."""
        fine = obs[:, :FINE_SIZE].reshape(-1, FINE_CELLS, FINE_CELLS)
        return torch.nn.functional.pad(fine, (CELL_PAD,) * 4).reshape(len(obs), -1)

    def feasible(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, 3, K)`` bool: the candidates each swing leg may land on. A leg with none left keeps
        those the tall obstacles allow, and with none of those, all of them."""
        b = len(obs)
        phase = self.geometry.phase(obs)
        hm = self.padded(obs).reshape(b, 1, self.size, self.size)
        index = self.index[phase].reshape(b, -1)  # (B, 3K)
        hit = []
        for above, r in ((0.0, self.margin_cells), (LOW_KNEE, self.tall_cells)):
            near = torch.nn.functional.max_pool2d((hm > above).float(), 2 * r + 1, stride=1, padding=r)
            hit.append(near.reshape(b, -1).gather(1, index).reshape(b, 3, -1) > 0.5)
        if self.leg_check:
            tall = torch.nn.functional.max_pool2d((hm > LOW_KNEE).float(), 3, stride=1, padding=1)
            line = self.leg_line[phase].reshape(b, -1)  # (B, 3K S)
            crossed = tall.reshape(b, -1).gather(1, line).reshape(b, 3, -1, len(LEG_SAMPLES)) > 0.5
            hit[1] = hit[1] | crossed.any(-1)
        stance = self.geometry.stance_feet(obs)  # (B, 3, 2)
        points = self.points[phase]  # (B, 3, K, 2)
        gap = (points[:, :, :, None, :] - stance[:, None, None, :, :]).square().sum(-1).min(-1).values
        crowded = gap < self.spacing**2
        ok = ~(hit[0] | hit[1] | crowded)
        ok_tall = ~(hit[1] | crowded)
        ok = torch.where(ok.any(-1, keepdim=True), ok, ok_tall)
        return torch.where(ok.any(-1, keepdim=True), ok, torch.ones_like(ok))

    def to_action(self, obs: torch.Tensor, footholds: torch.Tensor) -> torch.Tensor:
        """Actions ``(B, 6)`` of swing footholds ``(B, 3, 2)`` [m] (clipped to the action range)."""
        return self.geometry.to_action(obs, footholds)
