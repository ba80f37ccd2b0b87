"""Fixtures shared by the sandbox's test files (a file may define its own ``app`` where it needs
another sandbox)."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
import viser
from fastapi.testclient import TestClient
from test_app_api import make_sandbox

from hexsandbox.app.api import create_app
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.scene import SceneView
from hexsandbox.app.server import free_port


@pytest.fixture
def app(tmp_path: Path):
    """The API over a running sandbox (greedy, exact IK, the fake trainer): ``(sandbox, client)``."""
    sb = make_sandbox(tmp_path)
    with TestClient(create_app(sb)) as client:
        yield sb, client
    sb.stop()


@pytest.fixture
def view(tmp_path: Path):
    """The page's scene over a running sandbox (greedy, exact IK), on a viser server of its own:
    ``(SceneView, sandbox)``; both stopped after."""
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact")
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        yield SceneView(server, sb), sb
    finally:
        sb.stop()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
