"""The sandbox under hostile and careless clients (issue 16): nobody else drives it, nothing outlives
it, no input stalls it. Each test reproduces one probe of the issue against a live server (uvicorn and
viser on free ports of 127.0.0.1) or the in-process app."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import viser
import websockets

from hexsandbox.app.guard import CSRF_HEADER, Access
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.server import Servers, start_servers

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--no-first-run"]  # fmt: skip
EVIL = "http://evil.example"
TOKEN = "X-Hexsandbox-Token"


def wait_for(predicate, timeout: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory):
    sb = Sandbox(tmp_path_factory.mktemp("live"), policy="greedy", leg_controller="exact")
    servers = start_servers(sb, port=0)
    yield servers
    servers.stop()


def _ports(servers: Servers) -> tuple[int, int]:
    api = int(servers.url.split(":")[2].split("/")[0])
    return api, next(p for p in servers.access.ports if p != api)


async def _ws(port: int, headers: dict[str, str]) -> str:
    """'open' (and the first message came) or the refusal."""
    try:
        proto = [websockets.Subprotocol(f"viser-v{viser.__version__}")]
        async with websockets.connect(f"ws://127.0.0.1:{port}/", additional_headers=headers,
                                      subprotocols=proto, open_timeout=10) as c:  # fmt: skip
            await asyncio.wait_for(c.recv(), 10)
            return "open"
    except websockets.InvalidStatus as e:
        return f"refused {e.response.status_code}"


# --- 1. only the page itself drives the app --------------------------------------------------------


def test_websocket_refuses_foreign_origin_and_host(live: Servers) -> None:
    _, vport = _ports(live)
    assert asyncio.run(_ws(vport, {"Origin": f"http://127.0.0.1:{vport}"})) == "open"  # the page's own
    assert asyncio.run(_ws(vport, {"Origin": EVIL})) == "refused 403"
    assert asyncio.run(_ws(vport, {"Origin": "null"})) == "refused 403"
    assert asyncio.run(_ws(vport, {"Origin": "http://127.0.0.1:1"})) == "refused 403"  # another local port
    assert asyncio.run(_ws(vport, {"Host": "evil.example:18400"})) == "refused 403"  # DNS rebinding
    # The scene's page itself is refused under a foreign name, and may only be framed by our pages.
    assert httpx.get(f"http://127.0.0.1:{vport}/", headers={"Host": "evil.example"}).status_code == 403
    csp = httpx.get(f"http://127.0.0.1:{vport}/").headers["content-security-policy"]
    assert "frame-ancestors" in csp and "evil" not in csp


def test_the_scene_never_runs_unguarded() -> None:
    """If viser started its websocket server some other way than the hook the guard wraps (another
    viser version), the sandbox refuses to start rather than run with an open websocket."""
    from hexsandbox.app.guard import guarded_viser

    with pytest.raises(RuntimeError, match="did not start through the guard"):
        with guarded_viser(Access()):
            pass  # no ViserServer built inside: nothing went through the guard


def test_api_refuses_foreign_host_origin_and_bodyless_cross_origin_posts(live: Servers) -> None:
    base = live.url
    n = len(live.sandbox.loop.map.targets)
    r = httpx.post(base + "api/objects", json={"kind": "target", "x": 5.0, "y": 5.0},
                   headers={"Host": "evil.example:18400"})  # fmt: skip
    assert r.status_code == 403 and r.json()["detail"].startswith("host:")
    r = httpx.post(base + "api/objects", json={"kind": "target", "x": 5.0, "y": 5.0},
                   headers={"Origin": EVIL})  # fmt: skip
    assert r.status_code == 403 and r.json()["detail"].startswith("origin:")
    assert len(live.sandbox.loop.map.targets) == n  # nothing was added
    assert httpx.put(base + "api/maps/probe").status_code == 200  # a script (no Origin) may
    for method, path in (("POST", "api/maps/probe/load"), ("POST", "api/runs/nothere/stop"),
                         ("DELETE", "api/objects"), ("PUT", "api/maps/probe2")):  # fmt: skip
        r = httpx.request(method, base + path, headers={"Origin": EVIL})
        assert r.status_code == 403, (method, path, r.text)
        # A form post from a foreign page carries no Origin in some old browsers, but Sec-Fetch-Site.
        r = httpx.request(method, base + path, headers={"Sec-Fetch-Site": "cross-site"})
        assert r.status_code == 403, (method, path, r.text)
        # Even from the page's own origin a body-less change needs the header a form cannot send.
        own = {"Origin": base.rstrip("/")}
        assert httpx.request(method, base + path, headers=own).status_code == 403
    own = {"Origin": base.rstrip("/"), CSRF_HEADER: "1"}
    assert httpx.put(base + "api/maps/probe2", headers=own).status_code == 200
    assert httpx.get(base + "api/state", headers={"Host": "localhost"}).status_code == 200
    assert "probe2" in httpx.get(base + "api/maps").json()


def test_binding_beyond_loopback_needs_the_flag_and_a_token(tmp_path: Path, capsys) -> None:
    import argparse

    from hexsandbox.app import server

    parser = argparse.ArgumentParser()
    server.add_arguments(parser)
    args = parser.parse_args(["--host", "0.0.0.0", "--data-dir", str(tmp_path)])
    assert server.run(args) == 2
    assert "--allow-remote" in capsys.readouterr().err
    access = Access.for_bind("0.0.0.0")
    assert access.remote and access.token and len(access.token) >= 24
    assert Access.for_bind("127.0.0.1").token is None


def test_serve_beyond_loopback_warns_and_requires_the_printed_token(tmp_path: Path) -> None:
    from hexsandbox.app.server import free_port

    port = free_port()
    cmd = [sys.executable, "-m", "hexsandbox.cli", "serve", "--host", "0.0.0.0", "--allow-remote",
           "--port", str(port), "--data-dir", str(tmp_path), "--policy", "greedy",
           "--leg-controller", "exact"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        url = line.split("open ", 1)[1].split()[0]
        assert "?token=" in url, line
        token = url.split("?token=")[1]
        api = url.split("?")[0] + "api/state"
        assert httpx.get(api).status_code == 401
        assert httpx.get(api, params={"token": token}).status_code == 200
        # Beyond loopback an IP address is a fine Host (it cannot be re-bound); a name must be allowed.
        assert httpx.get(api, headers={"Host": f"10.1.2.3:{port}", TOKEN: token}).status_code == 200
        assert httpx.get(api, headers={"Host": "evil.example", TOKEN: token}).status_code == 403
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    assert "warning: listening on 0.0.0.0 beyond this machine" in err


@pytest.fixture
def tokened(tmp_path: Path):
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    servers = start_servers(sb, port=0, access=Access.for_bind("127.0.0.1", token="s3cret-token"))
    yield servers
    servers.stop()


def test_a_token_is_required_for_the_page_the_websocket_and_the_api(tokened: Servers) -> None:
    base = tokened.url.split("?")[0]
    assert tokened.url.endswith("?token=s3cret-token")
    _, vport = _ports(tokened)
    assert httpx.get(base).status_code == 401
    assert httpx.get(base + "api/state").status_code == 401
    assert httpx.get(base + "api/state", params={"token": "wrong"}).status_code == 401
    assert httpx.get(base + "api/state", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
    page = httpx.get(tokened.url)
    assert page.status_code == 200 and page.cookies.get("hexsandbox_token") == "s3cret-token"
    assert httpx.get(f"http://127.0.0.1:{vport}/").status_code == 401
    assert asyncio.run(_ws(vport, {})) == "refused 401"
    assert asyncio.run(_ws(vport, {"Cookie": "hexsandbox_token=s3cret-token"})) == "open"


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_the_page_works_with_a_token(tokened: Servers) -> None:
    """The printed URL, opened in a browser: the page sets the cookie and the framed scene connects."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        page = browser.new_page(viewport={"width": 800, "height": 600})
        page.goto(tokened.url)
        page.frame_locator("#scene").get_by_text("Connecting...").wait_for(state="detached", timeout=60_000)
        wait_for(lambda: len(tokened.viser.get_clients()) == 1, 20, "the scene's websocket")
        browser.close()


