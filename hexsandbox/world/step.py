"""The toy world of the paper (§VI-A, SPEC §2): one batched stepping function over N worlds.

``step(robot, state, footholds, controller)`` executes one HLC step (one tripod step) in every
world: it plans the gait (``gait.py``), then, waypoint by waypoint, runs the leg controller's closed
loop tick by tick. After each tick:

- the feet follow from forward kinematics of the actual actuator lengths;
- the body pose is the rigid transform that best maps the stance feet's BCS positions onto their
  fixed world positions (3-D least squares); its residual is the foot slip;
- the robot is tested against the obstacles' exact shapes (actuators, feet including the swing
  foot's path since the last tick, the body), and for static stability.

Events end a world's step where they happen and freeze it there: ``"collision"`` (any part touching
an obstacle, or a foothold on an obstacle's footprint), ``"fall"`` (the COM leaves the stance
triangle by less than the margin), ``"unsafe"`` (footholds closer than the minimum distance, legs
crossing, or a waypoint outside the feasible workspace). Targets and rewards are not the world's
business: see ``hexsandbox.env``.

The world is headless: nothing here imports a GUI or web framework.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from hexsandbox.core.robot import (
    LEG_NAMES,
    LegIK,
    Robot,
    body_to_leg,
    feasible_leg,
    ik_leg,
    leg_points,
    leg_to_body,
    swing_legs,
)
from hexsandbox.world import geometry
from hexsandbox.world.gait import (
    GaitConfig,
    body_path,
    fit_planar,
    fit_rigid,
    matrix_to_rpy,
    rot_z,
    rotate2,
    segments_cross,
    stability_margin,
    swing_path,
    transform,
)
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.track import LegController, Trace, run_track

CLASH_EVENTS = ("collision", "fall", "unsafe")
# What a clash was, as ``StepInfo.part`` says: the first four touch an obstacle (``StepInfo.obstacle``).
CLASH_PARTS = ("foothold", "swing foot", "body", "leg",
               "footholds too close", "legs crossing", "fall", "workspace")  # fmt: skip
BODY = "the body"  # what :func:`robot_hits` names when the body touched
# Neighbouring legs around the body, for the legs-crossing test (leg order of LEG_NAMES).
NEIGHBOURS = ((0, 1), (1, 2), (2, 5), (5, 4), (4, 3), (3, 0))
_NEIGHBOUR_PAIRS = np.array(NEIGHBOURS).T  # (2, 6): each pair's first legs and second legs


@dataclass(frozen=True)
class WorldConfig:
    """Geometry of the robot's parts for clash tests, and the gait."""

    gait: GaitConfig = field(default_factory=GaitConfig)
    actuator_radius: float = 0.04  # actuators as capsules of this radius [m]
    foot_radius: float = 0.03  # foot (and lower leg) capsule radius [m]
    body_radius: float = 0.55  # the body as a disc round the hips [m]
    body_below_hips: float = 0.10  # body bottom below the hip plane [m]
    cull_radius: float = 2.2  # obstacles farther from the body at step start cannot be reached [m]


@dataclass(frozen=True)
class WorldState:
    """The robots of N worlds and their obstacles."""

    position: np.ndarray  # (N, 3) body origin in the world [m]
    rotation: np.ndarray  # (N, 3, 3) body -> world
    lengths: np.ndarray  # (N, 6, 3) actuator lengths [m]
    feet_body: np.ndarray  # (N, 6, 3) feet in BCS, forward kinematics of ``lengths`` [m]
    feet_world: np.ndarray  # (N, 6, 3) where each foot last stood on the ground [m]
    phase: np.ndarray  # (N,) int: 0 -> group A swings next, 1 -> group B
    obstacles: Obstacles

    @property
    def n(self) -> int:
        return len(self.phase)

    @property
    def body_pose(self) -> np.ndarray:
        """``(N, 6)``: x, y, z [m], roll, pitch, yaw [rad]."""
        return np.concatenate([self.position, matrix_to_rpy(self.rotation)], -1)

    def feet_in_world(self) -> np.ndarray:
        """Current feet ``(N, 6, 3)`` in the world (from the body pose and BCS feet)."""
        return transform(self.rotation, self.position, self.feet_body)

    def take(self, idx: np.ndarray) -> WorldState:
        """The worlds ``idx`` only."""
        return WorldState(
            self.position[idx], self.rotation[idx], self.lengths[idx], self.feet_body[idx],
            self.feet_world[idx], self.phase[idx], self.obstacles.take(idx),
        )  # fmt: skip


