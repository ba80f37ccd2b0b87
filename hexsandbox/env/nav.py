"""The navigation task as Gymnasium environments: walk to targets through obstacles (paper §IV-C).

:class:`NavCore` is the task over N worlds at once: the world state, the targets, the rewards, the
observation. :class:`HexapodNavEnv` (``hexsandbox/HexapodNav-v0``) and
:class:`HexapodNavVectorEnv` are thin wrappers over it (N = 1 and N = num_envs); there is no
second physics.

Observation: ``Box(1759,)`` float32, laid out by ``hexsandbox.core.obs.OBS_SLICES`` (height map, feet in
BCS, phase, target in BCS). Action: ``Box(-1, 1, (6,))``, the three swing footholds as scaled
offsets from the nominal stance (``hexsandbox.core.obs.action_to_footholds``).

Reward: eq. 1 of the paper (``"paper"``, default) or eq. 2-3 (``"deeploco"``); both are always in
``info["reward_terms"]``.

Episode: starts at the map's start pose and pursues the map's targets in order, then random ones
(anywhere in the arena, clear of obstacles). A target is reached when the body centre
comes within 0.5 m (horizontal); the next one appears at once, and the episode goes on. It ends
(terminated) on a clash event — ``"collision"``, ``"fall"``, ``"unsafe"`` — and is truncated after
``EnvConfig.max_steps`` HLC steps (default 200).

``reset(seed=..., options={"map": Map | dict | name | path, "reward": "paper" | "deeploco"})``, a
name being a shipped map's (``"demo"``) or a family map's (``"forest-30012"``), as ``hexsandbox eval
--maps`` takes them; without a map, a fresh ``hexsandbox.core.maps.random_map`` is drawn from the
env's seeded generator (``maps="random"``, default), or a fresh family map (``maps="families"``:
``hexsandbox.core.families.draw_family_map``, a family drawn uniformly, then a map of it). Same
seed, same episode.

``info``: ``body_pose`` (x, y, z, roll, pitch, yaw), ``feet_body`` (6, 3), ``feet_world`` (6, 3),
``actuator_lengths`` (6, 3), ``targets_reached``, ``event`` (None, "target", "collision", "fall",
"unsafe"), ``detail`` (a sentence saying what clashed), ``part`` (what clashed: one of
``hexsandbox.world.step.CLASH_PARTS``, or ""), ``obstacle`` (the obstacle it touched, or -1),
``reward_terms``, ``llc_error`` [m] (mean distance between a foot and its waypoint when the leg
controller left it), ``llc_ticks``, ``foot_slip`` [m], ``target`` (x, y), ``steps``; with
``record_ticks=True`` also ``ticks``: the tick-by-tick ``body_pose`` (T, 6), ``feet_body``
(T, 6, 3), ``actuator_lengths`` (T, 6, 3) of the step; in the physics world (``world="physics"``)
also ``physics``: what only it measures (``hexsandbox.physics.step.PhysicsStepInfo.measures``).

Randomized physics (``randomize=True`` or a ``hexsandbox.physics.randomize.PhysicsRandomization``,
physics world only): each episode's masses, friction, servo gains, force limit, latency and contact
softness are drawn from its seed (``draw_physics(episode_seed(rng))``, the generator its targets
come from, not drawn from); ``NavCore.draws`` holds each world's draw, and the single env's reset
info has it as ``physics_draw``.

Noisy perception (``perception="noisy"`` or a ``hexsandbox.world.perception.PerceptionConfig``, either
world): the observation's height map and target as a robot's body camera and drifting pose
estimate give them, drawn from the episode's seed (``NavCore.pose_error`` holds each world's pose
error); the world's own checks still use the true state.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from hexsandbox.controllers.leg import make_leg_controller
from hexsandbox.core.families import draw_family_map, named_map
from hexsandbox.core.maps import Map, load_map, random_map, random_target
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE, action_to_footholds, build_obs
from hexsandbox.core.robot import Robot, load_robot
from hexsandbox.physics.randomize import PhysicsDraw, PhysicsRandomization, draw_physics, episode_seed
from hexsandbox.physics.step import PhysicsWorld
from hexsandbox.world import step as world
from hexsandbox.world.heightmap import height_map
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.perception import PerceptionConfig, SeenMemory, drift, perceive, perception_config
from hexsandbox.world.rewards import REWARDS, RewardConfig, reward_terms
from hexsandbox.world.track import LegController

MapSource = Map | dict | str | os.PathLike
MAP_DRAWS = ("random", "families")  # what an env draws a fresh map from per episode


def _check_draw(maps: str) -> str:
    if maps not in MAP_DRAWS:
        raise ValueError(f"maps must be one of {MAP_DRAWS} or a sequence of maps, got {maps!r}")
    return maps


def draw_map(kind: str, rng: np.random.Generator, density: float) -> Map:
    """A fresh map for one episode: ``"random"``, ``random_map`` of a seed from ``rng`` with
    ``density``; ``"families"``, ``draw_family_map(rng)`` (the families' own densities)."""
    if kind == "families":
        return draw_family_map(rng)
    return random_map(int(rng.integers(2**31)), density=density)


@dataclass(frozen=True)
class EnvConfig:
    """The task's settings."""

    max_steps: int = 200  # HLC steps before an episode is truncated
    target_radius: float = 0.5  # a target is reached within this horizontal distance [m]
    target_distance: float = 2.5  # random targets at least this far from the body [m]
    arena: float = 12.0  # random targets inside |x|, |y| <= arena / 2 - target_clearance [m]
    target_clearance: float = 0.6  # random targets at least this far from any obstacle [m]
    density: float = 0.08  # obstacles per m^2 of the random maps drawn when no map is given
    world: world.WorldConfig = field(default_factory=world.WorldConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)


def observation_space() -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)


