"""Train on this map: the run request of a fine-tune, shared by the page and ``POST /api/runs``.

A fine-tune starts from a policy of the menu (the shipped one or a run's) and trains it on the map
being played -- alone or mixed with random maps -- with the recipe that made that policy (the preset
its file names: ``cells`` for the shipped one, DAgger on the candidate-cell network, and for a stance
network its own, e.g. ``stance-ppo``; files of an unknown preset get :data:`FINE_TUNE_CONFIG`).
It validates on the map every two minutes (a PPO run every 2,048 env steps), starting before the
first step: the first validation is the
policy's success on the map *before*, the best one is the policy it offers to the menu, *after*.
"""

from __future__ import annotations

from hexsandbox.app.runs import RunError, RunRequest
from hexsandbox.app.sandbox import RUN_PREFIX, Sandbox
from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.core.checkpoint import CheckpointError
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.learning.config import CONFIGS, get_config, override
from hexsandbox.learning.finetune import check_compatible

FINE_TUNE_CONFIG = "cells"  # the shipped policy's recipe: for files whose preset is not known
FINE_TUNE_SETTINGS = (
    "eval_every_s=120",  # validate on the map every two minutes: the curves' validation success
    "eval_episodes=4",  # episodes on the map per validation (a few: each is up to 200 policy steps)
)
# what each method adds: a cloning run a small demonstration memory (a fine-tune of minutes cannot
# wait for 30k); PPO validation by env steps (its preset's 16,384 are most of a fine-tune)
METHOD_SETTINGS = {"clone": ("demo_transitions=4000",), "ppo": ("eval_every_steps=2048",)}


def fine_tune_settings(config: str) -> tuple[str, ...]:
    """The overrides of a fine-tune with preset ``config``."""
    return FINE_TUNE_SETTINGS + METHOD_SETTINGS.get(get_config(config).algo.method, ())


def policy_file(sandbox: Sandbox, name: str) -> str:
    """The checkpoint of a learned policy of the menu (``shipped`` or ``run:NAME``)."""
    if name == "shipped":
        path = POLICY_DIR / "hlc.pt"
        if not path.exists():
            raise RunError(f"init_from: {path} does not exist")
        return str(path)
    if name.startswith(RUN_PREFIX):
        try:
            run = sandbox.runs.get(name[len(RUN_PREFIX):])
        except KeyError:
            raise RunError(f"init_from: no run named {name[len(RUN_PREFIX):]!r}") from None
        if not run.policy:
            raise RunError(f"init_from: run {run.name!r} has no policy yet")
        return run.policy
    raise RunError(f"init_from: {name!r} is not a learned policy (shipped or run:NAME)")


def fine_tune_request(
    sandbox: Sandbox, init_from: str, minutes: float, map_fraction: float = 1.0, reward: str = "paper"
) -> RunRequest:
    """A run that fine-tunes ``init_from`` (a menu name) on the current map for ``minutes``. A policy
    of another make than the recipe's is refused here, at once, rather than by the trainer."""
    path = policy_file(sandbox, init_from)
    try:
        policy = LearnedPolicy.load(path)
        config = policy.config if policy.config in CONFIGS else FINE_TUNE_CONFIG
        check_compatible(policy, override(get_config(config), list(fine_tune_settings(config))), init_from)
    except (ValueError, CheckpointError) as e:
        raise RunError(f"init_from: {e}") from None
    return RunRequest(
        config=config,
        reward=reward,
        minutes=minutes,
        init_from=path,
        train_map=sandbox.snapshot().map.to_dict(),
        map_fraction=map_fraction,
        overrides=fine_tune_settings(config),
    )


def fine_tune_sources(sandbox: Sandbox) -> list[str]:
    """The menu's policies a fine-tune can start from (learned ones: the shipped policy and runs)."""
    return [n for n in sandbox.policy_names() if n == "shipped" or n.startswith(RUN_PREFIX)]
