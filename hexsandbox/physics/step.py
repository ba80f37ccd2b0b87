"""The physics world's step: the kinematic world's contract (``hexsandbox.world.step.step``) on N
MuJoCo worlds.

``PhysicsWorld(robot).step(robot, state, footholds, controller, cfg)`` plans the step exactly as
the kinematic world does (``plan_step``: footholds, the body's target pose, the plan checks, every
foot's waypoints), turns the plan into a target per foot per controller tick (``timing.py``: one
HLC step is ``K * seconds_per_waypoint`` of simulated time), and every ``control_period`` gives the
leg controller the actuator lengths as the encoders read them, the feet of its own forward
kinematics of those (``PhysicsConfig.sense_encoders``; else the simulated lengths and feet, leg
frames), and the targets of the tick its command will act in (``latency_ticks`` ahead: the plan is
known in advance). The lengths it returns, clipped to the stroke, are the drives' commands for the
next period (``Sim.advance``). Exact IK and the learned LLC fill the same slot. (Adding the
controller's change to the last set-point instead, an integral loop, would cancel the servos' sag
under load, but rings with the stance legs' large reflected mass.)

A world stops at its first event (``events.py``; ``"unsafe"`` when its targets head for a waypoint
outside the workspace, as in the kinematic world) and is frozen there. MuJoCo data persist between
steps: a world goes on from where its last step left it, velocities and all, unless the state it is
given is not the one it returned (a reset, a map edit); then it is put at rest where that state
says (and rebuilt if its obstacles changed). :meth:`PhysicsWorld.set_draw` gives a world its
episode's randomized physics (``randomize.py``); that world is rebuilt at its next step.

Besides ``StepInfo``, :attr:`PhysicsStepInfo.measures` holds what only physics measures.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hexsandbox.core.robot import Robot, body_to_leg, fk_leg, ik_leg
from hexsandbox.physics.config import PhysicsConfig
from hexsandbox.physics.events import FallCheck, obstacle_contact
from hexsandbox.physics.randomize import PhysicsDraw
from hexsandbox.physics.sim import Sim, obstacles_of
from hexsandbox.physics.timing import Schedule, schedule
from hexsandbox.world import step as kinematic
from hexsandbox.world.gait import matrix_to_rpy
from hexsandbox.world.step import StepInfo, StepPlan, WorldConfig, WorldState, plan_step
from hexsandbox.world.track import LegController


@dataclass
class PhysicsStepInfo(StepInfo):
    """``StepInfo`` and, in ``measures``, per world: ``slip (N, 3)`` how far each stance foot moved
    in the world during the step [m]; ``tracking (N, K, 6)`` each foot's distance from its target
    as the target passes each waypoint, the last when the step has settled [m] (NaN after an
    event); ``body_error`` (3-D), ``height_error`` [m] and ``yaw_error`` [rad] ``(N,)``, the body
    against the kinematic world's step from the same state (NaN where either had an event);
    ``peak_force (N,)`` the largest actuator force [N]; ``sim_time (N,)`` the step's simulated time
    [s]; ``support_margin (N,)`` the least margin of the centre of mass inside the support polygon
    during the step [m] (NaN where no tick ran) and ``margin_warning (N,)`` whether it came within the
    gait's stability margin (a warning, not a fall: ``events.py``). (No CPU times: the same state
    and footholds give the same info.)"""

    measures: dict[str, np.ndarray] | None = None


@dataclass
class _Run:
    """One step's closed loop in progress, all worlds."""

    alive: np.ndarray  # (N,) bool
    event: np.ndarray  # (N,) object, as StepInfo
    detail: np.ndarray
    part: np.ndarray
    obstacle: np.ndarray
    end: np.ndarray  # (N,) the last tick each world ran (T - 1 if it finished; -1 if it never moved)
    lengths: np.ndarray  # (N, 6, 3) simulated actuator lengths [m]
    feet_body: np.ndarray  # (N, 6, 3) simulated feet, BCS [m]
    feet_leg: np.ndarray  # (N, 6, 3) the same, leg frames [m]
    history: np.ndarray  # (T, N, 6, 3) the feet after each tick, leg frames [m]
    peak: np.ndarray  # (N,) largest actuator force so far [N]
    sensed: np.ndarray  # (N, 6, 3) the lengths as the encoders read them [m]
    estimate: np.ndarray  # (N, 6, 3) the feet of their forward kinematics, leg frames [m]
    margin: np.ndarray | None = None  # (N,) the least support margin of the step [m]

    def stop(self, w: int, event: str, part: str, detail: str, obstacle: int, tick: int) -> None:
        self.event[w], self.part[w], self.detail[w], self.obstacle[w] = event, part, detail, obstacle
        self.alive[w], self.end[w] = False, tick