def action_space() -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, (ACT_SIZE,), np.float32)


class NavCore:
    """The task over N worlds: one batched ``step(actions)`` that both envs wrap."""

    def __init__(
        self,
        n: int,
        leg_controller: str | LegController = "learned",
        reward: str = "paper",
        config: EnvConfig | None = None,
        record_ticks: bool = False,
        world_kind: str = "kinematic",
        randomize: bool | PhysicsRandomization | None = None,
        perception: str | PerceptionConfig | None = None,
    ) -> None:
        self.robot = load_robot()
        self.config = config or EnvConfig()
        self.world_kind = world_kind
        self.physics = PhysicsWorld(self.robot) if world_kind == "physics" else None
        self.world = world_step(world_kind, self.robot) if self.physics is None else self.physics.step
        self.randomize = physics_ranges(randomize, world_kind)
        self.draws: list[PhysicsDraw | None] = [None] * n  # each world's drawn physics (randomized)
        self.perception = perception_config(perception)
        self.pose_error = np.zeros((n, 3))  # the pose estimate's error (x, y [m], yaw [rad]) when noisy
        # the places each world's camera has seen this episode, when noisy perception remembers them
        self.memory = SeenMemory(n) if self.perception is not None and self.perception.memory else None
        # each world's episode seed (its generator's): its drawn physics and perception noise
        self.episode_seeds: list[tuple[int, ...]] = [(i,) for i in range(n)]
        self.controller = make_leg_controller(leg_controller, self.robot)
        self.reward = _check_reward(reward)
        self.record_ticks = record_ticks
        self.n = n
        self.maps: list[Map] = [Map.from_dict(_EMPTY)] * n
        self.rngs = [np.random.default_rng(i) for i in range(n)]
        self.queues: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.target = np.zeros((n, 2))
        self.d_best = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.targets_reached = np.zeros(n, dtype=np.int64)
        self.state = world.reset_state(
            self.robot, np.zeros((n, 3)), Obstacles.from_maps(self.maps), self.config.world
        )

    # --- episodes and maps ------------------------------------------------------------------

    def reset_worlds(
        self, idx: Sequence[int], maps: Sequence[Map], rngs: Sequence[np.random.Generator]
    ) -> None:
        """Start new episodes in worlds ``idx`` on ``maps``, drawing random targets from ``rngs``."""
        idx = np.asarray(idx, dtype=int)
        if len(idx) == 0:
            return
        for i, m, rng in zip(idx, maps, rngs, strict=True):
            self.maps[i], self.rngs[i] = m, rng
            self.queues[i] = [(t.x, t.y) for t in m.targets]
            self.episode_seeds[i] = episode_seed(rng)
            if self.physics is not None and self.randomize is not None:
                self.draws[i] = draw_physics(self.episode_seeds[i], self.randomize, self.physics.cfg)
                self.physics.set_draw(i, self.draws[i])
        starts = np.array([[m.start.x, m.start.y, m.start.yaw] for m in maps])
        obstacles = self.state.obstacles.set_worlds(idx, maps)
        fresh = world.reset_state(self.robot, starts, obstacles.take(idx), self.config.world)
        self.state = _merge(self.state, fresh, idx, obstacles)
        self.steps[idx] = 0
        self.targets_reached[idx] = 0
        self.pose_error[idx] = 0.0
        if self.memory is not None:
            self.memory.reset(idx, starts[:, :2])
        for i in idx:
            self._next_target(i)

    def set_map(self, i: int, m: Map) -> None:
        """Replace world i's obstacles and targets while its robot stays where it is (a live edit).
        An edit that leaves the targets as they were keeps the current target and the progress to it
        (an obstacle placed far away must not turn the robot round); one that changes them makes the
        map's first target the current one (or keeps the current one, if the map has none)."""
        targets_changed = m.targets != self.maps[i].targets
        self.maps[i] = m
        self.state = replace(self.state, obstacles=self.state.obstacles.set_world(i, m))
        if targets_changed:
            self.queues[i] = [(t.x, t.y) for t in m.targets]
            if self.queues[i]:
                self._next_target(i)

    def _next_target(self, i: int) -> None:
        if self.queues[i]:
            self.target[i] = self.queues[i].pop(0)
        else:
            self.target[i] = self._random_target(i)
        self.d_best[i] = np.linalg.norm(self.target[i] - self.state.position[i, :2])

    def _random_target(self, i: int) -> tuple[float, float]:
        """A random point of the arena, clear of obstacles, at least ``target_distance`` from the body
        (paper §IV-C: placed randomly in the map); 3 m ahead if the map is too crowded for one."""
        cfg, body = self.config, self.state.position[i, :2]
        try:
            away = [(float(body[0]), float(body[1]))]
            t = random_target(
                self.maps[i], self.rngs[i], cfg.arena / 2, away, cfg.target_distance, cfg.target_clearance
            )
        except ValueError:
            yaw = np.arctan2(self.state.rotation[i, 1, 0], self.state.rotation[i, 0, 0])
            return float(body[0] + 3 * np.cos(yaw)), float(body[1] + 3 * np.sin(yaw))
        return t.x, t.y

    # --- stepping -----------------------------------------------------------------------------

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Observations ``(N, 1759)`` of the current state (of the worlds ``idx`` only, if given)."""
        s = self.state if idx is None else self.state.take(idx)
        target = self.target if idx is None else self.target[idx]
        if self.perception is None:
            return exact_observation(s, target)
        # the map and the target placed by the pose estimate (hexsandbox.world.perception)
        yaw = np.arctan2(s.rotation[:, 1, 0], s.rotation[:, 0, 0])
        idx = np.arange(self.n) if idx is None else idx
        err = self.pose_error[idx]
        xy, yaw = s.position[:, :2] + err[:, :2], yaw + err[:, 2]
        rotation = np.matmul(_yaw_rotation(err[:, 2]), s.rotation)
        seeds = [self.episode_seeds[i] for i in idx]
        hm = perceive(self.perception, s.obstacles, xy, yaw, self.steps[idx], seeds, self.memory, idx)
        return _observation(hm, s, target, xy, rotation)

    def true_observation(self) -> np.ndarray:
        """Observations ``(N, 1759)`` of the current state with perception exact, whatever
        ``perception`` is: what a privileged teacher sees (``hexsandbox.learning.train``)."""
        return exact_observation(self.state, self.target)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One HLC step in every world. Returns obs, reward, terminated, truncated, info (batched)."""
        s0 = self.state
        footholds = action_to_footholds(self.robot, actions, s0.phase)
        self.state, info = self.world(
            self.robot, s0, footholds, self.controller, self.config.world, self.record_ticks
        )
        s1 = self.state
        clash = np.isin(info.event, world.CLASH_EVENTS)
        terms, d_new = step_rewards(self.target, s0, s1, self.d_best, clash, self.config.rewards)
        self.d_best = np.minimum(self.d_best, d_new)
        event = info.event.copy()
        for i in np.flatnonzero(~clash & (d_new < self.config.target_radius)):
            event[i] = "target"
            self.targets_reached[i] += 1
            self._next_target(i)
        self.steps += 1
        if self.perception is not None:
            self.pose_error = drift(self.perception, self.pose_error, self.steps, self.episode_seeds)
        terminated = clash
        truncated = ~clash & (self.steps >= self.config.max_steps)
        out = {
            "body_pose": s1.body_pose,
            "feet_body": s1.feet_body,
            "feet_world": s1.feet_in_world(),
            "actuator_lengths": s1.lengths,
            "targets_reached": self.targets_reached.copy(),
            "event": event,
            "detail": info.detail,
            "part": info.part,
            "obstacle": info.obstacle,
            "reward_terms": terms,
            "llc_error": info.llc_error,
            "llc_ticks": info.ticks,
            "foot_slip": info.foot_slip,
            "target": self.target.copy(),
            "steps": self.steps.copy(),
        }
        if info.trajectory is not None:
            out["ticks"] = info.trajectory
        if getattr(info, "measures", None) is not None:  # the physics world's (PhysicsStepInfo)
            out["physics"] = info.measures
        return self.observe(), terms[self.reward], terminated, truncated, out


