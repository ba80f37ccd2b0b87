"""The sandbox in a real headless Chromium: the page loads the scene, a cylinder added from the panel
reaches the world, a mouse drag on its gizmo moves it, and the world keeps stepping. Saves a
screenshot in pytest's tmp dir, or at ``$HEXSANDBOX_SCREENSHOT``: the README's picture is updated on
purpose only, with ``HEXSANDBOX_SCREENSHOT=docs/screenshot.png``."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.server import Servers, start_servers

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--no-first-run"]  # fmt: skip
# Screen pixels of points given in a scene node's local frame (three.js, inside the viser frame).
PROJECT = """([name, pts]) => {
  const m = window.__viserMutable, node = m.nodeRefFromName[name];
  if (!node) return null;
  const rect = m.canvas.getBoundingClientRect();
  node.updateWorldMatrix(true, false);
  return pts.map(([x, y, z]) => {
    const v = node.localToWorld(new node.position.constructor(x, y, z)).project(m.camera);
    return [rect.left + (v.x + 1) / 2 * rect.width, rect.top + (1 - v.y) / 2 * rect.height];
  });
}"""
CAMERA = "() => window.__viserMutable.camera.position.toArray()"
READY = "() => !!(window.__viserMutable && window.__viserMutable.nodeRefFromName['/robot/body'])"


CLOSE_WEBGL_NOTICE = """() => [...document.querySelectorAll('.mantine-Notification-root')]
  .filter((n) => n.textContent.includes('Software WebGL'))
  .forEach((n) => n.querySelector('.mantine-Notification-closeButton').click())"""


def wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


class Page:
    """A Chromium page on the sandbox's URL, the scene's frame loaded."""

    def __init__(self, playwright, servers: Servers) -> None:
        self.browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        self.page = self.browser.new_page(viewport={"width": 1280, "height": 800})
        self.errors: list[str] = []  # the console's errors, of the page and of the scene's frame
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.goto(servers.url)
        self.frame = self.page.frame_locator("#scene")
        self.frame.get_by_text("Connecting...").wait_for(state="detached", timeout=30_000)
        self.scene = next(f for f in self.page.frames if f is not self.page.main_frame)
        wait_for(lambda: self.scene.evaluate(READY), 30, "the robot in the scene")
        self.scene.evaluate(CLOSE_WEBGL_NOTICE)  # headless Chromium renders in software; a user's does not

    def open_folder(self, title: str) -> None:
        self.frame.get_by_text(title, exact=True).first.click(timeout=60_000)

    def press(self, button: str) -> None:
        """Click a panel button (slow under load: the software-rendered page shares two cores)."""
        self.frame.get_by_role("button", name=button).click(timeout=60_000)

    def shot(self, folder: Path, name: str) -> None:
        self.page.wait_for_timeout(500)
        self.page.screenshot(path=str(folder / name))

    def close(self) -> None:
        self.browser.close()


@contextlib.contextmanager
def sandbox_page(tmp_path: Path) -> Iterator[tuple[Sandbox, Servers, Page]]:
    """A sandbox (greedy, exact IK) served on free ports and a Chromium page on it, both closed after."""
    from playwright.sync_api import sync_playwright

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    servers = start_servers(sb, port=0)
    try:
        with sync_playwright() as p:
            view = Page(p, servers)
            try:
                yield sb, servers, view
            finally:
                view.close()
    finally:
        servers.stop()


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_page_edit_and_drag(tmp_path: Path) -> None:
    with sandbox_page(tmp_path) as (sb, servers, view):
        page, frame, scene = view.page, view.frame, view.scene

        # A still robot: the cylinder goes in ahead of it, and a robot that walked on before the
        # click (the faster the page loads, the farther) left it, and its gizmo, out of the view
        # (every grab point left of the page, x < 0: 2 of 4 CI runs, 2026-12-21).
        sb.playback("pause")
        n_before = len(sb.snapshot().map.obstacles)
        frame.get_by_role("button", name="Add cylinder").click()
        wait_for(lambda: len(sb.snapshot().map.obstacles) == n_before + 1, 10, "the new cylinder")
        assert len(sb.env.world_map.obstacles) == n_before + 1  # the world has it, not only the page
        added = [o for o in sb.objects() if o["kind"] == "cylinder"][-1]
        name = f"/objects/o{added['id']}"
        wait_for(lambda: scene.evaluate(PROJECT, [name, [[0, 0, 0]]]) is not None, 10, "its scene node")

        # Drag the gizmo's X arrow by 0.5 m. The arrow is grabbed near its tip (0.75 of the gizmo's
        # scale); a miss orbits the camera instead, so a few grab points are tried.
        sb.playback("pause")  # a still scene: the gizmo stays where it was projected
        time.sleep(1.0)  # and a still camera: a step or a camera move under way finishes first
        # Slowly, as a hand would: on a loaded machine the software-rendered page draws a few
        # frames a second, and the gizmo is hit-tested against what it last drew (with both cores
        # busy, a quick drag failed this test in 1 of 2 runs, this one in 1 of 10; 2026-12-18).
        moved, tries = False, []
        for grab in (0.6, 0.75, 0.9) * 3:
            camera = scene.evaluate(CAMERA)
            (x1, y1), (x2, y2) = scene.evaluate(PROJECT, [name, [[grab, 0, 0], [grab + 0.5, 0, 0]]])
            page.mouse.move(x1, y1)
            page.wait_for_timeout(400)  # the hover reaches the arrow
            page.mouse.down()
            page.wait_for_timeout(300)
            for k in range(1, 13):
                page.mouse.move(x1 + (x2 - x1) * k / 12, y1 + (y2 - y1) * k / 12)
                page.wait_for_timeout(80)
            page.wait_for_timeout(300)
            page.mouse.up()
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and not moved:
                moved = sb.object(added["id"])["x"] > added["x"] + 0.2
                time.sleep(0.1)
            if moved:
                break
            turned = max(abs(a - b) for a, b in zip(camera, scene.evaluate(CAMERA), strict=True)) > 1e-3
            what = "the camera turned" if turned else "nothing moved"
            tries.append(f"grab {grab} at ({x1:.0f}, {y1:.0f}): {what}")
            if not turned:  # the gizmo was not where the page hit-tested it yet: give it a second
                page.wait_for_timeout(1000)  # (all six grabs missed so on a quiet machine, 2026-12-18)
        assert moved, f"the drag on the gizmo did not move the cylinder: {'; '.join(tries)}"
        now = sb.object(added["id"])
        assert abs(now["y"] - added["y"]) < 0.05  # X arrow only
        world = [o for o in sb.env.world_map.obstacles if o.kind == "cylinder"]
        assert any(abs(o.x - now["x"]) < 1e-9 for o in world)

        sb.playback("play")
        step0 = sb.snapshot().counters.step
        wait_for(lambda: sb.snapshot().counters.step >= step0 + 2, 20, "the world to keep stepping")
        page.wait_for_timeout(500)
        shot = Path(os.environ.get("HEXSANDBOX_SCREENSHOT") or tmp_path / "screenshot.png")
        shot.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(shot))
        # Issue 34: the page asked for /favicon.ico and listed [::1] in its CSP (console errors).
        assert view.errors == []


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_page_loads_without_console_errors(tmp_path: Path) -> None:
    with sandbox_page(tmp_path) as (_, _, view):
        view.page.wait_for_timeout(1000)  # the icon, fetched after the load
        assert view.errors == []