class PhysicsWorld:
    """N MuJoCo worlds behind the kinematic world's ``step`` signature (module docstring).
    ``predict``: also run the kinematic world from each step's start state, for the pose errors."""

    def __init__(self, robot: Robot, cfg: PhysicsConfig | None = None, predict: bool = True) -> None:
        self.robot = robot
        self.cfg = cfg or PhysicsConfig()
        self.predict = predict
        self.sims: list[Sim] = []
        self._maps: list[list] = []
        self._world: WorldConfig | None = None
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # position, lengths last returned
        self._draws: dict[int, PhysicsDraw | None] = {}  # world -> its drawn physics (None: nominal)

    def set_draw(self, i: int, draw: PhysicsDraw | None) -> None:
        """World ``i``'s physics from its next step on: ``draw`` (randomized), or ``cfg`` (None)."""
        self._draws[i] = draw

    def sync(self, state: WorldState, world: WorldConfig) -> None:
        """Make each MuJoCo world stand where ``state`` says unless it already does (module docstring)."""
        if world != self._world:
            self.sims, self._maps, self._world, self._last = [], [], world, None
        last = self._last
        for i in range(state.n):
            obstacles, draw = obstacles_of(state.obstacles, i), self._draws.get(i)
            if i >= len(self.sims):
                self.sims.append(Sim(self.robot, obstacles, self.cfg, world, draw))
                self._maps.append(obstacles)
            elif self._maps[i] != obstacles or self.sims[i].draw is not draw:
                self.sims[i], self._maps[i] = Sim(self.robot, obstacles, self.cfg, world, draw), obstacles
            elif last is not None and i < len(last[0]) and np.array_equal(last[0][i], state.position[i]) \
                    and np.array_equal(last[1][i], state.lengths[i]):  # fmt: skip
                continue
            self.sims[i].set_pose(state.position[i], state.rotation[i], state.feet_body[i])
        for i in range(state.n):
            self.sims[i].seed_noise(state.position[i], state.lengths[i])

    def step(
        self, robot: Robot, state: WorldState, footholds: np.ndarray, controller: LegController,
        cfg: WorldConfig, record: bool = False,
    ) -> tuple[WorldState, PhysicsStepInfo]:  # fmt: skip
        """One tripod step in every world: the arguments and results of ``hexsandbox.world.step.step``."""
        n = state.n
        self.sync(state, cfg)
        plan = plan_step(robot, state, footholds, cfg)
        targets = schedule(robot, state, plan, self.cfg, cfg.gait)
        run, trajectory = self._loop(plan, targets, controller, cfg, record)
        at = targets.record_tick  # (N, K, 6)
        w_i, leg_i = np.arange(n)[:, None, None], np.arange(6)[None, None]
        miss = np.linalg.norm(targets.targets[at, w_i, leg_i] - run.history[at, w_i, leg_i], axis=-1)
        completed = np.where(run.alive, len(targets.targets), run.end)  # ticks run to their end
        tracking = np.where(at < completed[:, None, None], miss, np.nan)
        new_state, slip = self._finish(state, plan, run)
        ticks = run.end + 1
        errors = self._errors(robot, state, footholds, controller, cfg, new_state, run.event)
        margin = np.where(ticks > 0, run.margin, np.nan)
        measures = {"slip": slip, "tracking": tracking, "peak_force": run.peak,
                    "sim_time": ticks * self.cfg.control_period, "support_margin": margin,
                    "margin_warning": margin < cfg.gait.stability_margin, **errors}  # fmt: skip
        self._last = (new_state.position.copy(), new_state.lengths.copy())
        flat = tracking.reshape(n, -1)
        seen = np.isfinite(flat).any(1)
        llc_error = np.zeros(n)
        llc_error[seen] = np.nanmean(flat[seen], 1)
        info = PhysicsStepInfo(
            event=run.event, detail=run.detail, part=run.part, obstacle=run.obstacle,
            foot_slip=slip.max(1), llc_error=llc_error, ticks=ticks,
            trajectory=_trajectory(trajectory, n) if record else None, measures=measures,
        )  # fmt: skip
        return new_state, info

    def _loop(
        self, plan: StepPlan, targets: Schedule, controller: LegController, cfg: WorldConfig, record: bool
    ) -> tuple[_Run, list[tuple[np.ndarray, ...]]]:
        """The closed loop, tick by tick, until every world has finished or stopped."""
        robot, gait = self.robot, cfg.gait
        sims = self.sims[: len(plan.swing)]
        t_total, n = targets.targets.shape[:2]
        feet_body = np.array([s.feet_body() for s in sims])
        alive = plan.event == None  # noqa: E711 (elementwise on an object array)
        run = _Run(
            alive, plan.event.copy(), plan.detail.copy(), plan.part.copy(), plan.obstacle.copy(),
            np.where(alive, t_total - 1, -1), np.array([s.lengths() for s in sims]), feet_body,
            body_to_leg(robot, feet_body), np.empty((t_total, n, 6, 3)), np.zeros(n),
            np.array([s.encoders() for s in sims]), body_to_leg(robot, feet_body),
        )  # fmt: skip
        sense = self.cfg.sense_encoders
        if sense:  # each tick's feet estimated about where the plan has them as the tick starts
            around = np.concatenate([run.feet_leg[None], targets.targets[:-1]])
            lin = _linearize(robot, around)
        ahead = np.array([s.latency for s in sims], dtype=np.int64)  # each world's latency [ticks]
        compliant = self.cfg.stance_stiffness != 1.0 or self.cfg.stance_damping != 1.0
        falls = [FallCheck(self.cfg, gait.hip_height, gait.stability_margin) for _ in range(n)]
        lo, hi = robot.home, robot.home + robot.stroke
        trajectory: list[tuple[np.ndarray, ...]] = []
        for t in range(t_total):
            for w in np.flatnonzero(run.alive & (targets.unsafe_tick == t)):
                why = f"a waypoint is outside the workspace (waypoint {targets.unsafe_waypoint[w]})"
                run.stop(w, "unsafe", "workspace", why, -1, t - 1)
            idx = np.flatnonzero(run.alive)
            if idx.size == 0:
                break
            if sense:
                run.estimate[idx] = _estimate(robot, run.sensed[idx], around[t, idx], lin[0][t, idx],
                                              lin[1][t, idx], run.estimate[idx])  # fmt: skip
            lengths, feet = (run.sensed, run.estimate) if sense else (run.lengths, run.feet_leg)
            goal = targets.targets[np.minimum(t + ahead[idx], t_total - 1), idx]
            new = controller.tick(lengths[idx].reshape(-1, 3), feet[idx].reshape(-1, 3), goal.reshape(-1, 3))
            command = np.minimum(np.maximum(new.reshape(-1, 6, 3), lo), hi)  # (np.clip is slower)
            bad = ~np.isfinite(command)  # a target the controller has no answer for: hold the legs
            if bad.any():
                held = np.array([sims[w].setpoints() for w in idx])
                command[bad] = held[bad]
            if compliant:  # the legs on the ground get the stance's gains (Sim.set_stance)
                on_ground = np.ones((n, 6), dtype=bool)
                if targets.lifted[t]:
                    on_ground[np.arange(n)[:, None], plan.swing] = False
            for j, w in enumerate(idx):
                sim = sims[w]
                if compliant:
                    sim.set_stance(on_ground[w])
                sim.advance(command[j])
                pos, rot, run.lengths[w], feet_world, force = sim.read()
                if sense:
                    run.sensed[w] = sim.encoders(run.lengths[w])
                run.feet_body[w] = (feet_world - pos) @ rot
                run.peak[w] = max(run.peak[w], force)
                if sim.diverged():  # not the robot's doing: a modelling failure, shown as such
                    run.stop(w, "fall", "fall", "the simulation went unstable", -1, t)
                    continue
                ev = obstacle_contact(sim, plan.swing[w]) or falls[w](sim, pos, rot, feet_world)
                if ev is not None:
                    run.stop(w, ev.event, ev.part, ev.detail, ev.obstacle, t)
            run.feet_leg[idx] = body_to_leg(robot, run.feet_body[idx])
            run.history[t] = run.feet_leg
            if record:
                poses = [s.pose() for s in sims]
                pose = np.array([np.concatenate([p, matrix_to_rpy(r)]) for p, r in poses])
                trajectory.append((pose, run.feet_body.copy(), run.lengths.copy()))
        run.margin = np.array([f.least_margin for f in falls])
        return run, trajectory

    def _finish(self, state: WorldState, plan: StepPlan, run: _Run) -> tuple[WorldState, np.ndarray]:
        """The new state from the simulation (feet where they stand; the phase flipped where the
        step completed) and the stance feet's slip ``(N, 3)`` [m]."""
        sims = self.sims[: state.n]
        poses = [s.pose() for s in sims]
        now_world = np.array([s.feet_world() for s in sims])
        rows = np.arange(state.n)[:, None]
        slip = np.linalg.norm(now_world[rows, plan.stance] - state.feet_world[rows, plan.stance], axis=-1)
        new_state = replace(
            state,
            position=np.array([p for p, _ in poses]),
            rotation=np.array([r for _, r in poses]),
            lengths=run.lengths.copy(),
            feet_body=run.feet_body.copy(),
            feet_world=np.where(run.alive[:, None, None], now_world, state.feet_world),
            phase=np.where(run.alive, 1 - state.phase, state.phase),
        )
        return new_state, slip

    def _errors(
        self, robot: Robot, state: WorldState, footholds: np.ndarray, controller: LegController,
        cfg: WorldConfig, new_state: WorldState, event: np.ndarray,
    ) -> dict[str, np.ndarray]:  # fmt: skip
        """The body's pose error against the kinematic world's step from the same start state."""
        nan = np.full(state.n, np.nan)
        if not self.predict:
            return {"body_error": nan, "height_error": nan.copy(), "yaw_error": nan.copy()}
        kin, kin_info = kinematic.step(robot, state, footholds, controller, cfg)
        both = (event == None) & (kin_info.event == None)  # noqa: E711
        d = new_state.position - kin.position
        yaw = matrix_to_rpy(new_state.rotation)[:, 2] - matrix_to_rpy(kin.rotation)[:, 2]
        return {
            "body_error": np.where(both, np.linalg.norm(d, axis=-1), np.nan),
            "height_error": np.where(both, d[:, 2], np.nan),
            "yaw_error": np.where(both, (yaw + np.pi) % (2 * np.pi) - np.pi, np.nan),
        }


