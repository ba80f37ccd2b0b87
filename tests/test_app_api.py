"""The sandbox's HTTP API through FastAPI's TestClient, with the real world loop running (greedy policy,
exact leg IK) and a fake trainer injected for the run tests."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

from fastapi.testclient import TestClient

from hexsandbox.app.api import create_app
from hexsandbox.app.panel import status_text
from hexsandbox.app.runs import RunRequest
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.core.maps import Cylinder, Map, Pose2, Target, Wall, builtin_map, map_schema

# A trainer stand-in: writes an episode line every 50 ms, and final.pt when interrupted.
FAKE_TRAINER = """
import json, signal, sys, time, pathlib
out = pathlib.Path(sys.argv[1])
def stop(*_):
    (out / "final.pt").write_bytes(b"fake")
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
with open(out / "metrics.jsonl", "a") as f:
    for i in range(10000):
        f.write(json.dumps({"type": "episode", "episode": i, "return": float(i), "return_paper": float(i),
                            "targets_reached": i % 3, "event": "collision"}) + "\\n")
        f.flush()
        time.sleep(0.05)
"""
CRASHING_TRAINER = "import sys; sys.stderr.write('Traceback: the trainer fell over\\n'); sys.exit(3)"


def fake_command(request: RunRequest, out: Path) -> list[str]:
    code = CRASHING_TRAINER if request.config == "paper" else FAKE_TRAINER
    return [sys.executable, "-c", code, str(out)]


def make_sandbox(data_dir: Path) -> Sandbox:
    sb = Sandbox(data_dir, policy="greedy", leg_controller="exact", train_command=fake_command,
                 stop_grace_s=3.0)  # fmt: skip
    sb.start()
    return sb


def wait_for(predicate, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.05)


def test_map_round_trip(app) -> None:
    sb, client = app
    assert client.get("/api/map").json() == builtin_map("demo").to_dict()
    other = builtin_map("low_barriers").to_dict()
    r = client.put("/api/map", json=other)
    assert r.status_code == 200, r.text
    assert client.get("/api/map").json() == other
    assert sb.env.world_map.to_dict() == other
    assert json.loads(sb.store.current_map_path.read_text()) == other  # saved at once


def test_bad_map_names_the_field_and_changes_nothing(app) -> None:
    _, client = app
    before = client.get("/api/map").json()
    bad = builtin_map("low_barriers").to_dict()
    bad["obstacles"][1]["radius" if bad["obstacles"][1]["kind"] == "cylinder" else "length"] = -1.0
    r = client.put("/api/map", json=bad)
    assert r.status_code == 422
    assert "obstacles[1]" in r.json()["detail"]
    assert client.get("/api/map").json() == before


def test_the_openapi_documents_the_map_from_its_one_definition(app) -> None:
    _, client = app
    body = client.get("/openapi.json").json()["paths"]["/api/map"]["put"]["requestBody"]
    schema = body["content"]["application/json"]["schema"]
    assert body["required"] and {k: v for k, v in schema.items() if k != "title"} == map_schema()


def test_add_patch_delete_objects(app) -> None:
    sb, client = app
    n0 = len(sb.env.world_map.obstacles)
    body = {"kind": "cylinder", "x": 6.0, "y": 6.0, "radius": 0.3, "height": 0.08}
    r = client.post("/api/objects", json=body)
    assert r.status_code == 201, r.text
    obj = r.json()
    assert obj["kind"] == "cylinder" and obj["radius"] == 0.3
    assert len(sb.env.world_map.obstacles) == n0 + 1  # the world has it for its next step

    r = client.patch(f"/api/objects/{obj['id']}", json={"radius": 0.5, "x": 7.0})
    assert r.status_code == 200, r.text
    assert (r.json()["radius"], r.json()["x"]) == (0.5, 7.0)
    assert any(o.x == 7.0 and o.radius == 0.5 for o in sb.env.world_map.obstacles if o.kind == "cylinder")

    wall = client.post("/api/objects", json={"kind": "wall", "x": -6.0, "y": 5.0}).json()
    assert wall["length"] > 0 and wall["thickness"] > 0  # defaults fill the sizes
    target = client.post("/api/objects", json={"kind": "target", "x": 8.0, "y": -8.0}).json()
    assert sb.env.world_map.targets[-1].x == 8.0
    ahead = client.post("/api/objects", json={"kind": "cylinder"})  # no x, y: placed ahead of the robot
    assert ahead.status_code == 201, ahead.text

    for o in (obj, wall, target, ahead.json()):
        assert client.delete(f"/api/objects/{o['id']}").status_code == 204
    assert len(sb.env.world_map.obstacles) == n0
    assert client.delete(f"/api/objects/{obj['id']}").status_code == 404
    assert client.patch("/api/objects/999", json={"x": 1.0}).status_code == 404


def test_an_edit_far_from_the_robot_keeps_its_current_target(app) -> None:
    sb, client = app
    two = Map("two", Pose2(0.0, 0.0, 0.0), (Target(1.5, 0.0), Target(1.5, 4.0)), ())
    assert client.put("/api/map", json=two.to_dict()).status_code == 200
    client.post("/api/playback", json={"action": "speed", "speed": 10.0})
    wait_for(lambda: client.get("/api/state").json()["targets_reached"] >= 1, timeout=30.0)
    client.post("/api/playback", json={"action": "pause"})
    target = sb.env.core.target[0].tolist()
    assert target == [1.5, 4.0]  # the robot is on its way to the second target
    x, y = sb.env.state.position[0, :2]
    r = client.post("/api/objects", json={"kind": "cylinder", "x": float(x) - 25.0, "y": float(y),
                                          "radius": 0.3, "height": 1.0})  # fmt: skip
    assert r.status_code == 201, r.text
    assert sb.env.core.target[0].tolist() == target
    assert sb.env.core.targets_reached[0] >= 1


def test_a_clash_names_the_obstacle_by_its_id(app) -> None:
    """Ids are never reused: once an earlier obstacle is deleted, the wall ahead is the map's
    obstacle 1 but keeps its id 3, the one the API and the panel show."""
    sb, client = app
    far = [Cylinder(-20.0, 20.0, 0.3, 1.0), Cylinder(-20.0, -20.0, 0.3, 1.0)]
    wall = Wall(2.0, 0.0, math.pi / 2, 4.0, 0.2, 1.0)
    ahead = Map("ahead", Pose2(0.0, 0.0, 0.0), (Target(5.0, 0.0),), (*far, wall))
    assert client.put("/api/map", json=ahead.to_dict()).status_code == 200
    assert client.delete("/api/objects/1").status_code == 204
    client.post("/api/playback", json={"action": "speed", "speed": 10.0})
    wait_for(lambda: client.get("/api/state").json()["last_event"] == "collision", timeout=30.0)
    detail = client.get("/api/state").json()["last_detail"]
    assert detail.endswith("obstacle #3"), detail


def test_the_status_says_when_and_why_an_episode_restarted(tmp_path: Path) -> None:
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact", train_command=fake_command)
    sb.env.core.config = dataclasses.replace(sb.env.core.config, max_steps=4)
    sb.start()
    try:
        with TestClient(create_app(sb)) as client:
            assert client.get("/api/state").json()["restart"] == "server start"
            far = Map("far", Pose2(0.0, 0.0, 0.0), (Target(25.0, 0.0),), ())
            assert client.put("/api/map", json=far.to_dict()).status_code == 200
            wait_for(lambda: client.get("/api/state").json()["restart"] == "new map")
            client.post("/api/playback", json={"action": "speed", "speed": 10.0})
            wait_for(lambda: client.get("/api/state").json()["restart"] == "out of steps (4)", timeout=30.0)
            state = client.get("/api/state").json()
            assert state["last_event"] is None and state["restart_step"] >= 4  # no event said it
            text = status_text(sb.snapshot(), sb.loop.latency_stats())
            assert f"began** after step {state['restart_step']}: out of steps (4)" in text
            client.post("/api/playback", json={"action": "reset"})
            wait_for(lambda: client.get("/api/state").json()["restart"] == "reset")
    finally:
        sb.stop()


def test_edit_on_the_robot_is_refused(app) -> None:
    sb, client = app
    client.post("/api/playback", json={"action": "pause"})
    before = client.get("/api/map").json()
    x, y = client.get("/api/state").json()["body_pose"][:2]
    r = client.post("/api/objects", json={"kind": "wall", "x": x, "y": y, "yaw": 0.0, "length": 3.0,
                                          "thickness": 0.2, "height": 1.0})  # fmt: skip
    assert r.status_code == 409  # the world's state refuses it, not the request's form
    assert "robot" in r.json()["detail"]
    assert client.get("/api/map").json() == before
    # Moving an existing obstacle onto the robot is refused too, and it stays where it was.
    obj = client.post("/api/objects", json={"kind": "cylinder", "x": 6.0, "y": 6.0, "height": 1.0}).json()
    r = client.patch(f"/api/objects/{obj['id']}", json={"x": x + 0.7, "y": y + 0.4})
    assert r.status_code == 409 and "robot" in r.json()["detail"]
    assert sb.object(obj["id"])["x"] == 6.0


def test_invalid_bodies_name_the_field(app) -> None:
    _, client = app
    before = client.get("/api/map").json()
    r = client.post("/api/objects", json={"kind": "cylinder", "x": 5.0, "y": 5.0, "radius": -1.0})
    assert r.status_code == 422 and "radius" in json.dumps(r.json()["detail"])
    r = client.post("/api/objects", json={"kind": "cone", "x": 5.0, "y": 5.0})
    assert r.status_code == 422 and "kind" in json.dumps(r.json()["detail"])
    r = client.post("/api/objects", json={"kind": "cylinder", "x": 500.0, "y": 5.0})
    assert r.status_code == 422 and r.json()["detail"].startswith("x:")
    obj = client.post("/api/objects", json={"kind": "cylinder", "x": 5.0, "y": 5.0}).json()
    r = client.patch(f"/api/objects/{obj['id']}", json={"length": 2.0})  # a cylinder has no length
    assert r.status_code == 422 and r.json()["detail"].startswith("length")
    r = client.patch(f"/api/objects/{obj['id']}", json={"height": "tall"})
    assert r.status_code == 422 and "height" in json.dumps(r.json()["detail"])
    client.delete(f"/api/objects/{obj['id']}")
    assert client.get("/api/map").json() == before
    r = client.post("/api/playback", json={"action": "speed", "speed": 1000})
    assert r.status_code == 422 and "speed" in json.dumps(r.json()["detail"])
    assert client.put("/api/policy", json={"name": "nonsense"}).status_code == 404


def test_refusals_for_the_worlds_state_are_409_and_of_the_form_422(app) -> None:
    """A request the schema allows but the world's state refuses is 409 (documented on each route); one
    against the schema is 422 (the policy to fine-tune: shipped or run:NAME; the playback's actions)."""
    _, client = app
    client.post("/api/objects", json={"kind": "cylinder", "x": 12.0, "y": 12.0, "radius": 1.0, "height": 1.0})
    r = client.post("/api/objects", json={"kind": "target", "x": 12.0, "y": 12.0})
    assert r.status_code == 409 and r.json()["detail"] == "x: the target is inside an obstacle", r.text
    r = client.post("/api/runs", json={"init_from": "run:nope", "minutes": 1})
    assert r.status_code == 409 and r.json()["detail"] == "init_from: no run named 'nope'", r.text
    for init_from in ("", "nonsense", "shipped\n", "run:a..b"):
        assert client.post("/api/runs", json={"init_from": init_from, "minutes": 1}).status_code == 422
    for body in ({"action": "play", "speed": 2.0}, {"action": "speed"}, {"action": None}, [], "play"):
        assert client.post("/api/playback", json=body).status_code == 422, body
    paths = client.get("/openapi.json").json()["paths"]
    # Each action matches one of the body's schemas (no discriminator, whose mapping tools misread).
    playback = paths["/api/playback"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert len(playback["oneOf"]) == 2 and "discriminator" not in playback
    assert client.post("/api/playback", json={"action": "pause"}).status_code == 200
    for path, method in (("/api/objects", "post"), ("/api/objects/{obj_id}", "patch"), ("/api/map", "put"),
                         ("/api/maps/{name}/load", "post"), ("/api/runs", "post")):  # fmt: skip
        assert "409" in paths[path][method]["responses"], (method, path)
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    init_from = next(s for s in schemas["RunIn"]["properties"]["init_from"]["anyOf"] if s["type"] == "string")
    assert init_from["minLength"] == 1 and init_from["pattern"].startswith("^(?!.*\\n)(shipped|run:")


def test_names_cannot_escape_the_data_dir(app) -> None:
    sb, client = app
    for name in ("..", ".hidden", "a b", "-rf", "x" * 65):
        assert client.put(f"/api/maps/{name}").status_code in (400, 404, 405), name
    assert client.put("/api/maps/..%2F..%2Fevil").status_code in (400, 404)
    for name in ("../escape", "", "a\n"):  # the body's schema has the pattern
        r = client.post("/api/runs", json={"name": name, "minutes": 1})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "name"], r.text
    assert not (sb.store.root.parent / "escape").exists()
    assert client.put("/api/maps/mine").status_code == 200
    assert client.get("/api/maps").json() == ["mine"]
    assert client.post("/api/maps/mine/load").status_code == 200
    assert client.post("/api/maps/nothere/load").status_code == 404


def test_playback_and_policies(app) -> None:
    _, client = app
    assert client.post("/api/playback", json={"action": "speed", "speed": 8.0}).status_code == 200
    s0 = client.get("/api/state").json()["frame"]
    wait_for(lambda: client.get("/api/state").json()["step"] >= 2)
    assert client.get("/api/state").json()["frame"] > s0
    client.post("/api/playback", json={"action": "pause"})
    time.sleep(0.3)
    paused = client.get("/api/state").json()["step"]
    time.sleep(0.5)
    assert client.get("/api/state").json()["step"] == paused
    client.post("/api/playback", json={"action": "step"})
    wait_for(lambda: not client.get("/api/state").json()["playing"])
    assert client.get("/api/state").json()["step"] == paused + 1
    menu = client.get("/api/policies").json()
    assert menu["current"] == "greedy" and "planner" in menu["available"]
    assert client.post("/api/playback", json={"action": "reset"}).status_code == 200
    wait_for(lambda: client.get("/api/state").json()["episode_steps"] == 0)


def test_restart_brings_the_map_back(tmp_path: Path) -> None:
    sb = make_sandbox(tmp_path)
    with TestClient(create_app(sb)) as client:
        client.post("/api/objects", json={"kind": "wall", "x": 5.0, "y": -5.0, "yaw": 0.5, "length": 2.0,
                                                "thickness": 0.1, "height": 0.09}).json()  # fmt: skip
        saved = client.get("/api/map").json()
    sb.stop()
    sb2 = make_sandbox(tmp_path)
    try:
        with TestClient(create_app(sb2)) as client:
            assert client.get("/api/map").json() == saved
            objects = client.get("/api/objects").json()
            assert any(o["kind"] == "wall" and o["x"] == 5.0 and o["yaw"] == 0.5 for o in objects)
    finally:
        sb2.stop()


def test_run_start_stream_stop_and_crash(app) -> None:
    sb, client = app
    r = client.post("/api/runs", json={"config": "fast", "reward": "deeploco", "minutes": 1, "name": "fake1",
                                       "density": 0})  # fmt: skip
    assert r.status_code == 201, r.text
    assert client.post("/api/runs", json={"minutes": 1}).status_code == 409  # one at a time
    assert client.post("/api/runs", json={"minutes": 31}).status_code == 422  # budget capped
    assert client.post("/api/runs", json={"minutes": 1, "density": -1}).status_code == 422
    assert sb.runs.get("fake1").request.density == 0.0  # open ground
    wait_for(lambda: len(sb.runs.read_metrics("fake1")[0]) >= 3)
    body = client.get("/api/runs/fake1/metrics", params={"follow": "false"}).text
    events = [json.loads(line[6:]) for line in body.splitlines() if line.startswith("data: {\"type\"")]
    assert events[0]["type"] == "episode" and events[0]["episode"] == 0
    steps_before = client.get("/api/state").json()["frame"]
    # The fake trainer may already have exited by the time the reply is written.
    assert client.post("/api/runs/fake1/stop").json()["status"] in {"stopping", "stopped"}
    info = sb.runs.wait("fake1", timeout=10)
    assert info.status == "stopped" and info.policy and info.policy.endswith("final.pt")
    assert "run:fake1" in client.get("/api/policies").json()["available"]
    assert client.get("/api/state").json()["frame"] > steps_before  # the world kept going

    r = client.post("/api/runs", json={"config": "paper", "minutes": 1, "name": "crash1"})
    assert r.status_code == 201
    info = sb.runs.wait("crash1", timeout=10)
    assert info.status == "failed" and "the trainer fell over" in info.error
    assert client.get("/api/runs/crash1").json()["status"] == "failed"
    assert [run["name"] for run in client.get("/api/runs").json()] == ["fake1", "crash1"]
    assert client.get("/api/runs/nothere").status_code == 404
    assert client.get("/api/state").status_code == 200  # the server is still up


def test_training_panel_shows_the_latest_validation() -> None:
    from hexsandbox.app.curves import run_status_text

    plain = run_status_text("r1", "running", 12, None, None)
    assert plain == "**r1**: running · 12 episodes" and "validation" not in plain
    text = run_status_text("r1", "failed", 50, (40, 0.75, 0.1), "x" * 700 + "Traceback end")
    assert "validation at episode 40: success 0.75, clash 0.10" in text
    assert text.endswith("Traceback end\n```") and "x" * 601 not in text