_EMPTY = {"format": "hexsandbox.map/1", "name": "empty", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
          "targets": [], "obstacles": []}  # fmt: skip


WORLDS = ("kinematic", "physics")


def step_rewards(
    target: np.ndarray, s0: world.WorldState, s1: world.WorldState, d_best: np.ndarray, clash: np.ndarray,
    rewards: RewardConfig,
) -> tuple[dict[str, np.ndarray], np.ndarray]:  # fmt: skip
    """The reward terms of one step of worlds from ``s0`` to ``s1`` pursuing ``target (N, 2)``
    (``reward_terms``: ``d_best`` the best distance so far, ``clash (N,)`` bool), and the distance
    to the target after it ``(N,)`` [m]: for :meth:`NavCore.step` and a lookahead's branches."""
    to_target = target - s0.position[:, :2]
    d_prev = np.linalg.norm(to_target, axis=-1)
    toward = to_target / np.maximum(d_prev, 1e-9)[:, None]
    d_new = np.linalg.norm(target - s1.position[:, :2], axis=-1)
    moved = s1.position[:, :2] - s0.position[:, :2]
    return reward_terms(d_prev, d_new, d_best, clash, moved, toward, rewards), d_new


def exact_observation(state: world.WorldState, target: np.ndarray) -> np.ndarray:
    """Observations ``(N, 1759)`` of worlds ``state`` pursuing targets ``target (N, 2)`` (world
    frame), with perception exact: what :meth:`NavCore.observe` gives without noise, for any state
    (a lookahead's branches, ``hexsandbox.learning.lookahead``)."""
    yaw = np.arctan2(state.rotation[:, 1, 0], state.rotation[:, 0, 0])
    xy = state.position[:, :2]
    return _observation(height_map(state.obstacles, xy, yaw), state, target, xy, state.rotation)


