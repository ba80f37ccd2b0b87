"""The shield: what the world itself would refuse of a tripod step, or end an episode for,
predicted from the observation alone, and nothing else.

A stance network (``hexsandbox.controllers.stance_net``) proposes stances; the shield refuses those
the world would not let stand, one rule and one margin each (:class:`ShieldConfig`, which the
policy file carries):

- a foot on or against an obstacle: no cell holding an obstacle within ``margin_cells`` cells of a
  foothold's cell, no cell of a tall one within ``tall_cells`` (``FootholdCells``' mask);
- feet too close: a foothold at least ``spacing`` from every standing foot, and all six feet at
  least ``plan.foot_distance`` apart after the step;
- a stance outside the world's stability margin: the body target at least ``plan.stability``
  inside both support triangles;
- legs crossing: no neighbouring legs' hip-to-foot lines crossing in the body's end pose;
- a leg outside its workspace: every actuator and joint ``plan.workspace`` inside its limits at
  every waypoint of the step;
- a leg or the body meeting a tall obstacle the height map shows: no part of the robot within
  ``plan.near_distance`` of a tall cell it comes nearer to (the actuators' lower ends:
  ``plan.knee_near`` of the low obstacles at least ``plan.knee_obstacle`` tall), at any waypoint
  (``hexsandbox.controllers.stance_checks.robot_contacts``).

The shield never reads the target and adds nothing to any score: it only says yes or no. Where it
refuses every stance offered, the robot steps in place.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hexsandbox.controllers.footholds import FootholdCells
from hexsandbox.controllers.stance_checks import (
    Margins,
    apart_and_uncrossed,
    depths,
    dilate_cells,
    end_poses,
    robot_contacts,
)
from hexsandbox.core.obs import OBS_SLICES
from hexsandbox.core.robot import Robot, load_robot
from hexsandbox.world.step import WorldConfig


@dataclasses.dataclass(frozen=True)
class ShieldConfig:
    """The shield's margins, one per rule (see the module docstring)."""

    margin_cells: int = 1
    """cells: no obstacle cell this near a foothold's cell (1: the foot's disc 0.05 m + a cell clear)"""
    tall_cells: int = 3
    """cells: no tall obstacle's cell this near a foothold's cell"""
    spacing: float = 0.18
    """[m] a foothold's least distance to each standing foot"""
    plan: Margins = dataclasses.field(default_factory=Margins)
    """the stance and robot checks' margins (``stance_checks.Margins``)"""

    def __post_init__(self) -> None:
        if not 0 <= self.margin_cells <= self.tall_cells:
            raise ValueError(f"ShieldConfig: need 0 <= margin_cells <= tall_cells, got {self}")
        if self.spacing < 0:
            raise ValueError(f"ShieldConfig.spacing must be >= 0, got {self.spacing}")

    def to_dict(self) -> dict[str, Any]:
        return {"margin_cells": self.margin_cells, "tall_cells": self.tall_cells, "spacing": self.spacing,
                "plan": self.plan.to_dict()}  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ShieldConfig:
        """A policy file's shield; ``ValueError`` names what is wrong."""
        keys = {"margin_cells", "tall_cells", "spacing", "plan"}
        if not isinstance(data, dict) or set(data) != keys:
            raise ValueError(f"shield must name exactly {sorted(keys)}, got {data!r}")
        if not all(
            isinstance(data[k], int) and not isinstance(data[k], bool) for k in ("margin_cells", "tall_cells")
        ):
            raise ValueError(f"shield margin_cells and tall_cells must be ints, got {data!r}")
        if not isinstance(data["spacing"], (int, float)) or isinstance(data["spacing"], bool):
            raise ValueError(f"shield spacing must be a number, got {data['spacing']!r}")
        return cls(
            data["margin_cells"], data["tall_cells"], float(data["spacing"]), Margins.from_dict(data["plan"])
        )


