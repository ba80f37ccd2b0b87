"""The standard evaluation suite: the maps every policy is scored on, fixed once for all runs.

``hexsandbox eval --maps suite`` and the README's tables use it. It has two parts:

- :data:`HANDMADE`, the shipped maps that each test one skill the paper claims (listed there).
- :data:`SUITE_PER_FAMILY` maps of every map family (``hexsandbox.core.families.FAMILIES``: open
  clutter, corridors, dead ends, low barriers, gap walls, forests, targets behind walls, stepping
  fields, mixes), ``family_map(family, seed)`` for the seeds :data:`SUITE_SEEDS` (1000-1011; the
  family's index seeds its generator too, so the same seed gives each family its own draws). The
  ``open`` maps are the old suite's random maps (``random_map(seed, 0.12)``: ``open-1000`` has the
  obstacles of ``random-1000``) with a target 3.5-6 m away.

The hand-made maps come first, then the families interleaved (family 0 seed 1000, family 1 seed
1000, ..., family 0 seed 1001, ...), so that even a short run (``suite_maps(13)``) tests every
skill and every family; the full suite is ``len(HANDMADE) + len(FAMILIES) * len(SUITE_SEEDS)`` =
4 + 9 x 12 = 112 maps. :func:`validation_maps` draws from the same families with the seeds
:data:`VALIDATION_SEED` on (5000, 5001, ...), disjoint from the suite's; :func:`held_out_maps` are
validation maps past those a training run validates on, where runs and readings are compared
(``hexsandbox eval --maps held-out``).
"""

from __future__ import annotations

import numpy as np

from hexsandbox.core.families import FAMILIES, OPEN_DENSITY, family_map
from hexsandbox.core.maps import Map, builtin_map, random_map, random_target

SUITE_HALF_EXTENT = 6.0  # half the side of the random maps' arena (``random_map``'s default 12 m) [m]

# Why 0.12 for the open family (and the old suite's random maps): the suite should be hard for the
# greedy baseline and still passable round every obstacle. Density is obstacles per m² of the 12 m
# arena (0.12: about 17, half of them low). Greedy's success on 100 such maps, first target only,
# exact leg controller, 200 steps, with the target at least 2.5 / 3 / 3.5 / 4 / 5 / 6 m away:
# 50 / 46 / 42 / 37 / 34 / 29 %. With random_map's usual 2 m, most first targets lie before the
# first obstacle.
SUITE_DENSITY = OPEN_DENSITY
SUITE_TARGET_DISTANCE = 3.5  # suite_random_map's target at least this far from the start [m]
SUITE_PER_FAMILY = 12  # suite maps of each family
SUITE_SEEDS = tuple(range(1000, 1000 + SUITE_PER_FAMILY))  # every family's suite seeds
VALIDATION_SEED = 5000  # training's validation maps: family maps from this seed on

# The hand-made maps and the skill each one tests.
HANDMADE = (
    "low_barriers",  # three low walls across the way: step over them (walking round costs 2.5 m each)
    "wall_gap",  # a tall wall with a 2.2 m gap off the straight line: find the gap and go through
    "cylinder_forest",  # mixed low and tall cylinders: step over the low ones, weave round the tall ones
    "behind_wall",  # the target just behind a 3 m tall wall: walk away from it first, then round
)


def suite_maps(episodes: int | None = None) -> list[Map]:
    """The first ``episodes`` maps of the suite (all 112 when None): the hand-made ones, then the
    families interleaved seed by seed. Beyond the suite's length the maps repeat in order."""
    full = [builtin_map(name) for name in HANDMADE]
    full += [family_map(family, seed) for seed in SUITE_SEEDS for family in FAMILIES]
    if episodes is None:
        return full
    if episodes < 1:
        raise ValueError(f"suite_maps: episodes must be >= 1, got {episodes}")
    return [full[i % len(full)] for i in range(episodes)]


def suite_random_map(seed: int) -> Map:
    """The old suite's random map of ``seed`` (before the families): ``random_map(seed,
    SUITE_DENSITY)`` with one target at least :data:`SUITE_TARGET_DISTANCE` from the start, drawn
    from ``default_rng(seed)``."""
    m = random_map(seed, density=SUITE_DENSITY, n_targets=0)
    rng = np.random.default_rng(seed)
    start = [(m.start.x, m.start.y)]
    target = random_target(m, rng, SUITE_HALF_EXTENT, away_from=start, min_distance=SUITE_TARGET_DISTANCE)
    return m.with_targets([target])


def validation_maps(episodes: int) -> list[Map]:
    """``episodes`` held-out maps for validating during training: family maps round robin over the
    families (``family_map(FAMILIES[k % 9], VALIDATION_SEED + k // 9)`` for map ``k``): not the
    suite's seeds (so that picking the best policy by them does not tune it to the suite), and
    training draws its maps' seeds from [0, 2^31), so it meets one of them with negligible odds."""
    if episodes < 1:
        raise ValueError(f"validation_maps: episodes must be >= 1, got {episodes}")
    n = len(FAMILIES)
    return [family_map(FAMILIES[k % n], VALIDATION_SEED + k // n) for k in range(episodes)]


HELD_OUT_SKIP = 36  # validation maps training runs use (eval_episodes: 32 by default, the cells preset 27)
HELD_OUT_EPISODES = 54  # held-out maps: 6 per family


def held_out_maps() -> list[Map]:
    """The :data:`HELD_OUT_EPISODES` maps on which training runs, checkpoints and the reading of a
    policy are compared: ``validation_maps(HELD_OUT_SKIP + HELD_OUT_EPISODES)[HELD_OUT_SKIP:]``,
    family maps of validation seeds past those runs validate on (the first ``eval_episodes`` of
    :func:`validation_maps`: 27 for the ``cells`` preset, 32 by default; only the ``dagger``
    preset's 48 reach into them) and that the suite does not hold, so choosing on them tunes
    nothing to either."""
    return validation_maps(HELD_OUT_SKIP + HELD_OUT_EPISODES)[HELD_OUT_SKIP:]
