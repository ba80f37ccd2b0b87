"""What the world would refuse of a tripod step, checked from the observation alone: the hard
checks of a stance, kept apart from the preferences among the stances that pass them
(``hexsandbox.controllers.stance``).

- :func:`passing_stances`: the world's plan checks with room to spare: the body target inside
  both support triangles (static stability), the feet apart, no neighbouring legs crossing;
- :func:`robot_contacts`, the robot check: the robot's parts against the obstacles its height map
  shows at every waypoint of the step, and every leg inside its workspace.

Numpy, batched over steps; the world's own rules are ``hexsandbox.world.gait`` and
``hexsandbox.world.step``.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from hexsandbox.controllers.footholds import LOW_KNEE
from hexsandbox.core.obs import FINE_RES
from hexsandbox.core.robot import LegIK, Robot, body_to_leg, feasible_leg, ik_leg, leg_points
from hexsandbox.world.gait import GaitConfig, fit_planar, rotate2, stability_margin, swing_path
from hexsandbox.world.step import WorldConfig, legs_cross

# --- the plan checks ----------------------------------------------------------------------------

STABILITY_MARGIN = 0.05  # [m] the body target's least depth in a support triangle: the world's 0.04 + 1 cm
MIN_FOOT_DISTANCE = 0.17  # [m] the world's 0.15 m and 2 cm to spare


@functools.cache
def combinations(p: int) -> np.ndarray:
    """``(p ** 3, 3)``: every choice of one of ``p`` candidates for each of three legs (the first
    leg's slowest)."""
    out = np.stack(np.meshgrid(*(np.arange(p),) * 3, indexing="ij"), -1).reshape(-1, 3)
    out.flags.writeable = False
    return out


def depths(
    stance: np.ndarray, new: np.ndarray, centre: np.ndarray, w: np.ndarray, k: np.ndarray
) -> np.ndarray:
    """``(P,)`` [m]: the depth of the body target ``centre (B, C, 2)`` in the shallower of the two
    support triangles (the feet ``stance (B, 3, 2)`` standing during the step, the new footholds
    ``new (B, C, 3, 2)`` during the next) of the combinations ``w, k (P,)``."""
    return stability_margin(centre[w, k], np.stack([stance[w], new[w, k]])).min(0)


def end_poses(
    feet: np.ndarray, swing: np.ndarray, new: np.ndarray, w: np.ndarray, k: np.ndarray, robot: Robot
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The six feet after the steps ``w, k (P,)`` ``(P, 6, 2)`` and the body's end pose there
    (``fit_planar`` of the nominal stance: ``(P, 2)`` and ``(P,)``); ``feet (B, 6, 2)`` now,
    ``swing (B, 3)`` the swing legs, ``new (B, C, 3, 2)`` their footholds."""
    after = feet[w].copy()  # (P, 6, 2)
    after[np.arange(len(w))[:, None], swing[w]] = new[w, k]
    return (after, *fit_planar(robot.reference_feet[:, :2], after))


def apart_and_uncrossed(
    stance: np.ndarray, new: np.ndarray, w: np.ndarray, k: np.ndarray, after: np.ndarray, t1: np.ndarray,
    yaw1: np.ndarray, robot: Robot, foot_distance: float,
) -> np.ndarray:  # fmt: skip
    """``(P,)`` bool: whether the steps ``w, k`` keep the feet ``foot_distance`` apart (each new
    foothold from the standing feet and from the other new ones) and no neighbouring legs'
    hip-to-foot lines crossing in the body's end pose (``after``, ``t1``, ``yaw1``: :func:`end_poses`)."""
    moved = new[w, k]  # (P, 3, 2)
    pairs = np.concatenate([
        (moved[:, :, None] - stance[w][:, None]).reshape(-1, 9, 2),  # a new foothold and a standing foot
        moved[:, [0, 0, 1]] - moved[:, [1, 2, 2]],  # two new footholds
    ], 1)  # fmt: skip
    ok = np.einsum("pqi,pqi->pq", pairs, pairs).min(-1) >= foot_distance**2
    return ok & ~legs_cross(robot, after, t1, yaw1)


def passing_stances(
    feet: np.ndarray, swing: np.ndarray, stance: np.ndarray, new: np.ndarray, centre: np.ndarray,
    offered: np.ndarray, robot: Robot, margins: Margins | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Which stances the world's plan checks let stand, with room to spare: the body target
    ``centre (B, C, 2)`` at least :data:`STABILITY_MARGIN` inside both support triangles (the feet
    ``stance (B, 3, 2)`` standing during the step, and the new footholds ``new (B, C, 3, 2)``, which
    stand during the next), the feet at least :data:`MIN_FOOT_DISTANCE` apart, and no neighbouring
    legs' hip-to-foot lines crossing in the body's end pose. ``feet (B, 6, 2)``: the feet now (BCS);
    ``swing (B, 3)``: the swing legs; ``offered (B, C)`` bool: the combinations to look at.

    Returns the body target's depth in the shallower triangle ``(B, C)`` [m] (``-inf`` where not
    offered), and of the stances that pass, their flat indices ``w, k (P,)`` and the body's end
    pose (``fit_planar`` of the nominal stance: ``(P, 2)`` and ``(P,)``). The margin is worked out
    on every offered combination, the other checks only on those it passes. ``margins``: the
    checks' margins (default: this module's constants)."""
    m = margins or Margins.defaults()
    fw, fk = np.nonzero(offered)
    margin = np.full(offered.shape, -np.inf)
    margin[fw, fk] = depths(stance, new, centre, fw, fk)
    w, k = np.nonzero(margin >= m.stability)
    after, t1, yaw1 = end_poses(feet, swing, new, w, k, robot)
    ok = apart_and_uncrossed(stance, new, w, k, after, t1, yaw1, robot, m.foot_distance)
    return margin, w[ok], k[ok], t1[ok], yaw1[ok]


# --- the robot check ----------------------------------------------------------------------------

CLEAR_SAMPLES = 10  # points along each of a leg's four capsules where the robot check looks
RIM_POINTS = 48  # points round the body's rim where it looks: 0.07 m apart, less than the thinnest tree
_SAMPLE_FRACTIONS = np.linspace(0.0, 1.0, CLEAR_SAMPLES)[:, None]  # along a capsule, (CLEAR_SAMPLES, 1)
# The robot check keeps every actuator this far inside its stroke [m] and every joint inside its limit
# [rad]: the world's legs stand where the learned LLC put them and its body tilts by a milliradian,
# the check's stand where the observation says, upright (traced on validation maps: open-5050, step
# 30, a joint the check put 0.3 mrad inside its limit was past it in the world).
WORKSPACE_MARGIN = 0.005
# The actuators' lower ends among the robot check's points (the knee, the end of actuator 1, and the
# ends of actuators 2 and 3 on the shank: the last point of the capsules KNEE_CAPSULES of each leg).
# They stand 0.145-0.17 m above the foot, so that with the actuators' 0.04 m radius a stance leg
# that leans as the body moves on lowers them onto a low obstacle of nearly LOW_KNEE beside its foot
# (traced on fresh maps: forest-30026, forest-31004, open-31016, open-31020, open-31003,
# forest-30093, each "actuator 1" or "actuator 3 touched" an obstacle 0.098-0.1 m tall, 4-10 cm
# from the foot). The low obstacles count against these points alone (``_KNEES``): over their own
# cells, and beside them where a point comes nearer than KNEE_NEAR to such a cell's centre (the
# actuators' radius, a cell's half-diagonal and 1 cm). With NEAR_DISTANCE, as for the tall cells,
# the knees of legs standing among the stones of the stepping family counted in nearly every step
# and the robot stepped in place (traced on validation maps, stepping-5050: 117 steps); with 0.075
# a knee 4.1 cm from a cylinder's edge went unseen (forest-31004).
KNEE_CAPSULES = (0, 2, 3)
_KNEES = (np.arange(6)[:, None] * 4 + np.array(KNEE_CAPSULES)).ravel() * CLEAR_SAMPLES + CLEAR_SAMPLES - 1
KNEE_NEAR = 0.085  # [m]
# Low obstacles at least this tall go into the robot check (CellActor.stable_footholds): a knee's
# lowest reach lies above 0.09 m unless its leg leans far (its foot 0.3 m behind the nominal
# stance lowers it by 9 mm).
KNEE_OBSTACLE = 0.085  # [m]
# LOW_KNEE as the (float32) height map holds it, where the robot check floors the other points'
# reach, which it works out in float64: with LOW_KNEE itself, a low obstacle exactly LOW_KNEE tall
# (0.1 m, 0.1000000015 in float32) stood above the floor, and every point within reach of it
# counted (traced on fresh maps, stepping-35035: the lower ends of a swing leg's shank over
# 0.1 m stones, 0.14 m up, counted in every step on; the robot stepped in place for 170 steps).
_LOW_KNEE_MAP = float(np.float32(LOW_KNEE))
# A point this near an obstacle cell's centre [m] may touch it: the actuators' 0.04 m radius, the
# 0.035 m from a cell's centre to its corner (the obstacle may fill any part of a cell it marks) and
# 0.015 m for the body's pose, which the learned LLC reaches to about that (chosen on validation
# maps, against 0.075 and 0.11).
NEAR_DISTANCE = 0.09
# Coming nearer counts from this much on [m]: stepping in place, the body still moves by the
# fraction of a millimetre between its pose now and the fit of the stance, and a leg standing
# 0.075 m from a tree then counted in every stance, which left nothing to choose (traced on
# validation maps: open-5036, step 47; the robot walked its leg into the tree).
NEARER = 0.001
# A point counts as low enough to touch an obstacle up to this much above its top [m]: the world
# counts a capsule that reaches the top edge, and along the steep actuators the check's points lie
# 0.1 m apart in height, so one just above the top and the next well below it missed the touch
# between them (traced on validation maps: open-5041, step 98, actuator 2 over a wall's end, 0.3 mm
# into it; chosen on validation maps against 0.1, which gave the same clashes and one target fewer).
TOP_SLACK = 0.05
_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(9, 2)


@functools.cache
def _body_fractions(kw: int) -> np.ndarray:
    """``(kw + 2, 1)``: how far along its path the body is at each pose of :func:`robot_contacts`
    (now, the step's ``kw`` waypoints, the next step's lift-off)."""
    out = np.minimum(np.arange(kw + 2) / kw, 1.0)[:, None]
    out.flags.writeable = False
    return out


@functools.cache
def _rim(radius: float, below_hips: float) -> np.ndarray:
    """``(RIM_POINTS, 3)``: the points round the body's rim (BCS) where the robot check looks."""
    angle = np.linspace(0.0, 2 * np.pi, RIM_POINTS, endpoint=False)
    out = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.full(RIM_POINTS, -below_hips)], -1)
    out.flags.writeable = False
    return out


