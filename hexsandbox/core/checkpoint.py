"""Saving and strictly loading the project's network checkpoints (LLC, HLC).

A checkpoint is one ``torch.save``'d dict that ``torch.load(weights_only=True)`` can read::

    {"format": "hexsandbox.<kind>", "version": 1,
     "state_dict": {name: tensor, ...}, "meta": {plain str/int/float/bool/list/dict values}}

Loading never unpickles arbitrary objects, and every way a file can be wrong (missing, truncated,
not a checkpoint, the wrong kind or version, a missing or extra tensor, a wrong shape, a NaN)
raises :class:`CheckpointError` with a message that names the file and the problem.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and what is wrong."""


def save_checkpoint(
    path: str | Path,
    kind: str,
    state_dict: Mapping[str, torch.Tensor],
    meta: Mapping[str, Any],
    version: int = 1,
) -> Path:
    """Write a checkpoint of ``kind`` (e.g. ``"llc"``) atomically (temporary file, then rename),
    so that a reader never sees half a file. Tensors are stored detached, contiguous, on the CPU;
    ``meta`` must be JSON-like and is stored as plain JSON types (``weights_only`` loading refuses
    other objects, e.g. ``torch.__version__``'s ``TorchVersion``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": f"hexsandbox.{kind}",
        "version": int(version),
        "state_dict": {k: v.detach().cpu().contiguous().clone() for k, v in state_dict.items()},
        "meta": json.loads(json.dumps(dict(meta))),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, kind: str, version: int = 1) -> dict[str, Any]:
    """Read a checkpoint of ``kind`` with ``torch.load(weights_only=True)`` and check its envelope:
    the format tag, the version, a ``state_dict`` of finite tensors and a ``meta`` dict.

    Returns the dict (keys ``format``, ``version``, ``state_dict``, ``meta``). Check the tensor
    names and shapes of your network with :func:`require_shapes`.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch.load raises many types (EOF, zip, unpickling); all mean the same
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: expected a dict checkpoint, got {type(obj).__name__}")
    missing = {"format", "version", "state_dict", "meta"} - set(obj)
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks the keys {sorted(missing)}")
    if obj["format"] != f"hexsandbox.{kind}":
        raise CheckpointError(f"{path}: format is {obj['format']!r}, expected 'hexsandbox.{kind}'")
    if obj["version"] != version:
        raise CheckpointError(f"{path}: version is {obj['version']!r}, this code reads version {version}")
    if not isinstance(obj["meta"], dict):
        raise CheckpointError(f"{path}: 'meta' must be a dict, got {type(obj['meta']).__name__}")
    state = obj["state_dict"]
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: 'state_dict' must be a dict, got {type(state).__name__}")
    for name, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"{path}: state_dict[{name!r}] is a {type(value).__name__}, not a tensor")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(f"{path}: state_dict[{name!r}] holds NaN or infinite values")
    return obj


def require_shapes(
    path: str | Path, state_dict: Mapping[str, torch.Tensor], shapes: Mapping[str, tuple]
) -> None:
    """Check that ``state_dict`` holds exactly the tensors named in ``shapes``, each of that shape;
    raise :class:`CheckpointError` naming the file and the first tensor that differs."""
    missing = sorted(set(shapes) - set(state_dict))
    extra = sorted(set(state_dict) - set(shapes))
    if missing or extra:
        raise CheckpointError(f"{path}: tensors missing {missing}, unexpected {extra}")
    for name, shape in shapes.items():
        got = tuple(state_dict[name].shape)
        if got != tuple(shape):
            raise CheckpointError(f"{path}: tensor {name!r} has shape {got}, expected {tuple(shape)}")
