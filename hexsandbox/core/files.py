"""Durable file writes: a crash, a kill or a full disk leaves the old file or the new one, never
part of one (the map files, the sandbox's records)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Make a rename or a new file in folder ``path`` durable (the entry lives in the folder)."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(
    path: str | os.PathLike[str], data: bytes, prefix: str | None = None, suffix: str = ".tmp"
) -> None:
    """Write ``data`` to ``path`` atomically: a temp file beside it (``PREFIX*SUFFIX``, by default
    ``.NAME-*.tmp``), fsync, ``os.replace``, fsync of the folder. A failed write removes its temp
    file and raises."""
    path = Path(path)
    prefix = f".{path.name}-" if prefix is None else prefix
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)
