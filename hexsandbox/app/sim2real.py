"""The sandbox's sim-to-real choices (issue 35): randomized physics as a world of its own, the noisy
perception, and what the robot believes beside what is there.

The world menu offers ``WORLD_CHOICES``: the env's worlds and ``physics-randomized``, the physics world
whose masses, friction, servo gains, force limit, latency and contact softness are drawn per episode
(``hexsandbox.physics.randomize``). The perception menu offers the env's ``PERCEPTIONS``: ``exact``
or ``noisy`` (``hexsandbox.world.perception``). :func:`belief_of` reads, after a step, what only the
noisy perception has -- the exact map round the true pose, the cells the camera did not see, the pose
estimate's drift -- and is None, costing nothing, with the exact one.

Headless: neither viser nor FastAPI.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexsandbox.env.nav import WORLDS, NavCore
from hexsandbox.world.heightmap import height_map
from hexsandbox.world.perception import PerceptionConfig, known_cells

RANDOMIZED = "physics-randomized"  # the world menu's name of the physics world with drawn physics
WORLD_CHOICES = (*WORLDS, RANDOMIZED)  # what the world menu and PUT /api/world offer


def env_world(choice: str) -> tuple[str, bool]:
    """The env's ``world`` and ``randomize`` options of a world choice (``WORLD_CHOICES``)."""
    if choice not in WORLD_CHOICES:
        raise ValueError(f"world must be one of {WORLD_CHOICES}, got {choice!r}")
    return ("physics", True) if choice == RANDOMIZED else (choice, False)


def world_choice(core: NavCore) -> str:
    """The world choice ``core`` plays: its world kind, or ``physics-randomized``."""
    return RANDOMIZED if core.randomize is not None else core.world_kind


def perception_choice(core: NavCore) -> str:
    """``"noisy"`` when ``core`` observes through a :class:`PerceptionConfig`, else ``"exact"``."""
    return "exact" if core.perception is None else "noisy"


def physics_draw(core: NavCore) -> dict[str, Any] | None:
    """The current episode's drawn physics of world 0 (``PhysicsDraw.as_dict``), None unless randomized."""
    draw = core.draws[0]
    return None if draw is None else draw.as_dict()


@dataclass(frozen=True)
class Belief:
    """What the robot believes beside what is there, at the observation after one step (noisy
    perception). The observation's height map is the belief; this is what it is compared with."""

    true_height_map: np.ndarray  # (1744,) the exact height map round the true pose, obs order [m]
    unknown: np.ndarray  # (1744,) bool: the cells the camera did not see (they read unknown_height)
    pose_error: np.ndarray  # (3,) the pose estimate minus the true pose: x, y [m], yaw [rad]
    steps_since_correction: int  # HLC steps the error has accumulated over
    correction_steps: int  # a correction (the error back to zero) every this many HLC steps

    def as_dict(self) -> dict[str, Any]:
        """The noise state, JSON-ready (``GET /api/state``'s ``perception_noise``)."""
        x, y, yaw = (float(v) for v in self.pose_error)
        return {
            "pose_error": [x, y, yaw],
            "drift_m": math.hypot(x, y),
            "yaw_error_deg": math.degrees(yaw),
            "steps_since_correction": self.steps_since_correction,
            "correction_steps": self.correction_steps,
            "unknown_cells": int(self.unknown.sum()),
            "cells": int(self.unknown.size),
        }


def belief_of(core: NavCore) -> Belief | None:
    """World 0's :class:`Belief` as ``core.observe()`` last saw it; None with exact perception (the
    observation is the truth, and nothing more is computed)."""
    cfg: PerceptionConfig | None = core.perception
    if cfg is None:
        return None
    s = core.state.take(np.array([0]))
    xy = s.position[:, :2]
    yaw = np.arctan2(s.rotation[:, 1, 0], s.rotation[:, 0, 0])
    err = core.pose_error[:1]
    est_xy, est_yaw = xy + err[:, :2], yaw + err[:, 2]
    estimated = height_map(s.obstacles, est_xy, est_yaw)  # what the camera looked at
    known = known_cells(cfg, estimated, est_xy, est_yaw, core.memory, np.array([0]))  # seen now or before
    return Belief(
        true_height_map=height_map(s.obstacles, xy, yaw)[0],
        unknown=~known[0],
        pose_error=err[0].copy(),
        steps_since_correction=int(core.steps[0] % cfg.correction_steps),
        correction_steps=cfg.correction_steps,
    )


def noisy_config() -> dict[str, Any]:
    """The noisy perception's parameters (the defaults), JSON-ready (``GET /api/perception``)."""
    return dataclasses.asdict(PerceptionConfig())
