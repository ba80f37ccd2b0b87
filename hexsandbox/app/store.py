"""The sandbox's data directory: the live map, named maps and training runs, on disk.

Layout (default root ``~/.hexsandbox``, chosen with ``hexsandbox serve --data-dir``)::

    ROOT/map.json          the map being played; rewritten (atomically) after every accepted edit
    ROOT/maps/NAME.json    maps saved by name from the page or the API
    ROOT/runs/NAME/        one training run: run.json, metrics.jsonl, stdout.log, stderr.log, *.pt

Every name that reaches a path comes from the browser or the API, so it is checked here, once:
letters, digits, ``_ - .``, at most 64 characters, no leading dot (so no ``..``, no ``/``, no
absolute paths, no leading ``-``) -- a name can never point outside the data dir.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from hexsandbox.core.maps import Map, load_map, save_map

DEFAULT_DATA_DIR = Path("~/.hexsandbox")
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")


class StoreError(ValueError):
    """A name or path the data dir refuses; the message says which and why."""


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it is a safe file name in the data dir, else raise :class:`StoreError`."""
    if not isinstance(name, str) or not _NAME.fullmatch(name) or ".." in name:
        raise StoreError(
            f"{what} {name!r} is not allowed: use 1-64 letters, digits, '_', '-' or '.', "
            "not starting with '.' or '-', without '..'"
        )
    return name


class DataStore:
    """Paths and atomic saves under one data dir (created on first use)."""

    def __init__(self, root: str | os.PathLike[str] = DEFAULT_DATA_DIR) -> None:
        self.root = Path(root).expanduser().resolve()
        self.maps_dir = self.root / "maps"
        self.runs_dir = self.root / "runs"
        for d in (self.root, self.maps_dir, self.runs_dir):
            d.mkdir(parents=True, exist_ok=True)

    @property
    def current_map_path(self) -> Path:
        return self.root / "map.json"

    def load_current(self) -> Map | None:
        """The map saved by the last session, or None when there is none yet."""
        path = self.current_map_path
        return load_map(path) if path.exists() else None

    def save_current(self, world_map: Map) -> None:
        save_map(world_map, self.current_map_path)  # atomic: a crash never leaves half a map

    def map_path(self, name: str) -> Path:
        return self.maps_dir / f"{check_name(name, 'map name')}.json"

    def list_maps(self) -> list[str]:
        return sorted(p.stem for p in self.maps_dir.glob("*.json"))

    def run_dir(self, name: str) -> Path:
        return self.runs_dir / check_name(name, "run name")

