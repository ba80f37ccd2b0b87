"""The README and the documentation as a newcomer reads them: the README's Python runs as written,
its first lines hold both fresh-machine commands, and every ``METHOD /api/...`` that the README or a
documentation page names is a route of the sandbox's OpenAPI."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hexsandbox.app.api import create_app
from hexsandbox.app.sandbox import Sandbox

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
ROUTE = re.compile(r"\b(GET|PUT|POST|PATCH|DELETE)((?:/(?:GET|PUT|POST|PATCH|DELETE))*) `?(/api/[\w{}/-]*)")


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_readme_is_short_and_starts_with_the_two_commands() -> None:
    text = README.read_text()
    assert len(text.encode()) <= 15_000
    head = "\n".join(text.splitlines()[:15])
    assert "hexsandbox serve" in head and "python -m pytest" in head


def test_the_readme_python_runs_as_written(capsys: pytest.CaptureFixture[str]) -> None:
    blocks = _python_blocks(README.read_text())
    assert blocks
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {"__name__": "readme"})


SKIP = re.compile(r"<!-- not run by the tests: (.+?) -->\s*$")


def test_the_docs_python_runs_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every Python block of a documentation page runs, the blocks of a page in turn in one
    namespace (as a reader pastes them), in a scratch directory; a block the page marks with
    ``<!-- not run by the tests: why -->`` on the line before is left out, and says why."""
    monkeypatch.chdir(tmp_path)
    ran = 0
    for page in sorted((REPO / "docs").rglob("*.md")):
        text = page.read_text()
        namespace: dict = {"__name__": "docs"}
        for match in re.finditer(r"```python\n(.*?)```", text, flags=re.S):
            before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1]
            if SKIP.search(before):
                continue
            exec(compile(match.group(1), str(page.relative_to(REPO)), "exec"), namespace)
            ran += 1
    assert ran >= 4


def test_every_route_the_docs_name_exists(tmp_path: Path) -> None:
    pages = [README, *sorted((REPO / "docs").rglob("*.md"))]
    named = set()
    for page in pages:
        for first, more, path in ROUTE.findall(page.read_text()):
            for method in [first, *filter(None, more.split("/"))]:
                named.add((method, path.rstrip("/")))
    assert named, "no route named in the docs"
    schema = create_app(Sandbox(tmp_path, policy="greedy", leg_controller="exact")).openapi()
    routes = {(method.upper(), path) for path, item in schema["paths"].items() for method in item}
    assert sorted(named - routes) == []