def _observation(
    hm: np.ndarray, s: world.WorldState, target: np.ndarray, xy: np.ndarray, rotation: np.ndarray
) -> np.ndarray:  # fmt: skip
    """The observation of height map ``hm`` and the target seen from the body at ``xy``, ``rotation``."""
    rel = np.concatenate([target - xy, -s.position[:, 2:]], -1)
    goal = np.matmul(rel[:, None], rotation)[:, 0, :2]  # R^T rel
    return build_obs(hm, s.feet_body, s.phase, goal)


def world_step(name: str, robot: Robot) -> Callable[..., tuple[world.WorldState, world.StepInfo]]:
    """The stepping function of the world ``name``: ``"kinematic"`` (``hexsandbox.world.step.step``)
    or ``"physics"`` (MuJoCo: ``hexsandbox.physics``, the optional extra ``[physics]``; its own N
    simulations behind the same signature)."""
    if name == "kinematic":
        return world.step
    if name == "physics":
        return PhysicsWorld(robot).step
    raise ValueError(f"world must be one of {WORLDS}, got {name!r}")


def physics_ranges(
    randomize: bool | PhysicsRandomization | None, world_kind: str
) -> PhysicsRandomization | None:
    """The randomization ranges the envs' ``randomize`` option means: True, the default ranges; a
    ``PhysicsRandomization``, those; False or None, none. Only the physics world has them."""
    if randomize is None or randomize is False:
        return None
    if world_kind != "physics":
        raise ValueError(f"randomize needs world='physics' (MuJoCo's parameters), not {world_kind!r}")
    return PhysicsRandomization() if randomize is True else randomize


