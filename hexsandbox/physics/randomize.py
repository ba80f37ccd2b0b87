"""Randomized physics (issue 35, the sim-to-real gap): ranges for the physics world's parameters and
one draw of them per episode, from the episode's seed.

A real robot's masses, friction, servo gains, force limits, delays and ground are not the model's.
:class:`PhysicsRandomization` holds a uniform range for each; :func:`draw_physics` draws one
:class:`PhysicsDraw` from a seed, deterministically (``default_rng([*seed, STREAM])``: a stream of
its own, so the episode's random targets are the same with randomization on or off). A draw is a
``PhysicsConfig`` (friction, force limit, contact time constant: what the MJCF reads) and what the
built model is scaled by (:func:`scale_model`: masses and inertias, servo gains), and the latency
``Sim.advance`` applies. ``PhysicsDraw.as_dict`` is what an episode's result reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hexsandbox.core.robot import LEG_NAMES
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.physics.mjcf import BODY_NAME

STREAM = 0x5EED35  # appended to an episode's seed: the draw's own random stream
Range = tuple[float, float]


@dataclass(frozen=True)
class PhysicsRandomization:
    """Uniform ranges, drawn once per episode (issue 35's, where it names one)."""

    body_mass_scale: Range = (0.7, 1.3)
    """The body's mass and inertia, times this (±30 %)."""
    leg_mass_scale: Range = (0.7, 1.3)
    """Each leg's masses and inertias (crosses, stators, rods), times this, drawn per leg (±30 %)."""
    friction: Range = (0.4, 1.2)
    """Ground and obstacle sliding friction (nominal 1)."""
    stiffness_scale: Range = (0.3, 1.0)
    """The position servos' stiffness ``kp``, times this."""
    damping_scale: Range = (0.3, 1.0)
    """The rate servos' damping ``kv``, times this (drawn apart from the stiffness)."""
    force_limit: Range = (5e3, 2e4)
    """Each actuator's force limit [N]: from the nominal 2e4 N down to 5e3 N, about twice the
    largest force seen walking nominally (peaks of 2-2.5 kN), so that it binds in the peaks of a
    shove or a soft servo fighting, not in ordinary walking."""
    latency: Range = (0.0, 0.04)
    """The leg controller's command applied this late [s], in whole control ticks (0-40 ms: 0 to 4
    ticks of 10 ms, each equally likely)."""
    contact_timeconst: Range = (0.004, 0.02)
    """The foot contacts' solref time constant [s]: from the nominal 0.004 s (the stiffest MuJoCo
    allows at a 2 ms step, twice the timestep) to MuJoCo's default 0.02 s (softer ground, deeper
    sinking and a springier stance)."""

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.__dict__.items():
            if not 0 <= lo <= hi:
                raise ValueError(f"PhysicsRandomization.{name}: need 0 <= low <= high, got ({lo}, {hi})")


@dataclass(frozen=True)
class PhysicsDraw:
    """One episode's physics: the config the MJCF is built from and what the built model is scaled
    by. ``seed``: the seed it was drawn from."""

    seed: tuple[int, ...]
    config: PhysicsConfig
    body_mass_scale: float
    leg_mass_scale: tuple[float, ...]  # (6,) in LEG_NAMES order
    stiffness_scale: float
    damping_scale: float
    latency_ticks: int  # whole control periods

    def as_dict(self) -> dict[str, Any]:
        """The drawn values, JSON-ready (what an episode's result reports)."""
        return {
            "seed": list(self.seed),
            "body_mass_scale": self.body_mass_scale,
            "leg_mass_scale": list(self.leg_mass_scale),
            "friction": self.config.friction,
            "kp": self.config.kp * self.stiffness_scale,
            "stiffness_scale": self.stiffness_scale,
            "damping_scale": self.damping_scale,
            "force_limit_n": self.config.force_limit,
            "latency_ticks": self.latency_ticks,
            "latency_s": self.latency_ticks * self.config.control_period,
            "contact_timeconst_s": self.config.contact_solref[0],
        }


def draw_physics(
    seed: int | Sequence[int], ranges: PhysicsRandomization | None = None, base: PhysicsConfig | None = None
) -> PhysicsDraw:
    """One draw of ``ranges`` (default :class:`PhysicsRandomization`) around ``base`` (default
    ``PhysicsConfig()``) from ``seed`` (an int or ints, such as an evaluation's ``(seed, episode)``):
    the same seed, the same draw."""
    ranges = ranges or PhysicsRandomization()
    base = base or PhysicsConfig()
    key = tuple(int(s) for s in np.atleast_1d(np.asarray(seed, dtype=object)))
    rng = np.random.default_rng([*key, STREAM])

    def u(r: Range) -> float:
        return float(rng.uniform(r[0], r[1]))

    body, legs = u(ranges.body_mass_scale), tuple(u(ranges.leg_mass_scale) for _ in LEG_NAMES)
    friction, stiffness, damping = u(ranges.friction), u(ranges.stiffness_scale), u(ranges.damping_scale)
    force, timeconst = u(ranges.force_limit), u(ranges.contact_timeconst)
    lo = int(np.ceil(ranges.latency[0] / base.control_period - 1e-9))  # whole ticks within the range
    hi = max(lo, int(np.floor(ranges.latency[1] / base.control_period + 1e-9)))
    latency = int(rng.integers(lo, hi + 1))
    config = replace(base, friction=friction, force_limit=force,
                     contact_solref=(timeconst, base.contact_solref[1]))  # fmt: skip
    return PhysicsDraw(key, config, body, legs, stiffness, damping, latency)


def episode_draws(seed: int, episodes: int) -> list[dict[str, Any]]:
    """What ``hexsandbox eval`` and ``hexsandbox sim2sim`` with ``--randomize`` report: episode
    ``k``'s draw (the default ranges round the default config, from ``(seed, k)``, the seed its
    targets come from), as :meth:`PhysicsDraw.as_dict`, for ``k < episodes``."""
    return [draw_physics((seed, k)).as_dict() for k in range(episodes)]


def episode_seed(rng: np.random.Generator) -> tuple[int, ...]:
    """The seed an episode's generator was made from (``default_rng([seed, k])`` gives ``(seed, k)``),
    read without drawing from it, so the episode's targets stay as they are."""
    seq = rng.bit_generator.seed_seq
    return (*(int(e) for e in np.atleast_1d(np.asarray(seq.entropy, dtype=object))), *seq.spawn_key)


def scale_model(mujoco: Any, model: Any, data: Any, draw: PhysicsDraw) -> None:
    """Scale a built model (``mujoco.MjModel`` of ``mjcf.robot_mjcf``) by ``draw``: the body's and
    each leg's masses and inertias, the position servos' ``kp`` and the rate servos' ``kv``; then
    MuJoCo's derived constants (subtree masses, inverse weights) are recomputed."""
    body_names = [model.body(b).name for b in range(model.nbody)]
    scale = np.ones(model.nbody)
    scale[model.body(BODY_NAME).id] = draw.body_mass_scale
    for leg, name in enumerate(LEG_NAMES):
        scale[[b for b, n in enumerate(body_names) if n.startswith(f"{name}_")]] = draw.leg_mass_scale[leg]
    model.body_mass[:] *= scale
    model.body_inertia[:] *= scale[:, None]
    rates = np.array([model.actuator(f"{n}_a{i}_rate").id for n in LEG_NAMES for i in (1, 2, 3)])
    servos = np.array([model.actuator(f"{n}_a{i}").id for n in LEG_NAMES for i in (1, 2, 3)])
    # velocity: force = kv (ctrl - v), gainprm[0] = kv, biasprm[2] = -kv; intvelocity: kp on the
    # set-point, gainprm[0] = kp, biasprm[1] = -kp.
    model.actuator_gainprm[rates, 0] *= draw.damping_scale
    model.actuator_biasprm[rates, 2] *= draw.damping_scale
    model.actuator_gainprm[servos, 0] *= draw.stiffness_scale
    model.actuator_biasprm[servos, 1] *= draw.stiffness_scale
    mujoco.mj_setConst(model, data)
