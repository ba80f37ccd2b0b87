"""``hexsandbox serve``: the browser sandbox in one process.

Three parts run side by side: the world loop (two threads, ``loop.py``), the viser scene (its own
HTTP + websocket server, on ``--port + 1`` or the next free port: viser takes the next one silently
when a port is busy, so the real port is read back with ``get_port()``), and the FastAPI app under
uvicorn on ``--port``.

Why the printed URL is FastAPI's: viser has no ASGI app to mount the API in, so the two need two
ports; the FastAPI root serves a page that frames the viser scene full-window (scene and every
control live in viser's panel, where its GUI handles keep them in sync with the server), and the same
origin serves ``/api`` and ``/docs``. One URL gives the page, the API and its documentation.

Data dir (``--data-dir``, default ``~/.hexsandbox``): the live map (saved after every accepted edit
and brought back at the next start), maps saved by name, and training runs. One server per data
dir: a second ``serve`` on a dir in use exits 2 with a message before it touches anything
(``store.py``'s lock).

Who may use it (``guard.py``): only the page's own origin and this server's host names, on both
ports. Binding beyond loopback needs ``--allow-remote``, prints a warning, and then every request
needs the token printed in the URL (``--token`` or ``$HEXSANDBOX_TOKEN`` to choose it).

Ctrl-C stops it cleanly: uvicorn shuts down, then the training run (if any) is stopped, the world
loop's threads are joined and the viser server is stopped.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import signal
import socket
import sys
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path

import uvicorn
import viser

from hexsandbox.app.api import create_app
from hexsandbox.app.guard import Access, guarded_viser, is_loopback
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.scene import SceneView
from hexsandbox.app.store import DEFAULT_DATA_DIR
from hexsandbox.controllers.leg import LEG_CONTROLLERS

# A page may close between the moment the world loop lists the connected pages and the moment it
# sends one of them a view or a notification (the camera follows every page each frame; news goes
# to every page). viser then drops the message, as it should, but warns once per closed page on the
# server's console, where a user reads it as a fault. That one warning is benign and is silenced;
# every other warning still shows.
warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection", category=UserWarning)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host beyond loopback (anyone who can reach it and has the token drives the robot)",
    )
    parser.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another host name the page may be opened under (repeatable; loopback names always work)",
    )
    parser.add_argument(
        "--token",
        default=os.environ.get("HEXSANDBOX_TOKEN"),
        help="the access token beyond loopback (default: $HEXSANDBOX_TOKEN, else a random one); "
        "on loopback, given: required as well",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=8080,
        help="port of the page and the API (the 3-D scene takes the next free port above it); default 8080",
    )
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        help="map file to start with (default: the data dir's saved map, else the shipped demo map)",
    )
    parser.add_argument(
        "--policy",
        default="shipped",
        help="policy to start with: shipped (default; greedy "
        "while policies/hlc.pt does not exist), greedy, a planner (planner, planner-step, "
        "planner-local, planner-step-local), or run:NAME",
    )
    parser.add_argument(
        "--data-dir",
        type=Path,
        default=DEFAULT_DATA_DIR,
        help=f"where maps and training runs are kept (default {DEFAULT_DATA_DIR})",
    )
    parser.add_argument(
        "--leg-controller",
        default="learned",
        choices=LEG_CONTROLLERS,
        help="leg controller: the learned LLC (default) or the exact IK",
    )


@dataclass
class Servers:
    """A running sandbox: the core, the scene, the web servers. :meth:`stop` ends them all."""

    sandbox: Sandbox
    viser: viser.ViserServer
    scene: SceneView
    uvicorn: uvicorn.Server
    thread: threading.Thread  # uvicorn's, when started with ``start_servers(..., background=True)``
    url: str  # the page, with ``?token=`` when a token is required
    access: Access

    def stop(self) -> None:
        self.uvicorn.should_exit = True
        if self.thread is not threading.current_thread():
            self.thread.join(10.0)
        self.sandbox.stop()
        with contextlib.redirect_stdout(io.StringIO()):  # viser says "Server stopped" on stdout
            self.viser.stop()


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def start_servers(
    sandbox: Sandbox, host: str = "127.0.0.1", port: int = 8080, access: Access | None = None
) -> Servers:
    """Start the loop, the scene and the API (uvicorn in a thread); returns once the API answers.
    ``access`` defaults to :meth:`Access.for_bind` of ``host`` (a token is drawn beyond loopback)."""
    if access is None:
        access = Access.for_bind(host)
    if port == 0:
        port = free_port(host)
    access.ports.add(port)
    # viser's banner shows its own URL: one URL is ours
    with contextlib.redirect_stdout(io.StringIO()), guarded_viser(access):
        vs = viser.ViserServer(host=host, port=port + 1, verbose=False)
    access.ports.add(vs.get_port())
    scene = SceneView(vs, sandbox)
    sandbox.start()
    app = create_app(sandbox, viser_port=vs.get_port(), access=access)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    server.install_signal_handlers = lambda: None  # type: ignore[method-assign]  # Ctrl-C is ours
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    while not server.started:
        if not thread.is_alive():
            sandbox.stop()
            vs.stop()
            raise OSError(f"the API could not listen on {host}:{port} (in use?)")
        thread.join(0.05)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    shown = f"[{shown}]" if ":" in shown else shown
    query = f"?token={access.token}" if access.token else ""
    return Servers(sandbox, vs, scene, server, thread, f"http://{shown}:{port}/{query}", access)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    if not is_loopback(args.host) and not args.allow_remote:
        print(
            f"hexsandbox serve: --host {args.host} would let other machines drive the sandbox; "
            "add --allow-remote to mean it (a token is then required)",
            file=sys.stderr,
        )
        return 2
    access = Access.for_bind(args.host, tuple(args.allow_host), args.token or None)
    try:
        sandbox = Sandbox(
            args.data_dir, map_source=args.map, policy=args.policy, leg_controller=args.leg_controller
        )
    except (ValueError, OSError) as e:
        print(f"hexsandbox serve: {e}", file=sys.stderr)
        return 2
    for warning in sandbox.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    try:
        servers = start_servers(sandbox, args.host, args.port, access)
    except OSError as e:
        print(f"hexsandbox serve: {e}", file=sys.stderr)
        return 2
    if access.remote:
        print(
            f"warning: listening on {args.host} beyond this machine: anyone who can reach port {args.port} "
            "and knows the token can drive the robot and start training runs; traffic is not encrypted",
            file=sys.stderr,
        )
    print(
        f"hexsandbox: open {servers.url}  (API docs: {servers.url.split('?')[0]}docs; "
        f"data: {sandbox.store.root}; "
        "Ctrl-C to stop)",
        flush=True,
    )
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops it as cleanly as Ctrl-C
    try:
        while servers.thread.is_alive():
            servers.thread.join(0.5)
    except KeyboardInterrupt:
        print("\nhexsandbox: stopping...", flush=True)
    finally:
        servers.stop()
    return 0
