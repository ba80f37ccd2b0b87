"""Events from the physics state (SPEC §2's events, from contacts instead of shape tests).

- collision: the first contact of a robot geom (a clash shell or a sole) with an obstacle, named as
  the kinematic world names it: ``"body"`` or ``"leg"`` (a stance leg's actuator or foot), or
  ``"swing foot"`` (the foot of a leg in swing), with the obstacle's index;
- fall (a true one): the body tilted past ``PhysicsConfig.fall_tilt``, dropped ``fall_drop`` below
  the nominal hip height, or the body's disc or a shin on the ground (read from the geoms' poses: robot
  parts do not collide with the ground, the soles stand on it);
- support-margin warning: the centre of mass (the BCS origin, as in the kinematic world) within the
  gait's stability margin of the edge of the support polygon, the convex hull of the feet that carry
  weight, from the real contacts (normal force above ``support_force``). A warning while the robot
  stands; with ``PhysicsConfig.margin_falls``, a fall (the rule before the drive model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexsandbox.core.robot import LEG_NAMES
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.physics.sim import Sim
from hexsandbox.world.step import BODY


@dataclass(frozen=True)
class Event:
    """One world's event, as ``StepInfo`` says it."""

    event: str  # "collision" or "fall"
    part: str  # one of CLASH_PARTS
    detail: str  # a sentence saying what happened
    obstacle: int = -1  # the obstacle touched, or -1


def obstacle_contact(sim: Sim, swing: np.ndarray) -> Event | None:
    """The first contact (in MuJoCo's order) of a robot geom with an obstacle, or None. ``swing``:
    the legs in swing now (their feet are "swing foot")."""
    d = sim.data
    if d.ncon == 0 or sim.n_obstacles == 0:
        return None
    geoms = d.contact.geom
    ob = sim.obstacle_of[geoms]  # (ncon, 2)
    if ob.max() < 0:
        return None
    hits = np.flatnonzero((ob >= 0).any(1))
    pair = geoms[hits[0]]
    side = 0 if ob[hits[0], 0] >= 0 else 1
    obstacle, robot_geom = int(ob[hits[0], side]), int(pair[1 - side])
    leg, what = sim.part_of[robot_geom]
    if leg < 0:
        return Event("collision", "body", f"{BODY} touched obstacle {obstacle}", obstacle)
    if what == "foot" and leg in swing:
        why = f"the {LEG_NAMES[leg]} swing foot touched obstacle {obstacle}"
        return Event("collision", "swing foot", why, obstacle)
    return Event("collision", "leg", f"{LEG_NAMES[leg]} {what} touched obstacle {obstacle}", obstacle)


def support_feet(sim: Sim, cfg: PhysicsConfig) -> np.ndarray:
    """``(6,)`` bool: the feet whose soles press on the ground with more than ``support_force``."""
    d = sim.data
    out = np.zeros(6, dtype=bool)
    if d.ncon == 0:
        return out
    contact = d.contact
    geoms = contact.geom
    legs = sim.sole_leg[geoms].max(1)
    normal = d.efc_force[contact.efc_address]  # elliptic cones: the normal force comes first
    out[legs[(legs >= 0) & (geoms.min(1) == sim.ground) & (normal > cfg.support_force)]] = True
    return out


def hull_edges(points: np.ndarray) -> np.ndarray:
    """The counter-clockwise edges ``(E, 2)`` (index pairs) of the convex hull of ``points`` ``(P, 2)``;
    none with fewer than three points."""
    if len(points) < 3:
        return np.zeros((0, 2), dtype=np.int64)
    e = points[None] - points[:, None]  # (P, P, 2) edges i -> j
    rel = points[None, None] - points[:, None, None]  # (P, 1, P, 2) every point from edge start i
    side = e[..., None, 0] * rel[..., 1] - e[..., None, 1] * rel[..., 0]  # cross(e_ij, p_k - p_i)
    hull = (np.linalg.norm(e, axis=-1) > 1e-9) & (side >= -1e-9).all(-1)  # all points on the left
    return np.argwhere(hull)


