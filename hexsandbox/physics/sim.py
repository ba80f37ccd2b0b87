"""One physics world: the MuJoCo model of the robot among one world's obstacles, its data, and the
index tables the step reads (actuator slides, feet, soles, clash shells, obstacles).

Robot state in and out is the kinematic world's (``WorldState`` rows): :meth:`Sim.set_pose` puts
the robot where a state says (the joints from the IK of its feet, at rest), and :meth:`Sim.lengths`,
:meth:`Sim.feet_world`, :meth:`Sim.feet_body` read the simulated actuator lengths and feet.

The drive (``PhysicsConfig``'s drive model): :meth:`Sim.advance` applies each command
``latency_ticks`` periods late (a queue), through the position loop's bandwidth (a first-order lag:
the motor's set-point), the backlash (a play operator: the rod's set-point), and the velocity and
acceleration limits (the set-point's rate), with the friction loss as a force against the drive's
motion; :meth:`Sim.encoders` reads the lengths as the drives' encoders give them, and
:meth:`Sim.set_stance` gives the legs on the ground the stance's servo gains. Given a
``PhysicsDraw`` (``randomize.py``), the model is built from its config and scaled by it, with the
draw's latency.
"""

from __future__ import annotations

import math
import zlib
from collections import deque
from collections.abc import Sequence

import numpy as np

from hexsandbox.core.maps import Cylinder, Obstacle, Wall
from hexsandbox.core.robot import LEG_NAMES, Robot, body_to_leg, ik_leg
from hexsandbox.physics import require_mujoco
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.physics.mjcf import ACTUATOR_PARTS, BODY_NAME, quat, robot_mjcf
from hexsandbox.physics.randomize import PhysicsDraw, scale_model
from hexsandbox.world.obstacles import CYLINDER, WALL, Obstacles
from hexsandbox.world.step import BODY, WorldConfig

FRICTION_SPEED = 0.005  # [m/s] the drive's friction loss reaches 76 % of its size at this rate


def obstacles_of(obstacles: Obstacles, i: int) -> list[Obstacle]:
    """World ``i``'s obstacles as map objects, in the order of their ``source`` index (so that the
    model's ``obstacle_<k>`` is the obstacle the kinematic world calls ``k``)."""
    source = obstacles.source[i] if obstacles.source is not None else np.arange(obstacles.kind.shape[1])
    out: dict[int, Obstacle] = {}
    for slot in np.flatnonzero(obstacles.kind[i] >= 0):
        (x, y), (a, b) = obstacles.center[i, slot], obstacles.half[i, slot]
        h = float(obstacles.height[i, slot])
        if obstacles.kind[i, slot] == CYLINDER:
            out[int(source[slot])] = Cylinder(float(x), float(y), float(a), h)
        elif obstacles.kind[i, slot] == WALL:
            out[int(source[slot])] = Wall(float(x), float(y), float(obstacles.yaw[i, slot]), 2 * float(a),
                                          2 * float(b), h)  # fmt: skip
    if sorted(out) != list(range(len(out))):
        raise ValueError(f"obstacles_of: world {i}'s obstacle indices are not 0..{len(out) - 1}")
    return [out[k] for k in range(len(out))]


