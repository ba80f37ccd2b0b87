"""The camera of every page: it follows the robot unless the user asks for a free camera.

Following: the point looked at eases towards the body (time constant ``FOLLOW_S``), and the view
turns as the robot's heading turns, eased slowly (``HEADING_S``): the page starts behind the robot
and to one side, so that it walks into the picture, and keeps that angle round it without swinging
at every step. The user may orbit and zoom at any time: a page reports its camera when the user
moves it (and now and then echoes a view it was sent); a report that is none of the views sent
lately is the user's hand, and that page's camera is left alone until the hand rests (``HOLD_S``)
-- every view sent would cancel the drag under way -- and followed on from the distance,
elevation and angle round the robot it chose (a camera that fights the user's hand is worse
than none). While the world is paused the camera keeps still too, so that objects stay under the pointer
for editing. *Free camera* stops the following; *Frame the map* shows every object,
the start and the robot from above, and turns following off so that the view stays.

The panel is docked to the right edge (``main_panel.dock_right``), so the canvas is the part of the
window left of it, and the robot, centred in the canvas, is never behind the panel.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
import viser

from hexsandbox.app.loop import Snapshot

FOLLOW_S = 0.5  # time constant of the point looked at following the body [s]
HEADING_S = 3.0  # time constant of the heading the camera's angle is relative to [s]
START_DISTANCE = 5.5  # camera to body at the start [m]
START_ELEVATION = math.radians(38.0)  # above the horizon
START_ANGLE = math.radians(-150.0)  # round the body from its heading: behind it, on its right
LOOK_Z = 0.25  # height of the point looked at [m]
# A page's report this close to a view set lately is its echo. Echoes come back exact to 0.002 deg
# (measured in Chromium, 2026-12-24), so anything the hand moves by more than 0.02 deg between two
# reports is taken for the hand (it was 0.3 deg: a slow drag's reports passed for echoes).
ECHO_TOLERANCE = math.radians(0.02)
SENT_KEPT = 40  # views set lately, per page (a second of frames)
HOLD_S = 1.0  # the camera is left alone this long after the user's hand last moved it [s]
FOV = math.radians(75.0)  # the page's vertical field of view (viser's default), for framing the map


def orbit_offset(distance: float, elevation: float, azimuth: float) -> np.ndarray:
    """Camera position relative to the point looked at ``(3,)`` [m]; azimuth from +x, about +z."""
    c = math.cos(elevation)
    return np.array([distance * c * math.cos(azimuth), distance * c * math.sin(azimuth),
                     distance * math.sin(elevation)])  # fmt: skip


def frame_points(points: np.ndarray, fov: float = FOV) -> tuple[np.ndarray, np.ndarray]:
    """Camera (position, look_at) that shows every point ``(P, 2)`` from above and the south."""
    lo, hi = points.min(0) - 1.0, points.max(0) + 1.0
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
    radius = float(np.linalg.norm(hi - lo)) / 2
    distance = max(4.0, radius / math.tan(fov / 2) * 1.1)
    return centre + orbit_offset(distance, math.radians(60.0), math.radians(-90.0)), centre


class CameraControl:
    """Moves each connected page's camera every frame while following is on."""

    def __init__(self, server: viser.ViserServer, snap: Snapshot) -> None:
        self.server = server
        x, y, yaw = (float(v) for v in snap.body_pose[[0, 1, 5]])
        self._focus = np.array([x, y, LOOK_Z])
        self._heading = yaw
        self._sent: dict[int, deque[tuple[float, float, float]]] = {}  # per page: views set lately
        self._hold: dict[int, float] = {}  # per page: follow again from this time on (monotonic) [s]
        self._heading_sent: dict[int, float] = {}  # per page: the eased heading its view was turned to
        self._time = snap.time
        self._snap = snap
        offset = orbit_offset(START_DISTANCE, START_ELEVATION, yaw + START_ANGLE)
        server.initial_camera.look_at = tuple(self._focus)
        server.initial_camera.position = tuple(self._focus + offset)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    def build_panel(self, gui: viser.GuiApi) -> None:
        self.follow = gui.add_checkbox("Follow the robot", True, hint="off: a free camera")
        gui.add_button("Frame the map").on_click(lambda e: self.frame_map(e.client))

    def frame_map(self, client: viser.ClientHandle | None) -> None:
        """Show the whole map; following stops so that the view stays."""
        snap = self._snap
        pts = [snap.body_pose[:2], [snap.map.start.x, snap.map.start.y]]
        pts += [[item.x, item.y] for _, item in snap.objects]
        position, look_at = frame_points(np.array(pts, dtype=float))
        self.follow.value = False
        for c in [client] if client is not None else self.server.get_clients().values():
            with c.atomic():
                c.camera.position = position
                c.camera.look_at = look_at

    def update(self, snap: Snapshot) -> None:
        dt = max(0.0, snap.time - self._time)
        self._time, self._snap = snap.time, snap
        x, y, yaw = (float(v) for v in snap.body_pose[[0, 1, 5]])
        self._focus += (np.array([x, y, LOOK_Z]) - self._focus) * (1.0 - math.exp(-dt / FOLLOW_S))
        turn = (yaw - self._heading + math.pi) % (2 * math.pi) - math.pi
        self._heading += turn * (1.0 - math.exp(-dt / HEADING_S))
        if not self.follow.value or not snap.playing:  # a paused world keeps still for editing
            self._heading_sent.clear()
            return
        for client_id, client in self.server.get_clients().items():
            self._move(client_id, client, snap.time)

    def _watch(self, client_id: int, client: viser.ClientHandle) -> None:
        """Hear the page's own camera reports: one that is none of the views set lately is the
        user's hand, and the camera is left alone until it rests."""
        sent: deque[tuple[float, float, float]] = deque(maxlen=SENT_KEPT)
        self._sent[client_id] = sent

        def reported(cam: viser.CameraHandle) -> None:
            seen = _view(cam.position - cam.look_at)
            if seen is not None and not any(_same(seen, view) for view in list(sent)):
                self._hold[client_id] = time.monotonic() + HOLD_S

        client.camera.on_update(reported)

    def _move(self, client_id: int, client: viser.ClientHandle, now: float) -> None:
        if client_id not in self._sent:
            self._watch(client_id, client)
        if now < self._hold.get(client_id, -math.inf):
            self._heading_sent.pop(client_id, None)  # the hand chose the view: follow on from it
            return
        cam = client.camera
        try:
            view = _view(cam.position - cam.look_at)
        except AssertionError:  # the page has not reported its camera yet
            return
        if view is None:
            return
        azimuth, elevation, distance = view
        # The view turns as much as the (eased) heading turned since the last frame: the angle round
        # the robot stays whatever the start or the user made it.
        azimuth += self._heading - self._heading_sent.get(client_id, self._heading)
        self._heading_sent[client_id] = self._heading
        self._sent[client_id].append((azimuth, elevation, distance))
        focus = self._focus.copy()  # eased in place every frame
        with client.atomic():
            cam.position = focus + orbit_offset(distance, elevation, azimuth)
            cam.look_at = focus


def _view(offset: np.ndarray) -> tuple[float, float, float] | None:
    """(azimuth, elevation [rad], distance [m]) of a camera ``offset`` from the point it looks at."""
    distance = float(np.linalg.norm(offset))
    if distance < 1e-6:
        return None
    return math.atan2(offset[1], offset[0]), math.asin(max(-1.0, min(1.0, offset[2] / distance))), distance


def _same(a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    turn = abs((a[0] - b[0] + math.pi) % (2 * math.pi) - math.pi)
    return turn < ECHO_TOLERANCE and abs(a[1] - b[1]) < ECHO_TOLERANCE and abs(a[2] - b[2]) < 0.005 * b[2]
