"""The standard evaluation suite: the maps every policy is scored on, fixed once for all runs.

``hexsandbox eval --maps suite`` and the README's tables use it. It has two parts:

- :data:`SUITE_SEEDS` random maps (``hexsandbox.maps.random_map``) at :data:`SUITE_DENSITY`, each
  with one random target: the bulk of the score, on the training distribution's kind of map but
  denser, where walking straight at the target usually fails.
- :data:`HANDMADE`, the shipped maps that each test one skill the paper claims (listed there).

The hand-made maps come first, then the random ones, so that even a short run (``suite_maps(8)``)
tests every skill; the full suite is ``len(HANDMADE) + len(SUITE_SEEDS)`` = 104 maps.
"""

from __future__ import annotations

from hexsandbox.maps import Map, builtin_map, random_map

# Obstacles per m² of the 12 m arena (about 17 obstacles, half of them low). Measured on seeds
# 1000-1099 with the exact leg controller, up to 200 steps (success = first target reached): greedy
# 53 % at 0.08, 48 % at 0.10, 47 % at 0.12, 41 % at 0.15; the planner 97 %, 98 %, 94 %, 92 %.
# (Measured before the greedy rule learned to shorten its stride while turning; re-measure with
# `hexsandbox eval --compare planner,greedy --maps suite`.) 0.12 keeps most maps passable round
# every obstacle while straight lines mostly fail.
SUITE_DENSITY = 0.12
SUITE_SEEDS = tuple(range(1000, 1100))  # seeds of the suite's random maps; training uses other seeds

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
    full += [random_map(seed, density=SUITE_DENSITY, n_targets=1) for seed in SUITE_SEEDS]
    if episodes is None:
        return full
    if episodes < 1:
        raise ValueError(f"suite_maps: episodes must be >= 1, got {episodes}")
    return [full[i % len(full)] for i in range(episodes)]
