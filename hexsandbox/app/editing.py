"""Editing the world's map: its obstacles and targets as objects with ids, and the checks every
edit and every new map pass before the world plays them.

:class:`MapEditing` is the part of :class:`hexsandbox.app.loop.WorldLoop` that owns the map; its
commands run on the world thread (through ``WorldLoop.call``), and each one refuses with
:class:`EditError`, whose message starts with the field it is about, leaving the map unchanged. An
obstacle may not touch the robot as it is on screen, at the end of any step still to be shown, or as
the env has it. Ids start at 1 in map order (obstacles, then targets) and are never reused.
"""

from __future__ import annotations

import dataclasses
import re
import threading
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from hexsandbox.app.records import MapItem, StepRecord
from hexsandbox.core.maps import (
    MAX_OBSTACLES,
    MAX_TARGETS,
    Map,
    MapError,
    Target,
    check_item_limits,
    check_limits,
    clearance,
)
from hexsandbox.world.gait import rpy_to_matrix
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.step import reset_state, robot_hits

OBSTACLE_INDEX = re.compile(r"\bobstacle (\d+)\b")  # how the world's sentences name an obstacle


def name_obstacles(detail: str, ids: Sequence[int]) -> str:
    """The world's sentence with each obstacle's index in the map (from 0) replaced by its object id
    (``obstacle #18``), the name the panel and the API use; an index out of range is kept."""

    def repl(m: re.Match[str]) -> str:
        k = int(m.group(1))
        return f"obstacle #{ids[k]}" if 0 <= k < len(ids) else m.group(0)

    return OBSTACLE_INDEX.sub(repl, detail)


class EditError(ValueError):
    """An edit the world refuses; the message starts with the field and says why. Nothing changed."""


class WorldRefusal(EditError):
    """An edit refused for the world's state, not for the request's form: where the robot stands, the
    map's start, a trial step, the map's room for objects (the API answers 409, not 422)."""


def check_map(robot: Any, wcfg: Any, world_map: Map) -> None:
    """Everything a map must pass before a world plays it, whichever way it came (the API, a saved map,
    a file at start-up): the limits of :func:`hexsandbox.core.maps.check_limits`, and the robot's
    start pose clear of every obstacle. :class:`EditError` names the field."""
    try:
        check_limits(world_map)
    except MapError as e:
        raise EditError(str(e)) from None
    start = np.array([[world_map.start.x, world_map.start.y, world_map.start.yaw]])
    obstacles = Obstacles.from_maps([world_map])
    s = reset_state(robot, start, obstacles, wcfg)
    hit, _, detail = robot_hits(robot, s.position, s.rotation, s.feet_body, obstacles, wcfg)
    if hit[0] >= 0:
        raise WorldRefusal(f"obstacles[{hit[0]}]: the map's start is not free ({detail[0]})")