def support_margin(com_xy: np.ndarray, points: np.ndarray, edges: np.ndarray | None = None) -> float:
    """Signed distance [m] from ``com_xy`` ``(2,)`` to the edge of the convex hull of ``points``
    ``(P, 2)`` (its ``edges`` from :func:`hull_edges`, if known): positive inside; ``-inf`` with
    fewer than three points."""
    edges = hull_edges(points) if edges is None else edges
    if len(edges) == 0:
        return -np.inf
    a, b = points[edges[:, 0]], points[edges[:, 1]]
    e, c = b - a, com_xy - a
    return float(((e[:, 0] * c[:, 1] - e[:, 1] * c[:, 0]) / np.linalg.norm(e, axis=1)).min())


HULL_MOVE = 0.01  # [m] a supporting foot moved this far: FallCheck works out the hull again


class FallCheck:
    """Falls by tilt, height or support margin (module docstring), for one world and one step. The
    support polygon's hull is worked out again for a set of supporting feet once one of them has
    moved :data:`HULL_MOVE` since it was: a stance foot slips millimetres, but the six feet down at
    the end of a step are not those of its start (the swing feet have landed elsewhere), and a hull
    kept from the start once put its edge through the new stance and counted a fall on flat ground."""

    def __init__(self, cfg: PhysicsConfig, hip_height: float, margin: float) -> None:
        self.cfg, self.hip_height, self.margin = cfg, hip_height, margin
        self._upright = math.cos(cfg.fall_tilt)  # the body's z axis's z component at the tilt limit
        self._hulls: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}  # feet down -> (their xy, edges)
        self.least_margin = math.inf  # the smallest support margin seen [m]
        self.warned = False  # whether it came within the stability margin

    def __call__(self, sim: Sim, pos: np.ndarray, rot: np.ndarray, feet_world: np.ndarray) -> Event | None:
        """The fall of ``sim`` with its body at ``pos``, ``rot``, feet ``feet_world`` ``(6, 3)``; or None."""
        cfg = self.cfg
        if rot[2, 2] < self._upright:
            tilt = math.acos(max(-1.0, float(rot[2, 2])))
            return Event("fall", "fall", f"the body tilted {tilt:.2f} rad")
        if pos[2] < self.hip_height - cfg.fall_drop:
            return Event("fall", "fall", f"the body dropped to {pos[2]:.3f} m")
        grounded = ground_touch(sim, cfg, feet_world) if sim is not None else None
        if grounded is not None:
            return Event("fall", "fall", f"{grounded} touched the ground")
        down = support_feet(sim, cfg)
        feet = feet_world[down, :2]
        key = down.tobytes()
        hull = self._hulls.get(key)
        if hull is None or (len(feet) and np.abs(hull[0] - feet).max() > HULL_MOVE):
            hull = self._hulls[key] = feet, hull_edges(feet)
        m = support_margin(pos[:2], feet, hull[1])
        self.least_margin = min(self.least_margin, m)
        if m < self.margin:
            self.warned = True
            if cfg.margin_falls:
                why = f"the centre of mass left the support polygon of {len(feet)} feet (margin {m:.3f} m)"
                return Event("fall", "fall", why)
        return None


def ground_touch(sim: Sim, cfg: PhysicsConfig, feet_world: np.ndarray | None = None) -> str | None:
    """The robot part on the ground (within its radius of the ground plane), or None: the body's disc
    (its lowest rim point), or a shin (the lower leg from the knee, the rod's end, to the foot point
    ``feet_world`` ``(6, 3)``), its part more than ``shin_clearance`` from the foot point."""
    d, ground = sim.data, -cfg.sole_radius
    up = float(d.xmat[sim.body, 8])  # the body's z axis's z component
    rim = sim.shell_radius * math.sqrt(max(0.0, 1.0 - up * up))  # how far the tilted rim reaches down
    if float(d.xpos[sim.body, 2]) - sim.shell_depth * up - rim <= ground:
        return BODY
    foot = d.site_xpos[sim.foot_sites, 2] if feet_world is None else feet_world[:, 2]
    knee = d.xpos[sim.knees, 2]
    # The shin's lowest point above the part next to the sole: its knee or its point shin_clearance up.
    low = np.minimum(knee, foot + (knee - foot) * sim.shin_share)
    if low.min() > ground + sim.shin_radius:
        return None
    return f"the {LEG_NAMES[int(np.argmin(low))]} shin"
