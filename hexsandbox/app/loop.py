"""The world loop: the thread that owns the env and the thread that plays its steps back.

Two threads, because a policy step (policy + env, tens of milliseconds, more while a training run
shares the CPU) must not stall the picture:

- the *world* thread owns the env. It runs the commands that the API and the scene send through
  :meth:`WorldLoop.call` (edits, resets, policy changes: each is validated against the robot as it
  stands and takes effect at the policy's next step), and keeps the next step computed one step
  ahead of the one on screen, as a :class:`StepRecord` (its ticks, its counters, its event);
- the *frame* thread plays the records at a steady ``fps``: each step is shown over
  ``max(STEP_S, ticks * TICK_S) / speed`` seconds, interpolated between the recorded ticks, and after
  every frame it publishes an immutable :class:`Snapshot` and hands it to the listeners (the viser
  scene). The counters in a snapshot belong to the step on screen, so the page never runs ahead of
  the picture.

After a clash the step plays up to the clash, holds for ``CLASH_HOLD_S``, and the robot goes back to
the map's start. A policy or env error is caught, reported as the event ``"error"``, and the
episode restarts; the loop never dies of it.

This module imports neither viser nor FastAPI: it is the headless half of the app.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from hexsandbox.controllers.base import Policy
from hexsandbox.core.maps import (
    AREA,
    MAX_OBSTACLES,
    MAX_TARGETS,
    Cylinder,
    Map,
    MapError,
    Target,
    Wall,
    check_item_limits,
    check_limits,
    clearance,
)
from hexsandbox.core.obs import OBS_SLICES
from hexsandbox.core.robot import GROUP_A, GROUP_B
from hexsandbox.env import HexapodNavEnv
from hexsandbox.world.gait import rpy_to_matrix
from hexsandbox.world.obstacles import Obstacles
from hexsandbox.world.step import CLASH_EVENTS, reset_state, robot_hits

T = TypeVar("T")
MapItem = Cylinder | Wall | Target

FPS = 40.0  # frames published per second (scene updates) [1/s]
TICK_S = 0.01  # robot time of one controller tick (paper dt = 10 ms) [s]
STEP_S = 0.5  # shortest on-screen duration of one step at speed 1 [s]
START_HOLD_S = 0.4  # the start pose stays on screen this long after a reset [s]
CLASH_HOLD_S = 1.2  # the clash pose stays on screen this long before the reset [s]
SPEEDS = (0.1, 10.0)  # allowed playback speed range, times real time
BOUND = AREA  # objects must lie within |x|, |y| <= BOUND of the origin [m] (hexsandbox.core.maps)
TRAIL_LEN = 2000  # body positions kept for the trail (one per step)
CONTACTS_LEN = 3000  # footholds kept for the contact marks (three per step)
LATENCY_LEN = 200  # HLC step latencies kept for the statistics
MAX_BATCH = 64  # commands run between two steps at most (then one commit: env map, saved map)
COMMIT_PERIOD_S = 0.05  # batches of commands come at most this often [s]


class EditError(ValueError):
    """An edit the world refuses; the message starts with the field and says why. Nothing changed."""


class Busy(RuntimeError):
    """The world did not take the command in time (or is not running); it was not applied."""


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
        raise EditError(f"obstacles[{hit[0]}]: the map's start is not free ({detail[0]})")


@dataclass(frozen=True)
class Counters:
    """Episode and session counters as of the end of one step."""

    step: int = 0  # HLC steps since the server started
    episode: int = 0  # episodes started (after clashes, truncations, resets, map loads)
    episode_steps: int = 0  # steps in this episode
    targets_reached: int = 0  # targets reached in this episode
    targets_total: int = 0  # targets reached since the server started
    clashes: dict[str, int] = field(default_factory=lambda: {e: 0 for e in CLASH_EVENTS})  # by event
    last_event: str | None = None  # the last "target", clash event or "error"
    last_detail: str = ""  # the world's sentence about it
    last_event_step: int = 0  # the step it happened at
    llc_error: float = 0.0  # the LLC's mean foot error in this step [m]
    foot_slip: float = 0.0  # largest stance-fit residual in this step [m]
    step_latency_ms: float = 0.0  # wall time of this step's policy + env call [ms]


@dataclass(frozen=True)
class StepRecord:
    """One step as the frame thread shows it: keyframes from the pose before the step to its end."""

    body_pose: np.ndarray  # (K, 6) x, y, z [m], roll, pitch, yaw [rad]; K = ticks + 1
    feet_body: np.ndarray  # (K, 6, 3) feet in BCS [m]
    swing: tuple[int, ...]  # legs swinging in this step (empty for a rest pose)
    duration_s: float  # on-screen time at speed 1 [s]
    hold_s: float  # pause on the last keyframe before the next record [s]
    counters: Counters
    target: np.ndarray  # (2,) world xy of the target after this step [m]
    height_map: np.ndarray  # (1744,) the observation's height map after this step [m]
    obs_pose: np.ndarray  # (6,) body pose the height map was taken at
    footholds: np.ndarray  # (3, 3) x, y [m], leg index of the feet this step put down; (0, 3) if none
    reset: bool  # a new episode starts here: the trail starts over
    end: tuple[np.ndarray, np.ndarray, np.ndarray]  # (1, 3), (1, 3, 3), (1, 6, 3) robot after the step


@dataclass(frozen=True)
class Snapshot:
    """The world at one frame. Arrays are never modified after publishing."""

    frame: int  # frames published so far
    time: float  # monotonic time of the frame [s]
    map: Map  # the map being played
    objects: tuple[tuple[int, MapItem], ...]  # (id, obstacle or target) in map order
    map_version: int  # increases with every accepted edit or map load
    body_pose: np.ndarray  # (6,) x, y, z [m], roll, pitch, yaw [rad] on screen
    feet_body: np.ndarray  # (6, 3) feet in BCS on screen [m]
    swing: tuple[int, ...]  # legs swinging on screen
    target: np.ndarray  # (2,) world xy of the current target [m]
    height_map: np.ndarray  # (1744,) the policy's height-map observation [m]
    height_map_pose: np.ndarray  # (6,) body pose it was taken at
    trail: np.ndarray  # (K, 3) body position at the end of each step of this episode [m]
    contacts: np.ndarray  # (C, 3) footholds: x, y [m] and leg index
    trail_version: int  # increases when trail or contacts change
    counters: Counters  # of the step on screen
    playing: bool
    speed: float
    policy: str  # menu name of the policy in control


class WorldLoop:
    """Owns ``env`` and ``policy``. :meth:`start` runs both threads, :meth:`stop` joins them."""

    def __init__(
        self,
        env: HexapodNavEnv,
        world_map: Map,
        policy: Policy,
        policy_name: str,
        on_edit: Callable[[Map], None] | None = None,
        fps: float = FPS,
        seed: int = 0,
    ) -> None:
        self.env = env
        self._robot = env.core.robot
        self._wcfg = env.core.config.world  # the robot's clash geometry, for validating edits
        self.policy = policy
        self.policy_name = policy_name  # the policy menu's name for it
        self.on_edit = on_edit
        self.fps = fps
        self._seed = seed
        self._commands: queue.Queue[tuple[Callable[[], Any], Future[Any]]] = queue.Queue()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._stop = threading.Event()
        self._wake = threading.Event()  # wakes the world thread: a command, or a record was taken
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()  # guards the records queue, the playback state, the snapshot

        # World thread state.
        self._counters = Counters()
        self._latencies: deque[float] = deque(maxlen=LATENCY_LEN)
        self._errors_seen: set[str] = set()
        self._error_streak = 0  # policy or env errors in a row
        self._dirty = False  # the map was edited since the env and the disk last had it
        self._unsaved = False  # a new map the env has, the disk not yet
        self._set_objects(world_map)

        # Shared: the records not yet fully shown (the first one is on screen).
        self._records: deque[StepRecord] = deque()
        self.playing = True
        self.speed = 1.0
        self._single_step = False  # pause once the step record numbered _pause_at has been shown
        self._pause_at = 0
        self._seq = 0  # records that have come on screen

        # Frame thread state.
        self._t = 0.0  # time into the record on screen, at speed 1 [s]
        self._frame = 0
        self._frame_times: deque[float] = deque(maxlen=400)
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_LEN)
        self._contacts: deque[np.ndarray] = deque(maxlen=CONTACTS_LEN)
        self._trail_version = 0
        self._snapshot: Snapshot | None = None

        self._reset_episode()
        self._publish()

    # --- the public face (any thread) ---------------------------------------------------

    def start(self) -> None:
        self._threads = [
            threading.Thread(target=self._world_thread, name="world", daemon=True),
            threading.Thread(target=self._frame_thread, name="frames", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout)
        while not self._commands.empty():  # nobody will run these now: release their callers
            _, fut = self._commands.get_nowait()
            fut.set_exception(Busy("the world loop has stopped"))

    def snapshot(self) -> Snapshot:
        with self._lock:
            assert self._snapshot is not None
            return self._snapshot

    def objects(self) -> tuple[tuple[int, MapItem], ...]:
        """(id, obstacle or target) of the map as it is now (a snapshot may be a frame behind)."""
        with self._lock:
            return tuple(self._items.items())

    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """``fn(snapshot)`` after every frame, on the frame thread; it must be quick."""
        self._listeners.append(fn)

    def call(self, fn: Callable[[], T], timeout: float = 10.0) -> T:
        """Run ``fn`` on the world thread between steps and return its result (or raise its error).
        Not taken within ``timeout``: :class:`Busy`, and it never runs. Taken: its answer, always (a
        command, once taken, finishes with its batch)."""
        if not self._threads or not self._threads[0].is_alive() or self._stop.is_set():
            raise Busy("the world loop is not running")
        fut: Future[T] = Future()
        self._commands.put((fn, fut))
        self._wake.set()
        try:
            return fut.result(timeout)
        except TimeoutError:
            if fut.cancel():
                raise Busy(
                    f"the world did not take the command within {timeout:g} s; nothing was applied"
                ) from None
            return fut.result()  # taken meanwhile: it finishes with its batch

    def latency_stats(self) -> dict[str, float]:
        """HLC step latency over the last steps [ms] and the frame rate of the last 10 s [1/s]."""
        lat = np.array(self._latencies) if self._latencies else np.zeros(1)
        times = [t for t in list(self._frame_times) if t > time.monotonic() - 10.0]
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        return {
            "step_mean_ms": float(lat.mean()),
            "step_p95_ms": float(np.percentile(lat, 95)),
            "steps": len(self._latencies),
            "fps": (len(times) - 1) / span if span > 0 else 0.0,
        }

    def reset_stats(self) -> None:
        """Start the latency and frame-rate statistics afresh (benchmark windows)."""
        self._latencies.clear()
        self._frame_times.clear()

    # --- commands: run them through call() ------------------------------------------------

    def add_object(self, item: MapItem) -> int:
        if isinstance(item, Target) and len(self.map.targets) >= MAX_TARGETS:
            raise EditError(f"targets: the map has the most targets it may have ({MAX_TARGETS})")
        if not isinstance(item, Target) and len(self.map.obstacles) >= MAX_OBSTACLES:
            raise EditError(f"obstacles: the map has the most obstacles it may have ({MAX_OBSTACLES})")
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
        self._check_item(new)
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
            self._reset_episode()  # the old map, from its start: the env's state was the trial's
            raise EditError(f"map: the world cannot step on it ({type(e).__name__}: {e})") from None
        self._set_objects(world_map)
        self._reset_episode()  # the env has it now; the disk gets it at the batch's commit
        self._dirty, self._unsaved = False, True

    def set_policy(self, policy: Policy, name: str) -> None:
        self.policy, self.policy_name = policy, name

    def playback(self, action: str, speed: float | None = None) -> None:
        """``play``, ``pause``, ``step`` (one step, then pause), ``reset`` (back to the map start) or
        ``speed`` (set ``speed``, times real time)."""
        if action == "reset":
            self._reset_episode()
            return
        with self._lock:
            if action == "play":
                self.playing, self._single_step = True, False
            elif action == "pause":
                self.playing, self._single_step = False, False
            elif action == "step":  # the rest of the step on screen at once, then one more step
                rec = self._records[0]
                self._t = max(self._t, rec.duration_s + rec.hold_s)
                self.playing, self._single_step, self._pause_at = True, True, self._seq + 1
            elif action == "speed":
                if speed is None or not SPEEDS[0] <= speed <= SPEEDS[1]:
                    raise EditError(f"speed: must be in [{SPEEDS[0]}, {SPEEDS[1]}], got {speed!r}")
                self.speed = float(speed)
            else:
                raise EditError(f"action: must be play, pause, step, reset or speed, got {action!r}")

    # --- the world thread -----------------------------------------------------------------

    def _world_thread(self) -> None:
        last_batch = -math.inf
        while not self._stop.is_set():
            pending = not self._commands.empty()
            wait = COMMIT_PERIOD_S - (time.monotonic() - last_batch)
            if pending and wait <= 0:
                self._run_commands()
                last_batch = time.monotonic()
            with self._lock:
                ahead = len(self._records) < 2  # the record on screen, and one step computed ahead
            if ahead:
                self._produce()
            else:
                self._wake.wait(min(0.05, wait) if pending else 0.05)
                self._wake.clear()

    def _run_commands(self) -> None:
        """One batch: up to ``MAX_BATCH`` commands in order, then one commit of what they changed (the
        world's obstacle arrays and the saved map), then their answers -- so an answer always means
        applied and saved, and edits coalesce: ten moves of one object in a batch cost the world and
        the disk one update. Batches come at most every ``COMMIT_PERIOD_S``, and a step due is computed
        between two batches, so edits cannot starve the world."""
        batch: list[tuple[Future[Any], Any, BaseException | None]] = []
        while len(batch) < MAX_BATCH:
            try:
                fn, fut = self._commands.get_nowait()
            except queue.Empty:
                break
            if not fut.set_running_or_notify_cancel():
                continue  # its caller gave up (timeout): it was never applied
            try:
                batch.append((fut, fn(), None))
            except Exception as e:  # the caller gets the error; the loop goes on
                batch.append((fut, None, e))
        try:
            self._commit()
        finally:
            for fut, result, error in batch:
                if error is None:
                    fut.set_result(result)
                else:
                    fut.set_exception(error)

    def _commit(self) -> None:
        """Hand the edited map to the env and save it, once for a batch of edits."""
        if self._dirty:
            self.env.set_map(self.map)
        if self._dirty or self._unsaved:
            self._dirty = self._unsaved = False
            self._notify_edit()

    def _produce(self) -> None:
        try:
            records = self._policy_step()
        except Exception as e:  # a broken policy or env must not take the sandbox down
            msg = f"{type(e).__name__}: {e}"[:500]
            if msg not in self._errors_seen and len(self._errors_seen) < 100:
                self._errors_seen.add(msg)
                traceback.print_exc(file=sys.stderr)
            self._counters = dataclasses.replace(
                self._counters, last_event="error", last_detail=msg, last_event_step=self._counters.step
            )
            self._reset_episode(hold_s=CLASH_HOLD_S)
            # Errors in a row back off (up to 1 s): a world that cannot step must not spin a CPU on
            # resets. A command (a new map, an edit) still wakes it at once.
            self._error_streak += 1
            self._wake.wait(min(1.0, 0.01 * 2 ** min(self._error_streak, 7)))
            self._wake.clear()
            return
        self._error_streak = 0
        with self._lock:
            self._records.extend(records)

    def _policy_step(self) -> list[StepRecord]:
        before = self.env.state
        pose0, feet0 = before.body_pose[0], before.feet_body[0]
        phase = int(self._obs[OBS_SLICES["phase"]][0])
        t0 = time.perf_counter()
        action = self.policy.act(self._obs[None], before)[0]
        obs, _, terminated, truncated, info = self.env.step(action)
        latency = (time.perf_counter() - t0) * 1e3
        self._latencies.append(latency)
        self._obs = obs
        ticks = info.get("ticks", {})
        poses = np.asarray(ticks.get("body_pose", np.zeros((0, 6))), dtype=np.float64).reshape(-1, 6)
        feet = np.asarray(ticks.get("feet_body", np.zeros((0, 6, 3))), dtype=np.float64).reshape(-1, 6, 3)
        swing = GROUP_A if phase == 0 else GROUP_B
        event = info["event"]
        c = self._counters
        changes: dict[str, Any] = dict(
            step=c.step + 1, episode_steps=c.episode_steps + 1, targets_reached=int(info["targets_reached"]),
            llc_error=float(info["llc_error"]), foot_slip=float(info["foot_slip"]), step_latency_ms=latency,
        )  # fmt: skip
        if event == "target":
            changes.update(targets_total=c.targets_total + 1, last_event="target", last_detail="",
                           last_event_step=c.step + 1)  # fmt: skip
        if terminated:
            changes.update(clashes={**c.clashes, event: c.clashes.get(event, 0) + 1}, last_event=event,
                           last_detail=str(info.get("detail", "")), last_event_step=c.step + 1)  # fmt: skip
        self._counters = dataclasses.replace(c, **changes)
        feet_world = np.asarray(info["feet_world"], dtype=np.float64)
        landed = np.zeros((0, 3)) if terminated else np.array([[*feet_world[leg, :2], leg] for leg in swing])
        s = self.env.state
        record = StepRecord(
            body_pose=np.concatenate([pose0[None], poses]),
            feet_body=np.concatenate([feet0[None], feet]),
            swing=swing,
            duration_s=max(STEP_S, len(poses) * TICK_S),
            hold_s=CLASH_HOLD_S if terminated else 0.0,
            counters=self._counters,
            target=np.asarray(info["target"], dtype=np.float64),
            height_map=obs[OBS_SLICES["height_map"]],
            obs_pose=np.asarray(info["body_pose"], dtype=np.float64),
            footholds=landed,
            reset=False,
            end=(s.position.copy(), s.rotation.copy(), s.feet_body.copy()),
        )
        if terminated or truncated:  # the step is shown to its end, then the robot starts over
            return [record, self._reset_record(START_HOLD_S)]
        return [record]

    def _reset_record(self, hold_s: float) -> StepRecord:
        """Start a new episode at the map's start; the record showing the start pose."""
        c = self._counters
        self._counters = dataclasses.replace(c, episode=c.episode + 1, episode_steps=0, targets_reached=0)
        obs, info = self.env.reset(seed=self._seed + self._counters.episode, options={"map": self.map})
        self._obs = obs
        s = self.env.state
        pose = s.body_pose[0]
        return StepRecord(
            body_pose=pose[None], feet_body=s.feet_body[:1].copy(), swing=(), duration_s=0.0, hold_s=hold_s,
            counters=self._counters, target=np.asarray(info["target"], dtype=np.float64),
            height_map=obs[OBS_SLICES["height_map"]], obs_pose=pose, footholds=np.zeros((0, 3)), reset=True,
            end=(s.position.copy(), s.rotation.copy(), s.feet_body.copy()),
        )  # fmt: skip

    def _reset_episode(self, hold_s: float = START_HOLD_S) -> None:
        """A new episode now: what was queued is dropped and the start pose shows at once."""
        record = self._reset_record(hold_s)
        with self._lock:
            self._records.clear()
            self._records.append(record)
            self._t = 0.0
            self._trail.clear()
            self._contacts.clear()
            self._trail_version += 1

    # --- the frame thread -----------------------------------------------------------------

    def _frame_thread(self) -> None:
        period = 1.0 / self.fps
        deadline = time.monotonic()
        while not self._stop.is_set():
            self._advance(period)
            self._publish()
            snap = self._snapshot
            for fn in self._listeners:
                try:
                    fn(snap)  # type: ignore[arg-type]
                except Exception:  # a listener's bug (a client gone mid-update) must not stop playback
                    traceback.print_exc(file=sys.stderr)
            deadline += period
            # A late frame (the CPU was busy) moves the clock on instead of rushing to catch up.
            deadline = max(deadline, time.monotonic() - period)
            self._stop.wait(max(0.0, deadline - time.monotonic()))

    def _advance(self, dt: float) -> None:
        with self._lock:
            if not self.playing:
                return
            self._t += dt * self.speed
            while len(self._records) > 1:
                rec = self._records[0]
                if self._t < rec.duration_s + rec.hold_s:
                    return
                if self._single_step and self._seq >= self._pause_at and rec.duration_s > 0:
                    self.playing = self._single_step = False  # the requested step has been shown
                    self._t = rec.duration_s + rec.hold_s
                    return
                self._t -= rec.duration_s + rec.hold_s
                self._records.popleft()
                self._seq += 1
                self._wake.set()
                self._on_shown_start(self._records[0])
            self._t = min(self._t, self._records[0].duration_s + self._records[0].hold_s)

    def _on_shown_start(self, rec: StepRecord) -> None:
        """A record comes on screen: its trail point and footholds join the marks."""
        if rec.reset:
            self._trail.clear()
            self._contacts.clear()
        self._trail.append(rec.obs_pose[:3])
        self._contacts.extend(rec.footholds)
        self._trail_version += 1

    def _publish(self) -> None:
        with self._lock:
            rec = self._records[0]
            pose, feet = _interpolate(rec, self._t)
            now = time.monotonic()
            self._frame += 1
            self._frame_times.append(now)
            self._snapshot = Snapshot(
                frame=self._frame,
                time=now,
                map=self.map,
                objects=tuple(self._items.items()),
                map_version=self._map_version,
                body_pose=pose,
                feet_body=feet,
                swing=rec.swing if self._t < rec.duration_s else (),
                target=rec.target,
                height_map=rec.height_map,
                height_map_pose=rec.obs_pose,
                trail=np.array(self._trail).reshape(-1, 3),
                contacts=np.array(self._contacts).reshape(-1, 3),
                trail_version=self._trail_version,
                counters=rec.counters,
                playing=self.playing,
                speed=self.speed,
                policy=self.policy_name,
            )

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

    def _notify_edit(self) -> None:
        if self.on_edit is not None:
            self.on_edit(self.map)

    def _item(self, obj_id: int) -> MapItem:
        if obj_id not in self._items:
            raise KeyError(f"no object with id {obj_id}")
        return self._items[obj_id]

    def _check_item(self, item: MapItem) -> None:
        """Within the area and the size limits; an obstacle must not touch the robot -- as on screen, at the
        end of every step still to be shown, and as the env has it now; a target must not be inside an
        obstacle."""
        try:
            check_item_limits(item)
        except MapError as e:
            raise EditError(str(e)) from None
        if isinstance(item, Target):
            if clearance(self.map, item.x, item.y) <= 0.0:
                raise EditError("x: the target is inside an obstacle")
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
                raise EditError(f"x: the {item.kind} would touch the robot ({part[0]})")


def _kind(item: MapItem) -> str:
    return "target" if isinstance(item, Target) else item.kind


def _interpolate(rec: StepRecord, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Body pose ``(6,)`` and feet ``(6, 3)`` at time ``t`` into the record, between keyframes."""
    k = len(rec.body_pose)
    if k == 1 or rec.duration_s <= 0.0:
        return rec.body_pose[-1], rec.feet_body[-1]
    u = min(1.0, max(0.0, t / rec.duration_s)) * (k - 1)
    i = min(k - 2, math.floor(u))
    w = u - i
    a, b = rec.body_pose[i], rec.body_pose[i + 1]
    delta = b - a
    delta[3:] = (delta[3:] + math.pi) % (2 * math.pi) - math.pi  # angles the short way round
    return a + w * delta, (1 - w) * rec.feet_body[i] + w * rec.feet_body[i + 1]
