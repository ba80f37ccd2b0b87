"""Fixtures shared by the sandbox's test files (a file may define its own ``app`` where it needs
another sandbox)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from test_app_api import make_sandbox

from hexsandbox.app.api import create_app


@pytest.fixture
def app(tmp_path: Path):
    """The API over a running sandbox (greedy, exact IK, the fake trainer): ``(sandbox, client)``."""
    sb = make_sandbox(tmp_path)
    with TestClient(create_app(sb)) as client:
        yield sb, client
    sb.stop()
