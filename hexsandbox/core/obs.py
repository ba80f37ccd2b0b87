"""The HLC's observation and action, laid out once (SPEC §4, paper §IV-A/B).

The observation is ``o_H`` (height map, feet, phase: 1757 values) followed by the goal ``g_H``
(2 values): 1759 float32 values in all. Every consumer (the env, the networks, the replay buffer,
the app) slices it with :data:`OBS_SLICES`, never with literal offsets.

The action is six values in [-1, 1]: the three swing footholds (x, y) in BCS, in the order of the
swinging tripod group (``hexsandbox.core.robot.GROUP_A`` or ``GROUP_B``), as offsets from the nominal
(reference-stance) footholds scaled by :data:`ACTION_SCALE`. In a steady tripod gait the swing foot
lands 1.5 body advances ahead of its nominal spot, so 0.40 m allows an advance of 0.27 m per step
(SPEC asks for at least 0.2 m).
"""

from __future__ import annotations

import numpy as np

from hexsandbox.core.robot import Robot, swing_legs

# The height map's two grids (Fig. 3; filled by ``hexsandbox.world.heightmap``, which documents
# the cell layout).
FINE_CELLS = 40  # cells per side of the internal grid
FINE_RES = 0.05  # internal cell size [m]
COARSE_CELLS = 12  # cells per side of the external grid
COARSE_RES = 0.4  # external cell size [m]
FINE_SIZE = FINE_CELLS * FINE_CELLS  # 1600 values
COARSE_SIZE = COARSE_CELLS * COARSE_CELLS  # 144 values
HEIGHT_MAP_SIZE = FINE_SIZE + COARSE_SIZE  # 1744 values

OBS_SLICES: dict[str, slice] = {
    "height_map": slice(0, HEIGHT_MAP_SIZE),  # obstacle heights, fine 40x40 then coarse 12x12 [m]
    "feet": slice(HEIGHT_MAP_SIZE, HEIGHT_MAP_SIZE + 12),  # six feet (x, y) in BCS, leg order [m]
    "phase": slice(HEIGHT_MAP_SIZE + 12, HEIGHT_MAP_SIZE + 13),  # 0: group A swings next, 1: group B
    "goal": slice(HEIGHT_MAP_SIZE + 13, HEIGHT_MAP_SIZE + 15),  # current target (x, y) in BCS [m]
}
OBS_SIZE = HEIGHT_MAP_SIZE + 15
ACT_SIZE = 6
ACTION_SCALE = np.array([0.40, 0.25])  # foothold offset at |a| = 1, (x, y) in BCS [m]


def build_obs(
    height_map: np.ndarray, feet_body: np.ndarray, phase: np.ndarray, goal_body: np.ndarray
) -> np.ndarray:
    """Observation ``(N, 1759)`` float32 from the height map ``(N, 1744)``, feet ``(N, 6, 3)`` in BCS,
    phase ``(N,)`` and the target ``(N, 2)`` in BCS."""
    n = len(phase)
    obs = np.empty((n, OBS_SIZE), dtype=np.float32)
    obs[:, OBS_SLICES["height_map"]] = height_map
    obs[:, OBS_SLICES["feet"]] = feet_body[:, :, :2].reshape(n, 12)
    obs[:, OBS_SLICES["phase"]] = phase[:, None]
    obs[:, OBS_SLICES["goal"]] = goal_body
    return obs


def action_to_footholds(robot: Robot, action: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Swing footholds ``(N, 3, 2)`` in BCS from actions ``(N, 6)`` (clipped to [-1, 1])."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0).reshape(-1, 3, 2)
    nominal = robot.reference_feet[swing_legs(phase), :2]
    return nominal + a * ACTION_SCALE


def footholds_to_action(robot: Robot, footholds: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Inverse of :func:`action_to_footholds`: actions ``(N, 6)``, clipped to [-1, 1]."""
    nominal = robot.reference_feet[swing_legs(phase), :2]
    a = (np.asarray(footholds) - nominal) / ACTION_SCALE
    return np.clip(a, -1.0, 1.0).reshape(-1, 6)


# Left-right mirror symmetry. The robot is symmetric about its x-z plane (the reference stance and
# hips of ``pp-hexapod.json``), so the world mirrored in the body's x axis is a world too: each leg
# becomes its mirror leg, tripod group A becomes group B in the same order (left_front, right_middle,
# left_rear -> right_front, left_middle, right_rear), and every y flips sign.
MIRROR_LEGS = (3, 4, 5, 0, 1, 2)  # leg order of hexsandbox.core.robot.LEG_NAMES -> the mirror leg


def mirror_layout() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The mirror image of observations and actions as index maps: ``obs[..., perm] * sign + shift``
    (each ``(OBS_SIZE,)``) is the observation of the mirrored world, ``action * act_sign``
    (``(ACT_SIZE,)``) the mirrored action. The height map's cells ``[i, j]`` swap with ``[i, -1 - j]``,
    each foot with its mirror leg's (y negated), the phase ``p`` becomes ``1 - p``, the goal's and
    the footholds' y are negated."""
    perm = np.arange(OBS_SIZE)
    sign = np.ones(OBS_SIZE, dtype=np.float32)
    shift = np.zeros(OBS_SIZE, dtype=np.float32)
    fine = np.arange(FINE_SIZE).reshape(FINE_CELLS, FINE_CELLS)[:, ::-1].ravel()
    coarse = FINE_SIZE + np.arange(COARSE_CELLS**2).reshape(COARSE_CELLS, COARSE_CELLS)[:, ::-1].ravel()
    perm[OBS_SLICES["height_map"]] = np.concatenate([fine, coarse])
    feet = OBS_SLICES["feet"].start + 2 * np.repeat(MIRROR_LEGS, 2) + np.tile([0, 1], 6)
    perm[OBS_SLICES["feet"]] = feet
    sign[OBS_SLICES["feet"].start + 1 : OBS_SLICES["feet"].stop : 2] = -1.0
    sign[OBS_SLICES["phase"]], shift[OBS_SLICES["phase"]] = -1.0, 1.0
    sign[OBS_SLICES["goal"].start + 1] = -1.0
    act_sign = np.tile(np.array([1.0, -1.0], dtype=np.float32), ACT_SIZE // 2)
    return perm, sign, shift, act_sign
