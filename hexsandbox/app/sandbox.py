"""The sandbox's headless core: data dir, world loop, policy, world and perception menus and training
runs in one object.

Both faces of the app -- the HTTP API (``api.py``) and the viser scene (``scene.py``) -- call the
methods here, so an edit made in the page and one made with ``curl`` go through the same
validation and the same command queue into the world loop. Nothing here imports viser or FastAPI.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hexsandbox.app.editing import check_map
from hexsandbox.app.loop import EditError, MapItem, Snapshot, WorldLoop
from hexsandbox.app.runs import RunInfo, RunManager, RunRequest, train_command
from hexsandbox.app.sim2real import WORLD_CHOICES, env_world, noisy_config
from hexsandbox.app.store import DataStore
from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.llc import DEFAULT_WEIGHTS
from hexsandbox.controllers.policies import BASELINES, SHIPPED, load_policy
from hexsandbox.core.maps import OBSTACLE_KINDS, Map, MapError, Target, builtin_map, load_map, save_map
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.env import EnvConfig, HexapodNavEnv
from hexsandbox.physics import require_mujoco
from hexsandbox.world.perception import PERCEPTIONS

SANDBOX_MAX_STEPS = 1000  # HLC steps before an episode is cut and the robot starts over
AHEAD = {"cylinder": 2.0, "wall": 2.0, "target": 3.5}  # placement ahead of the body when no x, y [m]
DEFAULTS: dict[str, dict[str, float]] = {  # sizes of a new object when the request leaves them out [m]
    "cylinder": {"radius": 0.25, "height": 0.6},
    "wall": {"length": 1.5, "thickness": 0.15, "height": 0.08},
    "target": {},
}
RUN_PREFIX = "run:"  # policy-menu names of training runs: "run:NAME"


class PolicyError(ValueError):
    """A policy the menu does not have, or whose checkpoint cannot be loaded."""


def physics_missing() -> str | None:
    """Why the physics world cannot be played here (MuJoCo, the ``[physics]`` extra, is not
    installed), or None when it can."""
    try:
        require_mujoco()
    except ImportError as e:
        return str(e)
    return None


def item_fields(item: MapItem) -> dict[str, Any]:
    """An obstacle or target as JSON fields, with its ``kind``."""
    kind = "target" if isinstance(item, Target) else item.kind
    return {"kind": kind, **{k: float(v) for k, v in vars(item).items()}}


def build_item(kind: str, fields: dict[str, Any]) -> MapItem:
    """An obstacle or target from its fields; :class:`EditError` names a bad or missing field."""
    cls = Target if kind == "target" else OBSTACLE_KINDS.get(kind)
    if cls is None:
        raise EditError(f"kind: unknown kind {kind!r}, expected cylinder, wall or target")
    names = [f.name for f in dataclasses.fields(cls)]
    for key in fields:
        if key not in names:
            raise EditError(f"{key}: a {kind} has no field {key!r} (fields: {', '.join(names)})")
    for key in names:
        if key not in fields:
            raise EditError(f"{key}: missing")
    try:
        return cls(**fields)
    except MapError as e:
        raise EditError(str(e)) from None


class Sandbox:
    """Everything ``hexsandbox serve`` runs, minus the web servers. :meth:`start` / :meth:`stop`.

    Args:
        data_dir: where the live map, named maps and runs are kept (``store.py``).
        map_source: a map file to start with; None takes the data dir's map, else the ``demo`` map.
        policy: the policy-menu name to start with; ``"shipped"`` falls back to ``"greedy"`` (with a
            warning) when ``policies/hlc.pt`` does not exist yet.
        leg_controller: ``"learned"`` (``policies/llc.pt``; falls back to ``"exact"`` with a warning
            when missing) or ``"exact"``.
        train_command: builds a run's argv (tests inject a fake trainer).
    """

    def __init__(
        self,
        data_dir: str | os.PathLike[str],
        map_source: str | os.PathLike[str] | None = None,
        policy: str = "shipped",
        leg_controller: str = "learned",
        train_command: Callable[[RunRequest, Path], list[str]] = train_command,
        stop_grace_s: float = 15.0,
        fps: float | None = None,
    ) -> None:
        self.store = DataStore(data_dir)
        self._switching = threading.Lock()  # one world or perception switch at a time
        self.warnings: list[str] = []  # said once at start-up (printed by ``serve``)
        self._legs = self._leg_controller(leg_controller)
        self._first_env: HexapodNavEnv | None = self._make_env("kinematic")
        world_map = self._initial_map(map_source)
        self.run_listeners: list[Callable[[RunInfo], None]] = []
        self.runs = RunManager(self.store, train_command, on_end=self._run_ended, stop_grace_s=stop_grace_s)
        name, pol = self._initial_policy(policy)
        kwargs = {} if fps is None else {"fps": fps}
        env = self._first_env
        self.loop = WorldLoop(env, world_map, pol, name, on_edit=self.store.save_current, **kwargs)
        self._first_env = None  # the loop's now: ``env`` is the one it plays (a world switch replaces it)
        self.store.save_current(world_map)

    @property
    def env(self) -> HexapodNavEnv:
        """The env the world loop plays (a new one after every world switch)."""
        return self._first_env if self._first_env is not None else self.loop.env

    def _make_env(self, world: str, perception: str = "exact") -> HexapodNavEnv:
        """An env of the world choice ``world`` (``WORLD_CHOICES``) seeing through ``perception``."""
        kind, randomize = env_world(world)
        return HexapodNavEnv(leg_controller=self._legs, record_ticks=True,
                             config=EnvConfig(max_steps=SANDBOX_MAX_STEPS), world=kind, randomize=randomize,
                             perception=perception)  # fmt: skip

    def start(self) -> None:
        self.loop.start()

    def stop(self) -> None:
        self.runs.shutdown()
        self.loop.stop()
        self.store.close()  # the data dir is free for the next server

    # --- start-up -----------------------------------------------------------------------

    def _check(self, world_map: Map) -> Map:
        check_map(self.env.core.robot, self.env.core.config.world, world_map)
        return world_map

    def _initial_map(self, map_source: str | os.PathLike[str] | None) -> Map:
        """The map to start with, through the same checks as every other map (``check_map``)."""
        if map_source is not None:  # the user asked for this file: a bad one is an error
            try:
                return self._check(load_map(map_source))
            except EditError as e:
                field, _, problem = str(e).partition(": ")
                raise MapError(field, problem, os.fspath(map_source)) from None
        try:
            saved = self.store.load_current()
            return self._check(saved) if saved is not None else builtin_map("demo")
        except (MapError, EditError) as e:
            kept = self.store.keep_bad_current()
            self.warnings.append(f"the saved map cannot be played ({e}); kept as {kept}; "
                                 "starting with the demo map")  # fmt: skip
            return builtin_map("demo")

    def _leg_controller(self, name: str) -> str:
        if name == "learned" and not Path(DEFAULT_WEIGHTS).exists():
            self.warnings.append(f"{DEFAULT_WEIGHTS} does not exist yet: legs use the exact IK controller")
            return "exact"
        return name

    def _initial_policy(self, name: str) -> tuple[str, Policy]:
        try:
            return name, self._load(name)
        except PolicyError as e:
            if name != "shipped":
                raise
            self.warnings.append(f"{e}; playing the greedy baseline instead")
            return "greedy", self._load("greedy")

    # --- reading --------------------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        return self.loop.snapshot()

    def state(self) -> dict[str, Any]:
        """The world as ``GET /api/state`` reports it (JSON-ready)."""
        s = self.snapshot()
        return {
            "frame": s.frame,
            **dataclasses.asdict(s.counters),
            "body_pose": s.body_pose.tolist(),
            "feet_body": s.feet_body.tolist(),
            "target": s.target.tolist(),
            "playing": self.loop.playing,  # live, not a frame behind: a script polls it after a command
            "speed": s.speed,
            "policy": s.policy,
            "world": self.loop.world,  # live, as "playing": a script reads it right after a switch
            "perception": self.loop.perception,  # live, as "world"
            "physics_draw": s.physics_draw,  # the episode on screen's drawn physics (randomized), or None
            "perception_noise": None if s.belief is None else s.belief.as_dict(),  # noisy perception's drift
            "map_version": s.map_version,
            "objects": self.objects(s),
            "performance": self.loop.latency_stats(),
            "run": None if (r := self.runs.active()) is None else r.name,
        }

    def objects(self, snap: Snapshot | None = None) -> list[dict[str, Any]]:
        items = snap.objects if snap is not None else self.loop.objects()
        return [{"id": i, **item_fields(item)} for i, item in items]

    def object(self, obj_id: int) -> dict[str, Any]:
        for i, item in self.loop.objects():
            if i == obj_id:
                return {"id": i, **item_fields(item)}
        raise KeyError(f"no object with id {obj_id}")

    # --- editing (each one a command for the world loop) ----------------------------------

    def add_object(self, kind: str, fields: dict[str, Any]) -> dict[str, Any]:
        """Add a cylinder, wall or target; without x, y it goes ahead of the robot (a coordinate left out
        alone is taken from that point too)."""
        def command() -> int:
            f = {**DEFAULTS.get(kind, {}), **{k: v for k, v in fields.items() if v is not None}}
            x, y, yaw = self.loop.snapshot().body_pose[[0, 1, 5]]
            d = AHEAD.get(kind, 2.0)
            f.setdefault("x", round(float(x + d * math.cos(yaw)), 3))  # [mm], as the page shows it
            f.setdefault("y", round(float(y + d * math.sin(yaw)), 3))
            if kind == "wall" and "yaw" not in f:
                f["yaw"] = float(np.round((yaw + math.pi / 2) % math.pi, 3))  # across the robot's path
            return self.loop.add_object(build_item(kind, f))

        return self.object(self.loop.call(command))

    def update_object(self, obj_id: int, changes: dict[str, Any]) -> dict[str, Any]:
        self.loop.call(lambda: self.loop.update_object(obj_id, changes))
        return self.object(obj_id)

    def delete_object(self, obj_id: int) -> None:
        self.loop.call(lambda: self.loop.delete_object(obj_id))

    def clear(self) -> None:
        self.loop.call(self.loop.clear_objects)

    def load_map(self, source: Map | dict[str, Any]) -> Map:
        """Play a new map from its start; MapError names a bad field, EditError a blocked start."""
        world_map = source if isinstance(source, Map) else load_map(source)
        self.loop.call(lambda: self.loop.load_map(world_map))
        return world_map

    def save_map_as(self, name: str) -> Path:
        path = self.store.map_path(name)
        save_map(self.snapshot().map, path)
        return path

    def load_named_map(self, name: str) -> Map:
        path = self.store.map_path(name)
        if not path.exists():
            raise KeyError(f"no saved map named {name!r}")
        return self.load_map(load_map(path))

    def playback(self, action: str, speed: float | None = None) -> None:
        self.loop.call(lambda: self.loop.playback(action, speed))

    # --- policies ---------------------------------------------------------------------------

    def policy_names(self) -> list[str]:
        names = [n for n, file in SHIPPED.items() if (POLICY_DIR / file).exists()]
        names += list(BASELINES)
        names += [RUN_PREFIX + r.name for r in self.runs.runs() if r.policy and r.status != "running"]
        return names

    def set_policy(self, name: str) -> None:
        policy = self._load(name)  # loading a checkpoint takes a while: not on the loop thread
        self.loop.call(lambda: self.loop.set_policy(policy, name))

    def _load(self, name: str) -> Policy:
        if name.startswith(RUN_PREFIX):
            run = self.runs.get(name[len(RUN_PREFIX):])
            if not run.policy:
                raise PolicyError(f"run {run.name!r} has no checkpoint yet")
            source: str | Path = run.policy
        elif name in SHIPPED:
            source = name
            if not (POLICY_DIR / SHIPPED[name]).exists():
                raise PolicyError(f"{POLICY_DIR / SHIPPED[name]} does not exist yet")
        elif name in BASELINES:
            source = name
        else:
            raise PolicyError(f"name: unknown policy {name!r}, expected one of {self.policy_names()}")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # torch's load warnings say nothing to a page user
                return load_policy(source)
        except (OSError, ValueError, KeyError, RuntimeError) as e:
            raise PolicyError(f"policy {name!r} cannot be loaded: {e}") from None

    # --- worlds -------------------------------------------------------------------------------

    def worlds(self) -> dict[str, Any]:
        """The world being played, the worlds it can play now (``WORLD_CHOICES``: the physics ones only
        with MuJoCo), and why physics cannot be played (or None); asked afresh each time, so that an
        extra installed while the server runs shows."""
        missing = physics_missing()
        available = [w for w in WORLD_CHOICES if w == "kinematic" or missing is None]
        return {"current": self.loop.world, "available": available, "physics_missing": missing}

    def set_world(self, name: str) -> None:
        """Play the same map with the same policy and perception in the world ``name``
        (``WORLD_CHOICES``), from the map's start; :class:`EditError` names the field when the world is
        unknown or cannot be played."""
        if name not in WORLD_CHOICES:
            raise EditError(f"world: unknown world {name!r}, expected one of {list(WORLD_CHOICES)}")
        if name != "kinematic" and (why := physics_missing()) is not None:
            raise EditError(f"world: {why}; the world stays {self.loop.world}")
        with self._switching:  # a perception switch meanwhile must not build on the old world
            if name == self.loop.world:
                return
            env = self._make_env(name, self.loop.perception)  # the LLC's weights load here, not in the loop
            self.loop.call(lambda: self.loop.set_env(env))

    def perceptions(self) -> dict[str, Any]:
        """The perception the robot has, those it can have, and the noisy one's parameters."""
        return {"current": self.loop.perception, "available": list(PERCEPTIONS), "noisy": noisy_config()}

    def set_perception(self, name: str) -> None:
        """Let the robot see through ``name`` (``PERCEPTIONS``): the same map, policy and world, from the
        map's start (the pose estimate starts at the truth); :class:`EditError` names the field when the
        name is unknown. The noisy perception costs only while chosen."""
        if name not in PERCEPTIONS:
            raise EditError(f"perception: unknown perception {name!r}, expected one of {list(PERCEPTIONS)}")
        with self._switching:
            if name == self.loop.perception:
                return
            env = self._make_env(self.loop.world, name)
            self.loop.call(lambda: self.loop.set_env(env, why=f"perception switched to {name}"))

    # --- runs -------------------------------------------------------------------------------

    def start_run(self, request: RunRequest, name: str | None = None) -> RunInfo:
        return self.runs.start(request, name)

    def _run_ended(self, info: RunInfo) -> None:
        for fn in self.run_listeners:
            fn(info)
