"""The world's leg-controller slot.

Each tick the world asks the controller how to change the actuators of every active leg, given the
actuator lengths, the foot position and the foot's waypoint, all in the leg's own frame (every leg
is the same mechanism in its frame, so one controller serves all six). The world applies the new
lengths within the stroke, runs forward kinematics and repeats until the foot is within
``tolerance`` of its waypoint or ``max_ticks`` ticks have passed (SPEC §5).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hexsandbox.robot import LegIK, Robot, fk_jacobian, fk_leg, ik_leg


class LegController(Protocol):
    """One closed-loop tick for M legs at once."""

    name: str
    tolerance: float  # stop when the foot is this close to its waypoint [m]
    max_ticks: int  # tick budget per waypoint

    def tick(self, lengths: np.ndarray, feet: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """New actuator lengths ``(M, 3)`` from lengths ``(M, 3)``, feet and waypoints ``(M, 3)``
        (leg frame, m). The world clips the result to the stroke."""
        ...


@dataclass(frozen=True)
class Trace:
    """Every tick of a closed-loop run over a list of waypoints, for M legs."""

    lengths: np.ndarray  # (T, M, 3) actuator lengths after each tick [m]
    feet: np.ndarray  # (T, M, 3) feet after each tick, leg frame [m]
    waypoint: np.ndarray  # (T,) int: the waypoint each tick worked toward
    error: np.ndarray  # (K, M) distance from each waypoint when the loop left it [m]
    moved: np.ndarray  # (T, M) bool: the legs that got new lengths in each tick
    ik: LegIK | None = None  # (T, M) the IK of the feet after each tick, when the controller has it


def track(
    controller: LegController, robot: Robot, lengths: np.ndarray, feet: np.ndarray, waypoints: np.ndarray,
    waypoint_ik: LegIK | None = None,
) -> Trace:  # fmt: skip
    """The closed loop (SPEC §5) through waypoints ``(K, M, 3)`` from lengths and feet ``(M, 3)``
    (leg frame): per tick, the legs farther than the tolerance from their waypoint get new lengths
    from the controller, clipped to the stroke; forward kinematics gives the feet; a waypoint is
    left when every foot is within tolerance or after ``max_ticks`` ticks. Ticks are shared by all
    legs: a leg that has arrived waits. ``waypoint_ik``: the waypoints' IK, when the caller has it.

    FK is Newton's method from the waypoint, whose IK and FK Jacobian are worked out once for all
    waypoints: its first step is a product with that Jacobian, and FK goes on from there."""
    lengths = np.array(lengths, dtype=np.float64)
    feet = np.array(feet, dtype=np.float64)
    wp_ik = ik_leg(robot, waypoints) if waypoint_ik is None else waypoint_ik
    wp_jac = fk_jacobian(wp_ik, waypoints)  # (K, M, 3, 3) d foot / d lengths at the waypoints
    out_l, out_f, out_k, out_m, errors = [], [], [], [], []
    for k, target in enumerate(waypoints):
        error = np.linalg.norm(target - feet, axis=-1)
        for _ in range(controller.max_ticks):
            active = np.flatnonzero(error > controller.tolerance)
            if active.size == 0:
                break
            new = np.clip(controller.tick(lengths[active], feet[active], target[active]), robot.home,
                          robot.home + robot.stroke)  # fmt: skip
            lengths[active] = new
            dl = new - wp_ik.lengths[k, active]
            guess = target[active] + np.matmul(wp_jac[k, active], dl[:, :, None])[:, :, 0]
            # Micrometre convergence: three orders below any controller tolerance, and reached in
            # that first step once the foot is near its waypoint (1e-12, FK's default, needs two).
            feet[active] = fk_leg(robot, new, guess, tol=1e-6)[0]
            error[active] = np.linalg.norm(target[active] - feet[active], axis=-1)
            moved = np.zeros(len(feet), dtype=bool)
            moved[active] = True
            out_l.append(lengths.copy())
            out_f.append(feet.copy())
            out_k.append(k)
            out_m.append(moved)
        errors.append(error)
    m = len(lengths)
    return Trace(
        lengths=np.array(out_l).reshape(-1, m, 3),
        feet=np.array(out_f).reshape(-1, m, 3),
        waypoint=np.array(out_k, dtype=np.int64),
        error=np.array(errors).reshape(-1, m),
        moved=np.array(out_m, dtype=bool).reshape(-1, m),
    )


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


def run_track(
    controller: LegController, robot: Robot, lengths: np.ndarray, feet: np.ndarray, waypoints: np.ndarray,
    waypoint_ik: LegIK | None = None,
) -> Trace:  # fmt: skip
    """The controller's own vectorised :meth:`track` where it has one (given the waypoints' IK when
    the caller has it), else the generic loop."""
    own = getattr(controller, "track", None)
    if own:
        return own(robot, lengths, feet, waypoints, waypoint_ik)
    return track(controller, robot, lengths, feet, waypoints, waypoint_ik)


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
