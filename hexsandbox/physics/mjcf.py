"""The MJCF of the robot and a map, generated from ``pp-hexapod.json`` (through
``hexsandbox.core.robot``) and a ``hexsandbox.map/1`` map's obstacles. Never hand-edited.

The model is built in the reference stance (``robot.reference_feet`` at the gait's hip height), so
every joint's ``ref`` is robot.py's value there and the joint positions *are* robot.py's
coordinates: a slide's qpos is its actuator's length [m], a hinge's qpos a universal-joint angle.

Each leg, in its own frame (``leg_to_body``) at its hip:

- chain 1 (UP): U1 as two hinges, ``alpha1`` about y then ``beta1`` about the turned z (robot.py's
  ``Ry(alpha1) @ Rz(beta1)``), then actuator 1's slide along the thigh axis; its rod carries the
  foot and the S2, S3 points (the thigh frame);
- chains 2 and 3 (UPS): U2 / U3 as two hinges (the direction angles of ``S_i - U_i``), the slide,
  and the rod's end held on S2 / S3 by a ``connect`` equality (the S joint; the loop closure).

Geoms, by job (collision bits: ground 1, obstacles 2, soles 4, clash shells 8):

- a ``sole`` sphere (``PhysicsConfig.sole_radius``) at each foot point stands on the ground (and
  touches obstacles);
- clash shells, the kinematic world's capsules and disc (``WorldConfig``): each actuator as a
  stator and a rod capsule whose union runs from its U joint to its moving end, the lower leg from
  the knee to the foot, the body's disc. They touch only obstacles: robot parts never collide with
  each other or the ground;
- obstacles: static cylinders and boxes named ``obstacle_<k>`` (k: the index in the map's list),
  from the ground to their height. The ground plane lies ``sole_radius`` below z = 0, so that a
  standing foot point is at z = 0 as in the kinematic world, and obstacle tops are where they are
  there.

Drives: each slide has a position servo (stiffness ``kp``) whose set-point is its activation,
integrated from a commanded rate (``intvelocity``: the set-point ramps smoothly inside MuJoCo, within
the stroke), and a velocity servo (critically damped for the actuator's own moving mass) at that
same rate, so a moving set-point is tracked without the damper dragging on it. Both take the same
control, the rate [m/s]; the joint clamps their summed force to the force limit. Each slide has
the drive's reflected inertia (``armature``); its friction loss, velocity limit, bandwidth, latency
and backlash are the drive model's (``sim.py``).

Masses: ``data/masses.json`` (an assumption stated there; 290 kg in all).
"""

from __future__ import annotations

from collections.abc import Sequence
from xml.etree import ElementTree as ET

import numpy as np

from hexsandbox.core.maps import Cylinder, Map, Obstacle
from hexsandbox.core.robot import LEG_NAMES, Masses, Robot, body_to_leg, ik_leg, load_masses
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.world.step import WorldConfig

GROUND, OBSTACLE, SOLE, SHELL = 1, 2, 4, 8  # collision bits
BODY_NAME = "body"
ACTUATOR_PARTS = ("actuator 1", "actuator 2", "actuator 3")


def _f(values: Sequence[float] | np.ndarray | float) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.atleast_1d(values))