def _yaw_rotation(yaw: np.ndarray) -> np.ndarray:
    """Rotations ``(N, 3, 3)`` about the world's z by ``yaw`` ``(N,)`` [rad]."""
    c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _check_reward(reward: str) -> str:
    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
    return reward


def _merge(
    old: world.WorldState, fresh: world.WorldState, idx: np.ndarray, obstacles: Obstacles
) -> world.WorldState:
    """``old`` with worlds ``idx`` replaced by ``fresh`` (in order) and the given obstacles."""
    arrays = {}
    for name in ("position", "rotation", "lengths", "feet_body", "feet_world", "phase"):
        a = getattr(old, name).copy()
        a[idx] = getattr(fresh, name)
        arrays[name] = a
    return world.WorldState(obstacles=obstacles, **arrays)


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None:
        raise ValueError(f"the env renders nothing itself (render_mode None), got {render_mode!r}")


def _as_map(source: MapSource) -> Map:
    """A map from what the env's ``map`` options take: a Map, a dict, a shipped or family map's
    name (``"demo"``, ``"forest-30012"``, as ``hexsandbox eval --maps``) or a map file's path."""
    if isinstance(source, Map):
        return source
    named = named_map(source) if isinstance(source, str) else None
    return named if named is not None else load_map(source)


