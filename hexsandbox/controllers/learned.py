"""A trained HLC as a ``Policy``: the policy checkpoint format and its strict loader.

A policy checkpoint (``best.pt``, ``final.pt``, the shipped ``policies/hlc.pt``) is a
``hexsandbox.core.checkpoint`` file of kind ``hlc``, version 1 (format tag ``hexsandbox.hlc/1``):

- ``state_dict``: the actor's tensors, the fixed observation scaling included
  (``obs_offset``, ``obs_scale``, ``(1759,)``: the network sees ``(obs - offset) * scale``; and, in
  policies trained with ``low_gain``, the scalar ``low_gain``: ``hexsandbox.controllers.networks.scaled``);
- ``meta``: ``hidden`` (layer widths), ``obs_size`` 1759, ``act_size`` 6, ``obs_slices``
  (``{name: [start, stop]}``, the layout it was trained on), ``config`` (learner preset name),
  ``reward`` ("paper" | "deeploco"), ``run`` (plain values: seed, episodes, env_steps,
  mean_return, leg_controller, ...) and, in policies trained with a safety layer, ``safety``:
  ``{"foothold_correction": {"margin": m, "tall_margin": m, "spacing": m}}``
  (``hexsandbox.controllers.safety.FootholdCorrectionConfig``), by name;
- ``meta["arch"]``, in policies of the candidate-cell actor only: ``{"name": "cells",
  "margin_cells": n, "tall_cells": n, "spacing": m, "leg_check": bool}`` (without ``leg_check``:
  False) (``hexsandbox.controllers.networks.CellActor``, ``hidden`` its
  head's widths); in policies of the stance network, ``{"name": "stance", "shield": {...}}``
  (``hexsandbox.controllers.stance_net.StanceActor``, its shield's margins
  ``hexsandbox.controllers.shield.ShieldConfig``, by name); without it the policy is the fully
  connected ``Actor``.

Files written before the named settings carry the correction's margins as a ``(3,)`` tensor
``correction`` in the state dict, in the order (margin, tall margin, spacing); :func:`_legacy_correction`
reads them, in this one place.

Loading refuses, naming the reason, any file that is not such a checkpoint, was trained on another
observation layout, or whose tensors do not fit the network its meta describes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hexsandbox.controllers.networks import Actor, CellActor
from hexsandbox.controllers.safety import FootholdCorrectionConfig
from hexsandbox.controllers.shield import ShieldConfig
from hexsandbox.controllers.stance_net import StanceActor
from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint, require_shapes, save_checkpoint
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE, OBS_SLICES
from hexsandbox.core.threads import one_thread

POLICY_KIND = "hlc"
POLICY_VERSION = 1
POLICY_FORMAT = f"hexsandbox.{POLICY_KIND}/{POLICY_VERSION}"
POLICY_META = ("hidden", "obs_size", "act_size", "obs_slices", "config", "reward", "run")


def obs_slices_table() -> dict[str, list[int]]:
    """``OBS_SLICES`` as plain lists, for storing in checkpoints."""
    return {name: [sl.start, sl.stop] for name, sl in OBS_SLICES.items()}


def save_policy(
    path: str | os.PathLike,
    actor: Actor | CellActor | StanceActor,
    hidden: tuple[int, ...],
    config: str,
    reward: str,
    run: dict[str, Any],
    correction: FootholdCorrectionConfig | None = None,
) -> Path:
    """Write ``actor`` as a policy checkpoint (atomically); ``run`` holds plain metadata values,
    ``correction`` the foothold correction the policy was trained with (if any)."""
    meta = {
        "hidden": list(hidden),
        "obs_size": OBS_SIZE,
        "act_size": ACT_SIZE,
        "obs_slices": obs_slices_table(),
        "config": config,
        "reward": reward,
        "run": dict(run),
    }
    if correction is not None:
        meta["safety"] = {"foothold_correction": correction.to_dict()}
    if isinstance(actor, StanceActor):
        meta["arch"] = {"name": "stance", "shield": actor.shield.config.to_dict()}
    elif isinstance(actor, CellActor):
        c = actor.cells
        meta["arch"] = {"name": "cells", "margin_cells": c.margin_cells, "tall_cells": c.tall_cells,
                        "spacing": c.spacing, "leg_check": c.leg_check}  # fmt: skip
    return save_checkpoint(path, POLICY_KIND, actor.state_dict(), meta, version=POLICY_VERSION)


def _check_meta(meta: dict[str, Any], source: str) -> None:
    missing = [k for k in POLICY_META if k not in meta]
    if missing:
        raise CheckpointError(f"{source}: HLC policy meta lacks {missing}")
    if (meta["obs_size"], meta["act_size"]) != (OBS_SIZE, ACT_SIZE):
        raise CheckpointError(
            f"{source}: obs/act sizes {meta['obs_size']}/{meta['act_size']}, "
            f"this build uses {OBS_SIZE}/{ACT_SIZE}"
        )
    if meta["obs_slices"] != obs_slices_table():
        raise CheckpointError(
            f"{source}: trained on observation layout {meta['obs_slices']}, "
            f"this build uses {obs_slices_table()}"
        )
    hidden = meta["hidden"]
    if not (isinstance(hidden, list) and hidden and all(isinstance(h, int) and h > 0 for h in hidden)):
        raise CheckpointError(f"{source}: meta 'hidden' must be a list of positive ints, got {hidden!r}")
    for key in ("config", "reward"):
        if not isinstance(meta[key], str):
            raise CheckpointError(f"{source}: meta {key!r} must be a string, got {meta[key]!r}")
    if not isinstance(meta["run"], dict):
        raise CheckpointError(f"{source}: meta 'run' must be a dict")


def _safety(meta: dict[str, Any], source: str) -> FootholdCorrectionConfig | None:
    """The safety layer named in ``meta`` (see the module docstring), or None."""
    safety = meta.get("safety")
    if safety is None:
        return None
    if not isinstance(safety, dict) or set(safety) - {"foothold_correction"}:
        raise CheckpointError(
            f"{source}: meta 'safety' must be {{'foothold_correction': ...}}, got {safety!r}"
        )
    try:
        return FootholdCorrectionConfig.from_dict(safety["foothold_correction"])
    except (KeyError, ValueError) as err:
        raise CheckpointError(f"{source}: meta 'safety': {err}") from err


def _arch(meta: dict[str, Any], source: str) -> dict[str, Any] | None:
    """The candidate-cell actor's settings named in ``meta["arch"]``, or None (the fully connected actor)."""
    arch = meta.get("arch")
    if arch is None:
        return None
    if isinstance(arch, dict) and arch.get("name") == "stance":
        if set(arch) != {"name", "shield"}:
            raise CheckpointError(
                f"{source}: meta 'arch' of a stance network must be {{'name', 'shield'}}, got {arch!r}"
            )
        try:
            ShieldConfig.from_dict(arch["shield"])
        except ValueError as err:
            raise CheckpointError(f"{source}: meta 'arch': {err}") from err
        return arch
    keys = {"name", "margin_cells", "tall_cells", "spacing"}  # and, optionally, "leg_check"
    if not isinstance(arch, dict) or set(arch) - {"leg_check"} != keys or arch["name"] != "cells":
        raise CheckpointError(
            f"{source}: meta 'arch' must be {{'name': 'cells', ...}} with {sorted(keys)}, got {arch!r}"
        )
    ok = all(isinstance(arch[k], int) and arch[k] >= 0 for k in ("margin_cells", "tall_cells"))
    ok = ok and isinstance(arch.get("leg_check", False), bool)
    if not ok or not isinstance(arch["spacing"], (int, float)) or arch["spacing"] < 0:
        raise CheckpointError(f"{source}: meta 'arch' has bad margins: {arch!r}")
    return arch


