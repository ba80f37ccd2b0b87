"""The world loop: the thread that owns the env and the thread that plays its steps back.

Two threads, because a policy step (policy + env, tens of milliseconds, more while a training run
shares the CPU) must not stall the picture:

- the *world* thread (here) owns the env. It runs the commands that the API and the scene send
  through :meth:`WorldLoop.call` (edits, resets, policy changes, world switches: each is validated
  against the robot as it stands and takes effect at the policy's next step), and keeps the next step
  computed one step ahead of the one on screen, as a :class:`StepRecord` (its ticks, its counters,
  its event). In the physics world a step lasts its simulated time on screen; a step not computed
  by the time the last one has played holds the picture at its end, and the frames go on;
- the *frame* thread (``playback.py``) plays the records at a steady ``fps`` and publishes a
  :class:`Snapshot` after every frame.

The map and its edits are ``editing.py``'s, the records and snapshots ``records.py``'s: the loop is
those parts put together (:class:`MapEditing`, :class:`Playback`) round the world thread.

After a clash the step plays up to the clash, holds for ``CLASH_HOLD_S``, and the robot goes back to
the map's start. A policy or env error is caught, reported as the event ``"error"``, and the
episode restarts. Both threads are supervised besides: anything else an iteration raises (the
error path's own reset included) is logged with its traceback, reported as the event ``"error"``
naming the thread, and the thread goes on after a back-off -- a dead world thread would answer every
command with 503 for ever, a dead frame thread would freeze the picture.

This module imports neither viser nor FastAPI: it is the headless half of the app.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

import numpy as np

from hexsandbox.app.editing import EditError, MapEditing
from hexsandbox.app.playback import SPEEDS, Playback
from hexsandbox.app.records import Counters, MapItem, Snapshot, StepRecord
from hexsandbox.app.sim2real import belief_of, perception_choice, physics_draw, world_choice
from hexsandbox.controllers.base import Policy
from hexsandbox.core.maps import AREA, Map
from hexsandbox.core.obs import OBS_SLICES
from hexsandbox.core.robot import GROUP_A, GROUP_B
from hexsandbox.env import HexapodNavEnv

T = TypeVar("T")
logger = logging.getLogger(__name__)
__all__ = ["SPEEDS", "Busy", "EditError", "MapItem", "Snapshot", "WorldLoop"]  # what the app imports

FPS = 40.0  # frames published per second (scene updates) [1/s]
TICK_S = 0.01  # robot time of one controller tick (paper dt = 10 ms) [s]
STEP_S = 0.5  # shortest on-screen duration of one step at speed 1 [s]
START_HOLD_S = 0.4  # the start pose stays on screen this long after a reset [s]
CLASH_HOLD_S = 1.2  # the clash pose stays on screen this long before the reset [s]
BOUND = AREA  # objects must lie within |x|, |y| <= BOUND of the origin [m] (hexsandbox.core.maps)
TRAIL_LEN = 2000  # body positions kept for the trail (one per step)
CONTACTS_LEN = 3000  # footholds kept for the contact marks (three per step)
LATENCY_LEN = 200  # HLC step latencies kept for the statistics
MAX_BATCH = 64  # commands run between two steps at most (then one commit: env map, saved map)
COMMIT_PERIOD_S = 0.025  # batches of commands come at most this often [s]
CALL_TIMEOUT_S = 10.0  # a command not taken by the world thread within this is refused (Busy) [s]
FAULT_BACKOFF_S = (0.05, 2.0)  # a thread's wait after a fault: first, and most (it doubles in a row) [s]
FAULT_RESET_S = 10.0  # a fault this long after the last one starts the back-off afresh [s]


def physics_measures(info: dict[str, Any]) -> dict[str, float | None]:
    """The counters' physics fields from a step's ``info["physics"]`` (None in the kinematic world,
    and where the step measured nothing: a tracking error is NaN after an event)."""
    m = info.get("physics")
    if m is None:
        return {"physics_slip": None, "physics_tracking": None}
    slip, tracking = np.asarray(m["slip"], dtype=np.float64), np.asarray(m["tracking"], dtype=np.float64)
    slip, tracking = slip[np.isfinite(slip)], tracking[np.isfinite(tracking)]
    return {"physics_slip": float(slip.max()) if slip.size else None,
            "physics_tracking": float(tracking.mean()) if tracking.size else None}  # fmt: skip


class SaveError(OSError):
    """The edit is live in the world but the data dir could not save it (a full disk)."""


class Busy(RuntimeError):
    """The world did not take the command in time (or is not running); it was not applied."""


class WorldLoop(MapEditing, Playback):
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
        self.call_timeout = CALL_TIMEOUT_S
        self._seed = seed
        self._commands: queue.Queue[tuple[Callable[[], Any], Future[Any]]] = queue.Queue()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._stop = threading.Event()
        self._wake = threading.Event()  # wakes the world thread: a command, or a record was taken
        self._threads: list[threading.Thread] = []
        self._faults: dict[str, tuple[float, float]] = {}  # by thread: (its last back-off [s], when)
        self._faults_seen: set[str] = set()  # messages logged with their traceback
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

        self._reset_episode(why="server start")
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

    def call(self, fn: Callable[[], T], timeout: float | None = None) -> T:
        """Run ``fn`` on the world thread between steps and return its result (or raise its error).
        Not taken within ``timeout`` (default ``call_timeout``): :class:`Busy`, and it never runs.
        Taken: its answer, always (a command, once taken, finishes with its batch)."""
        timeout = self.call_timeout if timeout is None else timeout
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

    def set_policy(self, policy: Policy, name: str) -> None:
        self.policy, self.policy_name = policy, name

    def set_env(self, env: HexapodNavEnv, why: str | None = None) -> None:
        """Play ``env`` (another world or perception) from now on: the same map and policy, a new
        episode from the map's start (the old world's state means nothing in the new one); ``why``: the
        status's reason, by default the world switched to. The snapshot has the new world at once."""
        self.env = env
        self._counters = dataclasses.replace(self._counters, physics_slip=None, physics_tracking=None)
        self._latencies.clear()  # the step times shown are the new world's
        self._reset_episode(why=why or f"world switched to {self.world}")
        self._publish()  # a script reading the state after the switch sees the new world's episode

    @property
    def world(self) -> str:
        """The world being played: one of ``sim2real.WORLD_CHOICES``."""
        return world_choice(self.env.core)

    @property
    def perception(self) -> str:
        """The robot's perception: ``"exact"`` or ``"noisy"``."""
        return perception_choice(self.env.core)

    # --- the world thread -----------------------------------------------------------------

    def _world_thread(self) -> None:
        last_batch = -math.inf
        while not self._stop.is_set():
            try:  # free unless it raises (zero-cost exceptions): the normal path pays nothing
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
            except Exception as e:
                self._fault("world", e)

    def _fault(self, thread: str, error: Exception) -> None:
        """The supervisor of both threads: an iteration of ``thread`` (``"world"`` or ``"frame"``)
        raised ``error``. Log it (its traceback the first time its message is seen), report it on the
        page, and wait before the next iteration: 50 ms, doubling while faults come in a row, up to 2 s
        (a stop ends the wait at once). Never raises, so the thread outlives it."""
        msg = f"{thread} thread: {type(error).__name__}: {error}"[:500]
        try:
            if msg not in self._faults_seen and len(self._faults_seen) < 100:
                self._faults_seen.add(msg)
                logger.error("the world loop's %s thread failed; it goes on", thread, exc_info=error)
            else:
                logger.error("the world loop's %s thread failed again (%s); it goes on", thread, msg)
            if thread == "world":
                self._report_fault(msg)
            else:  # the counters are the world thread's: it reports, between two steps
                self._commands.put((lambda: self._report_fault(msg), Future()))
                self._wake.set()
        except Exception:
            logger.exception("the world loop's %s thread could not report its failure", thread)
        now = time.monotonic()
        delay, last = self._faults.get(thread, (0.0, -math.inf))
        delay = FAULT_BACKOFF_S[0] if now - last > FAULT_RESET_S else min(FAULT_BACKOFF_S[1], 2 * delay)
        self._faults[thread] = (delay, now)
        self._stop.wait(delay)

    def _report_fault(self, msg: str) -> None:
        """Make ``msg`` the last event ``"error"`` (world thread): of the counters from now on, of the
        records not yet shown and of the snapshot -- so the page has it even while no frame is drawn."""
        c = self._counters
        event = dict(last_event="error", last_detail=msg, last_event_step=c.step)
        self._counters = dataclasses.replace(c, **event)
        with self._lock:
            for i, rec in enumerate(self._records):
                patched = dataclasses.replace(rec.counters, **event)
                self._records[i] = dataclasses.replace(rec, counters=patched)
            if self._snapshot is not None:
                counters = dataclasses.replace(self._snapshot.counters, **event)
                self._snapshot = dataclasses.replace(self._snapshot, counters=counters)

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
        failed: SaveError | None = None
        try:
            self._commit()
        except Exception as e:  # a full disk must not end the world thread
            traceback.print_exc(file=sys.stderr)
            failed = SaveError(f"data dir: the change is live but was not saved ({type(e).__name__}: {e})")
        for fut, result, error in batch:
            if error is None and failed is None:
                fut.set_result(result)
            else:
                fut.set_exception(error or failed)  # type: ignore[arg-type]

    def _commit(self) -> None:
        """Hand the edited map to the env and save it, once for a batch of edits."""
        if self._dirty:
            self.env.set_map(self.map)
        if self._dirty or self._unsaved:
            self._dirty = self._unsaved = False
            self._notify_edit()
            with self._lock:  # the snapshot has the edit before it is answered (GET /api/state after it)
                if self._snapshot is not None:
                    self._snapshot = dataclasses.replace(self._snapshot, map=self.map,
                                                         objects=tuple(self._items.items()),
                                                         map_version=self._map_version)  # fmt: skip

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
            self._reset_episode(hold_s=CLASH_HOLD_S, why="error")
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
            **physics_measures(info),
        )  # fmt: skip
        if event == "target":
            changes.update(targets_total=c.targets_total + 1, last_event="target", last_detail="",
                           last_event_step=c.step + 1)  # fmt: skip
        if terminated:
            changes.update(clashes={**c.clashes, event: c.clashes.get(event, 0) + 1}, last_event=event,
                           last_detail=self._name_obstacles(str(info.get("detail", ""))),
                           last_event_step=c.step + 1)  # fmt: skip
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
            belief=belief_of(self.env.core),
            physics_draw=physics_draw(self.env.core),
        )
        if terminated or truncated:  # the step is shown to its end, then the robot starts over
            why = event if terminated else f"out of steps ({self._counters.episode_steps})"
            return [record, self._reset_record(START_HOLD_S, why)]
        return [record]

    def _reset_record(self, hold_s: float, why: str) -> StepRecord:
        """Start a new episode at the map's start (``why``: the reason the status gives); the record
        showing the start pose."""
        c = self._counters
        self._counters = dataclasses.replace(c, episode=c.episode + 1, episode_steps=0, targets_reached=0,
                                             restart=why, restart_step=c.step)  # fmt: skip
        obs, info = self.env.reset(seed=self._seed + self._counters.episode, options={"map": self.map})
        self._obs = obs
        s = self.env.state
        pose = s.body_pose[0]
        return StepRecord(
            body_pose=pose[None], feet_body=s.feet_body[:1].copy(), swing=(), duration_s=0.0, hold_s=hold_s,
            counters=self._counters, target=np.asarray(info["target"], dtype=np.float64),
            height_map=obs[OBS_SLICES["height_map"]], obs_pose=pose, footholds=np.zeros((0, 3)), reset=True,
            end=(s.position.copy(), s.rotation.copy(), s.feet_body.copy()), belief=belief_of(self.env.core),
            physics_draw=physics_draw(self.env.core),
        )  # fmt: skip

    def _reset_episode(self, why: str, hold_s: float = START_HOLD_S) -> None:
        """A new episode now (``why``: as :meth:`_reset_record`): what was queued is dropped and the
        start pose shows at once."""
        record = self._reset_record(hold_s, why)
        with self._lock:
            self._records.clear()
            self._records.append(record)
            self._t = 0.0
            self._trail.clear()
            self._contacts.clear()
            self._trail_version += 1


