"""When each foot reaches each waypoint: the time law that turns the gait plan into motion.

The kinematic world has no time; the physics world gives one HLC step ``K * seconds_per_waypoint``
of simulated time, in three parts:

- **double support** (the first and last ``double_support_fraction`` of the moving time): all six
  feet are down while the body speeds up from rest or slows to rest, so its inertia loads a
  six-foot polygon, not a tripod;
- **swing** (between them): the swing feet go up, across and down, each part from rest to rest on a
  minimum-jerk time law (a foot that turned a corner at speed would jerk its leg), while the body
  cruises at constant speed;
- **settle** (the last ``settle_fraction`` of the step): every target holds still.

The body's speed ramps up and down smoothly (smoothstep), so nothing jerks. Both laws are given as
"how far along the K waypoints" (``x`` in [0, K]) at each controller tick, so a foot heads for
waypoint ``floor(x)`` (0-based) from the one before it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexsandbox.core.robot import Robot, body_to_leg
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.world.gait import GaitConfig, matrix_to_rpy, rpy_to_matrix
from hexsandbox.world.step import StepPlan, WorldState

SWING_SHARES = (0.25, 0.5, 0.25)  # shares of the swing time going up, across and down


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10 - 15 * u + 6 * u * u)


def progress(cfg: PhysicsConfig, gait: GaitConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(stance, swing)``, each ``(T,)``: how far along the gait's K waypoints the stance and the
    swing feet's targets are at the end of each of the step's T controller ticks."""
    k = gait.waypoints
    t_total = k * cfg.ticks_per_waypoint
    t = np.arange(1, t_total + 1)
    t_move = t_total * (1 - cfg.settle_fraction)
    ramp = t_move * cfg.double_support_fraction
    # Body speed: smooth ramps over the double-support parts, constant between; its integral, scaled.
    speed = _smoothstep(np.minimum(t, t_move - t + 1) / ramp) * (t <= t_move)
    stance = k * np.cumsum(speed) / speed.sum()
    # The swing: up, across, down, each from rest to rest (the foot stops at the rectangle's corners),
    # in SWING_SHARES of the swing time.
    u = np.clip((t - ramp) / (t_move - 2 * ramp), 0.0, 1.0)
    counts = (gait.lift_waypoints, gait.across_waypoints, gait.down_waypoints)
    edges = np.cumsum((0.0, *SWING_SHARES))
    swing = np.zeros(t_total)
    for i, count in enumerate(counts):
        within = (u - edges[i]) / SWING_SHARES[i]
        swing += count * _min_jerk(within)
    return stance, swing


@dataclass(frozen=True)
class Schedule:
    """Every foot's target at every controller tick of one step in N worlds, worked out before the
    step (the targets follow the plan, not the simulation; the closed loop is the controller's)."""

    targets: np.ndarray  # (T, N, 6, 3) each foot's target at the end of each tick, its leg frame [m]
    unsafe_tick: np.ndarray  # (N,) the first tick heading for a waypoint outside the workspace, or T
    unsafe_waypoint: np.ndarray  # (N,) that waypoint (-1 if none)
    record_tick: np.ndarray  # (N, K, 6) the tick at which each foot's target passes each waypoint
    lifted: np.ndarray  # (T,) bool: the ticks in which the swing feet are off the ground (lift to landing)


def schedule(
    robot: Robot, state: WorldState, plan: StepPlan, cfg: PhysicsConfig, gait: GaitConfig
) -> Schedule:
    """The targets of the step ``plan`` from ``state`` (module docstring): each foot's world path and
    the body's planned path (``gait.body_path``'s, from the body's pose now to the target pose), each
    on its own time law, and the foot's target in BCS from the two."""
    n, k = state.n, gait.waypoints
    stance_x, swing_x = progress(cfg, gait)
    t_total = len(stance_x)
    is_swing = np.zeros((n, 6), dtype=bool)
    is_swing[np.arange(n)[:, None], plan.swing] = True
    x = np.where(is_swing, swing_x[:, None, None], stance_x[:, None, None])  # (T, N, 6)
    seg = np.minimum(x.astype(np.int64), k - 1)  # each target heads for waypoint seg
    # The feet's path points: where they stand, then the K waypoints, (K + 1, N, 6, 3).
    points = np.concatenate([state.feet_world[None], plan.world_waypoints.transpose(1, 0, 2, 3)])
    w, legs = np.arange(n)[None, :, None], np.arange(6)[None, None]
    a, b = points[seg, w, legs], points[seg + 1, w, legs]
    foot_world = a + (x - seg)[..., None] * (b - a)  # (T, N, 6, 3)
    rpy0 = matrix_to_rpy(state.rotation)
    d_rpy = np.stack([-rpy0[:, 0], -rpy0[:, 1], plan.target_yaw - rpy0[:, 2]], -1)
    d_rpy[:, 2] = (d_rpy[:, 2] + np.pi) % (2 * np.pi) - np.pi
    s = stance_x[:, None, None] / k
    body_rot = rpy_to_matrix(rpy0 + s * d_rpy)  # (T, N, 3, 3)
    body_pos = state.position + s * (plan.target_position - state.position)  # (T, N, 3)
    targets = body_to_leg(robot, np.matmul(foot_world - body_pos[:, :, None], body_rot))  # R^T (p - t)
    heads = seg.max(-1)  # (T, N)
    bad = ~plan.reachable[np.arange(n)[None], heads]
    unsafe_tick = np.where(bad.any(0), bad.argmax(0), t_total)
    unsafe_waypoint = np.where(bad.any(0), heads[np.minimum(unsafe_tick, t_total - 1), np.arange(n)], -1)
    # Waypoint j is passed at the first tick whose target is at or beyond it; the last one is
    # recorded when the step has settled.
    record = np.empty((2, k), dtype=np.int64)
    for row, law in enumerate((stance_x, swing_x)):
        record[row] = np.searchsorted(law + 1e-9, np.arange(1, k + 1))
    record[:, -1] = t_total - 1
    record_tick = np.where(is_swing[:, None, :], record[1][None, :, None], record[0][None, :, None])
    landed = np.concatenate([[0.0], swing_x[:-1]]) >= k - 1e-9  # down by the tick's start
    lifted = (swing_x > 1e-9) & ~landed
    return Schedule(targets, unsafe_tick, unsafe_waypoint, np.minimum(record_tick, t_total - 1), lifted)
