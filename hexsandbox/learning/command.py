"""The ``hexsandbox train`` command line of a run, built in one place for every caller: the
sandbox's runs (a child process) and the sweep's trials (their recorded provenance)."""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

# How a user types the command: what a run records as its provenance.
TYPED: tuple[str, ...] = ("hexsandbox",)
# The command run by this interpreter: a child process gets this venv's hexsandbox, not PATH's.
THIS_PYTHON: tuple[str, ...] = (sys.executable, "-m", "hexsandbox.cli")


def train_command(
    out: str | os.PathLike,
    *,
    config: str | None = None,
    reward: str | None = None,
    seed: int | None = None,
    density: float | None = None,
    leg_controller: str | None = None,
    max_steps: int | None = None,
    init_from: str | os.PathLike | None = None,
    maps: Sequence[str | os.PathLike] = (),
    map_fraction: float | None = None,
    overrides: Sequence[str] = (),
    minutes: float | None = None,
    episodes: int | None = None,
    steps: int | None = None,
    resume: str | os.PathLike | None = None,
    program: Sequence[str] = TYPED,
) -> list[str]:
    """``program train`` with an option for each argument given (None or empty: left to
    ``hexsandbox train``'s default), in one fixed order: ``--resume``, the run's settings, the
    starting policy and maps, the ``--set`` overrides, the budget, ``--out``.

    Args:
        out: the run directory (``--out``).
        overrides: ``FIELD=VALUE`` settings of the config, one ``--set`` each.
        maps: map files to train on (``--maps``); ``map_fraction`` their share of the episodes.
        resume: a ``checkpoint.pt`` to continue from; the run's settings then come from it, so a
            resumed session passes only its budget and ``out``.
        program: what runs ``train``: :data:`TYPED` (``hexsandbox``) or :data:`THIS_PYTHON`.
    """
    argv = [*program, "train"]
    if resume is not None:
        argv += ["--resume", str(resume)]
    if config is not None:
        argv += ["--config", config]
    if reward is not None:
        argv += ["--reward", reward]
    if seed is not None:
        argv += ["--seed", str(seed)]
    if density is not None:
        argv += ["--density", str(density)]
    if leg_controller is not None:
        argv += ["--leg-controller", leg_controller]
    if max_steps is not None:
        argv += ["--max-steps", str(max_steps)]
    if init_from is not None:
        argv += ["--init-from", str(init_from)]
    if maps:
        argv += ["--maps", *(str(m) for m in maps)]
    if map_fraction is not None:
        argv += ["--map-fraction", f"{map_fraction:g}"]
    for item in overrides:
        argv += ["--set", item]
    if minutes is not None:
        argv += ["--minutes", f"{minutes:g}"]
    if episodes is not None:
        argv += ["--episodes", str(episodes)]
    if steps is not None:
        argv += ["--steps", str(steps)]
    return [*argv, "--out", str(out)]
