"""mkdocs hooks: pages quote the program itself, so the docs cannot drift from it.

- ``<!-- hexsandbox-help -->``, ``<!-- hexsandbox-help: train -->``, ``<!-- hexsandbox-help: bench env -->``:
  the ``--help`` text of ``hexsandbox``, of a subcommand or of a benchmark target, formatted in-process
  from the same argparse parsers the command line uses (``hexsandbox.cli.build_parser``).
- ``<!-- hexsandbox-api-routes -->``: the sandbox's HTTP routes, a table read from the OpenAPI schema
  of ``hexsandbox.app.api.create_app`` over a throwaway sandbox.

The docstrings' Sphinx roles (``:class:`X` ``) are dropped from the rendered reference, which shows
the name as code.
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from functools import cache

HELP = re.compile(r"<!-- hexsandbox-help(?::\s*([\w-]+(?:\s+[\w-]+)?))?\s*-->")
ROUTES = "<!-- hexsandbox-api-routes -->"
ROLE = re.compile(r":(?:class|func|meth|data|attr|mod|exc|obj):(?=<code>)")
WIDTH = "100"  # argparse wraps at $COLUMNS: fixed, so that the page does not depend on the terminal


@cache
def help_text(command: str | None) -> str:
    """``hexsandbox [COMMAND [TARGET]] --help``'s text."""
    from hexsandbox.bench import target_parser
    from hexsandbox.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        words = (command or "").split()
        if not words:
            return build_parser().format_help()
        if words[0] == "bench" and len(words) == 2:
            return target_parser(words[1]).format_help()
        parser = build_parser(words[0])
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        return sub.choices[words[0]].format_help()
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


@cache
def routes_table() -> str:
    """A Markdown table of the API's routes: method, path, summary."""
    from hexsandbox.app.api import create_app
    from hexsandbox.app.sandbox import Sandbox

    with tempfile.TemporaryDirectory() as data_dir:
        sandbox = Sandbox(data_dir, policy="greedy", leg_controller="exact")
        try:
            schema = create_app(sandbox).openapi()
        finally:
            sandbox.stop()
    rows = ["| method | path | what it does |", "| --- | --- | --- |"]
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            summary = op.get("summary", "").replace("|", "\\|")
            rows.append(f"| `{method.upper()}` | `{path}` | {summary} |")
    return "\n".join(rows)


def on_page_markdown(markdown: str, **kwargs: object) -> str:
    markdown = HELP.sub(lambda m: f"```text\n{help_text(m.group(1)).rstrip()}\n```", markdown)
    if ROUTES in markdown:
        markdown = markdown.replace(ROUTES, routes_table())
    return markdown


def on_page_content(html: str, **kwargs: object) -> str:
    return ROLE.sub("", html)
