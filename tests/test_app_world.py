"""The sandbox's world switch (issue 14, item 5): the same map and policy in the kinematic world or in
MuJoCo, from the API and from the page's World menu, with the physics measures in the state and the
panel."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
from pathlib import Path

import pytest
import viser
from test_app_api import wait_for
from test_browser import CHROMIUM, sandbox_page
from test_browser import wait_for as wait_until

from hexsandbox.app import panel as panel_module
from hexsandbox.app import sandbox as sandbox_module
from hexsandbox.app.panel import status_text
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.scene import SceneView
from hexsandbox.app.server import free_port
from hexsandbox.core.maps import builtin_map


def test_switch_to_physics_and_back(app) -> None:
    pytest.importorskip("mujoco")
    sb, client = app
    client.put("/api/map", json=builtin_map("low_barriers").to_dict())
    state = client.get("/api/state").json()
    assert state["world"] == "kinematic"
    assert state["physics_slip"] is None and state["physics_tracking"] is None
    available = ["kinematic", "physics", "physics-randomized"]
    assert client.get("/api/world").json() == {"current": "kinematic", "available": available,
                                               "physics_missing": None}  # fmt: skip
    policy, the_map = state["policy"], client.get("/api/map").json()

    r = client.put("/api/world", json={"world": "physics"})
    assert r.status_code == 200, r.text
    assert r.json() == {"current": "physics"}
    assert sb.env.core.world_kind == "physics"
    assert client.get("/api/state").json()["world"] == "physics"  # at once, as the answer says
    frame = sb.snapshot().frame
    wait_for(lambda: sb.snapshot().frame > frame + 1)  # a frame of the new world
    state = client.get("/api/state").json()
    assert state["policy"] == policy  # the same policy
    assert client.get("/api/map").json() == the_map  # the same map
    start = builtin_map("low_barriers").start
    assert math.dist(state["body_pose"][:2], (start.x, start.y)) < 0.05  # from the map's start
    step0 = state["step"]

    def measured() -> bool:
        s = client.get("/api/state").json()
        return s["step"] >= step0 + 2 and s["physics_slip"] is not None and s["physics_tracking"] is not None

    wait_for(measured, timeout=60.0)
    s = client.get("/api/state").json()
    assert s["world"] == "physics" and 0.0 <= s["physics_slip"] < 0.05 and 0.0 <= s["physics_tracking"] < 0.05

    r = client.put("/api/world", json={"world": "kinematic"})
    assert r.status_code == 200 and r.json() == {"current": "kinematic"}
    step1 = client.get("/api/state").json()["step"]
    wait_for(lambda: client.get("/api/state").json()["step"] >= step1 + 2, timeout=30.0)
    s = client.get("/api/state").json()
    assert s["world"] == "kinematic" and s["physics_slip"] is None and s["physics_tracking"] is None
    assert client.get("/api/map").json() == the_map


def test_unknown_world_is_refused_naming_the_field(app) -> None:
    sb, client = app
    for body in ({"world": "vrep"}, {"world": 1}, {"world": "physics", "extra": 1}, {}):
        r = client.put("/api/world", json=body)
        assert r.status_code == 422, r.text
        assert any("world" in e["loc"] or "extra" in e["loc"] for e in r.json()["detail"]), r.text
    assert client.get("/api/state").json()["world"] == "kinematic"
    with pytest.raises(sandbox_module.EditError, match=r"^world: unknown world"):
        sb.set_world("vrep")


def test_physics_not_installed_says_so_and_stays_kinematic(app, monkeypatch) -> None:
    sb, client = app
    why = "the physics world needs MuJoCo, an optional extra: pip install 'hexsandbox[physics]'"
    monkeypatch.setattr(sandbox_module, "physics_missing", lambda: why)
    assert client.get("/api/world").json() == {"current": "kinematic", "available": ["kinematic"],
                                               "physics_missing": why}  # fmt: skip
    r = client.put("/api/world", json={"world": "physics"})
    assert r.status_code == 422
    assert r.json()["detail"].startswith("world: ") and "pip install" in r.json()["detail"]
    assert client.get("/api/state").json()["world"] == "kinematic"
    assert "stance-foot slip" not in status_text(sb.snapshot(), sb.loop.latency_stats())


def test_the_world_menu_without_physics_says_so_and_is_kinematic(tmp_path: Path, monkeypatch) -> None:
    why = "the physics world needs MuJoCo, an optional extra: pip install 'hexsandbox[physics]'"
    monkeypatch.setattr(sandbox_module, "physics_missing", lambda: why)
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        panel = SceneView(server, sb).panel
        menu = panel.world_menu
        assert menu.value == "kinematic" and menu.disabled and menu.hint == why
        assert menu.options == ("kinematic", "physics (not installed)")
        # Issue 34: the extra installed while the server runs. The menu offers physics within a
        # second, as GET /api/world does, and shows it when another page or a script switches to it.
        monkeypatch.setattr(sandbox_module, "physics_missing", lambda: None)
        snap = sb.snapshot()
        later = dataclasses.replace(snap, time=snap.time + panel_module.WORLD_CHECK_S)
        panel.update(later, refresh=True)
        assert menu.options == ("kinematic", "physics", "physics-randomized") and not menu.disabled
        assert menu.hint != why and sb.worlds()["available"] == ["kinematic", "physics", "physics-randomized"]
        panel.update(dataclasses.replace(later, world="physics"), refresh=True)
        assert menu.value == "physics"
    finally:
        sb.stop()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    snap = dataclasses.replace(sb.snapshot(), world="physics")  # before its first step: dashes
    assert "stance-foot slip — · LLC tracking —" in status_text(snap, sb.loop.latency_stats())


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_page_world_menu_plays_physics_and_shows_slip(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    with sandbox_page(tmp_path) as (sb, servers, view):
        frame = view.frame
        assert frame.get_by_text("stance-foot slip").count() == 0  # kinematic: no physics measures
        frame.get_by_label("World", exact=True).click(timeout=60_000)
        frame.get_by_role("option", name="physics", exact=True).click(timeout=60_000)
        wait_until(lambda: sb.snapshot().world == "physics", 30, "the world switch")
        frame.get_by_text("stance-foot slip").first.wait_for(timeout=60_000)
        frame.get_by_text("restarts from the map's start").first.wait_for(timeout=30_000)  # the notice
        wait_until(lambda: sb.snapshot().counters.physics_slip is not None, 60, "a physics step shown")
        frame.get_by_text("LLC tracking").first.wait_for(timeout=30_000)