@dataclass
class StepInfo:
    """What happened in one step, per world."""

    event: np.ndarray  # (N,) object: None, "collision", "fall" or "unsafe"
    detail: np.ndarray  # (N,) object: a sentence saying what clashed, or ""
    part: np.ndarray  # (N,) object: what clashed, one of CLASH_PARTS, or ""
    obstacle: np.ndarray  # (N,) int: the obstacle it touched, or -1
    foot_slip: np.ndarray  # (N,) largest stance-fit residual over the step [m]
    llc_error: np.ndarray  # (N,) mean final foot-to-waypoint distance over the step [m]
    ticks: np.ndarray  # (N,) controller ticks this step took
    trajectory: dict[str, np.ndarray] | None = None  # per tick, (T, N, ...), when recorded


def reset_state(robot: Robot, start: np.ndarray, obstacles: Obstacles, cfg: WorldConfig) -> WorldState:
    """Robots standing in the reference stance at the nominal hip height, at planar poses ``start``
    ``(N, 3)`` (x, y, yaw)."""
    n = len(start)
    feet = np.broadcast_to(robot.reference_feet, (n, 6, 3)).copy()
    feet[..., 2] = -cfg.gait.hip_height
    rot = rot_z(start[:, 2])
    pos = np.stack([start[:, 0], start[:, 1], np.full(n, cfg.gait.hip_height)], -1)
    lengths = ik_leg(robot, body_to_leg(robot, feet)).lengths
    feet_world = transform(rot, pos, feet)
    return WorldState(pos, rot, lengths, feet, feet_world, np.zeros(n, dtype=np.int64), obstacles)


