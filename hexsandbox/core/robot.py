"""The robot: geometry of the parallel-legged hexapod and the kinematics of its UP + 2-UPS legs.

Everything here is pure numpy and batched: a foot array has shape ``(..., 3)`` and an actuator
array ``(..., 3)`` with the same leading shape, so ``(N, 6, 3)`` serves N robots of six legs.

Frames (SPEC §1):
- BCS (body): x forward, y left, z up, origin at the hip plane centre.
- leg frame: origin at the leg's U1 joint; ``p_body = hip + R_leg @ p_leg``; its x axis runs along
  actuator 1 at its home direction (down and 20 deg outward).
- thigh frame: U1 moved by ``l1`` along the thigh axis, rotated from the leg frame by
  ``Ry(alpha1) @ Rz(beta1)``, the two angles of universal joint U1.

Inverse kinematics is closed form. Forward kinematics has none; it is Newton's method on the IK,
warm-started from a nearby foot position (``fk_leg``), or on the thigh's two angles, warm-started
from nearby angles (``fk_leg_angles``, the closed loop's).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from importlib import resources

import numpy as np

LEG_NAMES = ("left_front", "left_middle", "left_rear", "right_front", "right_middle", "right_rear")
GROUP_A = (0, 4, 2)  # left_front, right_middle, left_rear: swing when phase == 0
GROUP_B = (3, 1, 5)  # right_front, left_middle, right_rear: swing when phase == 1


@dataclass(frozen=True)
class Robot:
    """Geometry of one hexapod, read from ``pp-hexapod.json``. Arrays are read-only."""

    hips: np.ndarray  # (6, 3) U1 joint of each leg in BCS [m]
    leg_to_body: np.ndarray  # (6, 3, 3) rotation leg frame -> BCS
    u2: np.ndarray  # (3,) U2 in the leg frame [m]
    u3: np.ndarray  # (3,) U3 in the leg frame [m]
    s2: np.ndarray  # (3,) S2 in the thigh frame [m]
    s3: np.ndarray  # (3,) S3 in the thigh frame [m]
    foot: np.ndarray  # (3,) foot point in the thigh frame [m]
    home: np.ndarray  # (3,) actuator lengths at the bottom of the stroke [m]
    stroke: float  # usable stroke of each actuator [m]
    joint_limit: float  # universal-joint angle limit [rad]
    reference_feet: np.ndarray  # (6, 3) reference stance feet in BCS [m]
    reference_lengths: np.ndarray  # (6, 3) listed actuator lengths at the reference stance [m]
    mass: float  # [kg]
    base_joints: np.ndarray  # (6, 3, 3) U1, U2, U3 of every leg in BCS, fixed to the body [m]

    @property
    def hip_height(self) -> float:
        """Hip-plane height above flat ground in the reference stance [m]."""
        return float(-self.reference_feet[0, 2])

    @property
    def groups(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Leg indices of tripod group A and B; ``groups[phase]`` swings."""
        return GROUP_A, GROUP_B


def swing_legs(phase: np.ndarray) -> np.ndarray:
    """Indices ``(N, 3)`` of the legs that swing in the phases ``(N,)`` (the stance legs are
    ``swing_legs(1 - phase)``)."""
    return np.array((GROUP_A, GROUP_B))[np.asarray(phase, dtype=int)]


def _ro(a: list | np.ndarray) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def _nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The json lists rotations to 6 digits; snap them to the nearest orthonormal matrix so that
    frame changes round-trip exactly (the change is below 1e-6)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


