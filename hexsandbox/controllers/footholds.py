"""What an observation says about swing footholds: where an action puts them, which feet stand
during the step, and how far each foothold is from the obstacles its fine height map shows.

Shared by the foothold correction (``hexsandbox.controllers.safety``) and the learner's foothold
term (``hexsandbox.learning.ddpg.FootholdTerm``). Torch tensors, batched over observations ``(B, 1759)``.
"""

from __future__ import annotations

import numpy as np
import torch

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
