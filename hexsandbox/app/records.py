"""What the world loop hands on: the counters of a step, a step as it is played back, and the
immutable snapshot of one frame that the scene and the API read.

Kept apart from the threads (``loop.py``) so that the readers of a snapshot -- the scene's parts,
the API -- depend on these plain records only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hexsandbox.app.sim2real import Belief
from hexsandbox.core.maps import Cylinder, Map, Target, Wall
from hexsandbox.world.step import CLASH_EVENTS

MapItem = Cylinder | Wall | Target


@dataclass(frozen=True)
class Counters:
    """Episode and session counters as of the end of one step."""

    step: int = 0  # HLC steps since the server started
    episode: int = 0  # episodes started (after clashes, truncations, resets, map loads)
    episode_steps: int = 0  # steps in this episode
    targets_reached: int = 0  # targets reached in this episode
    targets_total: int = 0  # targets reached since the server started
    clashes: dict[str, int] = field(default_factory=lambda: {e: 0 for e in CLASH_EVENTS})  # by event
    last_event: str | None = None  # the last "target", clash event or "error"
    last_detail: str = ""  # the world's sentence about it, naming obstacles by their ids
    last_event_step: int = 0  # the step it happened at
    restart: str = "server start"  # why this episode began: "out of steps (200)", a clash event, "reset", ...
    restart_step: int = 0  # the step it began after
    llc_error: float = 0.0  # the LLC's mean foot error in this step [m]
    foot_slip: float = 0.0  # largest stance-fit residual in this step [m]
    step_latency_ms: float = 0.0  # wall time of this step's policy + env call [ms]
    physics_slip: float | None = None  # physics world: the largest stance-foot slip in this step [m]
    physics_tracking: float | None = None  # physics world: mean distance foot to target at waypoints [m]


@dataclass(frozen=True)
class StepRecord:
    """One step as the frame thread shows it: keyframes from the pose before the step to its end."""

    body_pose: np.ndarray  # (K, 6) x, y, z [m], roll, pitch, yaw [rad]; K = ticks + 1
    feet_body: np.ndarray  # (K, 6, 3) feet in BCS [m]
    swing: tuple[int, ...]  # legs swinging in this step (empty for a rest pose)
    duration_s: float  # on-screen time at speed 1 [s]
    hold_s: float  # pause on the last keyframe before the next record [s]
    counters: Counters
    target: np.ndarray  # (2,) world xy of the target after this step [m]
    height_map: np.ndarray  # (1744,) the observation's height map after this step [m]
    obs_pose: np.ndarray  # (6,) body pose the height map was taken at
    footholds: np.ndarray  # (3, 3) x, y [m], leg index of the feet this step put down; (0, 3) if none
    reset: bool  # a new episode starts here: the trail starts over
    end: tuple[np.ndarray, np.ndarray, np.ndarray]  # (1, 3), (1, 3, 3), (1, 6, 3) robot after the step
    belief: Belief | None = None  # noisy perception: the truth beside the height map, the drift
    physics_draw: dict[str, Any] | None = None  # randomized physics: the episode's draw (PhysicsDraw.as_dict)


@dataclass(frozen=True)
class Snapshot:
    """The world at one frame. Arrays are never modified after publishing."""

    frame: int  # frames published so far
    time: float  # monotonic time of the frame [s]
    map: Map  # the map being played
    objects: tuple[tuple[int, MapItem], ...]  # (id, obstacle or target) in map order
    map_version: int  # increases with every accepted edit or map load
    map_loads: int  # whole maps loaded since the start (a page tells its user)
    body_pose: np.ndarray  # (6,) x, y, z [m], roll, pitch, yaw [rad] on screen
    feet_body: np.ndarray  # (6, 3) feet in BCS on screen [m]
    swing: tuple[int, ...]  # legs swinging on screen
    target: np.ndarray  # (2,) world xy of the current target [m]
    height_map: np.ndarray  # (1744,) the policy's height-map observation [m]
    height_map_pose: np.ndarray  # (6,) body pose it was taken at
    trail: np.ndarray  # (K, 3) body position at the end of each step of this episode [m]
    contacts: np.ndarray  # (C, 3) footholds: x, y [m] and leg index
    trail_version: int  # increases when trail or contacts change
    counters: Counters  # of the step on screen
    playing: bool
    speed: float
    policy: str  # menu name of the policy in control
    world: str = "kinematic"  # the world being played: one of hexsandbox.app.sim2real.WORLD_CHOICES
    perception: str = "exact"  # the robot's perception: "exact" or "noisy"
    belief: Belief | None = None  # noisy perception, of the height map shown: the truth and the drift
    physics_draw: dict[str, Any] | None = None  # randomized physics: the episode's draw on screen


def interpolate(rec: StepRecord, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Body pose ``(6,)`` and feet ``(6, 3)`` at time ``t`` into the record, between keyframes."""
    k = len(rec.body_pose)
    if k == 1 or rec.duration_s <= 0.0:
        return rec.body_pose[-1], rec.feet_body[-1]
    u = min(1.0, max(0.0, t / rec.duration_s)) * (k - 1)
    i = min(k - 2, math.floor(u))
    w = u - i
    a, b = rec.body_pose[i], rec.body_pose[i + 1]
    delta = b - a
    delta[3:] = (delta[3:] + math.pi) % (2 * math.pi) - math.pi  # angles the short way round
    return a + w * delta, (1 - w) * rec.feet_body[i] + w * rec.feet_body[i + 1]