@lru_cache(maxsize=1)
def load_robot() -> Robot:
    """Read the shipped hexapod geometry (a copy of ``shared/robot/pp-hexapod.json``)."""
    raw = json.loads(resources.files("hexsandbox.data").joinpath("pp-hexapod.json").read_text())
    legs = {leg["name"]: leg for leg in raw["legs"]}
    if tuple(legs) != LEG_NAMES:
        raise ValueError(f"pp-hexapod.json: legs must be {LEG_NAMES}, got {tuple(legs)}")
    for name, group in zip(LEG_NAMES, ("A", "B", "A", "B", "A", "B"), strict=True):
        if legs[name]["tripod_group"] != group:
            raise ValueError(f"pp-hexapod.json: leg {name} must be in tripod group {group}")
    c = raw["leg_constants_in_leg_frame"]
    ref = raw["reference_stance"]
    hips = np.array([legs[n]["hip"] for n in LEG_NAMES], dtype=np.float64)
    rotations = _nearest_rotation(np.array([legs[n]["leg_to_body_rotation"] for n in LEG_NAMES]))
    return Robot(
        hips=_ro(hips),
        leg_to_body=_ro(rotations),
        u2=_ro(c["U2"]),
        u3=_ro(c["U3"]),
        s2=_ro(c["S2_in_thigh_frame"]),
        s3=_ro(c["S3_in_thigh_frame"]),
        foot=_ro(c["foot_in_thigh_frame"]),
        home=_ro(c["home_lengths"]),
        stroke=float(c["stroke"]),
        joint_limit=float(np.deg2rad(c["universal_joint_limit_deg"])),
        reference_feet=_ro([ref["feet_body"][n] for n in LEG_NAMES]),
        reference_lengths=_ro([ref["actuator_lengths"][n] for n in LEG_NAMES]),
        mass=float(raw["paper_facts"]["mass_kg"]),
        base_joints=_ro(
            np.matmul(np.stack([np.zeros(3), c["U2"], c["U3"]]), rotations.transpose(0, 2, 1)) + hips[:, None]
        ),
    )


@dataclass(frozen=True)
class Masses:
    """The robot's masses [kg], from ``data/masses.json`` (an assumption stated there: the paper
    gives only the 290 kg total, ``pp-hexapod.json``'s ``paper_facts.mass_kg``). Each leg has the
    same parts."""

    body: float  # the body, centre of mass at the BCS origin [kg]
    joint_cross: float  # each universal-joint cross (three per leg: U1, U2, U3) [kg]
    thigh_stator: float  # actuator 1's fixed part, on U1 [kg]
    thigh_rod: float  # actuator 1's moving part, with the foot [kg]
    ups_stator: float  # actuator 2's or 3's fixed part, on U2 / U3 [kg]
    ups_rod: float  # actuator 2's or 3's moving part, ending at S2 / S3 [kg]

    @property
    def leg(self) -> float:
        """One leg [kg]."""
        parts = 3 * self.joint_cross + self.thigh_stator + self.thigh_rod
        return parts + 2 * (self.ups_stator + self.ups_rod)

    @property
    def total(self) -> float:
        """The whole robot [kg]."""
        return self.body + 6 * self.leg


@lru_cache(maxsize=1)
def load_masses() -> Masses:
    """The masses of ``data/masses.json``; kept beside, not inside, ``pp-hexapod.json``, which is
    the shared robot file unchanged."""
    raw = json.loads(resources.files("hexsandbox.data").joinpath("masses.json").read_text())
    return Masses(*(float(raw[f"{name}_kg"]) for name in Masses.__dataclass_fields__))


# --- frame changes -------------------------------------------------------------------------


def body_to_leg(robot: Robot, p_body: np.ndarray) -> np.ndarray:
    """Points ``(..., 6, 3)`` in BCS -> each leg's own frame ``(..., 6, 3)``."""
    return np.matmul((p_body - robot.hips)[..., None, :], robot.leg_to_body)[..., 0, :]


def leg_to_body(robot: Robot, p_leg: np.ndarray) -> np.ndarray:
    """Points ``(..., 6, 3)`` in each leg's frame -> BCS ``(..., 6, 3)``."""
    return np.matmul(p_leg[..., None, :], robot.leg_to_body.transpose(0, 2, 1))[..., 0, :] + robot.hips


# --- inverse kinematics --------------------------------------------------------------------