def robot_contacts(
    feet: np.ndarray, swing: np.ndarray, new: np.ndarray, tall_height: np.ndarray, robot: Robot,
    cfg: WorldConfig, dilated: np.ndarray | None = None, fit: tuple[np.ndarray, np.ndarray] | None = None,
    margins: Margins | None = None,
) -> np.ndarray:  # fmt: skip
    """``(P,)`` int: how far a step is from keeping the robot clear of the tall obstacles and every
    leg within its workspace at each of its waypoints, as far as the height map shows them: the
    number of the robot's sample points that touch an obstacle, and :data:`CLEAR_SAMPLES` for each
    leg out of its workspace (0: clear).

    ``feet (P, 6, 2)``: the feet now (BCS of the step's start); ``swing (P, 3)``: the swing legs;
    ``new (P, 3, 2)``: their footholds; ``tall_height (P, S, S)``: the tall obstacles' heights of the
    padded fine map (0 elsewhere), and those of the low ones a knee can touch (from
    :data:`KNEE_OBSTACLE`), which count only against the actuators' lower ends. The body follows the
    gait's plan (uniformly to the 2-D fit of the nominal stance, at the hips' height), the stance
    feet stay, the swing feet follow the gait's rectangles; a last pose is the next step's lift-off,
    as far as this step decides it: the body at its end pose, the legs standing now lifting their
    feet straight up (a stance from which the next step cannot lift a foot leaves no step clear:
    traced on validation and fresh maps, forest-5036, open-31003, forest-30053, each "outside the
    workspace (waypoint 0)" with every stance offered touching). At each pose the legs' IK gives the
    four capsules of each leg (``leg_points``), sampled at :data:`CLEAR_SAMPLES` points, and the
    body's rim (:data:`RIM_POINTS`); a leg counts as out of its workspace within
    :data:`WORKSPACE_MARGIN` of its limits. A point less than the actuators' radius (and
    :data:`TOP_SLACK`) above the obstacle height of its own cell touches it; so does one within
    :data:`NEAR_DISTANCE` of the centre of a cell round it whose obstacle stands that tall, where it
    comes nearer to such a cell (by :data:`NEARER`) than in the robot's pose now, which the world
    found clear: the grid is too coarse to tell, beside the robot's parts, a near miss from a touch,
    so what counts there is coming nearer. ``dilated``: ``tall_height`` dilated by a cell (a 3 x 3
    maximum), if at hand; ``fit``: the body's end pose (``fit_planar`` of the nominal stance to the
    feet after the step, ``(P, 2)`` and ``(P,)``), if at hand. The low obstacles count only against
    the actuators' lower ends (``_KNEES``), beside a cell within :data:`KNEE_NEAR`. ``margins``: the
    check's margins (default: this module's constants)."""
    mg = margins or Margins.defaults()
    p = len(feet)
    if fit is None:
        after = feet.copy()
        after[np.arange(p)[:, None], swing] = new
        fit = fit_planar(robot.reference_feet[:, :2], after)
    feet_body, centre, yaw = _poses(feet, swing, new, fit, cfg.gait)
    m = cfg.gait.waypoints + 2
    sol = ik_leg(robot, body_to_leg(robot, feet_body))
    out = (~feasible_leg(robot, sol, -mg.workspace)[p:]).sum(-1) * CLEAR_SAMPLES  # ((m - 1) P,)
    if not tall_height.any():  # nothing the parts could touch
        return out.reshape(m - 1, p).sum(0)
    xy, low = _sample_points(robot, cfg, feet_body, sol, centre, yaw, mg.top_slack)
    if dilated is None:
        dilated = dilate_cells(tall_height)
    out = out + _touches(xy, low, tall_height, dilated, m, p, mg)
    return out.reshape(m - 1, p).sum(0)


