"""What the physics world measures, per episode and summed up over an evaluation (SPEC §7).

:class:`EpisodeMeasures` collects, step by step, the ``measures`` the physics world puts in the
env's ``info["physics"]`` (``hexsandbox.physics.step.PhysicsStepInfo``); :func:`physics_metrics`
sums the episodes up under the keys of :data:`PHYSICS_KEYS` (the eval JSON's extra keys in
``--world physics``):

- ``slip_mean_m`` / ``slip_p95_m``: the stance-foot slip per step (the farthest a stance foot moved
  in the world during the step), mean and 95th percentile over steps;
- ``height_error_mean_m``: the mean absolute difference of the body's height from the kinematic
  world's after the same step from the same state; ``pose_error_mean_m`` / ``pose_error_p95_m``:
  the same for the body's position (3-D); ``yaw_error_mean_rad``;
- ``tracking_mean_m`` / ``tracking_p95_m``: the leg controller's tracking error under load, each
  foot's distance from its target as the target passes each waypoint (the last one settled);
- ``peak_force_n``: the largest actuator force of the evaluation; ``peak_force_p95_n`` over steps;
- ``margin_warning_rate``: the share of steps in which the centre of mass came within the gait's
  stability margin of the real support polygon's edge (a warning, not a fall: ``physics/events.py``);
- ``cpu_per_step_s``: CPU time of the env's step per HLC step and episode (the physics world and
  its kinematic prediction, rewards, the next observation; not the policy); ``real_time_factor``:
  simulated time over that CPU time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

PHYSICS_KEYS = (
    "slip_mean_m", "slip_p95_m", "height_error_mean_m", "pose_error_mean_m", "pose_error_p95_m",
    "yaw_error_mean_rad", "tracking_mean_m", "tracking_p95_m", "peak_force_n", "peak_force_p95_n",
    "margin_warning_rate", "cpu_per_step_s", "real_time_factor",
)  # fmt: skip


@dataclass
class EpisodeMeasures:
    """One episode's physics measures, one entry per HLC step (tracking: every value)."""

    slip: list[float] = field(default_factory=list)  # [m] the largest stance-foot slip of each step
    height: list[float] = field(default_factory=list)  # [m] body height minus the kinematic world's
    pose: list[float] = field(default_factory=list)  # [m] body position error (3-D)
    yaw: list[float] = field(default_factory=list)  # [rad]
    tracking: list[np.ndarray] = field(default_factory=list)  # [m] each step's finite values
    peak: list[float] = field(default_factory=list)  # [N]
    warning: list[float] = field(default_factory=list)  # 1 where the step had a support-margin warning
    cpu: list[float] = field(default_factory=list)  # [s] the env step's CPU time
    sim_time: list[float] = field(default_factory=list)  # [s]

    def add(self, measures: dict[str, np.ndarray], w: int, cpu: float) -> None:
        """Add world ``w``'s row of one step's ``info["physics"]``, and the step's CPU time [s] (not
        in ``info``: an env's info is the same for the same seed and actions)."""
        self.slip.append(float(measures["slip"][w].max()))
        self.height.append(float(measures["height_error"][w]))
        self.pose.append(float(measures["body_error"][w]))
        self.yaw.append(float(measures["yaw_error"][w]))
        t = measures["tracking"][w].ravel()
        self.tracking.append(t[np.isfinite(t)])
        self.peak.append(float(measures["peak_force"][w]))
        self.warning.append(float(measures["margin_warning"][w]))
        self.cpu.append(cpu)
        self.sim_time.append(float(measures["sim_time"][w]))


def _stat(values: np.ndarray, fn: str) -> float:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan")
    return float(np.percentile(values, 95) if fn == "p95" else values.max() if fn == "max" else values.mean())


def physics_metrics(episodes: Sequence[EpisodeMeasures]) -> dict[str, float]:
    """The evaluation's physics figures, keyed by :data:`PHYSICS_KEYS` (module docstring)."""

    def cat(name: str) -> np.ndarray:
        return np.concatenate([np.asarray(getattr(e, name), dtype=np.float64) for e in episodes] or [[]])

    tracking = np.concatenate([np.concatenate(e.tracking) for e in episodes if e.tracking] or [[]])
    cpu, sim_time = cat("cpu"), cat("sim_time")
    return {
        "slip_mean_m": _stat(cat("slip"), "mean"),
        "slip_p95_m": _stat(cat("slip"), "p95"),
        "height_error_mean_m": _stat(np.abs(cat("height")), "mean"),
        "pose_error_mean_m": _stat(cat("pose"), "mean"),
        "pose_error_p95_m": _stat(cat("pose"), "p95"),
        "yaw_error_mean_rad": _stat(np.abs(cat("yaw")), "mean"),
        "tracking_mean_m": _stat(tracking, "mean"),
        "tracking_p95_m": _stat(tracking, "p95"),
        "peak_force_n": _stat(cat("peak"), "max"),
        "peak_force_p95_n": _stat(cat("peak"), "p95"),
        "margin_warning_rate": _stat(cat("warning"), "mean"),
        "cpu_per_step_s": _stat(cpu, "mean"),
        "real_time_factor": float(sim_time.sum() / cpu.sum()) if cpu.sum() > 0 else float("nan"),
    }