def quat(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix ``(3, 3)``."""
    m = rot
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _rod_inertia(mass: float, length: float, radius: float) -> str:
    """Diagonal inertia of a uniform cylinder along x [kg m^2]."""
    ixx = mass * radius**2 / 2
    iyy = mass * (3 * radius**2 + length**2) / 12
    return _f([ixx, iyy, iyy])


class _Leg:
    """Writes one leg's bodies, joints, geoms and sites into the model."""

    def __init__(self, robot: Robot, masses: Masses, cfg: PhysicsConfig, world: WorldConfig) -> None:
        self.robot, self.masses, self.cfg, self.world = robot, masses, cfg, world

    def _cross(self, parent: ET.Element, name: str, pos: np.ndarray, alpha: float, beta: float) -> ET.Element:
        """A universal joint at ``pos``: the cross turns by ``alpha`` about y, the next body by ``beta``
        about its z; returns the next body (its x axis along the chain)."""
        size = self.cfg.joint_cross_size
        cross = ET.SubElement(parent, "body", name=f"{name}_cross", pos=_f(pos), quat=_f(quat(_ry(alpha))))
        inertia = self.masses.joint_cross * 2 * size**2 / 5
        ET.SubElement(cross, "inertial", pos="0 0 0", mass=_f(self.masses.joint_cross),
                      diaginertia=_f([inertia] * 3))  # fmt: skip
        limit = _f([-self.robot.joint_limit, self.robot.joint_limit])
        ET.SubElement(cross, "joint", name=f"{name}_alpha", type="hinge", axis="0 1 0", ref=_f(alpha),
                      range=limit)  # fmt: skip
        outer = ET.SubElement(cross, "body", name=f"{name}_stator", quat=_f(quat(_rz(beta))))
        ET.SubElement(outer, "joint", name=f"{name}_beta", type="hinge", axis="0 0 1", ref=_f(beta),
                      range=limit)  # fmt: skip
        return outer

    def _actuator(self, stator: ET.Element, name: str, i: int, length: float, radius: float,
                  stator_kg: float, rod_kg: float) -> ET.Element:  # fmt: skip
        """Actuator ``i``'s stator capsule and its rod (a slide along x, qpos = length); returns the
        rod, whose frame origin is the actuator's moving end."""
        r, home = self.robot, float(self.robot.home[i])
        ET.SubElement(stator, "inertial", pos=_f([home / 2, 0, 0]), mass=_f(stator_kg),
                      diaginertia=_rod_inertia(stator_kg, home, radius))  # fmt: skip
        shell = {"contype": str(SHELL), "conaffinity": str(OBSTACLE), "group": "1"}
        ET.SubElement(stator, "geom", name=f"{name}_stator", type="capsule", size=_f(radius),
                      fromto=_f([0, 0, 0, home, 0, 0]), **shell)  # fmt: skip
        rod = ET.SubElement(stator, "body", name=f"{name}_rod", pos=_f([length, 0, 0]))
        ET.SubElement(rod, "inertial", pos=_f([-home / 2, 0, 0]), mass=_f(rod_kg),
                      diaginertia=_rod_inertia(rod_kg, home, radius))  # fmt: skip
        ET.SubElement(rod, "joint", name=f"{name}_slide", type="slide", axis="1 0 0", ref=_f(length),
                      range=_f([home, home + r.stroke]), armature=_f(self.cfg.armature),
                      actuatorfrcrange=_f([-self.cfg.force_limit, self.cfg.force_limit]))  # fmt: skip
        ET.SubElement(rod, "geom", name=f"{name}_rod", type="capsule", size=_f(radius),
                      fromto=_f([-home, 0, 0, 0, 0, 0]), **shell)  # fmt: skip
        return rod

    def build(self, body: ET.Element, leg: int, foot_leg: np.ndarray) -> None:
        """Leg ``leg`` with its foot at ``foot_leg`` (leg frame) in the model's pose."""
        r, m, w, name = self.robot, self.masses, self.world, LEG_NAMES[leg]
        sol = ik_leg(r, foot_leg)
        lengths, angles = sol.lengths, sol.angles
        frame = ET.SubElement(body, "body", name=f"{name}_hip", pos=_f(r.hips[leg]),
                              quat=_f(quat(r.leg_to_body[leg])))  # fmt: skip
        stator = self._cross(frame, f"{name}_a1", np.zeros(3), *angles[0])
        rod = self._actuator(stator, f"{name}_a1", 0, lengths[0], w.actuator_radius, m.thigh_stator,
                             m.thigh_rod)  # fmt: skip
        ET.SubElement(rod, "geom", name=f"{name}_foot", type="capsule", size=_f(w.foot_radius),
                      fromto=_f([0, 0, 0, *r.foot]), contype=str(SHELL), conaffinity=str(OBSTACLE),
                      group="1")  # fmt: skip
        ET.SubElement(rod, "geom", name=f"{name}_sole", type="sphere", size=_f(self.cfg.sole_radius),
                      pos=_f(r.foot), contype=str(SOLE), conaffinity=str(GROUND | OBSTACLE),
                      condim="3", solref=_f(self.cfg.contact_solref), solimp=_f(self.cfg.contact_solimp),
                      friction=_f([self.cfg.friction, 0.005, 0.0001]))  # fmt: skip
        ET.SubElement(rod, "site", name=f"{name}_foot", pos=_f(r.foot), size="0.005")
        for k, s in ((2, r.s2), (3, r.s3)):
            ET.SubElement(rod, "site", name=f"{name}_s{k}", pos=_f(s), size="0.005")
        for k, u in ((2, r.u2), (3, r.u3)):
            ups = self._cross(frame, f"{name}_a{k}", u, *angles[k - 1])
            end = self._actuator(ups, f"{name}_a{k}", k - 1, lengths[k - 1], w.actuator_radius,
                                 m.ups_stator, m.ups_rod)  # fmt: skip
            ET.SubElement(end, "site", name=f"{name}_a{k}_end", size="0.005")


def robot_mjcf(
    robot: Robot,
    obstacles: Sequence[Obstacle] | Map = (),
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    cfg: PhysicsConfig | None = None,
    world: WorldConfig | None = None,
) -> str:
    """The MJCF (XML text) of the robot standing in the reference stance at the planar pose
    ``start`` (x, y [m], yaw [rad]) among ``obstacles`` (a map's, or the map itself)."""
    cfg = cfg or PhysicsConfig()
    world = world or WorldConfig()
    if isinstance(obstacles, Map):
        obstacles = obstacles.obstacles
    masses = load_masses()
    feet = np.array(robot.reference_feet, dtype=np.float64)
    feet[:, 2] = -world.gait.hip_height
    feet_leg = body_to_leg(robot, feet)

    root = ET.Element("mujoco", model="hexsandbox")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", timestep=_f(cfg.timestep), integrator="implicitfast", solver="Newton",
                  iterations=str(cfg.solver_iterations), cone="elliptic")  # fmt: skip
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "joint", damping="0")
    ET.SubElement(default, "equality", solref=_f(cfg.loop_solref), solimp=_f(cfg.loop_solimp))
    wb = ET.SubElement(root, "worldbody")
    ET.SubElement(wb, "geom", name="ground", type="plane", size="0 0 1", pos=_f([0, 0, -cfg.sole_radius]),
                  contype=str(GROUND), conaffinity=str(SOLE),
                  friction=_f([cfg.friction, 0.005, 0.0001]))  # fmt: skip
    bottom = -cfg.sole_radius
    for k, ob in enumerate(obstacles):
        half_h = (ob.height - bottom) / 2
        common = {"name": f"obstacle_{k}", "contype": str(OBSTACLE), "conaffinity": str(SOLE | SHELL),
                  "friction": _f([cfg.friction, 0.005, 0.0001])}  # fmt: skip
        # Each in a static body of its own, so that MuJoCo's broad phase skips the ones far away.
        holder = ET.SubElement(wb, "body", name=f"obstacle_{k}", pos=_f([ob.x, ob.y, bottom + half_h]))
        if isinstance(ob, Cylinder):
            ET.SubElement(holder, "geom", type="cylinder", size=_f([ob.radius, half_h]), **common)
        else:
            ET.SubElement(holder, "geom", type="box", size=_f([ob.length / 2, ob.thickness / 2, half_h]),
                          quat=_f(quat(_rz(ob.yaw))), **common)  # fmt: skip
    x, y, yaw = start
    body = ET.SubElement(wb, "body", name=BODY_NAME, pos=_f([x, y, world.gait.hip_height]),
                         quat=_f(quat(_rz(yaw))))  # fmt: skip
    ET.SubElement(body, "freejoint", name="root")
    radius, thick = world.body_radius, world.body_below_hips
    ixx = masses.body * (3 * radius**2 + thick**2) / 12
    ET.SubElement(body, "inertial", pos="0 0 0", mass=_f(masses.body),
                  diaginertia=_f([ixx, ixx, masses.body * radius**2 / 2]))  # fmt: skip
    ET.SubElement(body, "geom", name="body_shell", type="cylinder", size=_f([radius, thick / 2]),
                  pos=_f([0, 0, -thick / 2]), contype=str(SHELL), conaffinity=str(OBSTACLE),
                  group="1")  # fmt: skip
    leg_writer = _Leg(robot, masses, cfg, world)
    for leg in range(6):
        leg_writer.build(body, leg, feet_leg[leg])
    equality = ET.SubElement(root, "equality")
    actuators = ET.SubElement(root, "actuator")
    for name in LEG_NAMES:
        for k in (2, 3):
            ET.SubElement(equality, "connect", name=f"{name}_s{k}_joint", site1=f"{name}_a{k}_end",
                          site2=f"{name}_s{k}")  # fmt: skip
    # The 18 rate servos, then the 18 position servos, each leg by leg and actuator by actuator, so
    # that the step writes both controls and reads the set-points (``data.act``) as plain slices.
    rods = (masses.thigh_rod, masses.ups_rod, masses.ups_rod)
    for name in LEG_NAMES:
        for i, rod_kg in enumerate(rods):
            # Critically damped for the actuator's own moving mass, about the set-point's rate.
            kv = 2 * np.sqrt(cfg.kp * (cfg.armature + rod_kg))
            ET.SubElement(actuators, "velocity", name=f"{name}_a{i + 1}_rate", joint=f"{name}_a{i + 1}_slide",
                          kv=_f(kv))  # fmt: skip
    for name in LEG_NAMES:
        for i in range(3):
            lo, hi = robot.home[i], robot.home[i] + robot.stroke
            ET.SubElement(actuators, "intvelocity", name=f"{name}_a{i + 1}", joint=f"{name}_a{i + 1}_slide",
                          kp=_f(cfg.kp), actrange=_f([lo, hi]))  # fmt: skip
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
