"""Playback: the frame thread that shows the world loop's steps at a steady rate, and the playback
commands (play, pause, step, speed).

Each step is shown over ``max(STEP_S, ticks * TICK_S) / speed`` seconds, interpolated between the
recorded ticks; after every frame an immutable :class:`Snapshot` is published and handed to the
listeners (the viser scene). The counters in a snapshot belong to the step on screen, so the page
never runs ahead of the picture. :class:`Playback` is the part of
:class:`hexsandbox.app.loop.WorldLoop` that owns the clock of the picture. A frame that raises is
handed to the loop's supervisor (logged, reported, a back-off) and the record on screen gives way.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from collections import deque

import numpy as np

from hexsandbox.app.editing import EditError
from hexsandbox.app.records import Snapshot, StepRecord, interpolate
from hexsandbox.app.sim2real import perception_choice, world_choice

SPEEDS = (0.1, 10.0)  # allowed playback speed range, times real time


class Playback:
    """The frame thread and the playback state (a part of the world loop: it uses the loop's lock,
    records and listeners)."""

    playing: bool
    speed: float
    fps: float
    _lock: threading.Lock
    _records: deque[StepRecord]

    def playback(self, action: str, speed: float | None = None) -> None:
        """``play``, ``pause``, ``step`` (one step, then pause), ``reset`` (back to the map start) or
        ``speed`` (set ``speed``, times real time)."""
        if action == "reset":
            self._reset_episode("reset")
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

    # --- the frame thread -----------------------------------------------------------------

    def _frame_thread(self) -> None:
        period = 1.0 / self.fps
        deadline = time.monotonic()
        while not self._stop.is_set():
            try:  # free unless it raises (zero-cost exceptions): the normal frame pays nothing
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
            except Exception as e:
                self._fault("frame", e)  # the loop's supervisor: logs, reports, backs off
                self._skip_shown()
                deadline = time.monotonic()

    def _skip_shown(self) -> None:
        """After a fault: the record on screen gives way to the next, if one is computed (a record
        that cannot be shown must not hold the picture for ever)."""
        with self._lock:
            if len(self._records) > 1:
                self._records.popleft()
                self._seq += 1
                self._t = 0.0
                self._wake.set()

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
            pose, feet = interpolate(rec, self._t)
            now = time.monotonic()
            self._frame += 1
            self._frame_times.append(now)
            self._snapshot = Snapshot(
                frame=self._frame,
                time=now,
                map=self.map,
                objects=tuple(self._items.items()),
                map_version=self._map_version,
                map_loads=self.map_loads,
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
                world=world_choice(self.env.core),
                perception=perception_choice(self.env.core),
                belief=rec.belief,
                physics_draw=rec.physics_draw,
            )
