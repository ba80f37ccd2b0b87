"""The physics world's settings: time scale, drives, contacts, solver and fall limits.

Values follow ``shared/reference/mujoco-notes.md`` (checked on this robot): MuJoCo's default
solref / solimp let the loop closures sag by centimetres, so the connects and the foot contacts get
stiff ones; 2 ms with ``implicitfast`` and Newton keeps 5e6 N/m position servos stable.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PhysicsConfig:
    """How the kinematic world's step becomes time, forces and contacts."""

    seconds_per_waypoint: float = 0.2
    """Time scale: simulated time per gait waypoint [s] (7 waypoints: 1.4 s per HLC step; 0.25 walks
    the same to 0.1 mm, 0.1 shakes the robot)."""
    settle_fraction: float = 0.1
    """Last share of the step's time in which every target holds still, so the feet settle."""
    double_support_fraction: float = 0.2
    """Share of the moving time at each of its ends in which all six feet are down while the body
    speeds up or slows down (``timing.py``)."""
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
    armature: float = 40.0
    """Reflected inertia of each actuator's drive (motor and ball screw) on its slide [kg]. At 20 kg a
    swing leg driven by a feedback controller (the learned LLC, fed the simulated feet) rings and
    diverges when it holds still; at 40 kg it does not, and exact IK tracks as well."""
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
        if not 0 <= self.settle_fraction < 1 or not 0 < self.double_support_fraction < 0.5:
            raise ValueError(
                f"PhysicsConfig: need settle_fraction in [0, 1) and double_support_fraction in (0, 0.5), "
                f"got {self.settle_fraction}, {self.double_support_fraction}"
            )

    @property
    def substeps(self) -> int:
        """MuJoCo steps per controller tick."""
        return round(self.control_period / self.timestep)

    @property
    def ticks_per_waypoint(self) -> int:
        """Controller ticks per gait waypoint."""
        return round(self.seconds_per_waypoint / self.control_period)
