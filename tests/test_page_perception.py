"""The page shows the sim-to-real gap (issue 35, item 7): randomized physics as a world and noisy
perception as a choice, switched live from the API and the page's menus; the state and the panel
report the episode's drawn physics and the pose estimate's drift; the height-map view draws what the
robot believes (unseen cells marked) beside what is there; the noisy perception costs nothing unless
chosen."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from test_app_api import wait_for
from test_browser import CHROMIUM, sandbox_page
from test_browser import wait_for as wait_until

from hexsandbox.app import sandbox as sandbox_module
from hexsandbox.app import sim2real
from hexsandbox.app.panel import sim2real_text, status_text
from hexsandbox.app.scene import UNKNOWN_COLOR
from hexsandbox.core.maps import builtin_map
from hexsandbox.physics.randomize import PhysicsRandomization
from hexsandbox.world.heightmap import height_map
from hexsandbox.world.perception import PerceptionConfig

DRAW_KEYS = {"seed", "body_mass_scale", "leg_mass_scale", "friction", "kp", "stiffness_scale",
             "damping_scale", "force_limit_n", "latency_ticks", "latency_s",
             "contact_timeconst_s"}  # fmt: skip


def _in(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] - 1e-9 <= value <= bounds[1] + 1e-9


def test_the_api_switches_perception_and_the_state_reports_the_drift(app) -> None:
    sb, client = app
    client.put("/api/map", json=builtin_map("low_barriers").to_dict())
    state = client.get("/api/state").json()
    assert state["perception"] == "exact" and state["perception_noise"] is None
    menu = client.get("/api/perception").json()
    assert menu["current"] == "exact" and menu["available"] == ["exact", "noisy"]
    assert menu["noisy"] == dataclasses.asdict(PerceptionConfig())  # the stated defaults
    the_map, policy = client.get("/api/map").json(), state["policy"]

    r = client.put("/api/perception", json={"perception": "noisy"})
    assert r.status_code == 200 and r.json() == {"current": "noisy"}, r.text
    assert sb.env.core.perception == PerceptionConfig() and sb.loop.world == "kinematic"
    state = client.get("/api/state").json()  # at once, as the answer says
    assert state["perception"] == "noisy" and state["world"] == "kinematic" and state["policy"] == policy
    noise = state["perception_noise"]
    assert noise["pose_error"] == [0.0, 0.0, 0.0] and noise["steps_since_correction"] == 0  # from the start
    assert 0 < noise["unknown_cells"] < noise["cells"] == 1744  # behind the camera: unseen
    assert client.get("/api/perception").json()["current"] == "noisy"

    def drifted() -> bool:
        n = client.get("/api/state").json()["perception_noise"]
        return n["steps_since_correction"] >= 2 and n["drift_m"] > 0

    wait_for(drifted, timeout=30.0)
    n = client.get("/api/state").json()["perception_noise"]
    assert n["drift_m"] == pytest.approx(math.hypot(*n["pose_error"][:2]))
    assert n["drift_m"] < 0.2 and abs(n["yaw_error_deg"]) < 5  # a random walk of 1 cm and 0.2° a step
    assert client.get("/api/map").json() == the_map

    r = client.put("/api/perception", json={"perception": "exact"})
    assert r.status_code == 200 and r.json() == {"current": "exact"}
    assert sb.env.core.perception is None
    state = client.get("/api/state").json()
    assert state["perception"] == "exact" and state["perception_noise"] is None


def test_the_api_switches_to_randomized_physics_and_reports_each_episodes_draw(app) -> None:
    pytest.importorskip("mujoco")
    sb, client = app
    assert client.get("/api/world").json()["available"] == ["kinematic", "physics", "physics-randomized"]
    client.put("/api/perception", json={"perception": "noisy"})
    assert client.get("/api/state").json()["physics_draw"] is None  # the toy world draws nothing

    r = client.put("/api/world", json={"world": "physics-randomized"})
    assert r.status_code == 200 and r.json() == {"current": "physics-randomized"}, r.text
    core = sb.env.core
    assert core.world_kind == "physics" and core.randomize == PhysicsRandomization()
    state = client.get("/api/state").json()
    assert state["world"] == "physics-randomized" and state["perception"] == "noisy"  # perception kept
    draw = state["physics_draw"]
    assert set(draw) == DRAW_KEYS and draw == core.draws[0].as_dict()
    ranges = PhysicsRandomization()
    assert _in(draw["body_mass_scale"], ranges.body_mass_scale) and _in(draw["friction"], ranges.friction)
    legs = draw["leg_mass_scale"]
    assert len(legs) == 6 and all(_in(m, ranges.leg_mass_scale) for m in legs)
    assert _in(draw["stiffness_scale"], ranges.stiffness_scale) and _in(draw["latency_s"], ranges.latency)
    assert _in(draw["force_limit_n"], ranges.force_limit)
    assert _in(draw["contact_timeconst_s"], ranges.contact_timeconst)
    assert client.get("/api/world").json()["current"] == "physics-randomized"

    client.post("/api/playback", json={"action": "reset"})  # a new episode: a new draw
    wait_for(lambda: client.get("/api/state").json()["physics_draw"] != draw, timeout=10.0)
    again = client.get("/api/state").json()["physics_draw"]
    assert set(again) == DRAW_KEYS and again["seed"] != draw["seed"]

    r = client.put("/api/world", json={"world": "physics"})  # nominal physics: no draw
    assert r.status_code == 200 and r.json() == {"current": "physics"}
    assert sb.env.core.randomize is None and sb.env.core.perception is not None
    state = client.get("/api/state").json()
    assert state["world"] == "physics" and state["physics_draw"] is None
    r = client.put("/api/world", json={"world": "kinematic"})
    assert r.status_code == 200 and client.get("/api/state").json()["physics_draw"] is None


@pytest.mark.parametrize(
    "path, body, field",
    [("/api/perception", {"perception": "blurry"}, "perception"),
     ("/api/perception", {"perception": True}, "perception"),
     ("/api/perception", {}, "perception"),
     ("/api/perception", {"perception": "noisy", "drift": 0.1}, "drift"),
     ("/api/world", {"world": "physics-random"}, "world"),
     ("/api/world", {"world": "randomized"}, "world"),
     ("/api/world", {"world": "kinematic", "perception": "noisy"}, "perception")],
)  # fmt: skip
def test_invalid_choices_are_refused_naming_the_field(app, path, body, field) -> None:
    sb, client = app
    r = client.put(path, json=body)
    assert r.status_code == 422, r.text
    assert any(field in e["loc"] for e in r.json()["detail"]), r.text
    state = client.get("/api/state").json()
    assert state["world"] == "kinematic" and state["perception"] == "exact"
    with pytest.raises(sandbox_module.EditError, match=r"^perception: unknown perception"):
        sb.set_perception("blurry")


def test_the_schema_offers_the_choices_as_enums(app) -> None:
    _, client = app
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    assert schemas["WorldIn"]["properties"]["world"]["enum"] == ["kinematic", "physics", "physics-randomized"]
    assert schemas["PerceptionIn"]["properties"]["perception"]["enum"] == ["exact", "noisy"]
    paths = client.get("/openapi.json").json()["paths"]
    assert {"get", "put"} <= set(paths["/api/perception"])


def test_randomized_physics_without_mujoco_is_refused(app, monkeypatch) -> None:
    sb, client = app
    why = "the physics world needs MuJoCo, an optional extra: pip install 'hexsandbox[physics]'"
    monkeypatch.setattr(sandbox_module, "physics_missing", lambda: why)
    assert client.get("/api/world").json()["available"] == ["kinematic"]
    r = client.put("/api/world", json={"world": "physics-randomized"})
    assert r.status_code == 422 and r.json()["detail"].startswith("world: ") and "pip install" in r.text
    assert client.get("/api/state").json()["world"] == "kinematic"
    assert client.put("/api/perception", json={"perception": "noisy"}).status_code == 200  # needs no MuJoCo


def test_the_belief_marks_exactly_the_cells_the_camera_did_not_see(app) -> None:
    sb, client = app
    client.put("/api/map", json=builtin_map("low_barriers").to_dict())
    client.put("/api/perception", json={"perception": "noisy"})
    wait_for(lambda: (b := sb.snapshot().belief) is not None and b.steps_since_correction >= 2, timeout=30.0)
    snap = sb.snapshot()
    b = snap.belief
    assert b.unknown.shape == b.true_height_map.shape == snap.height_map.shape == (1744,)
    assert b.unknown.any() and not b.unknown.all()
    cfg = sb.env.core.perception
    assert np.all(snap.height_map[b.unknown] == cfg.unknown_height)  # an unseen cell reads unknown
    # The truth is the exact map round the true pose the height map is drawn at.
    pose = snap.height_map_pose
    truth = height_map(sb.env.core.state.obstacles, pose[None, :2], pose[None, 5])[0]
    assert np.mean(np.abs(b.true_height_map - truth) > 1e-6) < 0.005  # a cell on an edge may flip
    assert not np.array_equal(snap.height_map, b.true_height_map)  # the belief is not the truth
    text = sim2real_text(snap)
    assert text.startswith("**Perception** noisy: pose error") and f"{int(b.unknown.sum())} of 1744" in text
    assert "perception `noisy`" in status_text(snap, sb.loop.latency_stats())


def test_exact_perception_computes_no_belief(app, monkeypatch) -> None:
    """The server's speed: nothing of the noisy perception runs unless it is chosen."""
    sb, client = app

    def forbidden(*args, **kwargs):
        raise AssertionError("the noisy perception ran with exact perception chosen")

    monkeypatch.setattr(sim2real, "known_cells", forbidden)
    monkeypatch.setattr(sim2real, "height_map", forbidden)
    step = sb.snapshot().counters.step
    wait_for(lambda: sb.snapshot().counters.step >= step + 3, timeout=30.0)
    snap = sb.snapshot()
    assert snap.counters.last_event != "error" and snap.belief is None and snap.physics_draw is None
    assert sim2real_text(snap) == ""


