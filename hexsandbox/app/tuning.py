"""Train on this map: the run request of a fine-tune, shared by the page and ``POST /api/runs``.

A fine-tune starts from a policy of the menu (the shipped one or a run's) and trains it on the map
being played -- alone or mixed with random maps -- with the recipe that made that policy: the preset
its file names, with the settings its run changed on it where they are recorded beside the file
(:func:`recorded_recipe`: for the shipped stance network, ``stance-clone`` distilling the cell
policy, ``policies/hlc-cells.pt``); files of an unknown preset get :data:`FINE_TUNE_CONFIG`.
It validates on the map every 1,024 env steps (a PPO run every 2,048), starting before the first
step -- by env steps, so that the same fine-tune keeps the same policy on any machine: the first
validation is the policy's success on the map *before*, the best one is the policy it offers to
the menu, *after*. Measured on 4 fresh family maps the shipped policy failed: every fine-tune of
4,096 env steps (about two minutes here) got through its map (``docs/results/hlc.md``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from hexsandbox.app.runs import RunError, RunRequest
from hexsandbox.app.sandbox import RUN_PREFIX, Sandbox
from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.core.checkpoint import CheckpointError
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.learning.config import CONFIGS, TrainConfig, differences, field_of, get_config, override
from hexsandbox.learning.finetune import check_compatible

FINE_TUNE_CONFIG = "cells"  # the shipped policy's recipe: for files whose preset is not known
FINE_TUNE_SETTINGS = (
    "eval_every_s=0",  # validation by env steps only (``EVAL_EVERY_STEPS``), not by the clock
    "eval_episodes=4",  # episodes on the map per validation (a few: each is up to 200 policy steps)
)
EVAL_EVERY_STEPS = {"ppo": 2048}  # env steps between validations on the map, by method (else 1,024)
# what each method adds: a cloning run a small demonstration memory (a fine-tune of minutes cannot
# wait for 30k)
METHOD_SETTINGS = {"clone": ("demo_transitions=4000",)}


def fine_tune_settings(config: str) -> tuple[str, ...]:
    """The overrides of a fine-tune with preset ``config``."""
    method = get_config(config).algo.method
    every = EVAL_EVERY_STEPS.get(method, 1024)
    return (*FINE_TUNE_SETTINGS, f"eval_every_steps={every}", *METHOD_SETTINGS.get(method, ()))


def policy_file(sandbox: Sandbox, name: str) -> str:
    """The checkpoint of a learned policy of the menu (``shipped`` or ``run:NAME``)."""
    if name == "shipped":
        path = POLICY_DIR / "hlc.pt"
        if not path.exists():
            raise RunError(f"init_from: {path} does not exist")
        return str(path)
    if name.startswith(RUN_PREFIX):
        try:
            run = sandbox.runs.get(name[len(RUN_PREFIX) :])
        except KeyError:
            raise RunError(f"init_from: no run named {name[len(RUN_PREFIX) :]!r}") from None
        if not run.policy:
            raise RunError(f"init_from: run {run.name!r} has no policy yet")
        return run.policy
    raise RunError(f"init_from: {name!r} is not a learned policy (shipped or run:NAME)")


def recorded_recipe(path: str | os.PathLike) -> TrainConfig | None:
    """The whole training config that made the policy file ``path``, as recorded beside it: a shipped
    file's metadata (``hlc.json``'s ``training.config``) or its run's ``config.json``; None when
    neither holds one (the file names only its preset)."""
    path = Path(path)
    for meta, keys in (
        (path.with_suffix(".json"), ("training", "config")),
        (path.parent / "config.json", ("config",)),
    ):
        try:
            data = json.loads(meta.read_text())
            for key in keys:
                data = data[key]
            return TrainConfig.from_dict(data)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return None


def recipe_settings(config: str, path: str | os.PathLike) -> tuple[str, ...]:
    """The ``--set`` items of a fine-tune of the policy file ``path`` with preset ``config``: what its
    own run set on that preset (the shipped stance network's teacher and stance rate), then the
    fine-tune's own settings, which take the place of any the run set too."""
    own = fine_tune_settings(config)
    recorded = recorded_recipe(path)
    if recorded is None or recorded.name != config:
        return own
    mine = {field_of(item.partition("=")[0]) for item in own}
    kept = [i for i in differences(get_config(config), recorded) if field_of(i.partition("=")[0]) not in mine]
    return (*kept, *own)


def fine_tune_request(
    sandbox: Sandbox, init_from: str, minutes: float, map_fraction: float = 1.0, reward: str = "paper"
) -> RunRequest:
    """A run that fine-tunes ``init_from`` (a menu name) on the current map for ``minutes``. A policy
    of another make than the recipe's is refused here, at once, rather than by the trainer."""
    path = policy_file(sandbox, init_from)
    try:
        policy = LearnedPolicy.load(path)
        config = policy.config if policy.config in CONFIGS else FINE_TUNE_CONFIG
        settings = recipe_settings(config, path)
        check_compatible(policy, override(get_config(config), list(settings)), init_from)
    except (ValueError, CheckpointError) as e:
        raise RunError(f"init_from: {e}") from None
    return RunRequest(
        config=config,
        reward=reward,
        minutes=minutes,
        init_from=path,
        train_map=sandbox.snapshot().map.to_dict(),
        map_fraction=map_fraction,
        overrides=settings,
    )


def fine_tune_sources(sandbox: Sandbox) -> list[str]:
    """The menu's policies a fine-tune can start from (learned ones: the shipped policy and runs)."""
    return [n for n in sandbox.policy_names() if n == "shipped" or n.startswith(RUN_PREFIX)]