class Shield:
    """The shield's checks on numpy arrays, batched over observations ``o (B, 1759)``."""

    def __init__(self, config: ShieldConfig | None = None, robot: Robot | None = None) -> None:
        self.config = config or ShieldConfig()
        self.robot, self.world = robot or load_robot(), WorldConfig()
        c = self.config
        self.cells = FootholdCells(c.margin_cells, c.tall_cells, c.spacing, robot=self.robot)

    def footholds(self, o: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """``(B, 3, K)`` bool: the candidate footholds of each swing leg the shield allows: clear
        of every obstacle by the cell margins and apart from the standing feet (no fallback: a leg
        with none may only step in place)."""
        allowed, clear = self.cells.mask_numpy(o, phase)
        return allowed & clear[..., None]

    def in_place(
        self, o: np.ndarray, phase: np.ndarray, allowed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each swing leg's step in place ``(B, 3, 2)`` [m] and whether the footholds the shield
        ``allowed`` allow it ``(B, 3)`` (``FootholdCells.in_place``)."""
        cells, b = self.cells, len(o)
        feet = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2)
        return cells.in_place(feet[np.arange(b)[:, None], cells.swing[phase]], phase, allowed)

    def _after(
        self, o: np.ndarray, phase: np.ndarray, new: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The feet now ``(B, 6, 2)`` float64, the swing legs ``(B, 3)``, the feet that stand
        ``(B, 3, 2)`` and the body target of each combination ``new (B, C, 3, 2)``: the centroid of
        the six feet after the step ``(B, C, 2)``."""
        b = len(o)
        feet = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2).astype(np.float64)
        swing = self.cells.swing[phase]
        standing = np.ones((b, 6), dtype=bool)
        standing[np.arange(b)[:, None], swing] = False
        stance = feet[standing].reshape(b, 3, 2)
        return feet, swing, stance, (stance.sum(1)[:, None] + new.sum(2)) / 6.0

    def stances(
        self, o: np.ndarray, phase: np.ndarray, new: np.ndarray, offered: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The combinations ``new (B, C, 3, 2)`` (the swing legs' footholds) that are ``offered (B,
        C)``, and the shield's stance rules on them: stability (the body target's depth in both
        support triangles), the feet apart, no legs crossing (``stance_checks``, as
        ``passing_stances`` checks them). Returns the depth ``(B, C)`` (``-inf`` where not offered),
        the offered combinations' flat indices ``w, k (P,)``, their body's end pose ``t1 (P, 2)``,
        ``yaw1 (P,)`` -- worked out on every one of them, refused ones too, since the stance
        network's features read them -- and which of them pass ``(P,)``."""
        feet, swing, stance, centre = self._after(o, phase, new)
        w, k = np.nonzero(offered)
        margin = np.full(offered.shape, -np.inf)
        margin[w, k] = depths(stance, new, centre, w, k)
        after, t1, yaw1 = end_poses(feet, swing, new, w, k, self.robot)
        m = self.config.plan
        passing = margin[w, k] >= m.stability
        passing &= apart_and_uncrossed(stance, new, w, k, after, t1, yaw1, self.robot, m.foot_distance)
        return margin, w, k, t1, yaw1, passing

    def obstacle_heights(self, o: np.ndarray) -> np.ndarray:
        """``(B, S, S)``: the padded fine maps' heights of the obstacles the robot check counts (the
        tall ones, and the low ones from ``plan.knee_obstacle``), 0 elsewhere."""
        cells = self.cells
        guarded = cells.guarded(o).reshape(len(o), cells.size, cells.size)
        return np.where(guarded > self.config.plan.knee_obstacle, guarded, 0.0)

    def robot_clear(
        self, o: np.ndarray, phase: np.ndarray, rows: np.ndarray, new: np.ndarray,
        fit: tuple[np.ndarray, np.ndarray], heights: np.ndarray | None = None,
    ) -> np.ndarray:  # fmt: skip
        """``(P,)`` bool: whether the steps ``new (P, 3, 2)`` of observations ``rows (P,)`` keep the
        robot clear of the obstacles and every leg in its workspace (``robot_contacts`` is 0),
        given their end poses ``fit``; ``heights``: :meth:`obstacle_heights` of ``o``, if at hand."""
        if len(rows) == 0:
            return np.zeros(0, dtype=bool)
        heights = self.obstacle_heights(o) if heights is None else heights
        b = len(o)
        feet = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2).astype(np.float64)
        h = heights[rows]
        dilated = dilate_cells(h) if h.any() else h
        count = robot_contacts(feet[rows], self.cells.swing[phase[rows]], new, h, self.robot, self.world,
                               dilated, fit, self.config.plan)  # fmt: skip
        return count == 0