class LegIK:
    """Everything the closed-form IK finds for feet ``(..., 3)`` in the leg frame.

    The universal-joint angles are only worked out when asked for (the hot paths need lengths).
    """

    def __init__(self, lengths: np.ndarray, alpha: np.ndarray, beta: np.ndarray, thigh: np.ndarray,
                 s2: np.ndarray, s3: np.ndarray, d2: np.ndarray, d3: np.ndarray) -> None:  # fmt: skip
        self.lengths = lengths  # (..., 3) actuator lengths [m]
        self.thigh = thigh  # (..., 3, 3) thigh rotation Ry(alpha1) @ Rz(beta1)
        self.s2 = s2  # (..., 3) S2 in the leg frame [m]
        self.s3 = s3  # (..., 3) S3 in the leg frame [m]
        self._alpha, self._beta, self._d2, self._d3 = alpha, beta, d2, d3

    @property
    def thigh_angles(self) -> np.ndarray:
        """``(..., 2)`` the angles (alpha1, beta1) of universal joint U1 [rad]."""
        return np.stack((self._alpha, self._beta), -1)

    @property
    def _parts(self) -> tuple[np.ndarray, ...]:
        return self.lengths, self._alpha, self._beta, self.thigh, self.s2, self.s3, self._d2, self._d3

    def map(self, fn: Callable[[np.ndarray], np.ndarray]) -> LegIK:
        """A LegIK of ``fn(array)`` for every array, e.g. to index or reshape the leading dims."""
        return LegIK(*(fn(a) for a in self._parts))

    def put(self, rows: np.ndarray, other: LegIK) -> None:
        """Overwrite the leading-axis ``rows`` with ``other`` (in place)."""
        for a, b in zip(self._parts, other._parts, strict=True):
            a[rows] = b

    @staticmethod
    def concatenate(sols: Sequence[LegIK]) -> LegIK:
        """The IKs ``sols`` one after the other along the leading axis."""
        return LegIK(*(np.concatenate(parts) for parts in zip(*(s._parts for s in sols), strict=True)))

    @cached_property
    def angles(self) -> np.ndarray:
        """``(..., 3, 2)`` universal-joint angles (alpha, beta) of U1, U2, U3 [rad]."""
        out = np.empty((*self.lengths.shape, 2))
        out[..., 0, 0], out[..., 0, 1] = self._alpha, self._beta
        for i, (d, n) in enumerate(((self._d2, self.lengths[..., 1]), (self._d3, self.lengths[..., 2])), 1):
            out[..., i, 0], out[..., i, 1] = _direction_angles(d, n)
        return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _ry_rz(ca: np.ndarray, sa: np.ndarray, cb: np.ndarray, sb: np.ndarray) -> np.ndarray:
    """``Ry(alpha) @ Rz(beta)`` ``(..., 3, 3)`` from the cosines and sines of alpha and beta."""
    rot = np.empty((*np.shape(ca), 3, 3))
    rot[..., 0, 0], rot[..., 0, 1], rot[..., 0, 2] = ca * cb, -ca * sb, sa
    rot[..., 1, 0], rot[..., 1, 1], rot[..., 1, 2] = sb, cb, 0.0
    rot[..., 2, 0], rot[..., 2, 1], rot[..., 2, 2] = -sa * cb, sa * sb, ca
    return rot


