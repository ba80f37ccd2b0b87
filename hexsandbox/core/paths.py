"""Where the project's shipped files live, found in this one place: the page (``static/``) and the
shipped policies (``policies/``: ``hlc.pt``, ``llc.pt`` and their ``.json``).

In a source checkout they sit at the repository's top level, beside ``hexsandbox/``; a wheel
(``pip install .``) carries them inside the package as ``hexsandbox/static`` and
``hexsandbox/policies`` (mapped there by pyproject.toml). The package's own copy wins when it has
one (an installed package), else the checkout's top-level folders are used (an editable install, or a
checkout on ``sys.path``). ``HEXSANDBOX_POLICIES`` overrides the policy folder. Users' files (maps,
training runs) never go here but to the sandbox's data dir (``hexsandbox serve --data-dir``,
default ``~/.hexsandbox``).
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1]  # the hexsandbox package, wherever it is imported from
# The source checkout holding the package (pyproject.toml beside hexsandbox/), or None when the
# package is installed (site-packages): for git (``provenance``) and developer commands (``ship``).
REPO_ROOT: Path | None = PACKAGE_DIR.parent if (PACKAGE_DIR.parent / "pyproject.toml").is_file() else None


def _shipped(name: str) -> Path:
    inside = PACKAGE_DIR / name  # an installed wheel's copy
    return inside if inside.is_dir() or REPO_ROOT is None else REPO_ROOT / name


POLICY_DIR = Path(os.environ.get("HEXSANDBOX_POLICIES") or _shipped("policies"))
STATIC_DIR = _shipped("static")
# Where ``hexsandbox ship`` writes by default: the policy folder (a checkout's policies/ or
# HEXSANDBOX_POLICIES), never the installed package's own copy (None then: ship asks for --out).
SHIP_DIR: Path | None = None if POLICY_DIR == PACKAGE_DIR / "policies" else POLICY_DIR