class Sim:
    """A MuJoCo model and data of the robot among ``obstacles``; with ``draw``, of that draw's
    physics (its config replaces ``cfg``)."""

    def __init__(
        self, robot: Robot, obstacles: Sequence[Obstacle], cfg: PhysicsConfig, world: WorldConfig,
        draw: PhysicsDraw | None = None,
    ) -> None:  # fmt: skip
        mujoco = require_mujoco()
        self.mj = mujoco
        cfg = cfg if draw is None else draw.config
        self.robot, self.cfg, self.world, self.draw = robot, cfg, world, draw
        self.xml = robot_mjcf(robot, obstacles, cfg=cfg, world=world)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        if draw is not None:
            scale_model(mujoco, self.model, self.data, draw)
        self._clock = 0.0  # the simulated time before the last period [s]
        self.latency = cfg.latency_ticks if draw is None else draw.latency_ticks
        self._queue: deque[np.ndarray] = deque()  # the commands not yet applied, oldest first
        # The first-order lag's share of the way per period; 1: none.
        self._follow = 1.0 - math.exp(-2 * math.pi * cfg.servo_bandwidth * cfg.control_period)
        self._motor = np.zeros((6, 3))  # the motor side's set-point (after the lag) [m]
        self._rod = np.zeros((6, 3))  # the rod side's (after the backlash) [m]
        self._rate = np.zeros(18)  # the set-points' rate in the last period [m/s]
        self._vmax, self._amax = cfg.velocity_limit, cfg.acceleration_limit
        self._noise = np.random.default_rng(0)
        m = self.model
        self.body = m.body(BODY_NAME).id
        self.root_qpos = int(m.jnt_qposadr[m.joint("root").id])
        names = [[f"{leg}_a{i}" for i in (1, 2, 3)] for leg in LEG_NAMES]
        self.slide_qpos = np.array([[m.jnt_qposadr[m.joint(f"{a}_slide").id] for a in row] for row in names])
        self.slide_dof = np.array([[m.jnt_dofadr[m.joint(f"{a}_slide").id] for a in row] for row in names])
        self._slide_dofs = self.slide_dof.ravel()
        self.actuators = np.array([[m.actuator(a).id for a in row] for row in names])
        self.rates = np.array([[m.actuator(f"{a}_rate").id for a in row] for row in names])
        self.act_of = m.actuator_actadr[self.actuators]  # (6, 3) each set-point's place in data.act
        order = (self.rates.ravel(), self.actuators.ravel() - 18, self.act_of.ravel())
        if not all(np.array_equal(o, np.arange(18)) for o in order):
            raise ValueError("Sim: the model's actuators are not in mjcf.py's order")
        # The servos' gains as built (and scaled by a draw): the stance legs' are these, times
        # PhysicsConfig.stance_stiffness (set_stance).
        self._kp = m.actuator_gainprm[self.actuators, 0].copy()
        self._kv = m.actuator_gainprm[self.rates, 0].copy()
        self._stance = np.ones(6, dtype=bool)
        self.set_stance(self._stance, force=True)
        self.foot_sites = np.array([m.site(f"{leg}_foot").id for leg in LEG_NAMES])
        self.soles = np.array([m.geom(f"{leg}_sole").id for leg in LEG_NAMES])
        self.ground = m.geom("ground").id
        # What events.ground_touch reads: the body's disc (its radius, and how far its bottom lies
        # below the hips), the knees (each thigh rod's end: the lower leg's top), the lower legs'
        # radius and how far up them the part that must not touch the ground begins.
        shell, shin = m.geom("body_shell").id, m.geom(f"{LEG_NAMES[0]}_foot").id
        self.shell_radius = float(m.geom_size[shell, 0])
        self.shell_depth = float(m.geom_size[shell, 1] - m.geom_pos[shell, 2])
        self.knees = np.array([m.body(f"{leg}_a1_rod").id for leg in LEG_NAMES])
        self.shin_radius = float(m.geom_size[shin, 0])
        self.shin_share = cfg.shin_clearance / (2 * float(m.geom_size[shin, 1]))
        self.sole_leg = np.full(m.ngeom, -1)  # geom id -> the leg whose sole it is, or -1
        self.sole_leg[self.soles] = np.arange(6)
        self.n_obstacles = len(obstacles)
        ids = [m.geom(f"obstacle_{k}").id for k in range(len(obstacles))]
        # geom id -> obstacle index (-1: not an obstacle); geom id -> (leg or -1 for the body, part)
        self.obstacle_of = np.full(m.ngeom, -1)
        self.obstacle_of[ids] = np.arange(len(ids))
        self.part_of: dict[int, tuple[int, str]] = {m.geom("body_shell").id: (-1, BODY)}
        for leg, name in enumerate(LEG_NAMES):
            self.part_of[m.geom(f"{name}_foot").id] = (leg, "foot")
            self.part_of[m.geom(f"{name}_sole").id] = (leg, "foot")
            for i, part in enumerate(ACTUATOR_PARTS, 1):
                for piece in ("stator", "rod"):
                    self.part_of[m.geom(f"{name}_a{i}_{piece}").id] = (leg, part)

    # --- state in ------------------------------------------------------------------------

    def set_stance(self, stance: np.ndarray, force: bool = False) -> None:
        """Give the legs on the ground (``stance`` ``(6,)`` bool) the stance's servo gains (stiffness
        times ``PhysicsConfig.stance_stiffness``, damping times its square root and times
        ``stance_damping``) and the others those built for the drive alone."""
        if not force and np.array_equal(stance, self._stance):
            return
        self._stance = stance.copy()
        m, s, damping = self.model, self.cfg.stance_stiffness, self.cfg.stance_damping
        scale = np.where(stance[:, None], s, 1.0)
        kp, kv = self._kp * scale, self._kv * np.sqrt(scale) * np.where(stance[:, None], damping, 1.0)
        m.actuator_gainprm[self.actuators, 0], m.actuator_biasprm[self.actuators, 1] = kp, -kp
        m.actuator_gainprm[self.rates, 0], m.actuator_biasprm[self.rates, 2] = kv, -kv

    def set_pose(self, position: np.ndarray, rotation: np.ndarray, feet_body: np.ndarray) -> None:
        """Put the robot at rest with its body at ``position`` ``(3,)``, ``rotation`` ``(3, 3)`` and
        its feet at ``feet_body`` ``(6, 3)`` (BCS): every joint from the feet's IK, the drives
        commanding those lengths."""
        m, d = self.model, self.data
        self.mj.mj_resetData(m, d)
        sol = ik_leg(self.robot, body_to_leg(self.robot, feet_body))
        if not np.isfinite(sol.lengths).all():
            raise ValueError("Sim.set_pose: a foot is out of its leg's reach")
        d.qpos[self.root_qpos : self.root_qpos + 3] = position
        d.qpos[self.root_qpos + 3 : self.root_qpos + 7] = quat(rotation)
        for leg, name in enumerate(LEG_NAMES):
            for k in range(3):
                alpha, beta = sol.angles[leg, k]
                d.joint(f"{name}_a{k + 1}_alpha").qpos[0] = alpha
                d.joint(f"{name}_a{k + 1}_beta").qpos[0] = beta
        d.qpos[self.slide_qpos] = sol.lengths
        d.act[self.act_of] = sol.lengths  # the position servos' set-points
        d.ctrl[:] = 0.0
        self.mj.mj_forward(m, d)
        self._clock = d.time
        self._queue.clear()
        self._motor[:], self._rod[:] = sol.lengths, sol.lengths
        self._rate[:] = 0.0

    def seed_noise(self, *state: np.ndarray) -> None:
        """Seed the encoder noise from the bytes of ``state`` (a step's start position and lengths):
        a step from the same state reads the same noise, whatever ran before it."""
        key = b"".join(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in state)
        self._noise = np.random.default_rng(zlib.crc32(key))

    # --- state out -----------------------------------------------------------------------

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The body's position ``(3,)`` and rotation ``(3, 3)`` (body -> world)."""
        d = self.data
        return d.xpos[self.body].copy(), d.xmat[self.body].reshape(3, 3).copy()

    def lengths(self) -> np.ndarray:
        """Actuator lengths ``(6, 3)`` [m] (the slides' positions)."""
        return self.data.qpos[self.slide_qpos].copy()

    def feet_world(self) -> np.ndarray:
        """Foot points ``(6, 3)`` in the world [m]."""
        return self.data.site_xpos[self.foot_sites].copy()

    def feet_body(self) -> np.ndarray:
        """Foot points ``(6, 3)`` in BCS [m]."""
        pos, rot = self.pose()
        return (self.feet_world() - pos) @ rot

    def encoders(self, lengths: np.ndarray | None = None) -> np.ndarray:
        """The actuator lengths ``(6, 3)`` [m] as the drives' motor encoders read them: the rods'
        (``lengths``, the simulated ones by default), the backlash's play as it stands (the motor
        side against the rod side), and the encoder noise (``PhysicsConfig.encoder_noise``)."""
        out = self.lengths() if lengths is None else np.array(lengths, dtype=np.float64)
        out += self._motor - self._rod
        if self.cfg.encoder_noise > 0:
            out += self._noise.normal(0.0, self.cfg.encoder_noise, out.shape)
        return out

    def forces(self) -> np.ndarray:
        """Actuator forces ``(6, 3)`` [N] (positive pushes; both servos of a slide, as limited)."""
        return self.data.qfrc_actuator[self.slide_dof].copy()

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """Everything the step reads after a period, at once: the body's position ``(3,)`` and
        rotation ``(3, 3)``, the actuator lengths and the feet in the world ``(6, 3)``, and the
        largest actuator force [N]. The rotation is a view into the data: good until the next period."""
        d = self.data
        force = float(np.abs(d.qfrc_actuator[self.slide_dof]).max())
        return (d.xpos[self.body].copy(), d.xmat[self.body].reshape(3, 3), d.qpos[self.slide_qpos],
                d.site_xpos[self.foot_sites], force)  # fmt: skip

    def diverged(self) -> bool:
        """Whether MuJoCo found the simulation unstable in the last period (it then resets the data,
        and with it the clock, which is cheaper to read than its warning counter)."""
        return self.data.time < self._clock

    def setpoints(self) -> np.ndarray:
        """The actuators' position set-points ``(6, 3)`` [m]."""
        return self.data.act[self.act_of].copy()

    def advance(self, lengths: np.ndarray) -> None:
        """Run one controller period with the actuators' set-points ramping from where they are
        towards ``lengths`` ``(6, 3)`` [m] (within the stroke) through the drive (module docstring):
        with a latency of k ticks, the lengths commanded k periods before; the motor's set-point a
        first-order lag behind them, the rod's the backlash behind the motor's, its rate within
        the velocity and acceleration limits."""
        d, cfg = self.data, self.cfg
        self._clock = d.time
        command = lengths
        if self.latency:
            self._queue.append(np.array(lengths, dtype=np.float64))
            # Until the first command arrives, the drives hold their set-points.
            command = self._queue.popleft() if len(self._queue) > self.latency else self._motor.copy()
        motor, rod, half = self._motor, self._rod, cfg.backlash / 2
        motor += self._follow * (command - motor)
        # (np.minimum / np.maximum: np.clip costs several times more on arrays this small.)
        np.minimum(np.maximum(rod, motor - half, out=rod), motor + half, out=rod)
        gap = rod.ravel() - d.act  # (mjcf.py's actuator order)
        rate = gap / cfg.control_period
        if self._vmax < math.inf:
            np.minimum(np.maximum(rate, -self._vmax, out=rate), self._vmax, out=rate)
        if self._amax < math.inf:
            # No faster than it can still stop from at the target, and within a tick's change of rate.
            brake = np.sqrt(np.abs(gap) * (2 * self._amax))
            np.minimum(np.maximum(rate, -brake, out=rate), brake, out=rate)
            step = self._amax * cfg.control_period
            np.minimum(np.maximum(rate, self._rate - step, out=rate), self._rate + step, out=rate)
        self._rate = rate
        if cfg.friction_loss > 0:
            # The nut's dry friction against the drive's motion, smoothed over FRICTION_SPEED (MuJoCo's
            # frictionloss would be exact but doubles the solver's iterations).
            d.qfrc_applied[self._slide_dofs] = np.tanh(rate / FRICTION_SPEED) * -cfg.friction_loss
        d.ctrl[:18] = rate
        d.ctrl[18:] = rate
        self.mj.mj_step(self.model, d, nstep=self.cfg.substeps)
        # mj_step leaves the body and site poses at the positions before its last integration;
        # bring them up to the new joint positions, so that feet and lengths read together agree.
        self.mj.mj_kinematics(self.model, d)
