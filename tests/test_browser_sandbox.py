"""The sandbox as a newcomer meets it, in a real headless Chromium: a first training run's curves
draw, the camera keeps the robot in view, and a short tour of the page is saved as screenshots.

Screenshots go to pytest's tmp dir, or to ``$HEXSANDBOX_SCREENSHOTS`` (a folder): the README's
pictures in ``docs/`` are updated on purpose only, with ``HEXSANDBOX_SCREENSHOTS=docs``."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_browser import ARGS, CHROMIUM, Page, wait_for

from hexsandbox.app.runs import RunRequest
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.server import start_servers
from hexsandbox.core.maps import Map, Pose2, Target

REPO = Path(__file__).resolve().parents[1]
# The first 640 lines of a real training run's metrics.jsonl (episodes, train lines, five validations)
REPLAYED = REPO / "tests" / "data" / "replayed-metrics.jsonl"
# A trainer stand-in: replays a real run's metrics.jsonl, 50 lines a second; final.pt on SIGINT.
REPLAY_TRAINER = """
import signal, sys, time, pathlib
src, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
def stop(*_):
    (out / "final.pt").write_bytes(b"fake")
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
with open(out / "metrics.jsonl", "a") as f:
    for line in src.read_text().splitlines():
        f.write(line + "\\n")
        f.flush()
        time.sleep(0.02)
