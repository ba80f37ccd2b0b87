"""The greedy baseline: straight toward the target with nominal footholds, blind to obstacles. Its
stepping rule (:func:`step_toward`) is also how the planners follow their paths."""

from __future__ import annotations

import numpy as np

from hexsandbox.core.obs import OBS_SLICES, footholds_to_action
from hexsandbox.core.robot import Robot, load_robot, swing_legs
from hexsandbox.world.gait import rotate2
from hexsandbox.world.step import WorldState


def step_toward(
    robot: Robot,
    goal: np.ndarray,
    phase: np.ndarray,
    max_advance: float = 0.25,
    max_turn: float = 0.15,
) -> np.ndarray:
    """The greedy stepping rule: actions ``(N, 6)`` that move the body straight toward ``goal``
    ``(N, 2)`` (BCS) by up to ``max_advance`` [m] per step while turning to face it by up to
    ``max_turn`` [rad] per step, with the swing feet at their nominal spots. A target to the side or
    behind shortens the stride (to 30 % straight behind, and by up to half while turning), so that
    the feet of one side do not land on each other while the body turns round.

    The swing footholds are the nominal stance seen from the intended end pose, moved half a step
    ahead; with the stance feet half a step behind, the body's fit lands on that end pose, which
    makes the gait converge to a steady stride within a couple of steps.
    """
    turn, move = _greedy_motion(goal, max_advance, max_turn)
    turn = turn[:, None]
    nominal = robot.reference_feet[swing_legs(phase), :2]  # (N, 3, 2)
    # In the end pose's frame: the nominal feet half a turn on, half a move ahead.
    local = rotate2(nominal, turn / 2) + 0.5 * rotate2(move, -turn[:, 0])[:, None]
    footholds = rotate2(local, turn) + move[:, None]
    return footholds_to_action(robot, footholds, phase)


def greedy_footholds(
    robot: Robot, goal: np.ndarray, swing: np.ndarray, max_advance: float = 0.25, max_turn: float = 0.15
) -> np.ndarray:
    """The footholds ``(N, 3, 2)`` (BCS) of the swing legs ``swing (N, 3)`` that
    :func:`step_toward`'s action puts them on, in closed form (the same to about 1e-15 m, with
    fewer operations, for a caller that needs only the footholds): its two turns and moves
    add up to the nominal feet turned by 1.5 ``turn`` and moved by 1.5 ``move``."""
    turn, move = _greedy_motion(goal, max_advance, max_turn)
    c, s = np.cos(1.5 * turn)[:, None], np.sin(1.5 * turn)[:, None]
    nominal = robot.reference_feet[swing, :2]  # (N, 3, 2)
    x, y = nominal[..., 0], nominal[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], -1) + 1.5 * move[:, None]


def _greedy_motion(goal: np.ndarray, max_advance: float, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """The greedy rule's turn ``(N,)`` [rad] and move ``(N, 2)`` (BCS) toward ``goal (N, 2)``."""
    dist = np.linalg.norm(goal, axis=-1)
    heading = np.arctan2(goal[:, 1], goal[:, 0])
    turn = np.clip(heading, -max_turn, max_turn)
    slow = np.maximum(0.3, np.cos(heading)) * (1 - 0.5 * np.abs(turn) / max_turn)
    advance = np.minimum(max_advance, dist) * slow
    return turn, goal / np.maximum(dist, 1e-9)[:, None] * advance[:, None]


class Greedy:
    """Straight toward the target with nominal footholds; blind to obstacles."""

    name = "greedy"

    def __init__(self, robot: Robot | None = None, max_advance: float = 0.25, max_turn: float = 0.15) -> None:
        self.robot = robot or load_robot()
        self.max_advance = max_advance
        self.max_turn = max_turn

    def act(self, obs: np.ndarray, state: WorldState | None = None) -> np.ndarray:
        obs = np.atleast_2d(obs)
        goal = obs[:, OBS_SLICES["goal"]].astype(np.float64)
        phase = obs[:, OBS_SLICES["phase"]][:, 0].round().astype(int)
        return step_toward(self.robot, goal, phase, self.max_advance, self.max_turn)
