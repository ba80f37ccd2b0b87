"""The sandbox's data directory: the live map, named maps and training runs, on disk.

Layout (default root ``~/.hexsandbox``, chosen with ``hexsandbox serve --data-dir``)::

    ROOT/map.json          the map being played; rewritten (atomically) after every accepted edit
    ROOT/maps/NAME.json    maps saved by name from the page or the API
    ROOT/runs/NAME/        one training run: run.json, metrics.jsonl, stdout.log, stderr.log, *.pt

At start the temp files of writes that a kill cut short (``.map-*.json.tmp``, ``run.json.tmp``) are
removed (one server per data dir), and a saved map that cannot be played is kept beside the fresh
one as ``map.json.bad-TIME`` rather than overwritten.

Every name that reaches a path comes from the browser or the API, so it is checked here, once:
letters, digits, ``_ - .``, at most 64 characters, no leading dot (so no ``..``, no ``/``, no
absolute paths, no leading ``-``) -- a name can never point outside the data dir.
"""

from __future__ import annotations

import os
import re
import time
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
        self.removed_temp_files = self._clean_temp_files()

    def _clean_temp_files(self) -> list[Path]:
        """Remove what an interrupted atomic write left behind (save_map's and run.json's temp files)."""
        removed = []
        for pattern in (".map-*.json.tmp", "maps/.map-*.json.tmp", "runs/*/run.json.tmp"):
            for path in self.root.glob(pattern):
                try:
                    path.unlink()
                    removed.append(path)
                except OSError:
                    pass
        return removed

    def keep_bad_current(self) -> Path | None:
        """Move a saved map that cannot be played aside (``map.json.bad-TIME``); its new path."""
        path = self.current_map_path
        if not path.exists():
            return None
        kept = path.with_name(f"map.json.bad-{time.strftime('%Y%m%d-%H%M%S')}")
        k = 1
        while kept.exists():
            k += 1
            kept = path.with_name(f"map.json.bad-{time.strftime('%Y%m%d-%H%M%S')}-{k}")
        os.replace(path, kept)
        return kept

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

