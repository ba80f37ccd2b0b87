"""The stance a tripod step leaves, chosen among the candidate footholds of the three swing legs:
of the combinations that pass the world's checks (``hexsandbox.controllers.stance_checks``: what
the world would refuse), the one the preferences here rank first: the candidates' scores, the body
target's clearance from the tall obstacles and its depth in the support triangles, near the target
the approach to it, farther off the pull toward it (:func:`target_pull`, :func:`way_clear`).

Used by the candidate-cell actor (``hexsandbox.controllers.networks.CellActor.stable_footholds``).
Numpy, batched over observations.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from hexsandbox.controllers.footholds import LOW_KNEE
from hexsandbox.controllers.stance_checks import combinations, dilate_cells, passing_stances, robot_contacts
from hexsandbox.core.obs import COARSE_CELLS, COARSE_RES, FINE_CELLS, FINE_RES, FINE_SIZE, OBS_SLICES
from hexsandbox.core.robot import Robot
from hexsandbox.world.step import WorldConfig

CLEAR_COMBINATIONS = 4  # the best-scoring stances the robot check looks at first
CONTACT_WEIGHT = 1e12  # score per contact point: far more than any score (lexicographic)
BODY_CLEARANCE = 0.95  # [m] from the body target to the nearest tall obstacle's cell, where it can be
CLEARANCE_WEIGHT = 1e3  # score per metre that the body target lies closer than BODY_CLEARANCE
# Closer than HARD_CLEARANCE to a tall cell a body target pays HARD_CLEARANCE_WEIGHT per metre: more
# than the approach's, less than a contact, so that near the target the robot walks round a tree
# instead of straight at the target past it. Without it, the approach (APPROACH_WEIGHT, which
# outweighs CLEARANCE_WEIGHT) walked the robot in beside a tree until every step on touched it and
# only stepping in place was clear; it then stepped in place for the rest of the episode, or until
# the learned LLC's drift of a few millimetres per step made that touch too (traced on fresh forest
# maps: forest-30012, 0.9 m from the target with a tree 0.7 m beside the body, 43 steps in place,
# then a clash; forest-30052, 121 steps in place). Every family map has a way to its targets at
# least 1 m from the tall obstacles (``hexsandbox.core.families.PASSAGE_HALF_WIDTH``), which a body
# target 0.8 m from the cells' centres leaves room for. Chosen on fresh forest maps and the 432
# validation maps, against 0.7 (README).
HARD_CLEARANCE = 0.8  # [m]
HARD_CLEARANCE_WEIGHT = 1e9  # score per metre that the body target lies closer than HARD_CLEARANCE
# [m] the depth in both support triangles preferred where a stance can have it: in physics
# (``hexsandbox.physics``) the stance legs' servos push against each other as the swing tripod lifts
# off, which moves the centre of pressure by some centimetres and unloads a foot of a stance only
# 5 cm deep (traced; README, physics check). Chosen on validation maps in both worlds (0.10 raised
# the kinematic clashes).
DEEP_MARGIN = 0.08
DEPTH_WEIGHT = 1e3  # score per metre that the body target lies shallower than DEEP_MARGIN
APPROACH = 1.2  # [m] within this of the target the stance nearest to it comes first
APPROACH_WEIGHT = 1e6  # score per metre from it there: more than any candidate's, less than a contact
# Within APPROACH a stance shallower than NEAR_DEEP_MARGIN in either triangle pays NEAR_DEPTH_WEIGHT
# per metre: more than the approach (a centimetre of depth outweighs a metre nearer the target), less
# than HARD_CLEARANCE's and a contact. The approach outweighs DEPTH_WEIGHT a thousand times, and near
# the target the robot took the stance nearest it however shallow: in physics every fall on 108
# validation maps (60 steps; forest-5024, wall_gaps-5032, open-5033) came in a stance placed near
# the target 5.1-5.4 cm deep (traced). With the floor at DEEP_MARGIN the robot froze 1.05 m from a
# target on a fresh forest map, each step 1-3 mm (forest-35046). Chosen on validation maps in both
# worlds and fresh maps (README).
NEAR_DEEP_MARGIN = 0.065  # [m]
NEAR_DEPTH_WEIGHT = 1e8
# Farther from the target the stance nearer to it gains PULL_WEIGHT per metre within PULL_RADIUS,
# FAR_PULL_WEIGHT beyond, where the straight line to it crosses no tall cell of the coarse map: the
# network's own steps circle a target beside it at 1.5-2.5 m, striding on with turns that alternate
# between the tripods (traced on validation maps), and the teacher labels those states no better.
# Below a stance's clearance and depth terms (1e3 per metre), above the scores' differences between
# a leg's best candidates (about 1). Chosen on the 432 validation maps (README).
PULL_RADIUS = 2.0  # [m]
PULL_WEIGHT = 300.0  # score per metre of the body target's distance to the target, within PULL_RADIUS
FAR_PULL_WEIGHT = 10.0  # the same beyond it
SIGHT_SPARE = 0.4  # [m] the line is looked at up to this short of the target (which may stand by a wall)
_SIGHT_STEPS = np.arange(0.0, COARSE_CELLS * COARSE_RES / 2 - 0.05, COARSE_RES / 4)  # along the line [m]
# [m] how far to either side of the straight line to the target the robot's way must be clear
# (``way_clear``) for a step of the greedy rule to be offered beyond PULL_RADIUS
# (``CellActor.stable_footholds``): the feet's half-width. The line alone grazes a wall's end
# beside a dead end, where that step leads the robot back in (traced on fresh maps: 5 of 16
# dead ends without a target, none with the band).
SIGHT_WIDTH = 0.8
# The coarse map's cell centres (cells, 2) [m] (BCS; row-major as in the observation), and the same
# turned a quarter back: ``d @ _COARSE_NORMALS.T`` is each centre's offset across a direction ``d``.
_COARSE_CENTRES = np.stack(np.meshgrid(*(np.arange(COARSE_CELLS),) * 2, indexing="ij"), -1).reshape(-1, 2)
_COARSE_CENTRES = (_COARSE_CENTRES + 0.5) * COARSE_RES - COARSE_CELLS * COARSE_RES / 2
_COARSE_NORMALS = np.stack([_COARSE_CENTRES[:, 1], -_COARSE_CENTRES[:, 0]], -1)


def target_pull(obs: np.ndarray) -> np.ndarray:
    """``(B,)``: per metre of the body target's distance to the target, what a stance pays in
    :func:`stance_choice` (besides :data:`APPROACH`'s rule): :data:`PULL_WEIGHT` within
    :data:`PULL_RADIUS`, :data:`FAR_PULL_WEIGHT` beyond, and nothing where the straight line to
    the target crosses a tall cell of the coarse map (a wall or tree between: walking straight at
    it would hold the robot there, as in a dead end). ``obs (B, 1759)``."""
    goal = obs[:, OBS_SLICES["goal"]].astype(np.float64)
    dist = np.sqrt(np.einsum("bi,bi->b", goal, goal))
    # The line's points (B, S, 2), all inside the coarse map (S ends short of its half-width).
    xy = goal[:, None, :] * (_SIGHT_STEPS / np.maximum(dist, 1e-9)[:, None])[..., None]
    ij = ((xy + COARSE_CELLS * COARSE_RES / 2) * (1.0 / COARSE_RES)).astype(np.intp)
    cell = FINE_SIZE + ij[..., 0] * COARSE_CELLS + ij[..., 1]  # (B, S) into the observation
    tall = obs[np.arange(len(obs))[:, None], cell] > LOW_KNEE
    blocked = (tall & (_SIGHT_STEPS <= (dist - SIGHT_SPARE)[:, None])).any(-1)
    pull = np.where(dist <= PULL_RADIUS, PULL_WEIGHT, FAR_PULL_WEIGHT)
    return np.where(blocked, 0.0, pull)


def way_clear(obs: np.ndarray) -> np.ndarray:
    """``(B,)`` bool: whether no tall cell of the coarse map lies on the robot's way to the
    target: with its centre ahead, no farther than :data:`SIGHT_SPARE` short of the target, and
    within :data:`SIGHT_WIDTH` and half a cell of the straight line there (``obs (B, 1759)``)."""
    goal = obs[:, OBS_SLICES["goal"]].astype(np.float64)
    dist = np.sqrt(np.einsum("bi,bi->b", goal, goal))
    ahead = goal / np.maximum(dist, 1e-9)[:, None]  # (B, 2)
    along, across = ahead @ _COARSE_CENTRES.T, ahead @ _COARSE_NORMALS.T  # (B, cells) [m]
    on_way = (along >= 0.0) & (along <= (dist - SIGHT_SPARE)[:, None])
    on_way &= np.abs(across) < SIGHT_WIDTH + COARSE_RES / 2
    return ~(on_way & (obs[:, FINE_SIZE : FINE_SIZE + COARSE_CELLS**2] > LOW_KNEE)).any(-1)


def stance_choice(
    feet: np.ndarray, swing: np.ndarray, candidates: np.ndarray, scores: np.ndarray, tall: np.ndarray,
    robot: Robot, tall_height: np.ndarray | None = None, world: WorldConfig | None = None,
    goal: np.ndarray | None = None, pull: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The three swing legs' footholds chosen together so that the robot stands, by the world's own rules
    (``hexsandbox.world.gait``, ``hexsandbox.world.step``) with some room to spare.

    ``feet (B, 6, 2)``: the feet now (BCS); ``swing (B, 3)``: the swing legs; ``candidates (B, 3, P,
    2)``: each swing leg's candidate footholds, ``scores (B, 3, P)`` their scores (``-inf``:
    refused); ``tall (B, 40, 40)`` bool: the fine map's tall cells. Of the ``P ** 3`` combinations,
    those pass whose body target (the centroid of the six feet after the step, where the gait's 2-D
    fit of the nominal stance puts the body) lies at least
    :data:`~hexsandbox.controllers.stance_checks.STABILITY_MARGIN` inside both support triangles
    (the feet standing during the step, and the new footholds, which stand during the next), whose
    feet keep :data:`~hexsandbox.controllers.stance_checks.MIN_FOOT_DISTANCE` apart and whose
    neighbouring legs' hip-to-foot lines do not cross in the end pose
    (:func:`~hexsandbox.controllers.stance_checks.passing_stances`). The one taken has the highest
    total score less :data:`CLEARANCE_WEIGHT` per metre its body target comes closer than
    :data:`BODY_CLEARANCE` to a tall cell (:data:`HARD_CLEARANCE_WEIGHT` per metre closer than
    :data:`HARD_CLEARANCE`) and :data:`DEPTH_WEIGHT` per metre it lies shallower than
    :data:`DEEP_MARGIN` in either triangle.
    With ``tall_height`` (``(B, S, S)``, as for
    :func:`~hexsandbox.controllers.stance_checks.robot_contacts`), the best that pass go
    through the robot check (the robot's parts against the tall obstacles, the actuators' lower
    ends against the low ones, and the legs' workspace, in ``world``'s geometry:
    :func:`_check_robot`), and the best of those with the fewest contacts is taken.
    With ``goal (B, 2)`` (the target, BCS) within :data:`APPROACH`, the stance whose body target
    comes nearest to it comes first (after the contacts) among those at least
    :data:`NEAR_DEEP_MARGIN` deep in both triangles: near the target the robot walks onto it
    instead of circling it, on stances deep enough to stand in physics. Farther from it, ``pull
    (B,)`` (:func:`target_pull`) is what a stance pays per metre of its body target's distance to
    the target.
    Returns the footholds ``(B, 3, 2)`` and whether any combination passed ``(B,)`` (where none did,
    the footholds are the combination of each leg's first candidate)."""
    world = world or WorldConfig()
    b, _, p, _ = candidates.shape
    rows = np.arange(b)
    combo = combinations(p)  # (C, 3)
    c = len(combo)
    legs = np.arange(3)
    new = candidates[:, legs, combo]  # (B, C, 3, 2)
    total = scores[:, legs, combo].sum(-1)  # (B, C)
    standing = np.ones((b, 6), dtype=bool)
    standing[rows[:, None], swing] = False
    stance = feet[standing].reshape(b, 3, 2)
    centre = (stance.sum(1)[:, None] + new.sum(2)) / 6.0  # (B, C, 2)
    margin, w, k, t1, yaw1 = passing_stances(feet, swing, stance, new, centre, np.isfinite(total), robot)
    fits = np.zeros((b, c, 2)), np.zeros((b, c))  # the body's end pose of each that passed
    fits[0][w, k], fits[1][w, k] = t1, yaw1
    passed = np.full((b, c), -np.inf)
    passed[w, k] = _preferred(total, margin, centre, w, k, tall, goal, pull)
    if tall_height is not None:
        _check_robot(passed, combo, p, feet, swing, new, tall_height, robot, world, fits)
    best = passed.argmax(-1)
    return new[rows, best], np.isfinite(passed).any(-1)


def _preferred(
    total: np.ndarray, margin: np.ndarray, centre: np.ndarray, w: np.ndarray, k: np.ndarray,
    tall: np.ndarray, goal: np.ndarray | None, pull: np.ndarray | None,
) -> np.ndarray:  # fmt: skip
    """``(P,)``: the ranking of :func:`stance_choice` of the stances that passed (flat indices ``w,
    k``): their candidates' ``total (B, C)`` score, less the body target's (``centre (B, C, 2)``)
    clearance and depth (``margin (B, C)``) terms and, with ``goal``, the approach or the pull."""
    clearance = tall_distance(tall, w, centre[w, k])
    out = (total[w, k] - CLEARANCE_WEIGHT * np.maximum(BODY_CLEARANCE - clearance, 0.0)
           - HARD_CLEARANCE_WEIGHT * np.maximum(HARD_CLEARANCE - clearance, 0.0)
           - DEPTH_WEIGHT * np.maximum(DEEP_MARGIN - margin[w, k], 0.0))  # fmt: skip
    if goal is not None:  # near the target, the step that comes nearest to it (before the robot check)
        near = (_norm(goal) <= APPROACH)[w]
        if near.any():
            wn, kn = w[near], k[near]
            shallow = np.maximum(NEAR_DEEP_MARGIN - margin[wn, kn], 0.0)
            out[near] -= APPROACH_WEIGHT * _norm(centre[wn, kn] - goal[wn]) + NEAR_DEPTH_WEIGHT * shallow
        if pull is not None:
            far = ~near & (pull[w] > 0)
            wf, kf = w[far], k[far]
            out[far] -= pull[wf] * _norm(centre[wf, kf] - goal[wf])
    return out


def _norm(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` of real ``v (..., 2)``, its own arithmetic without its wrapper."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def _check_robot(
    passed: np.ndarray, combo: np.ndarray, p: int, feet: np.ndarray, swing: np.ndarray, new: np.ndarray,
    tall_height: np.ndarray, robot: Robot, world: WorldConfig,
    fits: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:  # fmt: skip
    """The robot check of :func:`stance_choice`, in place on ``passed (B, C)`` (the combinations'
    totals, ``-inf`` for those that failed): the :data:`CLEAR_COMBINATIONS` best (the best first,
    the others only where it touches, since a clear best is taken anyway); where all of them touch,
    also the best one's variants with some of its legs stepping in place (candidate ``p - 1``).
    Where any was checked, only the checked ones stay, each less :data:`CONTACT_WEIGHT` per contact
    (:func:`robot_contacts`): the fewest contacts first, then the score. ``fits``: the body's end
    pose of each combination (``(B, C, 2)`` and ``(B, C)``), if at hand."""
    b, c = passed.shape
    rows = np.arange(b)
    order = np.argsort(-passed, -1)[:, :CLEAR_COMBINATIONS]  # (B, R)
    count = np.full((b, c), -1)  # contacts of the checked combinations, -1: not checked
    # Once per observation for all stages (and only where some obstacle is tall).
    dilated = dilate_cells(tall_height) if tall_height.any() else tall_height
    for stage in range(3):
        todo = np.isfinite(passed[rows, order[:, 0]]) & ~(count == 0).any(-1)
        if not todo.any():
            break
        if stage == 0:  # the best
            w, k = rows[todo], order[todo, 0]
        elif stage == 1:  # the next best
            w, k = np.repeat(rows[todo], order.shape[1] - 1), order[todo, 1:].ravel()
        else:
            top = combo[order[todo, 0]]  # (b', 3) the best one's candidates
            variant = np.where(combinations(2) == 0, top[:, None], p - 1)  # (b', 8, 3): 1 steps in place
            w = np.repeat(rows[todo], len(variant[0]))
            k = np.ravel_multi_index(tuple(np.moveaxis(variant, -1, 0)), (p, p, p)).ravel()  # as combo
        keep = np.isfinite(passed[w, k]) & (count[w, k] < 0)
        w, k = w[keep], k[keep]
        if len(w):
            fit = None if fits is None else (fits[0][w, k], fits[1][w, k])
            count[w, k] = robot_contacts(feet[w], swing[w], new[w, k], tall_height[w], robot, world,
                                         dilated[w], fit)  # fmt: skip
    checked = count >= 0
    passed[:] = np.where(checked.any(-1, keepdims=True),
                         np.where(checked, passed - CONTACT_WEIGHT * count, -np.inf), passed)  # fmt: skip


def tall_distance(tall: np.ndarray, row: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(P,)`` [m]: from each point ``(P, 2)`` (BCS) of observation ``row (P,)`` to the nearest tall
    cell's centre of its fine map (``tall (B, 40, 40)``), read off a Euclidean distance transform at
    the point's cell (``inf`` without tall cells)."""
    half = FINE_CELLS * FINE_RES / 2
    out = np.full(len(points), np.inf)
    for v in np.flatnonzero(tall.any((1, 2))):  # the observations with tall cells
        at = row == v
        if at.any():
            ij = np.clip(np.floor((points[at] + half) / FINE_RES).astype(int), 0, FINE_CELLS - 1)
            out[at] = (distance_transform_edt(~tall[v]) * FINE_RES)[ij[:, 0], ij[:, 1]]
    return out
