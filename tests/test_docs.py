"""The documentation site builds with ``mkdocs build --strict``: every link, anchor, reference page and
``--help`` text resolves, with nothing fetched from the network. Needs the ``docs`` extra."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mkdocs")
pytest.importorskip("material")
pytest.importorskip("mkdocstrings_handlers.python")

ROOT = Path(__file__).resolve().parents[1]


def test_docs_build_strict(tmp_path: Path) -> None:
    site = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},  # material's notice of its end of life
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-4000:]  # --strict: any warning fails the build
    commands = (site / "commands" / "index.html").read_text()
    assert "usage: hexsandbox train" in commands  # the --help texts came from the parsers
    assert "/api/policies" in (site / "sandbox-api" / "index.html").read_text()  # the routes from the API
    assert "hexsandbox.core.robot" in (site / "reference" / "core" / "index.html").read_text()