def test_the_height_map_view_shows_the_belief_beside_the_truth(view) -> None:
    scene, sb = view
    sb.start()
    sb.load_map(builtin_map("low_barriers"))
    sb.set_perception("noisy")
    wait_for(lambda: (b := sb.snapshot().belief) is not None and b.steps_since_correction >= 1, timeout=30.0)
    sb.loop.stop()  # no frame thread drawing meanwhile: the test draws
    snap = sb.snapshot()
    p, d = scene.panel, scene.drawing
    assert p.height_view.options == ("belief", "truth", "both") and p.height_view.value == "belief"
    scene.update(snap)
    assert not d.heights.visible and not d.true_heights.visible  # the height map is off by default
    p.show_heights.value, p.height_view.value = True, "both"
    scene.update(snap)
    assert d.heights.visible and d.true_heights.visible
    b = snap.belief
    np.testing.assert_allclose(d.heights.points[:, 2], snap.height_map + 0.02, atol=1e-5)  # the belief
    np.testing.assert_allclose(d.true_heights.points[:, 2], b.true_height_map + 0.005, atol=1e-5)  # the truth
    assert (d.heights.colors[b.unknown] == UNKNOWN_COLOR).all()  # the unseen cells marked
    assert not (d.heights.colors[~b.unknown] == UNKNOWN_COLOR).all(-1).any()
    np.testing.assert_allclose(d.heights.points[:, :2], d.true_heights.points[:, :2])  # placed alike
    p.height_view.value = "truth"
    scene.update(snap)
    assert not d.heights.visible and d.true_heights.visible
    # Exact perception: the truth is the policy's own height map, and no cell is unknown.
    exact = dataclasses.replace(snap, belief=None, perception="exact")
    p.height_view.value = "both"
    scene.update(exact)
    np.testing.assert_allclose(d.true_heights.points[:, 2], snap.height_map + 0.005, atol=1e-5)
    assert not (d.heights.colors == UNKNOWN_COLOR).all(-1).any()


