"""Where the project's shipped files live: ``policies/`` and ``static/`` at the repository root
(the package is installed editable, ``pip install -e .``). ``HEXSANDBOX_POLICIES`` overrides the
policy folder."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
POLICY_DIR = Path(os.environ.get("HEXSANDBOX_POLICIES", REPO_ROOT / "policies"))
STATIC_DIR = REPO_ROOT / "static"
