"""Where a trained file came from: the command line and the git commit, for the metadata written
beside shipped weights (``policies/*.json``) and in training runs."""

from __future__ import annotations

import shlex
import subprocess
import sys

from hexsandbox.core.paths import REPO_ROOT


def command_line() -> str:
    """This process's command, as the user would type it (``hexsandbox ...``)."""
    return shlex.join(["hexsandbox", *sys.argv[1:]])


def git_commit() -> str | None:
    """The repository's HEAD commit, or None outside a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, cwd=REPO_ROOT
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None