def test_the_panel_menus_follow_a_switch_made_elsewhere(view) -> None:
    scene, sb = view
    p = scene.panel
    assert p.perception_menu.options == ("exact", "noisy") and p.perception_menu.value == "exact"
    if sb.worlds()["physics_missing"] is None:
        assert p.world_menu.options == ("kinematic", "physics", "physics-randomized")
    snap = sb.snapshot()
    assert not p.sim2real.visible
    draw = {"seed": [1, 2], "body_mass_scale": 1.1, "leg_mass_scale": [0.8, 0.9, 1.0, 1.1, 1.2, 1.25],
            "friction": 0.5, "kp": 2.5e6, "stiffness_scale": 0.5, "damping_scale": 0.6,
            "force_limit_n": 9000.0, "latency_ticks": 3, "latency_s": 0.03,
            "contact_timeconst_s": 0.01}  # fmt: skip
    later = dataclasses.replace(snap, perception="noisy", world="physics-randomized", physics_draw=draw)
    p.update(later, refresh=True)
    assert p.perception_menu.value == "noisy" and p.world_menu.value == "physics-randomized"
    assert p.sim2real.visible
    text = p.sim2real.content
    for shown in ("**Drawn physics**", "body mass ×1.10", "leg masses ×0.80–1.25", "friction 0.50",
                  "servo stiffness ×0.50", "force limit 9.0 kN", "latency 30 ms",
                  "contact time constant 10.0 ms", "**Perception** noisy"):  # fmt: skip
        assert shown in text, (shown, text)
    assert "stance-foot slip" in p.status.content  # the physics measures, randomized too
    nominal = dataclasses.replace(later, perception="exact", world="kinematic", physics_draw=None)
    p.update(nominal, refresh=True)
    assert not p.sim2real.visible and p.perception_menu.value == "exact"


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_page_menus_switch_perception_and_randomized_physics(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    with sandbox_page(tmp_path) as (sb, servers, view):
        frame = view.frame
        frame.get_by_label("Perception", exact=True).click(timeout=60_000)
        frame.get_by_role("option", name="noisy").click(timeout=60_000)
        wait_until(lambda: sb.loop.perception == "noisy", 30, "the perception switch")
        frame.get_by_text("cells unseen").first.wait_for(timeout=60_000)  # the drift in the panel
        frame.get_by_label("World", exact=True).click(timeout=60_000)
        frame.get_by_role("option", name="physics-randomized").click(timeout=60_000)
        wait_until(lambda: sb.loop.world == "physics-randomized", 30, "the world switch")
        frame.get_by_text("Drawn physics").first.wait_for(timeout=60_000)
        frame.get_by_text("servo stiffness").first.wait_for(timeout=30_000)
        assert sb.loop.perception == "noisy"  # kept across the world switch
        frame.get_by_text("Show height map", exact=True).click(timeout=60_000)
        wait_until(lambda: bool(servers.scene.panel.show_heights.value), 30, "the height map shown")
        assert view.errors == []
