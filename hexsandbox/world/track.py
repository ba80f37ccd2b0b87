"""The world's leg-controller slot and its closed loop (SPEC §5).

Each tick the world asks the controller how to change the actuators of every active leg, given the
actuator lengths, the foot position and the foot's waypoint, all in the leg's own frame (every leg
is the same mechanism in its frame, so one controller serves all six). The world applies the new
lengths within the stroke, runs forward kinematics and repeats until the foot is within
``tolerance`` of its waypoint or ``max_ticks`` ticks have passed. The controllers themselves (exact
IK, the learned LLC) live in ``hexsandbox.controllers``; the world only knows this protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hexsandbox.core.robot import LegIK, Robot, fk_leg_angles, ik_leg, thigh_jacobian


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

    FK is Newton's method on the thigh angles (``robot.fk_leg_angles``), warm-started a linear step
    from the waypoint's angles (the waypoints' IK and angle Jacobian are worked out once for all
    waypoints). Its last evaluation of each leg gives the trace's ``ik`` (when every FK converged)."""
    lengths = np.array(lengths, dtype=np.float64)
    start = np.array(feet, dtype=np.float64)
    start_lengths, feet = lengths.copy(), start.copy()
    lo, hi = robot.home, robot.home + robot.stroke
    wp_ik = ik_leg(robot, waypoints) if waypoint_ik is None else waypoint_ik
    wp_angles = wp_ik.thigh_angles  # (K, M, 2)
    wp_jac = thigh_jacobian(wp_ik)  # (K, M, 2, 3) d angles / d lengths at the waypoints
    # Per tick: the waypoint, the legs moved, their new lengths, feet and IK; laid out per tick and
    # leg at the end.
    ticks, moves, new_lengths, new_feet, sols, errors = [], [], [], [], [], []
    converged, start_angles = True, None
    for k, target in enumerate(waypoints):
        error = np.linalg.norm(target - feet, axis=-1)
        for _ in range(controller.max_ticks):
            active = np.flatnonzero(error > controller.tolerance)
            if active.size == 0:
                break
            # (``take``: numpy's fast gather along one axis.)
            goal = target.take(active, 0)
            new = np.clip(controller.tick(lengths.take(active, 0), feet.take(active, 0), goal), lo, hi)
            dl = new - wp_ik.lengths[k].take(active, 0)
            guess = wp_angles[k].take(active, 0) + np.einsum("mij,mj->mi", wp_jac[k].take(active, 0), dl)
            if not np.isfinite(guess).all():  # a waypoint without an IK: from the start's angles
                start_angles = ik_leg(robot, start).thigh_angles if start_angles is None else start_angles
                guess = np.where(np.isfinite(guess), guess, start_angles.take(active, 0))
            # Micrometre convergence: three orders below any controller tolerance, and reached at
            # that first guess once the foot is near its waypoint (1e-12, FK's default, needs more).
            reached, done, sol = fk_leg_angles(robot, new, guess, tol=1e-6)
            converged &= bool(done.all())
            lengths[active], feet[active] = new, reached
            miss = goal - reached
            error[active] = np.sqrt(np.einsum("mi,mi->m", miss, miss))
            ticks.append(k)
            moves.append(active)
            new_lengths.append(new)
            new_feet.append(reached)
            sols.append(sol)
        errors.append(error)
    m, t_total = len(lengths), len(ticks)
    moved = np.zeros((t_total, m), dtype=bool)
    if t_total:
        moved[np.repeat(np.arange(t_total), [len(a) for a in moves]), np.concatenate(moves)] = True
    # Where each (tick, leg) finds its values in the per-tick records laid end to end, after those of
    # the legs that wait in the first tick at their start: the leg's latest move.
    waiting = np.flatnonzero(~moved[0]) if t_total else np.arange(m)
    rows = np.full((t_total + 1, m), -1)
    rows[0, waiting] = np.arange(waiting.size)
    rows[1:][moved] = waiting.size + np.arange(moved.sum())  # tick-major, as recorded
    rows = np.maximum.accumulate(rows, axis=0)[1:]
    ik = None
    if converged and t_total:
        if waiting.size:
            sols.insert(0, ik_leg(robot, start[waiting]))
        ik = LegIK.concatenate(sols).map(lambda a: a.take(rows, 0))
    return Trace(
        lengths=np.concatenate([start_lengths[waiting], *new_lengths]).take(rows, 0),
        feet=np.concatenate([start[waiting], *new_feet]).take(rows, 0),
        waypoint=np.array(ticks, dtype=np.int64),
        error=np.array(errors).reshape(-1, m),
        moved=moved,
        ik=ik,
    )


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
