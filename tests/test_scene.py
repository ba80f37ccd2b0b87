"""The page's parts without a browser: the trail it draws, the curves it reads from a run, the names
it gives obstacles, the camera's framing (a viser server on a free port, no client)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import time
import types
from pathlib import Path

import numpy as np
import pytest
import viser

from hexsandbox.app.camera import frame_points, orbit_offset
from hexsandbox.app.curves import RunCurves, _at_least_two, losses_text, smooth
from hexsandbox.app.editing import name_obstacles
from hexsandbox.app.panel import TRAIL_FOOTHOLDS
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.scene import SceneView
from hexsandbox.app.server import free_port
from hexsandbox.app.training import before_after_text
from hexsandbox.core.maps import Target


def test_the_trail_keeps_the_last_footholds(view) -> None:
    """Issue 15, item 2: after ten minutes the ground was covered in foothold squares."""
    scene, sb = view
    snap = sb.snapshot()
    contacts = np.array([[0.01 * k, 0.0, k % 6] for k in range(3000)])
    trail = np.array([[0.03 * k, 0.0, 0.3] for k in range(1000)])
    long = dataclasses.replace(snap, contacts=contacts, trail=trail, trail_version=snap.trail_version + 1)
    scene.update(long)
    drawn = scene.drawing.contacts.points
    assert len(drawn) == TRAIL_FOOTHOLDS and drawn[-1][0] == pytest.approx(contacts[-1, 0])
    assert len(scene.drawing.trail.points) == TRAIL_FOOTHOLDS // 3
    scene.panel.trail_footholds.value = 90  # the panel's slider
    scene.update(long)
    assert len(scene.drawing.contacts.points) == 90


def test_clash_sentences_name_obstacles_by_their_ids(view) -> None:
    """Issue 15, item 6: the world counts obstacles from 0, the panel numbers objects from 1."""
    _, sb = view
    snap = sb.snapshot()
    obstacle_ids = [i for i, item in snap.objects if not isinstance(item, Target)]
    text = name_obstacles("the left_front swing foot touched obstacle 2", obstacle_ids)
    assert text == f"the left_front swing foot touched obstacle #{obstacle_ids[2]}"
    assert name_obstacles("touched obstacle 99", obstacle_ids) == "touched obstacle 99"  # not an index: kept


def test_run_curves_read_episodes_validations_and_losses() -> None:
    c = RunCurves()
    c.add([{"type": "start", "reward": "deeploco"}])
    c.add({"type": "episode", "return": float(k), "targets_reached": k % 2,
           "clash": "fall" if k % 4 else None} for k in range(10))  # fmt: skip
    c.add([{"type": "eval", "train_episodes": 4, "success_rate": 0.5, "clash_rate": 0.25},
           {"type": "train", "updates": 100, "critic_loss": 2.0, "actor_loss": -1.0},
           {"type": "train", "updates": 200, "sps": 3.0}])  # a line without losses adds no point  # fmt: skip
    assert c.reward == "deeploco" and c.episodes == 10 and c.last_eval == (4, 0.5, 0.25)
    ep = c.episode_series(window=1)
    assert ep["x"].tolist() == list(range(1, 11)) and ep["return"].tolist() == list(map(float, range(10)))
    assert ep["success"].tolist() == [k % 2 for k in range(10)]  # the first target reached
    assert ep["clash"].tolist() == [float(k % 4 != 0) for k in range(10)]
    assert ep["validation"][3] == 0.5 and np.isnan(np.delete(ep["validation"], 3)).all()
    assert c.episode_series(window=4)["return"][-1] == pytest.approx(np.mean([6, 7, 8, 9]))
    loss = c.loss_series()
    assert loss["x"].tolist() == [100.0] and loss["actor_loss"].tolist() == [-1.0]
    # A cloning run logs other losses (issue 34: the chart was empty for it): whatever the recipe logs,
    # the first two, a loss that starts later padded before it.
    empty = RunCurves().loss_series()  # a run that has logged no loss yet (a new run's first frame)
    assert list(empty) == ["x"] and len(empty["x"]) == 0
    clone = RunCurves()
    clone.add([{"type": "train", "updates": 10, "clone_loss": 4.0, "foothold_error": 0.05},
               {"type": "train", "updates": 20, "clone_loss": 3.0, "stance_loss": 1.2, "refused_nll": 0.01},
               {"type": "train", "updates": 30, "clone_loss": 2.0, "stance_loss": 1.0, "third_loss": 9.0}])
    assert list(clone.losses) == ["clone_loss", "stance_loss"]
    series = clone.loss_series()
    assert series["x"].tolist() == [10.0, 20.0, 30.0] and series["clone_loss"].tolist() == [4.0, 3.0, 2.0]
    assert np.isnan(series["stance_loss"][0]) and series["stance_loss"][1:].tolist() == [1.2, 1.0]
    assert losses_text(clone) == "Losses: clone loss (red, left axis), stance loss (blue, right axis)"
    assert losses_text(RunCurves()) == ""


def test_smoothing_and_padding() -> None:
    v = np.array([1.0, np.nan, 3.0, 5.0])
    assert np.allclose(smooth(v, 2), [1.0, 1.0, 3.0, 4.0])
    x, y = _at_least_two(np.zeros(0), np.zeros(0))  # a plot never starts empty (viser's x range)
    assert x.tolist() == [0.0, 1.0] and np.isnan(y).all()
    x, y = _at_least_two(np.array([3.0]), np.array([2.0]))
    assert x.tolist() == [3.0, 4.0] and y[0] == 2.0


def test_before_after_is_the_first_and_the_best_validation() -> None:
    c = RunCurves()
    assert before_after_text(c) == ""
    c.add([{"type": "eval", "train_episodes": at, "env_steps": n, "success_rate": ok, "clash_rate": clash}
           for at, n, ok, clash in ((0, 0, 0.1, 0.0), (50, 2048, 0.9, 0.1), (90, 4096, 0.6, 0.0))])
    text = before_after_text(c)
    assert "before: success 0.10" in text and "after: success 0.90, clash 0.10" in text
    assert "validation 2 of 3, at env step 2,048" in text and c.kept == 1
    # The trainer's own score decides (ties keep the earlier), and nothing better than the start is
    # "unchanged": the run's best.pt is the policy it started from.
    same = RunCurves()
    perfect = {"type": "eval", "success_rate": 1.0, "clash_rate": 0.0}
    same.add([{**perfect, "train_episodes": at, "score": score}
              for at, score in ((0, 1.004), (40, 1.004), (80, 1.003))])  # fmt: skip
    assert same.kept == 0 and "**unchanged**" in before_after_text(same)


def test_frame_the_map_sees_every_point() -> None:
    pts = np.array([[-3.0, 1.0], [8.0, -2.0], [2.0, 6.0]])
    position, look_at = frame_points(pts)
    fov = math.radians(75.0)
    for p in pts:
        to_point = np.array([p[0], p[1], 0.0]) - position
        axis = (look_at - position) / np.linalg.norm(look_at - position)
        angle = math.acos(np.dot(to_point, axis) / np.linalg.norm(to_point))
        assert angle < fov / 2
    assert np.allclose(orbit_offset(2.0, 0.0, math.pi / 2), [0.0, 2.0, 0.0])


def test_a_refused_size_change_names_the_size(tmp_path: Path) -> None:
    """Issue 15, item 6: a radius that would reach the robot was refused as ``x: ...``."""
    from hexsandbox.app.loop import EditError

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    sb.start()
    try:
        sb.playback("pause")
        x, y = sb.snapshot().body_pose[:2]
        obj = sb.add_object("cylinder", {"x": float(x), "y": float(y) + 2.0, "radius": 0.2, "height": 1.0})
        with pytest.raises(EditError, match=r"^radius: the cylinder would touch the robot"):
            sb.update_object(obj["id"], {"radius": 1.9})
        with pytest.raises(EditError, match=r"^x: the cylinder would touch the robot"):
            sb.update_object(obj["id"], {"y": float(y) + 0.3})
        loads = sb.snapshot().map_loads
        sb.load_map(sb.snapshot().map)
        wait = 0
        while sb.snapshot().map_loads == loads and wait < 50:  # the page's "map loaded" notice reads it
            wait += 1
            time.sleep(0.1)
        assert sb.snapshot().map_loads == loads + 1
    finally:
        sb.stop()


class FakeClient:
    """Stands in for a page: records its notifications."""

    def __init__(self) -> None:
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title: str, body: str, **_: object) -> None:
        self.notes.append((title, body))


def test_smaller_things_a_newcomer_trips_over(tmp_path: Path) -> None:
    """Issue 15, item 6: a queued target says so, objects ahead of the robot get round coordinates,
    the speed slider goes as far as the API, the status says whose update rate it shows."""
    from hexsandbox.app.loop import SPEEDS
    from hexsandbox.app.panel import status_text

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(port=free_port(), verbose=False)
    sb.start()
    try:
        scene = SceneView(server, sb)
        assert scene.panel.speed.max == SPEEDS[1]
        sb.playback("speed", 3.0)  # as the API sets it: the slider follows
        wait = 0
        while scene.panel.speed.value != 3.0 and wait < 50:
            scene.update(sb.snapshot())
            wait += 1
            time.sleep(0.05)
        assert scene.panel.speed.value == 3.0
        client = FakeClient()
        before = len(sb.snapshot().map.targets)
        scene.objects._add(client, "target")  # the demo map has targets: this one waits its turn
        assert before > 0 and client.notes and client.notes[-1][0] == "Target queued"
        for obj in sb.objects():
            assert obj["x"] == round(obj["x"], 3) and obj["y"] == round(obj["y"], 3)
        assert "scene updates" in status_text(sb.snapshot(), sb.loop.latency_stats())
        assert len(scene.training.plots.returns.series) == 2  # episode, return: one line
    finally:
        sb.stop()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


class FakeCamera:
    """A page's camera: set by the server, or moved by the user's hand (then reported)."""

    def __init__(self, position: np.ndarray, look_at: np.ndarray) -> None:
        self.position, self.look_at = position, look_at
        self._callbacks: list = []

    def on_update(self, callback) -> None:
        self._callbacks.append(callback)

    def moved_by_hand(self, position: np.ndarray) -> None:
        self.position = position
        for callback in self._callbacks:
            callback(self)


class FakeViewer:
    """One page's camera, and the server's face that CameraControl uses."""

    def __init__(self) -> None:
        self.initial_camera = types.SimpleNamespace()
        self.camera = FakeCamera(np.array([-5.0, 0.0, 3.0]), np.zeros(3))

    def get_clients(self) -> dict[int, FakeViewer]:
        return {1: self}

    def atomic(self) -> contextlib.AbstractContextManager[None]:
        return contextlib.nullcontext()


def test_the_camera_follows_and_keeps_the_users_orbit(tmp_path: Path) -> None:
    """Issue 15, item 2: the view was fixed; following must not fight the user's own orbit."""
    from hexsandbox.app.camera import HOLD_S, CameraControl

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    snap = sb.snapshot()
    viewer = FakeViewer()  # the page looks from -x (azimuth 180 deg), 5.8 m away
    cam = CameraControl(viewer, snap)  # type: ignore[arg-type]
    cam.follow = types.SimpleNamespace(value=True)  # type: ignore[assignment]
    clock = [snap.time]

    def step(x: float, yaw: float, dt: float = 0.025) -> None:
        pose = snap.body_pose.copy()
        pose[0], pose[5] = x, yaw
        clock[0] += dt
        cam.update(dataclasses.replace(snap, body_pose=pose, time=clock[0]))

    def view() -> tuple[float, float]:
        offset = viewer.camera.position - viewer.camera.look_at
        return math.degrees(math.atan2(offset[1], offset[0])) % 360, float(np.linalg.norm(offset))

    for k in range(1, 201):  # the robot walks 4 m along +x in 5 s
        step(4.0 * k / 200, 0.0)
    assert 3.5 < viewer.camera.look_at[0] < 4.0  # it followed, eased (a lag of speed x FOLLOW_S)
    for _ in range(120):
        step(4.0, 0.0)
    assert viewer.camera.look_at[0] == pytest.approx(4.0, abs=0.01)
    assert view()[0] == pytest.approx(180.0, abs=0.1)  # the angle round it kept
    for _ in range(800):  # it turns left by 90 deg: the view turns with it, eased
        step(4.0, math.pi / 2)
    assert view()[0] == pytest.approx(270.0, abs=2.0)
    # The user orbits to the robot's left side and zooms out: hands off, then following from there.
    viewer.camera.moved_by_hand(viewer.camera.look_at + orbit_offset(9.0, math.radians(50), 0.0))
    held = viewer.camera.position.copy()
    clock[0] = time.monotonic()  # the hand's report is stamped with the monotonic clock, as frames are
    for k in range(int(HOLD_S / 0.025) - 4):
        step(4.0 + 0.01 * k, math.pi / 2)
    assert np.array_equal(viewer.camera.position, held)  # not touched while the hand may still move
    for k in range(80):
        step(4.5 + 0.01 * k, math.pi / 2)
    assert view() == pytest.approx((0.0, 9.0), abs=0.5)
    assert viewer.camera.look_at[0] == pytest.approx(5.2, abs=0.3)  # and it follows again
    cam.follow.value = False  # free camera: nothing moves it
    before = viewer.camera.position.copy()
    step(8.0, 0.0)
    assert np.array_equal(viewer.camera.position, before)
