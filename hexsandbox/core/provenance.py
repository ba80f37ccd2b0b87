"""Where a trained file came from: the command line and the git commit, for the metadata written
beside shipped weights (``policies/*.json``) and in training runs."""

from __future__ import annotations

import shlex
import subprocess
import sys

from hexsandbox.core.paths import REPO_ROOT

UNKNOWN_COMMIT = "unknown"  # what git_commit() says outside a git checkout (an installed package)


def command_line() -> str:
    """This process's command, as the user would type it (``hexsandbox ...``)."""
    return shlex.join(["hexsandbox", *sys.argv[1:]])


def git_commit() -> str:
    """The source checkout's HEAD commit, or ``"unknown"`` when there is none: an installed package
    (never the commit of some other repository the environment happens to sit in), no git."""
    if REPO_ROOT is None or not (REPO_ROOT / ".git").exists():
        return UNKNOWN_COMMIT
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, cwd=REPO_ROOT
        )
    except (OSError, subprocess.SubprocessError):
        return UNKNOWN_COMMIT
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else UNKNOWN_COMMIT
