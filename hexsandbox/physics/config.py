"""The physics world's settings: time scale, drives, contacts, solver and fall limits.

Values follow ``shared/reference/mujoco-notes.md`` (checked on this robot): MuJoCo's default
solref / solimp let the loop closures sag by centimetres, so the connects and the foot contacts get
stiff ones; 2 ms with ``implicitfast`` and Newton keeps 5e6 N/m position servos stable.

The drive model (issue 35) is that of a ball-screw electric cylinder of the leg's stroke and force,
with figures from a datasheet (:data:`DRIVE_SOURCE`): a velocity limit, a finite servo bandwidth,
a tick of latency, friction loss, backlash, and encoders with noise that the leg controller reads
through its own forward kinematics. :meth:`PhysicsConfig.ideal_drives` is the model before it
(ideal position servos, the simulated feet fed to the controller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

DRIVE_SOURCE = (
    "Parker Hannifin, Electro Thrust Cylinder ETH, catalogue 192-550011 (size ETH050, 20 mm lead: "
    "about 1.3 m/s top speed, several kN of thrust, strokes to 1.6 m); Nook Industries, Electric "
    "Cylinder Glossary (backlash of ball-screw cylinders .003-.005 in, about 0.1 mm); JIS B 1192 "
    "(ball-screw lead variation, grade C7: 0.05 mm per 300 mm)"
)


@dataclass(frozen=True)
class PhysicsConfig:
    """How the kinematic world's step becomes time, forces and contacts."""

    seconds_per_waypoint: float = 0.2
    """Time scale: simulated time per gait waypoint [s] (7 waypoints: 1.4 s per HLC step; 0.25 walks
    the same to 0.1 mm, 0.1 shakes the robot)."""
    settle_fraction: float = 0.1
    """Last share of the step's time in which every target holds still, so the feet settle."""
    double_support_fraction: float = 0.15
    """Share of the moving time at each of its ends in which all six feet are down while the body
    speeds up or slows down (``timing.py``). At 0.2 the swing's lift asked the thigh drives for 1.43
    m/s, past their 1.3 m/s limit; a drive held at its limit lags, catches up, and its jolt unloaded
    a stance foot (support-margin warnings in 7 of the suite's first 24 episodes); at 0.15 the swing
    has 17 % more time and none."""
    control_period: float = 0.01
    """Leg-controller tick [s] (the paper's dt, 10 ms): 100 Hz."""
    timestep: float = 0.002
    """MuJoCo step [s]."""
    solver_iterations: int = 50
    """Newton solver iterations per step."""
    kp: float = 5e6
    """Position-servo stiffness of each actuator [N/m] (critically damped)."""
    force_limit: float = 2e4
    """Largest force an actuator can push or pull with [N]."""
    armature: float = 20.0
    """Reflected inertia of each actuator's drive (motor and ball screw) on its slide [kg]: a motor
    rotor of about 1e-4 kg m^2 through a 20 mm lead, (2 pi / 0.02)^2 x 1e-4 ~ 10 kg, and the screw.
    Fed the simulated feet, the learned LLC rang at this inertia: it put the loop closures' elastic
    give (the simulated foot against the foot of the simulated lengths) back into the set-point with
    a gain of one. Fed its own forward kinematics of the encoders it holds still (``sense_encoders``);
    at 10 kg the 5e6 N/m servo itself rings at 2 ms steps, exact IK as well."""
    velocity_limit: float = 1.3
    """Largest actuator speed [m/s] (``DRIVE_SOURCE``: ETH050, 20 mm lead): the set-point's rate is
    clipped to it; ``inf``, none."""
    acceleration_limit: float = 60.0
    """Largest change of the set-point's rate [m/s^2], with braking ahead of the target (a drive's
    motion profile): a rate clipped at the velocity limit would otherwise stop dead in one tick, a
    shove of the force limit's size through the leg. Well above the gait's own 25 m/s^2: at 30 the
    limit binds in ordinary walking and the controller's loop through the lagging drive bounces the
    robot; ``inf``, none."""
    servo_bandwidth: float = 40.0
    """Bandwidth of the drive's position loop [Hz]: the set-point follows the command as a first-order
    lag of time constant ``1 / (2 pi f)`` (a servo drive's position loop: tens of hertz); ``inf``, none."""
    latency_ticks: int = 1
    """Control ticks between the controller's reading of the encoders and its command reaching the
    drives (sensing, the bus, the drive's cycle); randomized physics draws its own."""
    friction_loss: float = 60.0
    """Dry friction of each actuator [N] (MuJoCo ``frictionloss``): a preloaded nut's drag torque of
    about 0.2 N m through a 20 mm lead, 2 pi 0.2 / 0.02."""
    backlash: float = 1e-4
    """Lost motion between the motor and the rod [m] (``DRIVE_SOURCE``: 0.003-0.005 in): the rod's
    set-point follows the motor's only once the motor has taken up the play (a play operator)."""
    encoder_noise: float = 2e-5
    """Standard deviation of each actuator length the controller reads [m]: the motor encoder's
    quantisation is far finer; what it cannot see is the screw's lead variation (C7: 0.05 mm per 300
    mm) and the backlash, so the reading is the rod's length, the play taken up, and this noise."""
    sense_encoders: bool = True
    """Feed the leg controller the encoder lengths and their forward kinematics (its own, from
    ``robot.fk_leg``), as a robot has them; False: the simulated lengths and feet."""
    sole_radius: float = 0.01
    """Radius of the foot's ground-contact sphere, centred on robot.py's foot point [m]; the ground
    plane lies this far below z = 0, so a standing foot point is at z = 0 as in the kinematic world."""
    friction: float = 1.0
    """Ground and obstacle sliding friction (paper: 1)."""
    contact_solref: tuple[float, float] = (0.004, 1.0)
    """Foot-ground contact time constant [s] and damping ratio (MuJoCo solref)."""
    contact_solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.001, 0.5, 2.0)
    """Foot-ground contact impedance (MuJoCo solimp)."""
    loop_solref: tuple[float, float] = (0.004, 1.0)
    """Loop-closure (S joint) constraint time constant [s] and damping ratio."""
    loop_solimp: tuple[float, float, float, float, float] = (0.999, 0.9999, 0.001, 0.5, 2.0)
    """Loop-closure constraint impedance."""
    joint_cross_size: float = 0.02
    """Half size of a universal-joint cross, for its inertia [m]."""
    fall_tilt: float = 0.3
    """Roll or pitch beyond this is a fall [rad]."""
    fall_drop: float = 0.15
    """The hip plane this far below the nominal hip height is a fall [m]."""
    support_force: float = 5.0
    """A foot carries weight (counts in the support polygon) above this normal force [N]."""
    stance_stiffness: float = 1.0
    """The compliant stance: the servo stiffness of a leg on the ground, times this (its damping
    times the square root, so it stays critically damped); a leg in the air keeps ``kp``."""
    stance_damping: float = 1.0
    """The damping of a leg on the ground, times this: the servos are critically damped for the
    drive's own moving mass, but a stance leg carries its share of the body's."""
    margin_falls: bool = False
    """Whether the centre of mass within the gait's stability margin of the support polygon's edge
    is a fall that ends the episode (as before the drive model), or a warning (``margin_warning``
    in the step's measures) while the robot stands: a true fall is a tilt, a drop, or the body or a
    shin on the ground."""
    shin_clearance: float = 0.05
    """The shin (the lower-leg capsule) touches the ground when its part more than this far from the
    foot point comes within its radius of the ground [m]: the part next to the sole is always near it."""

    def __post_init__(self) -> None:
        ratio = self.control_period / self.timestep
        if self.timestep <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"PhysicsConfig: control_period {self.control_period} must be a whole number of "
                f"timesteps {self.timestep}"
            )
        ticks = self.seconds_per_waypoint / self.control_period
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 2:
            raise ValueError(
                f"PhysicsConfig: seconds_per_waypoint {self.seconds_per_waypoint} must be two or more "
                f"control periods {self.control_period}"
            )
        limits = (self.velocity_limit, self.acceleration_limit, self.servo_bandwidth)
        flaws = (self.latency_ticks, self.friction_loss, self.backlash, self.encoder_noise)
        if min(limits) <= 0 or min(flaws) < 0:
            raise ValueError(
                "PhysicsConfig: need velocity_limit, acceleration_limit, servo_bandwidth > 0 and "
                "latency_ticks, friction_loss, backlash, encoder_noise >= 0"
            )
        if not 0 <= self.settle_fraction < 1 or not 0 < self.double_support_fraction < 0.5:
            raise ValueError(
                f"PhysicsConfig: need settle_fraction in [0, 1) and double_support_fraction in (0, 0.5), "
                f"got {self.settle_fraction}, {self.double_support_fraction}"
            )

    def ideal_drives(self) -> PhysicsConfig:
        """This config as the physics world was before the drive model: ideal servos (no velocity or
        acceleration limit, bandwidth, latency, friction, backlash or noise), 40 kg of reflected
        inertia, the simulated lengths and feet fed to the controller, double support of 0.2, and a
        centre of mass near the support polygon's edge counted as a fall."""
        return replace(self, armature=40.0, velocity_limit=math.inf, acceleration_limit=math.inf,
                       servo_bandwidth=math.inf, double_support_fraction=0.2,
                       latency_ticks=0, friction_loss=0.0, backlash=0.0, encoder_noise=0.0,
                       sense_encoders=False, margin_falls=True)  # fmt: skip

    @property
    def substeps(self) -> int:
        """MuJoCo steps per controller tick."""
        return round(self.control_period / self.timestep)

    @property
    def ticks_per_waypoint(self) -> int:
        """Controller ticks per gait waypoint."""
        return round(self.seconds_per_waypoint / self.control_period)