def robot_hits(
    robot: Robot,
    position: np.ndarray,
    rotation: np.ndarray,
    feet_body: np.ndarray,
    obstacles: Obstacles,
    cfg: WorldConfig,
    sol: LegIK | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The obstacle touching each robot as it stands, or -1; which part ("the body", "left_front
    actuator 2", ...), or ""; and a sentence saying so.

    Inputs ``(N, 3)``, ``(N, 3, 3)``, ``(N, 6, 3)``; ``sol``, the IK of the feet (N, 6) if known.
    Returns ``(N,)`` int and two ``(N,)`` object arrays.
    """
    n = len(position)
    pts = leg_points(robot, feet_body, sol)
    # The four capsules of each leg: u1-knee, knee-foot, u2-s2, u3-s3 (six legs each), in the world.
    ends = np.concatenate([pts[k] for k in ("u1", "knee", "u2", "u3", "knee", "foot", "s2", "s3")], -2)
    ends = transform(rotation, position, ends)
    a, b = ends[:, :24], ends[:, 24:]
    radius = np.repeat([cfg.actuator_radius, cfg.foot_radius, cfg.actuator_radius, cfg.actuator_radius], 6)
    seg = geometry.segment_hits(obstacles, a, b, radius)  # (N, 24)
    bottom = position[:, 2] - cfg.body_below_hips
    body = geometry.disc_hits(obstacles, position[:, :2], cfg.body_radius, bottom)
    hit = np.full(n, -1)
    what = np.full(n, "", dtype=object)
    detail = np.full(n, "", dtype=object)
    parts = ("actuator 1", "foot", "actuator 2", "actuator 3")
    for i in np.flatnonzero((seg >= 0).any(1) | (body >= 0)):
        if body[i] >= 0:
            hit[i], what[i] = body[i], BODY
        else:
            j = int(np.flatnonzero(seg[i] >= 0)[0])
            hit[i], what[i] = seg[i, j], f"{LEG_NAMES[j % 6]} {parts[j // 6]}"
        detail[i] = f"{what[i]} touched obstacle {hit[i]}"
    return hit, what, detail


def legs_cross(robot: Robot, feet_xy: np.ndarray, t1: np.ndarray, yaw1: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: whether the hip-to-foot lines of some neighbouring legs intersect in the body's
    end pose (translation ``t1 (N, 2)``, yaw ``yaw1 (N,)``), the feet ``feet_xy (N, 6, 2)`` given in
    the frame the pose is measured in."""
    feet_end = rotate2(feet_xy - t1[:, None], -yaw1[:, None])
    i, j = _NEIGHBOUR_PAIRS
    hips = robot.hips[:, :2]
    return segments_cross(hips[i], feet_end[:, i], hips[j], feet_end[:, j]).any(1)


def _plan_checks(
    robot: Robot, state: WorldState, after: np.ndarray, swing: np.ndarray, p1: np.ndarray, yaw1: np.ndarray,
    cfg: WorldConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Events known before the step starts: footholds on obstacles, too close, legs crossing.
    Returns event, detail, part, obstacle, as in :class:`StepInfo`."""
    n = state.n
    event = np.full(n, None, dtype=object)
    detail = np.full(n, "", dtype=object)
    part = np.full(n, "", dtype=object)
    obstacle = np.full(n, -1)
    rows = np.arange(n)[:, None]
    on = geometry.footprint_hits(state.obstacles, after[rows, swing, :2], cfg.foot_radius)  # (N, 3)
    d = np.linalg.norm(after[:, :, None, :2] - after[:, None, :, :2], axis=-1) + 1e9 * np.eye(6)
    close = d.min((1, 2)) < cfg.gait.min_foot_distance
    crossing = legs_cross(robot, after[..., :2], p1[:, :2], yaw1)
    for w in np.flatnonzero((on >= 0).any(1) | close | crossing):
        if (on[w] >= 0).any():
            k = int(np.flatnonzero(on[w] >= 0)[0])
            event[w], part[w], obstacle[w] = "collision", "foothold", on[w, k]
            detail[w] = f"the {LEG_NAMES[swing[w, k]]} foothold is on obstacle {on[w, k]}"
        elif close[w]:
            event[w], part[w] = "unsafe", "footholds too close"
            detail[w] = "two footholds are closer than the minimum distance"
        elif crossing[w]:
            event[w], part[w], detail[w] = "unsafe", "legs crossing", "the legs would cross"
    return event, detail, part, obstacle


@dataclass(frozen=True)
class StepPlan:
    """What one tripod step asks of every world, before any leg moves (shared by the kinematic world
    and the physics world, ``hexsandbox.physics``): footholds, the body's target pose, the plan
    checks' events and the waypoints of all six feet."""

    swing: np.ndarray  # (N, 3) the swing legs
    stance: np.ndarray  # (N, 3) the stance legs
    footholds_world: np.ndarray  # (N, 3, 3) the swing feet's footholds in the world, on the ground [m]
    target_position: np.ndarray  # (N, 3) the body's target position after the step [m]
    target_yaw: np.ndarray  # (N,) and its yaw [rad]
    event: np.ndarray  # (N,) object: the plan checks' event (None if clear), as StepInfo
    detail: np.ndarray  # (N,) object: their sentence
    part: np.ndarray  # (N,) object: their CLASH_PARTS entry
    obstacle: np.ndarray  # (N,) int: the obstacle a foothold is on, or -1
    world_waypoints: np.ndarray  # (N, K, 6, 3) every foot's waypoints in the world [m]
    leg_waypoints: np.ndarray  # (K, N * 6, 3) every foot's waypoints in its leg frame, on the body path [m]
    waypoint_ik: LegIK  # (K, N * 6) their IK
    reachable: np.ndarray  # (N, K) bool: every leg's waypoint k is feasible


def plan_step(robot: Robot, state: WorldState, footholds: np.ndarray, cfg: WorldConfig) -> StepPlan:
    """The gait plan of one tripod step in every world (``gait.py``) and its checks.
    ``footholds`` ``(N, 3, 2)``: as for :func:`step`."""
    gait = cfg.gait
    n = state.n
    rows = np.arange(n)[:, None]
    swing = swing_legs(state.phase)  # (N, 3)
    stance = swing_legs(1 - state.phase)
    rpy0 = matrix_to_rpy(state.rotation)
    pos0 = state.position

    # The footholds in the world, on the ground, and the body's target pose after the step.
    xy = pos0[:, None, :2] + rotate2(footholds, rpy0[:, 2:3])
    fh_world = np.concatenate([xy, np.zeros_like(xy[..., :1])], -1)
    after = state.feet_world.copy()
    after[rows, swing] = fh_world
    t1, yaw1 = fit_planar(robot.reference_feet[:, :2], after[..., :2])
    p1 = np.concatenate([t1, np.full((n, 1), gait.hip_height)], -1)
    rpy1 = np.stack([np.zeros(n), np.zeros(n), yaw1], -1)
    event, detail, part, obstacle = _plan_checks(robot, state, after, swing, p1, yaw1, cfg)

    # Waypoints of all six feet in BCS: swing rectangles, stance feet fixed in the world.
    k_total = gait.waypoints
    bpos, brot = body_path(pos0, rpy0, p1, rpy1, k_total)
    world_wp = np.broadcast_to(state.feet_world[:, None], (n, k_total, 6, 3)).copy()
    world_wp[rows, :, swing] = swing_path(state.feet_world[rows, swing], fh_world, gait).transpose(0, 2, 1, 3)
    body_wp = np.matmul(world_wp - bpos[:, :, None], brot)  # R^T (p - t), row-vector form
    leg_wp = body_to_leg(robot, body_wp).transpose(1, 0, 2, 3).reshape(k_total, n * 6, 3)  # (K, N*6, 3)
    wp_ik = ik_leg(robot, leg_wp)
    reachable = feasible_leg(robot, wp_ik).reshape(k_total, n, 6).all(-1).T  # (N, K)
    return StepPlan(
        swing, stance, fh_world, p1, yaw1, event, detail, part, obstacle, world_wp, leg_wp, wp_ik, reachable
    )


def step(
    robot: Robot,
    state: WorldState,
    footholds: np.ndarray,
    controller: LegController,
    cfg: WorldConfig,
    record: bool = False,
) -> tuple[WorldState, StepInfo]:
    """One tripod step in every world. ``footholds`` ``(N, 3, 2)``: the swing feet's footholds
    (x, y) in BCS at the step's start, for the legs ``robot.groups[phase]`` in that order.

    In stages: the gait plan and its checks (:func:`plan_step`), the leg controller's closed loop
    (:func:`_closed_loop`), the toy physics of every tick (:func:`_tick_physics`), each world's
    first event (:func:`_first_events`) and its state at the tick it stopped at
    (:func:`_stopped_state`). ``record``: keep the tick-by-tick trajectory in ``StepInfo``."""
    n = state.n
    plan = plan_step(robot, state, footholds, cfg)
    trace, feet_body = _closed_loop(robot, state, plan, controller)
    ticks = _tick_physics(robot, state, plan, trace, feet_body, cfg)
    event, detail, part, obstacle, end = _first_events(plan, trace, ticks, cfg, n)
    new_state = _stopped_state(state, plan, trace, ticks, feet_body, event, end)
    slip = np.zeros(n)
    upto = ticks.tt <= end[ticks.ww]
    np.maximum.at(slip, ticks.ww[upto], ticks.slip[upto])
    err = trace.error.reshape(cfg.gait.waypoints, n, 6)
    info = StepInfo(
        event=event,
        detail=detail,
        part=part,
        obstacle=obstacle,
        foot_slip=slip,
        llc_error=err.mean((0, 2)),
        ticks=end + 1,
        trajectory={
            "body_pose": np.concatenate([ticks.position, matrix_to_rpy(ticks.rotation)], -1),
            "feet_body": feet_body,
            "actuator_lengths": trace.lengths.reshape(len(trace.waypoint), n, 6, 3),
        }
        if record
        else None,
    )
    return new_state, info


def _closed_loop(
    robot: Robot, state: WorldState, plan: StepPlan, controller: LegController
) -> tuple[Trace, np.ndarray]:
    """The leg controller's closed loop through all the plan's waypoints (it only sees BCS
    targets): its trace, and the feet in BCS after every tick ``(T, N, 6, 3)`` [m]."""
    trace = run_track(
        controller, robot, state.lengths.reshape(-1, 3), body_to_leg(robot, state.feet_body).reshape(-1, 3),
        plan.leg_waypoints, plan.waypoint_ik,
    )  # fmt: skip
    return trace, leg_to_body(robot, trace.feet.reshape(len(trace.waypoint), state.n, 6, 3))


@dataclass(frozen=True)
class _Ticks:
    """The toy physics of every tick of a step. Only the ``P`` (tick, world) pairs where some leg
    moved are worked out (``tt``, ``ww``, tick-major); the per-pair arrays are indexed by pair."""

    tt: np.ndarray  # (P,) each pair's tick
    ww: np.ndarray  # (P,) and world
    position: np.ndarray  # (T, N, 3) the body's position at every tick [m]
    rotation: np.ndarray  # (T, N, 3, 3) and its rotation, body -> world
    swing_world: np.ndarray  # (T, N, 3, 3) the swing feet in the world [m]
    slip: np.ndarray  # (P,) the stance fit's residual [m]
    hit: np.ndarray  # (P,) int: the obstacle the robot touched, or -1 (:func:`robot_hits`)
    what: np.ndarray  # (P,) object: the part that touched it
    why: np.ndarray  # (P,) object: and the sentence saying so
    path: np.ndarray  # (P, 3) int: the obstacle each swing foot's path since the last tick hit, or -1
    margin: np.ndarray  # (P,) the body's static stability margin in the stance triangle [m]


def _tick_physics(
    robot: Robot, state: WorldState, plan: StepPlan, trace: Trace, feet_body: np.ndarray, cfg: WorldConfig
) -> _Ticks:
    """Toy physics, for every tick at once (a tick's body pose depends only on that tick's feet
    ``feet_body (T, N, 6, 3)``): the stance feet do not move in the world, the body is their 3-D
    least-squares fit; then the clash tests and the static stability margin of each pair."""
    n = state.n
    rows = np.arange(n)[:, None]
    swing, stance = plan.swing, plan.stance
    t_total = len(trace.waypoint)
    stance_world = state.feet_world[rows, stance]  # (N, 3, 3)
    tt, ww = np.nonzero(trace.moved.reshape(t_total, n, 6).any(-1))  # the P pairs, tick-major
    pairs = np.arange(len(tt))
    feet_p = feet_body[tt, ww]  # (P, 6, 3)
    pos_p, rot_p, slip_p = fit_rigid(feet_p[pairs[:, None], stance[ww]], stance_world[ww])
    # The pose at every (tick, world): that of the world's latest pair so far, or the start pose.
    latest = np.full((t_total, n), -1)
    latest[tt, ww] = pairs
    latest = np.maximum.accumulate(latest, axis=0)
    started = (latest >= 0)[..., None]
    position = np.where(started, pos_p[latest], state.position)  # (T, N, 3)
    rotation = np.where(started[..., None], rot_p[latest], state.rotation)  # (T, N, 3, 3)
    # Clash tests against the obstacles the robot can reach during this step.
    near = state.obstacles.near(state.position[:, :2], cfg.cull_radius).take(ww)
    # The controller's own IK of the feet, where it has one, spares working it out again.
    sol_p = None
    if trace.ik is not None:
        sol_p = trace.ik.map(lambda a: a.reshape(t_total, n, 6, *a.shape[2:])[tt, ww])
    hit_p, what_p, why_p = robot_hits(robot, pos_p, rot_p, feet_p, near, cfg, sol_p)
    # The swing feet's path since the previous tick.
    swing_world = transform(rotation, position, feet_body[:, np.arange(n)[:, None], swing])  # (T, N, 3, 3)
    swing_prev = np.concatenate([state.feet_world[rows, swing][None], swing_world[:-1]], 0)
    path_p = geometry.segment_hits(near, swing_prev[tt, ww], swing_world[tt, ww], cfg.foot_radius)  # (P, 3)
    margin_p = stability_margin(pos_p[:, :2], stance_world[ww][..., :2])
    return _Ticks(tt, ww, position, rotation, swing_world, slip_p, hit_p, what_p, why_p, path_p, margin_p)


def _first_events(
    plan: StepPlan, trace: Trace, ticks: _Ticks, cfg: WorldConfig, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first event of each world the plan let start, tick by tick: collision before fall
    before unsafe. Returns event, detail, part, obstacle (as in :class:`StepInfo`, the plan
    checks' where they found one) and ``(N,)`` the tick each world stopped at (-1: it never
    moved)."""
    event, detail = plan.event.copy(), plan.detail.copy()
    part, obstacle = plan.part.copy(), plan.obstacle.copy()
    alive = event == None  # noqa: E711 (elementwise on an object array)
    tt, ww = ticks.tt, ticks.ww
    k_total = cfg.gait.waypoints
    ticks_k = trace.waypoint
    t_total = len(ticks_k)
    never = t_total

    def first_tick(flags: np.ndarray) -> np.ndarray:
        out = np.full(n, never)
        np.minimum.at(out, ww[flags], tt[flags])
        return out

    collide = (ticks.hit >= 0) | (ticks.path >= 0).any(-1)
    waypoint_tick = np.searchsorted(ticks_k, np.arange(k_total))[None]  # (1, K) each waypoint's first tick
    unsafe_tick = np.where(~plan.reachable, waypoint_tick, never)  # (N, K)
    first = {
        "collision": first_tick(collide),
        "fall": first_tick(ticks.margin < cfg.gait.stability_margin),
        "unsafe": unsafe_tick.min(1) if k_total else np.full(n, never),
    }
    pair_at = np.full((t_total, n), -1)
    pair_at[tt, ww] = np.arange(len(tt))
    end = np.where(alive, t_total - 1, -1)  # the tick each world stops at; -1: it never moved
    for w in np.flatnonzero(alive):
        name = min(first, key=lambda e: first[e][w])
        t = int(first[name][w])
        if t >= never:
            continue
        event[w], end[w] = name, t
        j = pair_at[t, w]
        if name == "collision" and ticks.hit[j] >= 0:
            detail[w], obstacle[w] = ticks.why[j], ticks.hit[j]
            part[w] = "body" if ticks.what[j] == BODY else "leg"
        elif name == "collision":
            leg = int(np.flatnonzero(ticks.path[j] >= 0)[0])
            part[w], obstacle[w] = "swing foot", ticks.path[j, leg]
            detail[w] = f"the {LEG_NAMES[plan.swing[w, leg]]} swing foot touched obstacle {obstacle[w]}"
        elif name == "fall":
            part[w] = "fall"
            detail[w] = f"the centre of mass left the stance triangle (margin {ticks.margin[j]:.3f} m)"
        else:
            part[w] = "workspace"
            detail[w] = f"a waypoint is outside the workspace (waypoint {int(ticks_k[t])})"
    return event, detail, part, obstacle, end


def _stopped_state(
    state: WorldState, plan: StepPlan, trace: Trace, ticks: _Ticks, feet_body: np.ndarray, event: np.ndarray,
    end: np.ndarray,
) -> WorldState:  # fmt: skip
    """Each world's state at the tick ``end (N,)`` it stopped at (its last tick, or its event's;
    -1: the start state), from the feet in BCS ``feet_body (T, N, 6, 3)`` and the ticks' poses.
    The swing feet stand on their footholds, and the phase turns, only where no event ended the
    step."""
    n = state.n
    rows = np.arange(n)[:, None]
    swing = plan.swing
    alive = event == None  # noqa: E711
    t_total = len(trace.waypoint)
    lengths_t = trace.lengths.reshape(t_total, n, 6, 3)
    moved = end >= 0
    at = np.maximum(end, 0), np.arange(n)

    def pick(per_tick: np.ndarray, before: np.ndarray) -> np.ndarray:
        return np.where(moved.reshape((n,) + (1,) * (before.ndim - 1)), per_tick[at], before)

    feet_world = state.feet_world.copy()
    feet_world[rows, swing] = np.where(alive[:, None, None], ticks.swing_world[at], feet_world[rows, swing])
    return replace(
        state,
        position=pick(ticks.position, state.position),
        rotation=pick(ticks.rotation, state.rotation),
        lengths=pick(lengths_t, state.lengths),
        feet_body=pick(feet_body, state.feet_body),
        feet_world=feet_world,
        phase=np.where(alive, 1 - state.phase, state.phase),
    )