# --- 2. a trainer never outlives its server ---------------------------------------------------------

# The server in a process of its own (killed with -9 below), with a stand-in trainer that ignores
# SIGINT and SIGTERM: only SIGKILL ends it.
SERVER = """
import sys, pathlib
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.server import start_servers
TRAINER = ("import signal, time\\n"
           "for s in (signal.SIGINT, signal.SIGTERM): signal.signal(s, signal.SIG_IGN)\\n"
           "while True: time.sleep(0.1)\\n")
sb = Sandbox(sys.argv[1], policy="greedy", leg_controller="exact",
             train_command=lambda request, out: [sys.executable, "-c", TRAINER])
servers = start_servers(sb, port=0)
print(servers.url, flush=True)
servers.thread.join()
"""


def _start_server(data_dir: Path) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([sys.executable, "-c", SERVER, str(data_dir)], stdout=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()  # type: ignore[union-attr]
    assert url.startswith("http://"), "the server did not start"
    return proc, url


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _edit_on(url: str, acked: list[float]) -> None:
    """Move an object on (x = 9.001, 9.002, ...) until the server is gone; the answered x in ``acked``."""
    for k in range(1, 10_000):
        try:
            r = httpx.patch(url, json={"x": 9.0 + k / 1000})
        except httpx.HTTPError:
            return
        if r.status_code == 200:
            acked.append(9.0 + k / 1000)


def test_kill_9_of_the_server_takes_its_trainer_with_it_and_edits_survive(tmp_path: Path) -> None:
    """A kill -9 loop with edits going: each time the trainer dies within 10 s, the saved map is whole
    and has every answered edit, and the next server reports the run stopped and allows a new one."""
    import threading

    from hexsandbox.core.maps import load_map

    for round_ in range(2):
        proc, url = _start_server(tmp_path)
        try:
            runs = httpx.get(url + "api/runs").json()
            assert all(r["status"] in ("stopped", "finished", "failed") for r in runs), runs
            r = httpx.post(url + "api/runs", json={"minutes": 1, "name": f"r{round_}"}, timeout=30)
            assert r.status_code == 201, r.text
            pid = r.json()["pid"]
            assert _alive(pid)
            obj = httpx.post(url + "api/objects", json={"kind": "target", "x": 9.0, "y": 9.0 + round_}).json()
            acked: list[float] = []

            editor = threading.Thread(target=_edit_on, args=(url + f"api/objects/{obj['id']}", acked))
            editor.start()
            wait_for(lambda a=acked: len(a) >= 5, 60, "edits")  # killed in the middle of them
        finally:
            proc.kill()
            proc.wait()
        editor.join()
        t0 = time.monotonic()
        while _alive(pid) and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert not _alive(pid), "the trainer outlived its server by 10 s"
        saved = load_map(tmp_path / "map.json")  # the last save is whole, and has every answered edit
        mine = [t.x for t in saved.targets if t.y == 9.0 + round_]
        assert len(mine) == 1 and mine[0] >= acked[-1], (acked[-1], mine)  # no answered edit lost
    from hexsandbox.app.store import DataStore

    DataStore(tmp_path)  # what the next start does first: a kill mid-save leaves a temp file behind
    assert not list(tmp_path.glob(".map-*.tmp"))


def test_a_restart_reaps_a_leftover_trainer(tmp_path: Path) -> None:
    """A trainer that did outlive a server (here one started without the guard) is killed at the
    next start; only then does its run read "stopped", and a new run may start."""
    from hexsandbox.app.runs import RunInfo, RunManager, RunRequest, _start_time
    from hexsandbox.app.store import DataStore

    store = DataStore(tmp_path)
    sleeper = [sys.executable, "-c", "import time; time.sleep(600)"]
    leftover = subprocess.Popen(sleeper, start_new_session=True)
    try:
        info = RunInfo("old", RunRequest(), pid=leftover.pid, pid_start=_start_time(leftover.pid))
        store.run_dir("old").mkdir()
        (store.run_dir("old") / "run.json").write_text(json.dumps(info.to_dict()))
        manager = RunManager(store, command=lambda request, out: [sys.executable, "-c", "pass"])
        assert leftover.wait(5) == -9  # killed by the reaper
        assert manager.get("old").status == "stopped" and manager.active() is None
        assert json.loads((store.run_dir("old") / "run.json").read_text())["status"] == "stopped"
        # A pid that now belongs to another process (another start time) is left alone.
        other = subprocess.Popen(sleeper)
        try:
            for name, start in (("reused", 1), ("unknown", None)):  # another start time, or none known
                info = RunInfo(name, RunRequest(), pid=other.pid, pid_start=start)
                store.run_dir(name).mkdir()
                (store.run_dir(name) / "run.json").write_text(json.dumps(info.to_dict()))
            RunManager(store)
            assert other.poll() is None
        finally:
            other.kill()
            other.wait()
    finally:
        if leftover.poll() is None:
            leftover.kill()
            leftover.wait()


# --- 3. one validation for every way a map enters -------------------------------------------------


@pytest.fixture
def app(tmp_path: Path):
    from fastapi.testclient import TestClient

    from hexsandbox.app.api import create_app

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    sb.start()
    with TestClient(create_app(sb)) as client:
        yield sb, client
    sb.stop()


def _demo() -> dict:
    from hexsandbox.core.maps import builtin_map

    return builtin_map("demo").to_dict()


def _steps_in(sb: Sandbox, seconds: float) -> int:
    s0 = sb.snapshot().counters.step
    time.sleep(seconds)
    return sb.snapshot().counters.step - s0


BIG_MAP = [{"kind": "cylinder", "x": 20.0, "y": 20.0, "radius": 0.2, "height": 0.5}] * 1001
ON_START = {"kind": "cylinder", "x": 0.0, "y": 0.0, "radius": 0.3, "height": 1.0}


@pytest.mark.parametrize("change, field, status", [
    (lambda m: m["start"].update(x=1e308), "start.x", 422),
    (lambda m: m["targets"].append({"x": 3.0, "y": -1e308}), "targets[2].y", 422),
    (lambda m: m["obstacles"][0].update(x=31.0), "obstacles[0].x", 422),
    (lambda m: m["obstacles"][0].update(height=1e9), "obstacles[0].height", 422),
    (lambda m: m.update(name="n" * 101), "name", 422),
    (lambda m: m.update(name="a\x00b"), "name", 422),
    (lambda m: m["obstacles"].extend(BIG_MAP), "obstacles", 422),
    (lambda m: m["obstacles"].append(ON_START), "obstacles[8]", 409),  # the start, for the robot's geometry
])
def test_put_map_refuses_what_the_world_cannot_play_and_keeps_stepping(app, change, field, status) -> None:
    """A malformed map is 422; one whose start is not clear for the robot is 409 (the world's state)."""
    sb, client = app
    before, saved = client.get("/api/map").json(), sb.store.current_map_path.read_text()
    bad = _demo()
    change(bad)
    r = client.put("/api/map", json=bad)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert detail.startswith(field + ":") and len(detail) < 200, detail
    assert client.get("/api/map").json() == before and sb.store.current_map_path.read_text() == saved
    assert _steps_in(sb, 1.6) >= 2  # the world keeps stepping (2 steps/s at speed 1)


def test_single_edits_and_saved_maps_pass_the_same_checks(app) -> None:
    sb, client = app
    r = client.post("/api/objects", json={"kind": "cylinder", "x": 1e308, "y": 0.0})
    assert r.status_code == 422 and r.json()["detail"].startswith("x:") and len(r.json()["detail"]) < 100
    r = client.post("/api/objects", json={"kind": "cylinder", "x": 5.0, "y": 5.0, "radius": 1e6})
    assert r.status_code == 422 and r.json()["detail"].startswith("radius:")
    obj = client.post("/api/objects", json={"kind": "target", "x": 5.0, "y": 5.0}).json()
    r = client.patch(f"/api/objects/{obj['id']}", json={"y": -31.0})
    assert r.status_code == 422 and r.json()["detail"].startswith("y:")
    # A saved map edited by hand to something the world cannot play is refused when loaded.
    bad = _demo()
    bad["start"]["x"] = 1e308
    (sb.store.maps_dir / "handmade.json").write_text(json.dumps(bad))
    r = client.post("/api/maps/handmade/load", headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"].startswith("start.x:")


def test_a_map_the_world_cannot_step_never_goes_live(app, monkeypatch) -> None:
    """Past every check, the world takes one trial step on a new map before it is live."""
    sb, client = app
    real_step = sb.env.step

    def step(action):
        if sb.env.world_map.name == "poison":
            raise IndexError("index 7 is out of bounds")
        return real_step(action)

    monkeypatch.setattr(sb.env, "step", step)
    before = client.get("/api/map").json()
    poison = _demo()
    poison["name"] = "poison"
    r = client.put("/api/map", json=poison)
    assert r.status_code == 409 and r.json()["detail"].startswith("map: the world cannot step"), r.text
    assert client.get("/api/map").json() == before
    assert json.loads(sb.store.current_map_path.read_text())["name"] == before["name"]
    assert _steps_in(sb, 1.6) >= 2


def test_a_world_that_cannot_step_does_not_spin(app) -> None:
    """A policy that fails every step: the episode restarts, backing off, not hundreds of times a second."""
    sb, _ = app

    class Broken:
        def act(self, obs, state):
            raise IndexError("always")

    sb.loop.call(lambda: sb.loop.set_policy(Broken(), "broken"))  # type: ignore[arg-type]
    e0 = sb.snapshot().counters.episode
    time.sleep(2.0)
    assert sb.loop.objects() is not None
    resets = sb.loop._counters.episode - e0
    assert resets <= 15, f"{resets} episode resets in 2 s"
    assert sb.loop.call(lambda: 1) == 1  # commands still get through at once


def test_startup_refuses_a_saved_map_it_cannot_play_and_keeps_it(tmp_path: Path) -> None:
    from hexsandbox.core.maps import MapError

    blocked = _demo()
    blocked["obstacles"].append({"kind": "wall", "x": 0.0, "y": 0.0, "yaw": 0.0, "length": 2.0,
                                 "thickness": 0.2, "height": 1.0})  # fmt: skip
    (tmp_path / "map.json").write_text(json.dumps(blocked))
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    try:
        assert sb.loop.map.name == "demo" and len(sb.loop.map.obstacles) == len(_demo()["obstacles"])
        assert any("start is not free" in w for w in sb.warnings), sb.warnings
        kept = list(tmp_path.glob("map.json.bad-*"))
        assert len(kept) == 1 and json.loads(kept[0].read_text()) == blocked  # kept beside the fresh one
    finally:
        sb.stop()
    (tmp_path / "blocked.json").write_text(json.dumps(blocked))
    with pytest.raises(MapError, match="start is not free"):
        Sandbox(tmp_path, map_source=tmp_path / "blocked.json", policy="greedy", leg_controller="exact")


# --- 4. edits do not starve the simulation ---------------------------------------------------------


def _rate(sb: Sandbox, seconds: float) -> float:
    s0, t0 = sb.snapshot().counters.step, time.monotonic()
    time.sleep(seconds)
    return (sb.snapshot().counters.step - s0) / (time.monotonic() - t0)


# Ten editing clients in a process of their own (as browsers or scripts would be): each adds an object
# and moves it as fast as the server answers, for argv[2] seconds; prints the edit count and errors.
EDITORS = """
import sys, threading, time, httpx
base, seconds = sys.argv[1], float(sys.argv[2])
counts, errors = [], []
def client(k):
    with httpx.Client(base_url=base, timeout=30) as c:
        kind = "cylinder" if k % 2 else "target"
        obj = c.post("api/objects", json={"kind": kind, "x": -12.0 + k, "y": 12.0}).json()
        n, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            r = c.patch(f"api/objects/{obj['id']}", json={"y": 12.0 + (n % 10) / 10})
            if r.status_code != 200:
                errors.append(r.text)
            n += 1
        counts.append(n)
        c.delete(f"api/objects/{obj['id']}")
threads = [threading.Thread(target=client, args=(k,)) for k in range(10)]
for t in threads: t.start()
for t in threads: t.join()
print(sum(counts), len(errors), errors[:1])
"""


def test_ten_editing_clients_keep_the_world_at_half_its_rate_or_more(live: Servers) -> None:
    sb, base = live.sandbox, live.url
    httpx.post(base + "api/playback", json={"action": "speed", "speed": 4.0})
    httpx.post(base + "api/playback", json={"action": "play"})
    idle = _rate(sb, 4.0)
    seconds = 9.0
    editors = subprocess.Popen([sys.executable, "-c", EDITORS, base, str(seconds)], stdout=subprocess.PIPE,
                               text=True)  # fmt: skip
    try:
        time.sleep(2.0)  # the editors are up and editing
        loaded = _rate(sb, 6.0)
        out, _ = editors.communicate(timeout=60)
    finally:
        if editors.poll() is None:
            editors.kill()
    idle = min(idle, _rate(sb, 3.0))  # idle again after: a machine busier in between is not the editors
    httpx.post(base + "api/playback", json={"action": "speed", "speed": 1.0})
    edits, n_errors, first_error = out.split(maxsplit=2)
    edits_per_s = int(edits) / seconds
    print(f"world {idle:.2f} steps/s idle, {loaded:.2f} under {edits_per_s:.0f} edits/s from 10 clients")
    assert int(n_errors) == 0, first_error
    assert edits_per_s > 20  # the clients did edit hard
    assert loaded >= 0.5 * idle, f"{loaded:.2f} steps/s under load vs {idle:.2f} idle"


# --- 5. size limits, and no request ends in 500 ----------------------------------------------------


def test_a_30_mb_body_is_refused_with_413(live: Servers) -> None:
    n = len(live.sandbox.loop.map.obstacles)
    big = b'{"format": "hexsandbox.map/1", "name": "' + b"x" * (30 * 1024 * 1024) + b'"}'
    r = httpx.put(live.url + "api/map", content=big, headers={"Content-Type": "application/json"}, timeout=30)
    assert r.status_code == 413 and r.json()["detail"].startswith("body:")

    def chunks():  # no Content-Length: counted as it comes
        for _ in range(30):
            yield b"x" * (1024 * 1024)

    r = httpx.put(live.url + "api/map", content=chunks(), headers={"Content-Type": "application/json"},
                  timeout=30)  # fmt: skip
    assert r.status_code == 413
    assert len(live.sandbox.loop.map.obstacles) == n
    assert httpx.get(live.url + "api/state").status_code == 200


def test_a_busy_world_answers_503_and_applies_nothing(app) -> None:
    import threading

    sb, client = app
    sb.loop.call_timeout = 0.5
    release = threading.Event()
    blocker = threading.Thread(target=lambda: sb.loop.call(lambda: release.wait(10), timeout=20))
    blocker.start()
    try:
        time.sleep(0.2)  # the world thread is now inside the blocking command
        n = len(sb.loop.map.targets)
        r = client.post("/api/objects", json={"kind": "target", "x": 7.0, "y": 7.0})
        assert r.status_code == 503 and r.json()["detail"].startswith("world:"), r.text
        assert r.headers["retry-after"] == "1"
    finally:
        release.set()
        blocker.join()
    time.sleep(0.3)
    assert len(sb.loop.map.targets) == n  # the refused edit never ran, not even later
    assert len(json.loads(sb.store.current_map_path.read_text())["targets"]) == n
    # A command the world has taken is answered, however long it runs: never refused after the fact.
    assert sb.loop.call(lambda: (time.sleep(1.0), "done")[1], timeout=0.3) == "done"


# --- 6. NaN and Infinity are 4xx naming the field ------------------------------------------------


@pytest.mark.parametrize("method, path, body, field", [
    ("POST", "/api/playback", '{"action": "speed", "speed": NaN}', "speed"),
    ("POST", "/api/objects", '{"kind": "cylinder", "x": 5, "y": 5, "radius": NaN}', "radius"),
    ("POST", "/api/objects", '{"kind": "wall", "x": Infinity, "y": 5}', "x"),
    ("PATCH", "/api/objects/1", '{"height": -Infinity}', "height"),
    ("POST", "/api/runs", '{"minutes": NaN}', "minutes"),
    ("PUT", "/api/policy", '{"name": NaN}', "name"),
    ("PUT", "/api/map", "NaN", "body"),
    ("PUT", "/api/map", '{"format": "hexsandbox.map/1", "name": "n", "start": {"x": NaN, "y": 0, "yaw": 0},'
                        ' "targets": [], "obstacles": []}', "start.x"),
])  # fmt: skip
def test_nan_and_infinity_are_refused_naming_the_field(app, method, path, body, field) -> None:
    _, client = app
    r = client.request(method, path, content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    if isinstance(detail, str):
        assert detail.startswith(field + ":"), detail
    else:
        assert field in detail[0]["loc"], detail


# --- 7. inputs typed alike everywhere, the data dir kept clean -------------------------------------


def test_inputs_are_typed_strictly_and_alike_in_every_route(app) -> None:
    _, client = app
    for bad in ("1", True):
        r = client.post("/api/objects", json={"kind": "target", "x": bad, "y": 5.0})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "x", r.text
        m = _demo()
        m["targets"][0]["x"] = bad
        r = client.put("/api/map", json=m)
        assert r.status_code == 422 and r.json()["detail"].startswith("targets[0].x:"), r.text
        r = client.post("/api/playback", json={"action": "speed", "speed": bad})
        assert r.status_code == 422
    assert client.post("/api/objects", json={"kind": "target", "x": 4, "y": 5}).status_code == 201  # ints
    r = client.post("/api/playback", json={"action": "speed"})  # the speed's own route needs it
    assert r.status_code == 422 and "speed" in json.dumps(r.json()["detail"])
    r = client.put("/api/policy", json={"name": "p" * 5000})
    assert r.status_code == 422 and len(r.text) < 1000  # no echo of a huge input


def test_temp_files_are_cleaned_and_a_corrupt_map_is_kept(tmp_path: Path) -> None:
    from hexsandbox.app.store import DataStore

    (tmp_path / "maps").mkdir()
    (tmp_path / "runs" / "r1").mkdir(parents=True)
    left = [tmp_path / ".map-abc.json.tmp", tmp_path / "maps" / ".map-def.json.tmp",
            tmp_path / "runs" / "r1" / "run.json.tmp"]  # fmt: skip
    for p in left:
        p.write_text("{half a fi")
    (tmp_path / "maps" / "keep.json").write_text("{}")
    DataStore(tmp_path)
    assert not any(p.exists() for p in left) and (tmp_path / "maps" / "keep.json").exists()

    (tmp_path / "map.json").write_text('{"format": "hexsandbox.map/1", "name": "mine", "sta')  # cut short
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    try:
        kept = list(tmp_path.glob("map.json.bad-*"))
        assert len(kept) == 1 and kept[0].read_text().endswith('"sta')
        assert json.loads((tmp_path / "map.json").read_text())["name"] == "demo"
        assert any("kept as" in w for w in sb.warnings)
    finally:
        sb.loop.stop()


# --- 8. the OpenAPI describes every answer: schemathesis over a live server ------------------------


def test_schemathesis_over_the_openapi(tmp_path: Path) -> None:
    """Every operation, all checks (no 5xx, every status and body as documented, schema-valid data
    accepted, invalid data refused, Allow headers, SSE events), a few examples each; the settings that
    differ from the defaults are explained in tests/schemathesis.toml."""
    pytest.importorskip("schemathesis")
    trainer = "import signal, sys, time\nsignal.signal(signal.SIGINT, lambda *a: sys.exit(0))\ntime.sleep(30)"
    sb = Sandbox(tmp_path / "data", policy="greedy", leg_controller="exact", stop_grace_s=2.0,
                 train_command=lambda request, out: [sys.executable, "-c", trainer])  # fmt: skip
    servers = start_servers(sb, port=0)
    try:
        st = Path(sys.executable).with_name("schemathesis")
        cmd = [str(st), "--config-file", str(Path(__file__).with_name("schemathesis.toml")), "run",
               servers.url + "openapi.json", "--checks", "all", "--max-examples", "15", "--seed", "16",
               "--request-timeout", "20", "--report", "junit", "--report-dir", str(tmp_path)]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=tmp_path)
        summary = out.stdout[-3000:]
        assert out.returncode == 0, summary
        assert "passed" in summary and "failure" not in summary.split("SUMMARY")[-1], summary
    finally:
        servers.stop()


def test_an_answered_edit_is_in_the_next_state(app) -> None:
    """A 201 means applied, saved and visible: the state read right after it has the object."""
    _, client = app
    for k in range(5):
        obj = client.post("/api/objects", json={"kind": "target", "x": 3.0 + k, "y": -9.0}).json()
        assert obj["id"] in [o["id"] for o in client.get("/api/state").json()["objects"]]


def test_a_full_disk_is_507_and_the_world_goes_on(app, monkeypatch) -> None:
    """A save that fails is said (507, naming the data dir), and the world thread lives on."""
    sb, client = app

    def full(_map) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sb.loop, "on_edit", full)
    r = client.post("/api/objects", json={"kind": "target", "x": 8.0, "y": 8.0})
    assert r.status_code == 507 and r.json()["detail"].startswith("data dir:"), r.text
    monkeypatch.setattr("hexsandbox.app.sandbox.save_map", lambda m, path: full(m))
    r = client.put("/api/maps/full")  # a map saved by name
    assert r.status_code == 507 and r.json()["detail"].startswith("data dir:"), r.text
    monkeypatch.undo()
    assert client.post("/api/objects", json={"kind": "target", "x": 9.0, "y": 8.0}).status_code == 201
    assert _steps_in(sb, 1.6) >= 2