def _legacy_correction(state: dict[str, torch.Tensor], source: str) -> FootholdCorrectionConfig | None:
    """The margins of a file from before the named settings: a ``correction`` tensor holding
    (margin, tall margin, spacing) [m], taken out of ``state``."""
    if "correction" not in state:
        return None
    # stored as float32: rounded to the micrometre, the margins come back as they were set
    values = tuple(round(float(v), 6) for v in state.pop("correction").reshape(-1))
    if len(values) != 3:
        raise CheckpointError(
            f"{source}: 'correction' must hold (margin, tall margin, spacing) [m], got {values}"
        )
    try:
        return FootholdCorrectionConfig(margin=values[0], tall_margin=values[1], spacing=values[2])
    except ValueError as err:
        raise CheckpointError(f"{source}: 'correction' {values}: {err}") from err


class LearnedPolicy:
    """A trained HLC actor, the network alone; ``act`` is deterministic (no exploration or training
    noise) and ignores the world state (it sees only the observation, as on the robot).
    ``correction``: the foothold correction it was trained with, if any; ``load_policy`` wraps the
    policy in it (``hexsandbox.controllers.safety.SafePolicy``)."""

    def __init__(
        self, actor: Actor | CellActor | StanceActor, name: str, config: str, reward: str,
        run: dict[str, Any],
        correction: FootholdCorrectionConfig | None = None,
    ) -> None:  # fmt: skip
        self.actor = actor.eval()
        self.name = name
        self.config = config
        self.reward = reward
        self.run = run
        self.correction = correction

    @classmethod
    def load(cls, path: str | os.PathLike) -> LearnedPolicy:
        """Read and validate a policy checkpoint; ``CheckpointError`` names what is wrong."""
        source = str(path)
        ckpt = load_checkpoint(path, POLICY_KIND, version=POLICY_VERSION)
        meta = ckpt["meta"]
        _check_meta(meta, source)
        state = dict(ckpt["state_dict"])
        arch = _arch(meta, source)
        at = "legs." if arch is not None and arch["name"] == "stance" else ""  # the per-leg scorer's
        for key in ("obs_offset", "obs_scale"):
            if at + key not in state:
                raise CheckpointError(f"{source}: state_dict lacks the observation scaling {at + key!r}")
        correction = _safety(meta, source)
        legacy = _legacy_correction(state, source)
        if legacy is not None and correction is not None:
            raise CheckpointError(f"{source}: both meta 'safety' and a legacy 'correction' tensor")
        scaling = state[at + "obs_offset"].numpy(), state[at + "obs_scale"].numpy()
        low_gain = float(state[at + "low_gain"]) if at + "low_gain" in state else 0.0
        if arch is None:
            gain = state["action_gain"].numpy() if "action_gain" in state else None  # the output's range
            try:
                actor = Actor(OBS_SIZE, ACT_SIZE, tuple(meta["hidden"]), *scaling, low_gain=low_gain,
                              action_gain=gain)  # fmt: skip
            except ValueError as err:
                raise CheckpointError(f"{source}: {err}") from err
        elif arch["name"] == "stance":
            shield = ShieldConfig.from_dict(arch["shield"])
            actor = StanceActor(tuple(meta["hidden"]), *scaling, low_gain, shield)
        else:
            try:
                actor = CellActor(tuple(meta["hidden"]), *scaling, low_gain=low_gain,
                                  margin_cells=arch["margin_cells"], tall_cells=arch["tall_cells"],
                                  spacing=float(arch["spacing"]),
                                  leg_check=arch.get("leg_check", False))  # fmt: skip
            except ValueError as err:
                raise CheckpointError(f"{source}: meta 'arch': {err}") from err
        require_shapes(path, state, {k: tuple(v.shape) for k, v in actor.state_dict().items()})
        actor.load_state_dict(state)
        return cls(
            actor,
            f"{meta['config']}/{meta['reward']} ({Path(path).name})",
            meta["config"],
            meta["reward"],
            meta["run"],
            correction if correction is not None else legacy,
        )

    def act(self, obs: np.ndarray, state: object = None) -> np.ndarray:
        """Actions ``(N, 6)`` in [-1, 1] for observations ``(N, 1759)``."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != OBS_SIZE:
            raise ValueError(f"LearnedPolicy.act: observations must be (N, {OBS_SIZE}), got {obs.shape}")
        # One thread, torch's and numpy's products' (hexsandbox.core.threads), as the learned LLC's
        # calls: on a loaded machine a 2-thread pool waits for a core that another process holds.
        with one_thread(), torch.inference_mode():  # no autograd bookkeeping at all: cheaper than no_grad
            return self.actor.act_numpy(obs)