stop()
"""
# Coloured pixels of every uPlot canvas (curves are coloured; axes, grid and text are grey).
PLOT_PIXELS = """() => [...document.querySelectorAll('.uplot canvas')].map((c) => {
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    const hi = Math.max(d[i], d[i + 1], d[i + 2]), lo = Math.min(d[i], d[i + 1], d[i + 2]);
    if (d[i + 3] > 0 && hi - lo > 80) n++;
  }
  return n;
})"""


def replay_command(request: RunRequest, out: Path) -> list[str]:
    return [sys.executable, "-c", REPLAY_TRAINER, str(REPLAYED), str(out)]


def shots_dir(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("HEXSANDBOX_SCREENSHOTS") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_first_run_curves_draw(tmp_path: Path) -> None:
    """Issue 15, item 1: with a fresh data dir the first run's plots drew their axes and no line
    (the plots began with no points, and viser's x-range logic never recovered from that)."""
    from playwright.sync_api import sync_playwright

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact", train_command=replay_command)
    servers = start_servers(sb, port=0)
    try:
        with sync_playwright() as p:
            page = Page(p, servers)
            n_before = len(sb.snapshot().map.obstacles)
            page.press("Add cylinder")  # the tour: an edit, then a run
            wait_for(lambda: len(sb.snapshot().map.obstacles) == n_before + 1, 10, "the new cylinder")
            page.shot(shots_dir(tmp_path), "tour-2-edit.png")
            page.open_folder("Training")
            page.open_folder("From scratch")
            page.press("Start run")
            wait_for(lambda: sb.runs.active() is not None, 10, "the run to start")
            request = sb.runs.active().request  # the panel's defaults: the paper's DDPG, on open ground
            assert (request.config, request.density, request.init_from) == ("paper", 0.0, None)
            t0 = time.monotonic()
            pixels: list[int] = []

            def drawn() -> bool:
                nonlocal pixels
                pixels = page.scene.evaluate(PLOT_PIXELS)
                return len(pixels) >= 3 and min(pixels) >= 150

            deadline = t0 + 50.0
            while not drawn():
                assert time.monotonic() < deadline, f"coloured pixels per plot after 50 s: {pixels}"
                time.sleep(1.0)
            page.frame.get_by_text("Rates per episode").first.scroll_into_view_if_needed()
            page.shot(shots_dir(tmp_path), "tour-3-train.png")
            page.close()
    finally:
        servers.stop()


# Where the robot's body centre is on screen, and the canvas's rectangle (CSS pixels of the frame).
BODY_ON_SCREEN = """() => {
  const m = window.__viserMutable, node = m.nodeRefFromName['/robot/body'];
  const rect = m.canvas.getBoundingClientRect();
  node.updateWorldMatrix(true, false);
  const v = node.localToWorld(new node.position.constructor(0, 0, 0)).project(m.camera);
  return {x: rect.left + (v.x + 1) / 2 * rect.width, y: rect.top + (1 - v.y) / 2 * rect.height, z: v.z,
          left: rect.left, right: rect.right, top: rect.top, bottom: rect.bottom};
}"""


def in_view(p: dict, margin: float = 0.05) -> bool:
    w, h = p["right"] - p["left"], p["bottom"] - p["top"]
    return (p["left"] + margin * w <= p["x"] <= p["right"] - margin * w
            and p["top"] + margin * h <= p["y"] <= p["bottom"] - margin * h and -1 < p["z"] < 1)  # fmt: skip


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_camera_keeps_the_robot_in_view(tmp_path: Path) -> None:
    """Issue 15, item 2: the shipped policy walks the demo map at speed 4 and the robot stays in the
    canvas (sampled every 5 s for 30 s), which lies left of the docked panel."""
    from playwright.sync_api import sync_playwright

    from hexsandbox.core.paths import POLICY_DIR

    policy = "shipped" if (POLICY_DIR / "hlc.pt").exists() else "planner"
    sb = Sandbox(tmp_path, policy=policy)
    servers = start_servers(sb, port=0)
    try:
        with sync_playwright() as p:
            page = Page(p, servers)
            sb.playback("speed", 4.0)
            panel = page.frame.get_by_text("Playback").first.bounding_box()
            samples = []
            for k in range(7):
                if k == 1:
                    page.shot(shots_dir(tmp_path), "tour-1-walk.png")
                pose = sb.snapshot().body_pose[:2].tolist()
                samples.append(page.scene.evaluate(BODY_ON_SCREEN) | {"pose": pose})
                time.sleep(5.0)
            poses = np.array([sample["pose"] for sample in samples])
            assert np.ptp(poses, axis=0).max() > 1.0, "the robot hardly walked"  # (a clash starts it over)
            assert all(in_view(s) for s in samples), samples
            assert samples[0]["right"] <= panel["x"] + 1, "the canvas reaches under the panel"
            page.press("Frame the map")  # every object comes into view, and the view stays
            wait_for(lambda: not servers.scene.camera.follow.value, 10, "following to stop")
            names = [f"/objects/o{i}" for i, _ in sb.snapshot().objects]

            def off_screen() -> list[tuple[str, dict]]:
                seen = (
                    (n, page.scene.evaluate(BODY_ON_SCREEN.replace("'/robot/body'", repr(n)))) for n in names
                )
                return [(n, where) for n, where in seen if not in_view(where, margin=0.0)]

            # The framing reaches the browser as camera messages; on a loaded machine that can take
            # longer than a fixed wait, so wait for it, then check that the view stays framed.
            wait_for(lambda: not off_screen(), 15, "every object to come into view")
            page.page.wait_for_timeout(1500)
            assert not off_screen(), off_screen()
            page.close()
    finally:
        servers.stop()


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
@pytest.mark.xfail(
    raises=AssertionError,
    strict=False,
    reason="a known defect (2026-12-24): in headless Chromium's software rendering (a frame every "
    "0.3-0.5 s) the server's next view reaches the page before it renders the drag, so the page never "
    "reports a dragged view (every report during the drag matched a view sent, to 0.002 deg) and the "
    "drag is undone; paused, the same drag is kept and the hand detected. It passed only on a loaded "
    "machine, where fewer views are sent",
)
def test_a_drag_while_following_is_kept(tmp_path: Path) -> None:
    """The user orbits with the mouse while the camera follows the robot: the drag is not undone,
    and the robot stays in view. The robot walks straight on open ground (greedy, a far target), so
    that the view's angle round it changes by the drag alone (the shipped policy on the demo map can
    turn the robot round within the drag, and the followed heading with it)."""
    from playwright.sync_api import sync_playwright

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    servers = start_servers(sb, port=0)
    try:
        sb.load_map(Map(name="open", start=Pose2(0.0, 0.0, 0.0), targets=(Target(25.0, 0.0),), obstacles=()))
        with sync_playwright() as p:
            page = Page(p, servers)
            step0 = sb.snapshot().counters.step
            wait_for(lambda: sb.snapshot().counters.step >= step0 + 3, 30, "the robot to walk")
            camera, client = servers.scene.camera, next(iter(servers.viser.get_clients().values()))

            def angle_round_robot() -> float:
                offset = client.camera.position - client.camera.look_at
                return math.degrees(math.atan2(offset[1], offset[0]) - camera._heading) % 360

            before = angle_round_robot()
            page.page.mouse.move(300, 500)
            page.page.mouse.down()
            for k in range(1, 21):
                page.page.mouse.move(300 + 12 * k, 500)
            page.page.mouse.up()
            page.page.wait_for_timeout(3000)
            turned = abs((angle_round_robot() - before + 180) % 360 - 180)
            assert turned > 30, f"the view turned {turned:.0f} deg round the robot: the drag was undone"
            assert in_view(page.scene.evaluate(BODY_ON_SCREEN))  # and it still follows
            page.close()
    finally:
        servers.stop()


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_docs_load_nothing_from_the_internet(tmp_path: Path) -> None:
    """Issue 15, item 5: /docs was blank offline (Swagger UI's files came from a CDN)."""
    from playwright.sync_api import sync_playwright

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    servers = start_servers(sb, port=0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            page = browser.new_page()
            outside: list[str] = []

            def route(r) -> None:  # an offline machine: anything not local fails
                if r.request.url.startswith(servers.url):
                    r.continue_()
                else:
                    outside.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.goto(servers.url + "docs")
            page.locator(".swagger-ui .info .title").wait_for(timeout=30_000)
            assert "hexsandbox" in page.locator(".swagger-ui .info .title").inner_text()
            page.locator(".opblock-summary-path", has_text="/api/runs").first.wait_for(timeout=10_000)
            assert outside == []
            browser.close()
    finally:
        servers.stop()


# A page closes while the server still holds its handle (the camera follows every page each frame,
# news goes to every page): what the server's console shows.
LATE_SEND = """
import sys, tempfile
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from playwright.sync_api import sync_playwright
from test_browser import Page, wait_for
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.server import start_servers
sb = Sandbox(Path(tempfile.mkdtemp()), policy="greedy", leg_controller="exact")
servers = start_servers(sb, port=0)
with sync_playwright() as p:
    page = Page(p, servers)
    client = next(iter(servers.viser.get_clients().values()))
    page.close()
    wait_for(lambda: not servers.viser.get_clients(), 30, "the page to leave")
    client.add_notification("late", "news", auto_close_seconds=1.0)
    client.camera.position = (1.0, 2.0, 3.0)
print("sent")
"""


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_a_closed_tab_leaves_the_console_quiet() -> None:
    """Messages to a page that has just closed are dropped without a warning on the console."""
    import subprocess

    done = subprocess.run([sys.executable, "-c", LATE_SEND, str(REPO / "tests")], capture_output=True,
                          text=True, timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "sent" in done.stdout
    assert "Warning" not in done.stderr, done.stderr[-2000:]
