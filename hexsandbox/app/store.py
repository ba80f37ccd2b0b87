"""The sandbox's data directory: the live map, named maps and training runs, on disk.

Layout (default root ``~/.hexsandbox``, chosen with ``hexsandbox serve --data-dir``)::

    ROOT/map.json          the map being played; rewritten (atomically) after every accepted edit
    ROOT/maps/NAME.json    maps saved by name from the page or the API
    ROOT/runs/NAME/        one training run: run.json, metrics.jsonl, stdout.log, stderr.log, *.pt
    ROOT/serve.lock        held (``flock``) by the one server using the dir; it holds that server's pid

One server per data dir: a second one would reap the first one's trainer as a leftover and race its
saves, so :class:`DataStore` takes the lock before it touches anything and refuses a dir that another
process holds (:class:`DataDirBusy`); the lock goes with :meth:`DataStore.close` or the process.
Every record is written atomically (a temp file, fsync, ``os.replace``, fsync of the folder:
``hexsandbox.core.files.write_atomic``, which ``save_map`` uses too). At start the temp files of
writes that a kill cut short (``.map-*.json.tmp``, ``runs/NAME/.run.json-*.tmp``) are removed, and a
saved map that cannot be played is kept beside the fresh one as ``map.json.bad-TIME`` rather than
overwritten.

Every name that reaches a path comes from the browser or the API, so it is checked here, once:
letters, digits, ``_ - .``, at most 64 characters, no leading dot (so no ``..``, no ``/``, no
absolute paths, no leading ``-``) -- a name can never point outside the data dir.
"""

from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path

from hexsandbox.core.files import fsync_dir
from hexsandbox.core.maps import Map, load_map, save_map

DEFAULT_DATA_DIR = Path("~/.hexsandbox")
LOCK_FILE = "serve.lock"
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


class DataDirBusy(StoreError):
    """Another server (another process, or a store not closed yet) is using the data dir."""


def _lock(root: Path) -> int:
    """Open and ``flock`` ``root/serve.lock`` without waiting; the fd, or :class:`DataDirBusy`
    naming the holder's pid. The pid is written only once the lock is ours."""
    fd = os.open(root / LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
        os.close(fd)
        raise DataDirBusy(
            f"data dir {root} is in use by another hexsandbox serve (pid {holder}); stop that one "
            "first, or give this one another --data-dir"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


class DataStore:
    """Paths and atomic saves under one data dir (created on first use), locked for this store's life
    (:meth:`close` unlocks it)."""

    def __init__(self, root: str | os.PathLike[str] = DEFAULT_DATA_DIR) -> None:
        self._lock_fd: int | None = None
        self.root = Path(root).expanduser().resolve()
        self.maps_dir = self.root / "maps"
        self.runs_dir = self.root / "runs"
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock_fd = _lock(self.root)
        for d in (self.maps_dir, self.runs_dir):
            d.mkdir(exist_ok=True)
        self.removed_temp_files = self._clean_temp_files()

    def close(self) -> None:
        """Give the data dir up: another server may use it from now on. Idempotent."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the only fd of the open file drops the flock
            self._lock_fd = None

    def __del__(self) -> None:
        self.close()

    def _clean_temp_files(self) -> list[Path]:
        """Remove what an interrupted atomic write left behind (save_map's and write_atomic's temp files;
        ``run.json.tmp`` is the temp name of earlier versions)."""
        removed = []
        patterns = (".map-*.json.tmp", "maps/.map-*.json.tmp", "runs/*/.*.tmp", "runs/*/run.json.tmp")
        for pattern in patterns:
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
        fsync_dir(self.root)
        return kept

    @property
    def current_map_path(self) -> Path:
        return self.root / "map.json"

    def load_current(self) -> Map | None:
        """The map saved by the last session, or None when there is none yet."""
        path = self.current_map_path
        return load_map(path) if path.exists() else None

    def save_current(self, world_map: Map) -> None:
        save_map(world_map, self.current_map_path)  # atomic and fsynced, folder included

    def map_path(self, name: str) -> Path:
        return self.maps_dir / f"{check_name(name, 'map name')}.json"

    def list_maps(self) -> list[str]:
        return sorted(p.stem for p in self.maps_dir.glob("*.json"))

    def run_dir(self, name: str) -> Path:
        return self.runs_dir / check_name(name, "run name")
