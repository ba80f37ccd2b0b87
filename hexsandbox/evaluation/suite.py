"""The standard evaluation suite: the maps every policy is scored on, fixed once for all runs.

``hexsandbox eval --maps suite`` and the README's tables use it. It has two parts:

- :data:`SUITE_SEEDS` random maps (``hexsandbox.core.maps.random_map(seed, SUITE_DENSITY)``), each with
  one target drawn by ``hexsandbox.core.maps.random_target`` from ``default_rng(seed)`` at least
  :data:`SUITE_TARGET_DISTANCE` from the start (and 0.6 m from every footprint): the bulk of the
  score, on the training distribution's kind of map but denser and with the target far enough that
  walking straight at it usually meets an obstacle on the way.
- :data:`HANDMADE`, the shipped maps that each test one skill the paper claims (listed there).

The hand-made maps come first, then the random ones, so that even a short run (``suite_maps(8)``)
tests every skill; the full suite is ``len(HANDMADE) + len(SUITE_SEEDS)`` = 104 maps.
"""

from __future__ import annotations

import numpy as np

from hexsandbox.core.maps import Map, builtin_map, random_map, random_target

SUITE_HALF_EXTENT = 6.0  # half the side of the random maps' arena (``random_map``'s default 12 m) [m]

# Why these numbers: the suite should be hard for the greedy baseline (so that "at least twice the
# greedy baseline's success" means something) and still passable round every obstacle (so that the
# planner baseline succeeds). Density is obstacles per m² of the 12 m arena (0.12: about 17, half of
# them low). Greedy's success on the 100 random maps alone, first target only, exact leg
# controller, 200 steps, at 0.12 with the target at least 2.5 / 3 / 3.5 / 4 / 5 / 6 m away:
# 50 / 46 / 42 / 37 / 34 / 29 %. With random_map's usual 2 m, most first targets lie before the
# first obstacle. Measured on the suite's first 100 episodes (4 hand-made + 96 random maps, seed 0,
# learned leg controller), `hexsandbox eval --compare planner,greedy --maps suite --episodes 100`:
#   planner: success 97 %, targets/ep 3.45, clash 0 %;  greedy: success 38 %, targets/ep 0.66,
#   clash 98 % (greedy with the exact leg controller: 39 %).
SUITE_DENSITY = 0.12
SUITE_TARGET_DISTANCE = 3.5  # the suite's target at least this far from the start [m]
SUITE_SEEDS = tuple(range(1000, 1100))  # seeds of the suite's random maps; training uses other seeds
VALIDATION_SEED = 5000  # training's validation maps: suite-like random maps from this seed on

# The hand-made maps and the skill each one tests.
HANDMADE = (
    "low_barriers",  # three low walls across the way: step over them (walking round costs 2.5 m each)
    "wall_gap",  # a tall wall with a 2.2 m gap off the straight line: find the gap and go through
    "cylinder_forest",  # mixed low and tall cylinders: step over the low ones, weave round the tall ones
    "behind_wall",  # the target just behind a 3 m tall wall: walk away from it first, then round
)


def suite_maps(episodes: int | None = None) -> list[Map]:
    """The first ``episodes`` maps of the suite (all 104 when None): the hand-made ones, then the
    random ones. Beyond the suite's length the maps repeat in order."""
    full = [builtin_map(name) for name in HANDMADE]
    full += [suite_random_map(seed) for seed in SUITE_SEEDS]
    if episodes is None:
        return full
    if episodes < 1:
        raise ValueError(f"suite_maps: episodes must be >= 1, got {episodes}")
    return [full[i % len(full)] for i in range(episodes)]


def suite_random_map(seed: int) -> Map:
    """The suite's random map of ``seed``: ``random_map(seed, SUITE_DENSITY)`` with one target
    at least :data:`SUITE_TARGET_DISTANCE` from the start, drawn from ``default_rng(seed)``."""
    m = random_map(seed, density=SUITE_DENSITY, n_targets=0)
    rng = np.random.default_rng(seed)
    start = [(m.start.x, m.start.y)]
    target = random_target(m, rng, SUITE_HALF_EXTENT, away_from=start, min_distance=SUITE_TARGET_DISTANCE)
    return m.with_targets([target])


def validation_maps(episodes: int) -> list[Map]:
    """``episodes`` held-out maps for validating during training: drawn like the suite's random maps
    (:func:`suite_random_map`) from the seeds ``VALIDATION_SEED``, ``VALIDATION_SEED + 1``, ...: not
    the suite's (so that picking the best policy by them does not tune it to the suite), and
    training draws its maps' seeds from [0, 2^31), so it meets one of them with negligible odds."""
    if episodes < 1:
        raise ValueError(f"validation_maps: episodes must be >= 1, got {episodes}")
    return [suite_random_map(VALIDATION_SEED + k) for k in range(episodes)]
