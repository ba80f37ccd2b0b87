"""``hexsandbox bench serve``: does the sandbox keep its picture smooth while it plays?

The whole app runs in this process (world loop, viser scene, API on free ports) with the default
policy and leg controller (``shipped`` / ``learned``, or their fallbacks), and websocket clients
speaking viser's protocol (subprotocol ``viser-v<version>``, a camera message first, as the browser
does) connect to the scene. Three phases of ``--seconds`` each:

1. one client, playing;
2. five clients, playing;
3. one client, playing, while a training run (``hexsandbox train --config fast``) shares the CPU.

Per phase: scene updates pushed per second (frames the scene drew), websocket messages each client
received per second, and the HLC step latency (policy + env step, mean and 95th percentile). Bars
(issue 5): >= 30 updates/s while playing, >= 20 with a training run, and five clients within 10 % of
one client.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import tempfile
import threading
import time
from typing import Any

import msgspec
import viser
import websockets
from viser import _messages

from hexsandbox.app.runs import RunRequest
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.server import Servers, start_servers

BAR_PLAYING = 30.0  # scene updates/s while playing
BAR_TRAINING = 20.0  # scene updates/s with a training run going
BAR_CLIENTS = 0.10  # five clients may cost at most this fraction of the one-client rate
WARMUP_S = 2.0  # settling time before each phase's window [s]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each phase [s] (default 10)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--no-training", action="store_true", help="skip the phase with a training run")


class Clients:
    """N viser websocket clients on their own event loop thread, counting what they receive."""

    def __init__(self, port: int, n: int) -> None:
        self.port, self.n = port, n
        self.counts = [0] * n
        self._stop = threading.Event()
        self.connected = 0
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 30.0
        while self.connected < n:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError(f"only {self.connected} of {n} websocket clients connected")
            time.sleep(0.05)

    async def _client(self, i: int) -> None:
        proto = websockets.Subprotocol(f"viser-v{viser.__version__}")
        async with websockets.connect(
            f"ws://127.0.0.1:{self.port}", subprotocols=[proto], max_size=None
        ) as ws:
            camera = _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(-3.0, -3.0, 3.0),
                fov=1.0,
                near=0.01,
                far=100.0,
                image_height=720,
                image_width=1280,
                look_at=(0.0, 0.0, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
            await ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
            self.connected += 1  # one event loop thread: no lock needed
            while not self._stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                    self.counts[i] += 1
                except TimeoutError:
                    continue

    async def _main(self) -> None:
        await asyncio.gather(*(self._client(i) for i in range(self.n)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def measure(servers: Servers, n_clients: int, seconds: float) -> dict[str, Any]:
    clients = Clients(servers.viser.get_port(), n_clients)
    try:
        time.sleep(WARMUP_S)
        scene, loop = servers.scene, servers.sandbox.loop
        f0, c0 = scene.frames_pushed, list(clients.counts)
        loop.reset_stats()
        t0 = time.monotonic()
        time.sleep(seconds)
        dt = time.monotonic() - t0
        frames, msgs = scene.frames_pushed - f0, [c - c0[i] for i, c in enumerate(clients.counts)]
        stats = loop.latency_stats()
    finally:
        clients.close()
    return {
        "clients": n_clients,
        "scene_updates_per_s": frames / dt,
        "client_messages_per_s": sum(msgs) / len(msgs) / dt,
        "step_latency_mean_ms": stats["step_mean_ms"],
        "step_latency_p95_ms": stats["step_p95_ms"],
        "steps": stats["steps"],
    }


def run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="hexsandbox-bench-") as data_dir:
        sandbox = Sandbox(data_dir)
        with contextlib.redirect_stdout(io.StringIO()):
            servers = start_servers(sandbox, port=0)
        results: dict[str, Any] = {"warnings": sandbox.warnings, "policy": sandbox.snapshot().policy}
        try:
            results["playing"] = measure(servers, 1, args.seconds)
            results["playing_5_clients"] = measure(servers, 5, args.seconds)
            if not args.no_training:
                budget = max(1.0, (args.seconds + WARMUP_S) / 60 + 1)
                info = sandbox.start_run(RunRequest("fast", "paper", budget), "bench")
                try:
                    time.sleep(3.0)  # the trainer's imports and start-up, before it loads the CPU
                    results["training"] = measure(servers, 1, args.seconds)
                finally:
                    sandbox.runs.stop(info.name)
                    results["training"]["run_status"] = sandbox.runs.wait(info.name, 60.0).status
        finally:
            servers.stop()
    one, five = results["playing"]["scene_updates_per_s"], results["playing_5_clients"]["scene_updates_per_s"]
    bars = {
        "playing >= 30/s": one >= BAR_PLAYING,
        "5 clients within 10 %": five >= (1 - BAR_CLIENTS) * one,
    }
    if "training" in results:
        bars["training >= 20/s"] = results["training"]["scene_updates_per_s"] >= BAR_TRAINING
    results["bars"] = bars
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(f"policy {results['policy']}; " + "; ".join(results["warnings"]))
        print(f"{'phase':<20}{'updates/s':>10}{'msgs/s/client':>15}{'step ms':>9}{'p95 ms':>8}{'steps':>7}")
        for phase in ("playing", "playing_5_clients", "training"):
            if phase in results:
                r = results[phase]
                print(
                    f"{phase:<20}{r['scene_updates_per_s']:>10.1f}{r['client_messages_per_s']:>15.1f}"
                    f"{r['step_latency_mean_ms']:>9.1f}{r['step_latency_p95_ms']:>8.1f}{r['steps']:>7}"
                )
        print("bars: " + ", ".join(f"{k}: {'ok' if v else 'MISSED'}" for k, v in bars.items()))
    return 0 if all(bars.values()) else 1