def _poses(
    feet: np.ndarray, swing: np.ndarray, new: np.ndarray, fit: tuple[np.ndarray, np.ndarray], gait: GaitConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The poses :func:`robot_contacts` looks at, ``m = waypoints + 2`` of them for each of the ``P``
    steps (pose-major, ``m P`` rows): the feet in the body ``(m P, 6, 3)`` [m], the body's centre
    ``(m P, 3)`` [m] and yaw ``(m P,)`` [rad] in the BCS of the step's start."""
    p = len(feet)
    rows = np.arange(p)[:, None]
    t1, yaw1 = fit
    hip = gait.hip_height
    # The pose now, the step's waypoints (the world's: ``gait.swing_path`` and the body's uniform
    # path) and the next step's lift-off, at once, P rows each: the feet in the world (the start's
    # BCS) and the body.
    kw = gait.waypoints
    m = kw + 2
    ground = np.zeros((m, p, 6, 3))
    ground[..., :2] = feet
    end = np.concatenate([new, np.zeros((p, 3, 1))], -1)
    ground[1 : kw + 1, rows, swing] = swing_path(ground[0, rows, swing], end, gait).swapaxes(0, 1)
    # The next step's first waypoint, as far as this one decides it: from the end pose, the legs
    # standing now lift their feet straight up (``gait.swing_path``) as the other tripod lands.
    ground[kw + 1, rows, swing] = end
    lifting = np.ones((p, 6), dtype=bool)
    lifting[rows, swing] = False
    ground[kw + 1, lifting, 2] = gait.swing_lift
    ground = ground.reshape(m * p, 6, 3)
    s = _body_fractions(kw)  # (m, 1) how far along its path the body is
    centre = np.full((m, p, 3), hip)
    centre[..., :2] = s[..., None] * t1
    centre = centre.reshape(m * p, 3)
    yaw = (s * yaw1).ravel()
    rel = ground - centre[:, None]
    feet_body = np.concatenate([rotate2(rel[..., :2], -yaw[:, None]), rel[..., 2:]], -1)
    return feet_body, centre, yaw


def _sample_points(
    robot: Robot, cfg: WorldConfig, feet_body: np.ndarray, sol: LegIK, centre: np.ndarray, yaw: np.ndarray,
    top_slack: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The robot check's points at the poses of :func:`_poses` (``feet_body``, their IK ``sol``, the
    body's ``centre`` and ``yaw``): :data:`CLEAR_SAMPLES` along each of a leg's four capsules, then
    the body's rim; where they stand in the step's start BCS ``(m P, points, 2)`` [m], and how low
    each reaches ``(m P, points)`` [m] (its height less the actuators' radius and
    :data:`TOP_SLACK`, floored at the low obstacles' height except at the actuators' lower ends)."""
    hip, poses = cfg.gait.hip_height, len(feet_body)
    pts = leg_points(robot, feet_body, sol)
    a = np.stack([pts[k] for k in ("u1", "knee", "u2", "u3")], 2)  # (mP, 6, 4, 3)
    b = np.stack([pts[k] for k in ("knee", "foot", "s2", "s3")], 2)
    along = a[..., None, :] + _SAMPLE_FRACTIONS * (b - a)[..., None, :]
    rim = _rim(cfg.body_radius, cfg.body_below_hips)
    body = np.concatenate([along.reshape(poses, -1, 3), rim[None].repeat(poses, 0)], 1)
    xy = rotate2(body[..., :2], yaw[:, None]) + centre[:, None, :2]
    low = body[..., 2] + hip - cfg.actuator_radius - top_slack  # (mP, points) the parts' lowest reach
    # The low obstacles in ``tall_height`` count only against the actuators' lower ends (``_KNEES``,
    # without TOP_SLACK: each is its capsule's lowest point); the other parts see the tall ones.
    np.maximum(low, _LOW_KNEE_MAP, out=low)
    low[:, _KNEES] = body[:, _KNEES, 2] + hip - cfg.actuator_radius
    return xy, low


def _touches(
    xy: np.ndarray, low: np.ndarray, tall_height: np.ndarray, dilated: np.ndarray, m: int, p: int,
    margins: Margins,
) -> np.ndarray:
    """``((m - 1) P,)`` int: at each pose after the first (the robot's pose now, found clear by the
    world), how many of the points ``xy``, reaching down to ``low`` (:func:`_sample_points`), touch
    an obstacle of ``tall_height`` (its ``dilated`` copy finds the points beside one): over their
    own cell, or coming nearer than in the pose now to a cell round them (:data:`NEAR_DISTANCE`,
    for the low obstacles' cells :data:`KNEE_NEAR`)."""
    size = tall_height.shape[-1]
    first = -(size / 2 - 0.5) * FINE_RES  # centre of cell 0 [m]
    ij = np.rint((xy - first) / FINE_RES).astype(int)
    i, j = ij[..., 0], ij[..., 1]
    on_map = (i >= 0) & (i < size) & (j >= 0) & (j < size)
    ij = np.clip(ij, 0, size - 1)
    row = (np.arange(m * p) % p)[:, None]  # each pose's step
    h = tall_height[row, ij[..., 0], ij[..., 1]]
    own = (on_map & (h > 0.0) & (low < h)).reshape(m, p, -1)
    # How near each point comes to the centre of a cell round it (its own and the 8 others) whose
    # obstacle stands taller than the point's lowest reach, worked out where there is one.
    pose, k = np.nonzero(on_map & (low < dilated[row, ij[..., 0], ij[..., 1]]))
    cells = np.clip(ij[pose, k][:, None] + _OFFSETS, 0, size - 1)  # (points beside one, 9, 2)
    hn = tall_height[(pose % p)[:, None], cells[..., 0], cells[..., 1]]
    gap = np.sqrt(np.square(xy[pose, k][:, None] - (first + FINE_RES * cells)).sum(-1))
    reach = (hn > 0.0) & (low[pose, k][:, None] < hn)
    tall_cell = hn > LOW_KNEE
    # Nearest tall cell within reach, and nearest low one (only the actuators' lower ends reach a
    # low cell: the other points' reach is floored at LOW_KNEE above).
    d, d_low = np.full(low.shape, np.inf), np.full(low.shape, np.inf)
    d[pose, k] = np.where(tall_cell & reach, gap, np.inf).min(-1)
    d_low[pose, k] = np.where(~tall_cell & reach, gap, np.inf).min(-1)
    d, d_low = d.reshape(m, p, -1), d_low.reshape(m, p, -1)
    near = (d[1:] < margins.near_distance) & (d[1:] < d[0] - margins.nearer)
    near_low = (d_low[1:] < margins.knee_near) & (d_low[1:] < d_low[0] - margins.nearer)
    return (own[1:] | near).sum(-1).ravel() + near_low.sum(-1).ravel()


def dilate_cells(height: np.ndarray) -> np.ndarray:
    """``(B, S, S)``: the largest of each cell's and its eight neighbours' ``height (B, S, S)`` (a 3 x 3
    maximum filter, cut at the map's edges), a pass along each axis of slices (cheaper at this size
    than ``scipy.ndimage.maximum_filter``, with the same result)."""
    rows = height.copy()
    np.maximum(rows[:, 1:], height[:, :-1], out=rows[:, 1:])  # the cell above
    np.maximum(rows[:, :-1], height[:, 1:], out=rows[:, :-1])  # the cell below
    out = rows.copy()
    np.maximum(out[:, :, 1:], rows[:, :, :-1], out=out[:, :, 1:])  # left
    np.maximum(out[:, :, :-1], rows[:, :, 1:], out=out[:, :, :-1])  # right
    return out


@dataclasses.dataclass(frozen=True)
class Margins:
    """The margins of the checks of this module, one per rule, as a policy file carries them
    (``hexsandbox.controllers.shield``): each is the module constant of the same rule by default."""

    stability: float = STABILITY_MARGIN
    """[m] the body target's least depth in both support triangles"""
    foot_distance: float = MIN_FOOT_DISTANCE
    """[m] the least distance between any two feet after the step"""
    workspace: float = WORKSPACE_MARGIN
    """[m or rad] how far inside its strokes and joint limits every leg stays"""
    near_distance: float = NEAR_DISTANCE
    """[m] a part this near a tall obstacle's cell centre, and coming nearer, touches it"""
    knee_near: float = KNEE_NEAR
    """[m] the same for the actuators' lower ends against the low obstacles a knee reaches"""
    knee_obstacle: float = KNEE_OBSTACLE
    """[m] low obstacles at least this tall count against the actuators' lower ends"""
    top_slack: float = TOP_SLACK
    """[m] a part counts as low enough to touch an obstacle up to this much above its top"""
    nearer: float = NEARER
    """[m] coming nearer counts from this much on"""

    @classmethod
    def defaults(cls) -> Margins:
        """The module constants as they are now (read at the call, so that a test may change one)."""
        g = globals()
        return cls(stability=g["STABILITY_MARGIN"], foot_distance=g["MIN_FOOT_DISTANCE"],
                   workspace=g["WORKSPACE_MARGIN"], near_distance=g["NEAR_DISTANCE"],
                   knee_near=g["KNEE_NEAR"], knee_obstacle=g["KNEE_OBSTACLE"], top_slack=g["TOP_SLACK"],
                   nearer=g["NEARER"])  # fmt: skip

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, float]) -> Margins:
        """The margins of a policy file; ``ValueError`` names a missing, unknown or negative one."""
        names = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(data, dict) or set(data) != names:
            raise ValueError(f"shield margins must name exactly {sorted(names)}, got {data!r}")
        bad = [k for k, v in data.items() if not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0]
        if bad:
            raise ValueError(f"shield margins must be numbers >= 0, got {bad}: {data!r}")
        return cls(**{k: float(v) for k, v in data.items()})
