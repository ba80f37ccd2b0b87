"""The world loop's threads are supervised: an exception in one iteration -- even in the world
thread's own error path -- is logged with its traceback, reported in the state the page shows, and
the thread goes on after a short back-off instead of dying (a dead world thread answers 503 for ever)."""

from __future__ import annotations

import logging
import time

from test_app_api import wait_for


def test_a_fault_in_the_world_error_path_is_reported_and_stepping_resumes(app, monkeypatch, caplog) -> None:
    sb, client = app
    env = sb.loop.env
    wait_for(lambda: client.get("/api/state").json()["step"] >= 1)
    real_step, real_reset = env.step, env.reset

    def reset_once(*args, **kwargs):
        monkeypatch.setattr(env, "reset", real_reset)
        raise RuntimeError("reset boom")

    def step_once(action):  # the step fails, and so does the reset its error path makes
        monkeypatch.setattr(env, "step", real_step)
        monkeypatch.setattr(env, "reset", reset_once)
        raise RuntimeError("step boom")

    with caplog.at_level(logging.ERROR, logger="hexsandbox.app.loop"):
        monkeypatch.setattr(env, "step", step_once)
        wait_for(lambda: "reset boom" in client.get("/api/state").json()["last_detail"])
        state = client.get("/api/state").json()
        assert state["last_event"] == "error" and state["last_detail"].startswith("world thread:")
        step = state["step"]
        wait_for(lambda: client.get("/api/state").json()["step"] >= step + 2)  # stepping resumed
    assert any(r.exc_info and "reset boom" in str(r.exc_info[1]) for r in caplog.records)
    assert client.post("/api/playback", json={"action": "play"}).status_code == 200  # not 503
    t0 = time.monotonic()
    sb.loop.stop()
    assert time.monotonic() - t0 < 2.0 and not any(t.is_alive() for t in sb.loop._threads)


def test_a_fault_in_the_frame_thread_is_reported_and_playback_goes_on(app, monkeypatch, caplog) -> None:
    sb, client = app
    loop = sb.loop
    wait_for(lambda: client.get("/api/state").json()["step"] >= 1)
    real_advance, failed = loop._advance, []

    def advance_failing_once(dt: float) -> None:
        if not failed:
            failed.append(dt)
            raise RuntimeError("frame boom")
        real_advance(dt)

    def broken_listener(snap) -> None:
        raise ValueError("listener boom")

    with caplog.at_level(logging.ERROR, logger="hexsandbox.app.loop"):
        loop.add_listener(broken_listener)  # a listener's error is its own: playback goes on
        monkeypatch.setattr(loop, "_advance", advance_failing_once)
        wait_for(lambda: "frame boom" in client.get("/api/state").json()["last_detail"])
        state = client.get("/api/state").json()
        assert state["last_event"] == "error" and state["last_detail"].startswith("frame thread:")
        frame, step = sb.snapshot().frame, state["step"]
        wait_for(lambda: client.get("/api/state").json()["step"] >= step + 2)  # the picture moves on
        assert sb.snapshot().frame > frame
    assert any(r.exc_info and "frame boom" in str(r.exc_info[1]) for r in caplog.records)
    assert client.post("/api/playback", json={"action": "pause"}).status_code == 200