def _direction_angles(d: np.ndarray, norm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angles (alpha, beta) with ``d / |d| = Ry(alpha) @ Rz(beta) @ e_x``, given ``|d|``."""
    beta = np.arcsin(np.clip(d[..., 1] / norm, -1.0, 1.0))
    alpha = np.arctan2(-d[..., 2], d[..., 0])
    return alpha, beta


def ik_leg(robot: Robot, p: np.ndarray) -> LegIK:
    """Closed-form IK (SPEC §1) for feet ``p`` ``(..., 3)`` in the leg frame.

    Points the leg cannot reach at all (closer to U1 than the foot offset) give NaN lengths.
    """
    fx, fy, fz = robot.foot
    px, py, pz = p[..., 0], p[..., 1], p[..., 2]
    with np.errstate(invalid="ignore"):
        l1 = np.sqrt(px * px + py * py + pz * pz - fy * fy - fz * fz) - fx
        vx = l1 + fx
        # Rz(beta) carries v's y onto p's y: vx sin(b) + fy cos(b) = py.
        beta = np.arcsin(np.clip(py / np.hypot(vx, fy), -1.0, 1.0)) - np.arctan2(fy, vx)
    cb, sb = np.cos(beta), np.sin(beta)
    wx = cb * vx - sb * fy
    # Ry(alpha) turns (wx, fz) onto (px, pz) in the x-z plane.
    alpha = _wrap(np.arctan2(fz, wx) - np.arctan2(pz, px))
    return _leg_at(robot, l1, alpha, beta, np.cos(alpha), np.sin(alpha), cb, sb)


def _leg_at(
    robot: Robot, l1: np.ndarray, alpha: np.ndarray, beta: np.ndarray,
    ca: np.ndarray, sa: np.ndarray, cb: np.ndarray, sb: np.ndarray,
) -> LegIK:  # fmt: skip
    """The leg with thigh length ``l1`` [m] and thigh angles ``alpha``, ``beta`` [rad] (with their
    cosines and sines), all ``(...)``: where S2 and S3 are, and so the other two lengths."""
    rot = _ry_rz(ca, sa, cb, sb)
    knee = rot[..., 0] * l1[..., None]  # the thigh-frame origin, l1 along the thigh axis
    moving = knee[..., None] + rot @ np.stack((robot.s2, robot.s3), -1)  # (..., 3, 2): S2, S3
    s2, s3 = moving[..., 0], moving[..., 1]
    d2, d3 = s2 - robot.u2, s3 - robot.u3
    lengths = np.empty((*np.shape(l1), 3))
    lengths[..., 0] = l1
    lengths[..., 1] = np.sqrt(np.einsum("...i,...i", d2, d2))
    lengths[..., 2] = np.sqrt(np.einsum("...i,...i", d3, d3))
    return LegIK(lengths, alpha, beta, rot, s2, s3, d2, d3)


def ik(robot: Robot, feet_body: np.ndarray) -> np.ndarray:
    """Actuator lengths ``(..., 6, 3)`` for feet ``(..., 6, 3)`` in BCS."""
    return ik_leg(robot, body_to_leg(robot, feet_body)).lengths


def feasible_leg(robot: Robot, sol: LegIK, tol: float = 1e-9) -> np.ndarray:
    """Whether every actuator is within its stroke and every joint within its limit: ``(...)`` bool."""
    ext = sol.lengths - robot.home
    in_stroke = np.all((ext >= -tol) & (ext <= robot.stroke + tol), axis=-1)
    in_joint = np.all(np.abs(sol.angles) <= robot.joint_limit + tol, axis=(-1, -2))
    return in_stroke & in_joint


def feasible(robot: Robot, feet_body: np.ndarray) -> np.ndarray:
    """Feasibility of feet ``(..., 6, 3)`` in BCS, per leg ``(..., 6)``."""
    return feasible_leg(robot, ik_leg(robot, body_to_leg(robot, feet_body)))


# --- forward kinematics --------------------------------------------------------------------


def _angle_rates(sol: LegIK, ca: np.ndarray, sa: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """How actuators 2 and 3 change with the thigh angles, ``(dl_i / dalpha1, dl_i / dbeta1)``
    ``(M,)`` each, for the legs ``sol`` ``(M)`` with ``cos``, ``sin`` of alpha1: ``d_i . (e_y x S_i) /
    l_i`` and ``d_i . (k x S_i) / l_i``, ``k = Ry(alpha1) e_z`` (the axis of beta1)."""
    rates = []
    for i, (d, x) in enumerate(((sol._d2, sol.s2), (sol._d3, sol.s3)), 1):
        inv = 1.0 / sol.lengths[:, i]
        k_x = (-ca * x[:, 1], ca * x[:, 0] - sa * x[:, 2], sa * x[:, 1])
        rates.append((
            (d[:, 0] * x[:, 2] - d[:, 2] * x[:, 0]) * inv,
            (d[:, 0] * k_x[0] + d[:, 1] * k_x[1] + d[:, 2] * k_x[2]) * inv,
        ))  # fmt: skip
    return rates


def _joint_jacobian_inverse(sol: LegIK, ca: np.ndarray, sa: np.ndarray) -> np.ndarray:
    """``C^-1`` ``(M, 3, 3)``: how the joint coordinates ``q = (alpha1, beta1, l1)`` move with the
    actuator lengths. ``dl = C dq`` has rows ``(0, 0, 1)`` for actuator 1 and ``(dl_i / dalpha1,
    dl_i / dbeta1, d_i . axis / l_i)`` for actuators 2 and 3; that first row makes the inverse a
    2 x 2 one, written out (inf or NaN where the leg is singular)."""
    axis = sol.thigh[:, :, 0]
    (a0, a1), (b0, b1) = _angle_rates(sol, ca, sa)
    a2 = (sol._d2 * axis).sum(-1) / sol.lengths[:, 1]
    b2 = (sol._d3 * axis).sum(-1) / sol.lengths[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / (a0 * b1 - a1 * b0)
    c_inv = np.zeros((len(a0), 3, 3))
    c_inv[:, 0, 0], c_inv[:, 0, 1], c_inv[:, 0, 2] = (a1 * b2 - b1 * a2) * inv, b1 * inv, -a1 * inv
    c_inv[:, 1, 0], c_inv[:, 1, 1], c_inv[:, 1, 2] = (b0 * a2 - a0 * b2) * inv, -b0 * inv, a0 * inv
    c_inv[:, 2, 0] = 1.0
    return c_inv


def _newton_step(sol: LegIK, p: np.ndarray, res: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The Newton step ``(dp / dl) res`` of the IK at feet ``p`` ``(M, 3)``, for the rows ``rows``.

    Through the joint coordinates: the foot is ``p = R(alpha1, beta1) v(l1)``, so ``dp = A dq`` with
    A's columns ``e_y x p``, ``k x p`` and the thigh axis, and ``dp / dl = A C^-1``.
    """
    rows = np.flatnonzero(rows)
    sol, p = sol.map(lambda a: a.take(rows, 0)), p.take(rows, 0)
    ca, sa = np.cos(sol._alpha), np.sin(sol._alpha)
    a_cols = np.empty((len(p), 3, 3))  # columns: e_y x p, k x p, axis
    a_cols[:, 0, 0], a_cols[:, 1, 0], a_cols[:, 2, 0] = p[:, 2], 0.0, -p[:, 0]
    a_cols[:, 0, 1], a_cols[:, 2, 1] = -ca * p[:, 1], sa * p[:, 1]
    a_cols[:, 1, 1] = ca * p[:, 0] - sa * p[:, 2]
    a_cols[:, :, 2] = sol.thigh[:, :, 0]
    dq = np.einsum("mij,mj->mi", _joint_jacobian_inverse(sol, ca, sa), res.take(rows, 0))
    return np.einsum("mij,mj->mi", a_cols, dq)


def thigh_jacobian(sol: LegIK) -> np.ndarray:
    """``(..., 2, 3)``: how the thigh angles (alpha1, beta1) of the legs ``sol`` move with the
    actuator lengths [rad/m], in closed form; NaN where the IK is. With it, a nearby leg's angles
    are a linear step away, the warm start of :func:`fk_leg_angles`."""
    shape = sol.lengths.shape[:-1]
    flat = sol.map(lambda a: a.reshape(-1, *a.shape[len(shape) :]))
    c_inv = _joint_jacobian_inverse(flat, np.cos(flat._alpha), np.sin(flat._alpha))
    return c_inv[:, :2].reshape(*shape, 2, 3)


def fk_leg(
    robot: Robot,
    lengths: np.ndarray,
    guess: np.ndarray,
    tol: float = 1e-12,
    max_iter: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """Feet ``(..., 3)`` in the leg frame for actuator ``lengths`` ``(..., 3)``, by Newton's method.

    ``guess`` ``(..., 3)`` is the warm start (the previous foot position). Returns the feet and a
    bool array ``(...)`` telling which converged to ``tol`` in every length [m].
    """
    shape = lengths.shape
    ls = lengths.reshape(-1, 3)
    p = np.array(guess, dtype=np.float64).reshape(-1, 3)
    done = np.zeros(len(p), dtype=bool)
    idx = np.arange(len(p))
    for _ in range(max_iter):
        q = p.take(idx, 0)
        sol = ik_leg(robot, q)
        res = sol.lengths - ls.take(idx, 0)
        ok = np.all(np.abs(res) < tol, axis=-1)
        done[idx[ok]] = True
        keep = ~ok & np.all(np.isfinite(res), axis=-1)
        if not keep.any():
            break
        idx = idx[keep]
        p[idx] -= _newton_step(sol, q, res, keep)
    return p.reshape(shape), done.reshape(shape[:-1])


def fk_leg_angles(
    robot: Robot,
    lengths: np.ndarray,
    angles: np.ndarray,
    tol: float = 1e-12,
    max_iter: int = 30,
) -> tuple[np.ndarray, np.ndarray, LegIK]:
    """Feet ``(M, 3)`` in the leg frame for actuator ``lengths`` ``(M, 3)``, by Newton's method on the
    thigh angles (alpha1, beta1) from ``angles`` ``(M, 2)`` [rad], and their IK (the last evaluation).

    Actuator 1 is the thigh's length, and actuators 2 and 3 are explicit in the angles, so this is a
    2 x 2 Newton whose iterations cost less than :func:`fk_leg`'s (no IK of a foot). Returns the
    feet, which converged to ``tol`` in every length [m], and the IK.
    """
    l1 = lengths[:, 0]
    ang = np.array(angles, dtype=np.float64)
    done = np.zeros(len(lengths), dtype=bool)
    idx = np.arange(len(lengths))
    out = None
    for _ in range(max_iter):
        alpha, beta = ang.take(idx, 0).T
        ca, sa = np.cos(alpha), np.sin(alpha)
        sol = _leg_at(robot, l1.take(idx), alpha, beta, ca, sa, np.cos(beta), np.sin(beta))
        if out is None:
            out = sol
        else:
            out.put(idx, sol)
        res = sol.lengths[:, 1:] - lengths.take(idx, 0)[:, 1:]
        err = np.abs(res).max(-1)
        ok = err < tol
        done[idx[ok]] = True
        keep = ~ok & np.isfinite(err)
        if not keep.any():
            break
        # Solve [dl2; dl3] = R [dalpha; dbeta] for the residual (all rows: cheaper than picking).
        (a0, a1), (b0, b1) = _angle_rates(sol, ca, sa)
        with np.errstate(divide="ignore", invalid="ignore"):  # a singular leg stops unconverged
            inv = 1.0 / (a0 * b1 - a1 * b0)
        step = np.stack([b1 * res[:, 0] - a1 * res[:, 1], a0 * res[:, 1] - b0 * res[:, 0]], -1) * inv[:, None]
        idx = idx[keep]
        ang[idx] -= step[keep]
    assert out is not None  # max_iter >= 1
    # The foot: the thigh frame's origin (l1 along its axis) plus the rotated foot offset.
    fx, fy, fz = robot.foot
    rot = out.thigh
    feet = rot[:, :, 0] * (l1 + fx)[:, None] + rot[:, :, 1] * fy + rot[:, :, 2] * fz
    return feet, done, out


def fk(robot: Robot, lengths: np.ndarray, guess_body: np.ndarray) -> np.ndarray:
    """Feet ``(..., 6, 3)`` in BCS for actuator lengths ``(..., 6, 3)``, warm-started at ``guess_body``."""
    p_leg, _ = fk_leg(robot, lengths, body_to_leg(robot, guess_body))
    return leg_to_body(robot, p_leg)


# --- the rest of the leg, for drawing and clash tests ----------------------------------------


def leg_points(robot: Robot, feet_body: np.ndarray, sol: LegIK | None = None) -> dict[str, np.ndarray]:
    """Joint points of every leg in BCS, each ``(..., 6, 3)``.

    Keys: ``u1``, ``u2``, ``u3`` (base joints), ``knee`` (end of actuator 1, the thigh-frame origin),
    ``s2``, ``s3`` (moving joints of actuators 2 and 3), ``foot``. ``sol``: the IK of these feet,
    when the caller already has it.
    """
    sol = ik_leg(robot, body_to_leg(robot, feet_body)) if sol is None else sol
    knee = sol.thigh[..., :, 0] * sol.lengths[..., :1]  # l1 along the thigh axis
    moving = np.stack([knee, sol.s2, sol.s3], -2)  # (..., 6, 3 joints, 3) in the leg frames
    rot = robot.leg_to_body[:, None]  # (6, 1, 3, 3): p_body = hip + R @ p_leg, written out
    body = robot.hips[:, None] + sum(moving[..., k, None] * rot[..., k] for k in range(3))
    base = np.broadcast_to(robot.base_joints, (*feet_body.shape[:-2], 6, 3, 3))
    return {
        "u1": base[..., 0, :], "u2": base[..., 1, :], "u3": base[..., 2, :],
        "knee": body[..., 0, :], "s2": body[..., 1, :], "s3": body[..., 2, :],
        "foot": feet_body,
    }  # fmt: skip