def _unbatch(info: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {k: v[0] for k, v in info.items() if not isinstance(v, dict)}
    out["reward_terms"] = {k: float(v[0]) for k, v in info["reward_terms"].items()}
    if "physics" in info:
        out["physics"] = {k: v[0] for k, v in info["physics"].items()}
    if "ticks" in info:  # the ticks this world actually ran (it stops at its event)
        out["ticks"] = {k: v[: out["llc_ticks"], 0] for k, v in info["ticks"].items()}
    for k in ("targets_reached", "steps", "llc_ticks", "obstacle"):
        out[k] = int(out[k])
    for k in ("llc_error", "foot_slip"):
        out[k] = float(out[k])
    return out


class HexapodNavEnv(gym.Env):
    """One hexapod walking to targets: ``hexsandbox/HexapodNav-v0``. See the module docstring.

    Args:
        map: the map of every episode (a Map, a dict, a shipped or family map's name such as
            ``"demo"`` or ``"forest-30012"``, or a path); None draws a fresh map per reset,
            as ``maps`` says.
        maps: without ``map``, ``"random"`` (a ``random_map``, default) or ``"families"`` (a family
            map, ``hexsandbox.core.families.draw_family_map``) per reset.
        reward: ``"paper"`` (eq. 1) or ``"deeploco"`` (eq. 2-3).
        leg_controller: ``"learned"`` (the shipped LLC, default), ``"exact"`` (closed-form IK), a
            path to LLC weights, or a controller object.
        config: task settings (step limit, target placement, random-map density, world geometry).
        record_ticks: put the tick-by-tick trajectory of each step in ``info["ticks"]``.
        render_mode: only None (the env draws nothing itself: ``hexsandbox serve`` shows it).
        world: ``"kinematic"`` (the toy world, default) or ``"physics"`` (MuJoCo, the optional extra
            ``[physics]``; about 25x slower; the same spaces, and ``info["physics"]``: see
            ``hexsandbox.physics.step.PhysicsStepInfo``).
        randomize: in the physics world, draw each episode's physics from its seed: True (the
            default ranges) or a ``hexsandbox.physics.randomize.PhysicsRandomization``; the draw is
            in the reset info as ``physics_draw`` (``PhysicsDraw.as_dict``).
        perception: ``"exact"`` (the true height map and target, default) or ``"noisy"`` (as a
            robot's camera and drifting pose estimate give them: ``hexsandbox.world.perception``,
            drawn from the episode's seed), or a ``PerceptionConfig``; only the observation changes.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        map: MapSource | None = None,
        reward: str = "paper",
        leg_controller: str | LegController = "learned",
        config: EnvConfig | None = None,
        record_ticks: bool = False,
        render_mode: str | None = None,
        world: str = "kinematic",
        maps: str = "random",
        randomize: bool | PhysicsRandomization = False,
        perception: str | PerceptionConfig = "exact",
    ) -> None:
        _check_render_mode(render_mode)
        self._draw = _check_draw(maps)
        self.core = NavCore(1, leg_controller, reward, config, record_ticks, world_kind=world,
                            randomize=randomize, perception=perception)  # fmt: skip
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._map = None if map is None else _as_map(map)

    @property
    def state(self) -> world.WorldState:
        return self.core.state

    @property
    def world_map(self) -> Map:
        return self.core.maps[0]

    def set_map(self, m: MapSource) -> None:
        """Change the obstacles and targets now; the robot stays where it is (live editing)."""
        self.core.set_map(0, _as_map(m))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"map", "reward"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: 'map', 'reward'")
        if "reward" in options:
            self.core.reward = _check_reward(options["reward"])
        if "map" in options:
            m = _as_map(options["map"])
        elif self._map is not None:
            m = self._map
        else:
            m = draw_map(self._draw, self.np_random, self.core.config.density)
        rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        self.core.reset_worlds([0], [m], [rng])
        info = {"target": self.core.target[0].copy(), "body_pose": self.state.body_pose[0]}
        if self.core.draws[0] is not None:
            info["physics_draw"] = self.core.draws[0].as_dict()
        return self.core.observe()[0], info

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = self.core.step(np.asarray(action)[None])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), _unbatch(info)


class HexapodNavVectorEnv(VectorEnv):
    """N hexapods stepped together by one batched call (same-step autoreset).

    When world i ends, the returned ``obs[i]`` is already the first observation of its next episode
    and ``info["final_obs"]`` holds every world's last observation of the step (equal to ``obs``
    where nothing ended); ``info["_final_obs"]`` marks the worlds that ended.

    Takes the keyword arguments of :class:`HexapodNavEnv` as well, so that
    ``gym.make_vec("hexsandbox/HexapodNav-v0", num_envs, vectorization_mode=..., **kwargs)`` means
    the same in the ``"vector_entry_point"``, ``"sync"`` and ``"async"`` modes.

    Args:
        num_envs: number of worlds.
        maps: ``"random"`` draws a fresh random map per episode (``density`` obstacles per m^2);
            ``"families"`` a fresh family map (``hexsandbox.core.families.draw_family_map``: a family
            drawn uniformly, then a map of it; ``density`` does not apply); a sequence of maps
            (Map, dict, shipped or family map name, or path) is cycled through, one per episode.
        map: one map for every episode (``HexapodNavEnv``'s argument; ``maps=[map]``).
        reward, leg_controller, config, record_ticks, render_mode, world, randomize, perception: as for
            :class:`HexapodNavEnv` (the draws: ``core.draws``).
        density, max_steps: override those fields of ``config``.
        max_episode_steps: gymnasium's name for ``max_steps`` (what ``gym.make`` takes).
        seed: seeds the maps and targets; ``reset(seed=...)`` reseeds.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        maps: str | Sequence[MapSource] = "random",
        reward: str = "paper",
        leg_controller: str | LegController = "learned",
        density: float | None = None,
        max_steps: int | None = None,
        config: EnvConfig | None = None,
        seed: int | None = None,
        record_ticks: bool = False,
        map: MapSource | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        world: str = "kinematic",
        randomize: bool | PhysicsRandomization = False,
        perception: str | PerceptionConfig = "exact",
    ) -> None:
        _check_render_mode(render_mode)
        if map is not None:
            if not (isinstance(maps, str) and maps == "random"):
                raise ValueError("give either map (one map for every episode) or maps, not both")
            maps = [map]
        if max_episode_steps is not None:
            if max_steps is not None and max_steps != max_episode_steps:
                raise ValueError("max_steps and max_episode_steps disagree; give one")
            max_steps = max_episode_steps
        cfg = config or EnvConfig()
        overrides = {k: v for k, v in (("density", density), ("max_steps", max_steps)) if v is not None}
        cfg = EnvConfig(**{**cfg.__dict__, **overrides})
        self.core = NavCore(num_envs, leg_controller, reward, cfg, record_ticks, world_kind=world,
                            randomize=randomize, perception=perception)  # fmt: skip
        self.num_envs = num_envs
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._draw = "random"
        if isinstance(maps, str):
            self._draw = _check_draw(maps)
            self._maps: list[Map] | None = None
        else:
            self._maps = [_as_map(m) for m in maps]
            if not self._maps:
                raise ValueError("maps is an empty sequence")
        self._episodes = 0
        self._rng = np.random.default_rng(seed)

    @property
    def state(self) -> world.WorldState:
        return self.core.state

    def _new_episodes(self, idx: np.ndarray) -> None:
        maps, rngs = [], []
        for _ in idx:
            if self._maps is None:
                maps.append(draw_map(self._draw, self._rng, self.core.config.density))
            else:
                maps.append(self._maps[self._episodes % len(self._maps)])
            rngs.append(np.random.default_rng(int(self._rng.integers(2**63))))
            self._episodes += 1
        self.core.reset_worlds(idx, maps, rngs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._episodes = 0
        if options and "reward" in options:
            self.core.reward = _check_reward(options["reward"])
        self._new_episodes(np.arange(self.num_envs))
        return self.core.observe(), {"target": self.core.target.copy()}

    def step(self, actions: np.ndarray):
        obs, reward, terminated, truncated, info = self.core.step(np.asarray(actions))
        done = terminated | truncated
        info["final_obs"] = obs.copy()
        info["_final_obs"] = done
        if done.any():
            ended = np.flatnonzero(done)
            self._new_episodes(ended)
            obs[ended] = self.core.observe(ended)  # only the worlds that started over
        return obs, reward, terminated, truncated, info
