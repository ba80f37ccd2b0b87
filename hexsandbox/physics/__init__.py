"""The physics world (SPEC §7, paper §VI: the V-REP check before the real robot), in MuJoCo.

The same robot, maps, gait plan, events and clash parts as the kinematic world
(``hexsandbox.world.step``), with rigid bodies, contacts and servo-driven actuators instead of the
toy physics: it measures what the toy world cannot (stance-foot slip, body-pose error, the leg
controller's tracking under load, actuator forces) and whether an episode's outcome survives.

- ``config.py``: :class:`PhysicsConfig`, the time scale, the drives (by default a ball-screw drive
  model: velocity and acceleration limits, bandwidth, latency, friction loss, backlash, encoders
  read through the controller's own forward kinematics), the solver, the fall limits.
- ``mjcf.py``: the MJCF of the robot (from ``pp-hexapod.json`` through ``hexsandbox.core.robot``) and
  of a ``hexsandbox.map/1`` map, generated, never hand-edited.
- ``sim.py``: one world's MuJoCo model and data, with the index tables the step reads.
- ``timing.py``: the time law that turns a step's plan into a target per foot per controller tick.
- ``events.py``: collisions from the contacts (named to ``CLASH_PARTS``), true falls (tilt, drop,
  the body or a shin on the ground) and support-margin warnings. Contacts are read at the end of
  every controller period (10 ms), so a touch shorter than that can be missed.
- ``step.py``: ``PhysicsWorld``, the world's ``step`` contract on N MuJoCo worlds.

MuJoCo is an optional extra (``pip install 'hexsandbox[physics]'``); ``import mujoco`` happens only
in this package, through :func:`require_mujoco`.
"""

from __future__ import annotations

from types import ModuleType

INSTALL_HINT = "pip install 'hexsandbox[physics]'"


def require_mujoco() -> ModuleType:
    """The ``mujoco`` module, or an ImportError that says how to install it."""
    try:
        import mujoco
    except ImportError as err:
        raise ImportError(f"the physics world needs MuJoCo, an optional extra: {INSTALL_HINT}") from err
    return mujoco