class MapEditing:
    """The map as objects with ids (a part of the world loop: it uses the loop's env, lock, records
    and snapshot)."""

    map: Map
    map_loads: int = 0  # whole maps loaded since the start (a page tells its users)
    _lock: threading.Lock
    _records: deque[StepRecord]

    def add_object(self, item: MapItem) -> int:
        if isinstance(item, Target) and len(self.map.targets) >= MAX_TARGETS:
            raise WorldRefusal(f"targets: the map has the most targets it may have ({MAX_TARGETS})")
        if not isinstance(item, Target) and len(self.map.obstacles) >= MAX_OBSTACLES:
            raise WorldRefusal(f"obstacles: the map has the most obstacles it may have ({MAX_OBSTACLES})")
        self._check_item(item)
        new_id = self._next_id
        self._apply_objects({**self._items, new_id: item})
        self._next_id += 1
        return new_id

    def update_object(self, obj_id: int, changes: dict[str, Any]) -> MapItem:
        old = self._item(obj_id)
        names = [f.name for f in dataclasses.fields(old)]
        for key in changes:
            if key not in names:
                raise EditError(f"{key}: a {_kind(old)} has no field {key!r} (fields: {', '.join(names)})")
        try:
            new = dataclasses.replace(old, **changes)
        except MapError as e:
            raise EditError(str(e)) from None
        moved = "x" in changes or "y" in changes
        self._check_item(new, "x" if moved or not changes else next(iter(changes)))
        self._apply_objects({**self._items, obj_id: new})
        return new

    def delete_object(self, obj_id: int) -> None:
        self._item(obj_id)
        self._apply_objects({k: v for k, v in self._items.items() if k != obj_id})

    def clear_objects(self) -> None:
        self._apply_objects({})

    def load_map(self, world_map: Map) -> None:
        """A whole new map: the robot goes to its start. It must pass :func:`check_map`, and the world
        must take one step on it (a trial step, never shown) before it becomes the live map; a refused
        map leaves the world as it was."""
        check_map(self._robot, self._wcfg, world_map)
        try:
            obs, _ = self.env.reset(seed=self._seed, options={"map": world_map})
            self.env.step(self.policy.act(obs[None], self.env.state)[0])
        except Exception as e:
            self._reset_episode(why="map refused")  # the old map, from its start: the env had the trial
            raise WorldRefusal(f"map: the world cannot step on it ({type(e).__name__}: {e})") from None
        self._set_objects(world_map)
        self.map_loads += 1
        self._reset_episode(why="new map")  # the env has it now; the disk gets it at the batch's commit
        self._dirty, self._unsaved = False, True

    # --- the map as objects with ids ------------------------------------------------------

    def _set_objects(self, world_map: Map) -> None:
        items: list[MapItem] = [*world_map.obstacles, *world_map.targets]
        with self._lock:
            self._items: dict[int, MapItem] = dict(enumerate(items, start=1))
            self._next_id = len(items) + 1
            self.map = world_map
            self._map_version = getattr(self, "_map_version", 0) + 1

    def _apply_objects(self, items: dict[int, MapItem]) -> None:
        """The new map at once for the next edits and the page; the env and the disk get it at the
        batch's commit (:meth:`_run_commands`), before any step and before the edit is answered."""
        obstacles = [v for v in items.values() if not isinstance(v, Target)]
        targets = [v for v in items.values() if isinstance(v, Target)]
        world_map = dataclasses.replace(self.map, targets=tuple(targets), obstacles=tuple(obstacles))
        with self._lock:
            self._items = items
            self.map = world_map
            self._map_version += 1
        self._dirty = True

    def _name_obstacles(self, detail: str) -> str:
        """``detail`` (a sentence of the world about the map the env has) naming obstacles by id."""
        return name_obstacles(detail, [k for k, v in self._items.items() if not isinstance(v, Target)])

    def _notify_edit(self) -> None:
        if self.on_edit is not None:
            self.on_edit(self.map)

    def _item(self, obj_id: int) -> MapItem:
        if obj_id not in self._items:
            raise KeyError(f"no object with id {obj_id}")
        return self._items[obj_id]

    def _check_item(self, item: MapItem, field: str = "x") -> None:
        """Within the area and the size limits; an obstacle must not touch the robot -- as on screen, at the
        end of every step still to be shown, and as the env has it now; a target must not be inside an
        obstacle."""
        try:
            check_item_limits(item)
        except MapError as e:
            raise EditError(str(e)) from None
        if isinstance(item, Target):
            if clearance(self.map, item.x, item.y) <= 0.0:
                raise WorldRefusal(f"{field}: the target is inside an obstacle")
            return
        obstacles = Obstacles.from_maps([[item]])
        shown = self.snapshot()
        s = self.env.state
        with self._lock:
            poses = [rec.end for rec in self._records]
        pose = shown.body_pose[None]
        poses += [(pose[:, :3], rpy_to_matrix(pose[:, 3:]), shown.feet_body[None]),
                  (s.position, s.rotation, s.feet_body)]  # fmt: skip
        for position, rotation, feet_body in poses:
            hit, part, _ = robot_hits(self._robot, position, rotation, feet_body, obstacles, self._wcfg)
            if hit[0] >= 0:
                raise WorldRefusal(f"{field}: the {item.kind} would touch the robot ({part[0]})")


def _kind(item: MapItem) -> str:
    return "target" if isinstance(item, Target) else item.kind
