"""The world's leg-controller slot.

Each tick the world asks the controller how to change the actuators of every active leg, given the
actuator lengths, the foot position and the foot's waypoint, all in the leg's own frame (every leg
is the same mechanism in its frame, so one controller serves all six). The world applies the new
lengths within the stroke, runs forward kinematics and repeats until the foot is within
``tolerance`` of its waypoint or ``max_ticks`` ticks have passed (SPEC §5).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from hexsandbox.robot import Robot, ik_leg


class LegController(Protocol):
    """One closed-loop tick for M legs at once."""

    name: str
    tolerance: float  # stop when the foot is this close to its waypoint [m]
    max_ticks: int  # tick budget per waypoint

    def tick(self, lengths: np.ndarray, feet: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """New actuator lengths ``(M, 3)`` from lengths ``(M, 3)``, feet and waypoints ``(M, 3)``
        (leg frame, m). The world clips the result to the stroke."""
        ...


class ExactIK:
    """The kinematic reference: the closed-form IK of the waypoint, reached in one tick."""

    name = "exact"

    def __init__(self, robot: Robot, tolerance: float = 1e-6, max_ticks: int = 1) -> None:
        self.robot = robot
        self.tolerance = tolerance
        self.max_ticks = max_ticks

    def tick(self, lengths: np.ndarray, feet: np.ndarray, targets: np.ndarray) -> np.ndarray:
        return ik_leg(self.robot, targets).lengths


LEG_CONTROLLERS = ("learned", "exact")


def make_leg_controller(name: str | LegController, robot: Robot) -> LegController:
    """``"exact"``, ``"learned"`` (the shipped ``policies/llc.pt``), a path to LLC weights, or a
    controller object (returned as is)."""
    if not isinstance(name, str):
        return name
    if name == "exact":
        return ExactIK(robot)
    from hexsandbox.controllers.llc import load_llc  # torch is imported only when needed

    return load_llc(None if name == "learned" else name, robot)
