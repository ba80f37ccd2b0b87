"""The leg controllers that fill the world's slot (``hexsandbox.world.track.LegController``):
exact IK here, the learned LLC in ``hexsandbox.controllers.llc``."""

from __future__ import annotations

import numpy as np

from hexsandbox.core.robot import LegIK, Robot, fk_leg, ik_leg
from hexsandbox.world.track import LegController, Trace


class ExactIK:
    """The kinematic reference: the closed-form IK of the waypoint, reached in one tick.

    Its :meth:`track` gives what the generic closed loop gives with this controller (one tick per
    waypoint, the feet exactly on reachable waypoints), computed for all waypoints at once.
    """

    name = "exact"

    def __init__(self, robot: Robot, tolerance: float = 1e-6, max_ticks: int = 1) -> None:
        self.robot = robot
        self.tolerance = tolerance
        self.max_ticks = max_ticks

    def tick(self, lengths: np.ndarray, feet: np.ndarray, targets: np.ndarray) -> np.ndarray:
        return ik_leg(self.robot, targets).lengths

    def track(
        self, robot: Robot, lengths: np.ndarray, feet: np.ndarray, waypoints: np.ndarray,
        waypoint_ik: LegIK | None = None,
    ) -> Trace:  # fmt: skip
        r = self.robot
        sol = ik_leg(r, waypoints) if waypoint_ik is None else waypoint_ik
        exact = sol.lengths
        new = np.clip(exact, r.home, r.home + r.stroke)
        # Where the stroke did not clip, the feet are exactly on the waypoints (FK inverts the IK).
        reached = waypoints.copy()
        clipped = np.any(new != exact, axis=-1)
        if clipped.any():
            reached[clipped] = fk_leg(r, new[clipped], waypoints[clipped])[0]
        k = len(waypoints)
        error = np.linalg.norm(waypoints - reached, axis=-1)
        moved = np.ones(waypoints.shape[:2], dtype=bool)
        return Trace(new, reached, np.arange(k), error, moved, None if clipped.any() else sol)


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