FD_STEP = 1e-6  # [m] the finite difference of the IK that gives the kinematics' Jacobian


def _linearize(robot: Robot, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The IK lengths ``(..., 3)`` of feet ``points`` ``(..., 3)`` (leg frames) and the forward
    kinematics' Jacobian there, ``d foot / d lengths`` ``(..., 3, 3)``: the inverse of the IK's, from
    finite differences (one batched IK call per axis for a whole step, much cheaper than a Newton
    solve per tick; NaN where a point is out of reach)."""
    lengths = ik_leg(robot, points).lengths
    moved = [ik_leg(robot, points + FD_STEP * e).lengths for e in np.eye(3)]
    d_ik = np.stack([(m - lengths) / FD_STEP for m in moved], -1)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d_ik).all((-2, -1))
        jac = np.full_like(d_ik, np.nan)
        jac[ok] = np.linalg.inv(d_ik[ok])
    return lengths, jac


def _estimate(
    robot: Robot, sensed: np.ndarray, points: np.ndarray, lengths: np.ndarray, jac: np.ndarray,
    last: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """The feet ``(M, 6, 3)`` (leg frames) of the ``sensed`` lengths by forward kinematics, linearized
    about ``points`` (their IK ``lengths``, Jacobian ``jac``: :func:`_linearize`): millimetres from a
    plan point the linearization's error is micrometres. Where it has none (a point out of reach),
    Newton's method from the ``last`` estimate (kept where that does not converge either)."""
    feet = points + np.matmul(jac, (sensed - lengths)[..., None])[..., 0]
    if np.isfinite(feet).all():
        return feet
    bad = ~np.isfinite(feet).all(-1)
    solved, ok = fk_leg(robot, sensed[bad], last[bad], tol=1e-9)
    feet[bad] = np.where(ok[..., None], solved, last[bad])
    return feet


def _trajectory(ticks: list[tuple[np.ndarray, ...]], n: int) -> dict[str, np.ndarray]:
    """The recorded ticks as StepInfo.trajectory's arrays ``(T, N, ...)`` of ``n`` worlds, ``T`` = 0
    where every world's step ended before its first tick (a foothold on an obstacle)."""
    shapes = {"body_pose": (n, 6), "feet_body": (n, 6, 3), "actuator_lengths": (n, 6, 3)}
    return {
        key: np.array([t[i] for t in ticks]).reshape(-1, *shape)
        for i, (key, shape) in enumerate(shapes.items())
    }
