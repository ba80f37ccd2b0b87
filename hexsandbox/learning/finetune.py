"""Fine-tuning: a run that starts from a trained policy and trains on given maps.

``hexsandbox train --init-from POLICY.pt`` starts the actor (and its target) from a policy file
instead of random weights; the critic starts fresh. A stance network (``--config stance-ppo``) may
also start from a ``cells`` policy: its network becomes the per-leg scores, the stance score 0.
The file must be a policy of the same make as
the config asks for -- hidden widths, ``low_gain`` and safety layer -- because a policy runs inside
its safety layer and sees through its gain: a mismatch would fine-tune a different controller from
the one that was shipped, so it is refused, naming the field and both values.

``--maps FILE.json ... --map-fraction F`` trains on the given maps for a share F of the episodes
and on fresh random maps for the rest: :func:`map_cycle` lays the episodes out as a shuffled cycle
that ``HexapodNavVectorEnv`` walks through, one map per episode.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.controllers.networks import CellActor
from hexsandbox.controllers.stance_net import StanceActor
from hexsandbox.core.maps import Map, load_map, random_map
from hexsandbox.learning.clone import CloneLearner
from hexsandbox.learning.config import TrainConfig
from hexsandbox.learning.ddpg import Learner
from hexsandbox.learning.ppo import PPOLearner

CYCLE = 400  # episodes in one cycle of the map mix: the random maps it holds are distinct


def check_compatible(policy: LearnedPolicy, config: TrainConfig, source: str) -> None:
    """Refuse a policy whose network, input gain or safety layer differ from ``config``'s."""
    arch = {StanceActor: "stance", CellActor: "cells"}.get(type(policy.actor), "mlp")
    cloned_start = arch == "cells" and config.policy.arch == "stance"  # its network scores the legs
    if arch != config.policy.arch and not cloned_start:
        raise ValueError(
            f"--init-from {source}: policy.arch is {arch!r} in the policy file but {config.policy.arch!r} in "
            f"config {config.name!r}"
        )
    if arch == "stance":
        net = policy.actor.legs.head
    elif arch == "cells":
        net = policy.actor.head
    else:
        net = policy.actor.net
    hidden = tuple(layer.out_features for layer in net if hasattr(layer, "out_features"))[:-1]
    low_gain = float(getattr(getattr(policy.actor, "legs", policy.actor), "low_gain", 0.0))
    checks = (
        ("policy.hidden", hidden, tuple(config.policy.hidden), hidden == tuple(config.policy.hidden)),
        ("policy.low_gain", low_gain, config.policy.low_gain,
         math.isclose(low_gain, config.policy.low_gain, rel_tol=1e-6)),  # stored as float32
        ("policy.foothold_correction", policy.correction, config.policy.correction,
         policy.correction == config.policy.correction),
    )  # fmt: skip
    for name, theirs, ours, same in checks:
        if not same:
            raise ValueError(
                f"--init-from {source}: {name} is {theirs!r} in the policy file but {ours!r} in config "
                f"{config.name!r}; start from a policy trained with the same config (or --set {name}=...)"
            )


def init_from_policy(
    learner: Learner | CloneLearner | PPOLearner, path: str | os.PathLike, config: TrainConfig
) -> LearnedPolicy:
    """Load the actor of policy file ``path`` into ``learner`` (actor and actor target)."""
    policy = LearnedPolicy.load(path)
    check_compatible(policy, config, str(path))
    if isinstance(policy.actor, CellActor) and isinstance(learner.actor, StanceActor):
        learner.actor.legs.load_state_dict(policy.actor.state_dict())  # the stance score stays at 0
        return policy
    state = policy.actor.state_dict()
    learner.actor.load_state_dict(state)
    if hasattr(learner, "actor_target"):  # the cloning learner has no target networks
        learner.actor_target.load_state_dict(state)
    return policy


def load_maps(paths: Sequence[str | os.PathLike]) -> list[Map]:
    """The maps of ``--maps``; a bad file is refused naming it and the field."""
    maps = []
    for path in paths:
        try:
            maps.append(load_map(path))
        except (OSError, ValueError) as e:
            raise ValueError(f"--maps {path}: {e}") from None
    if not maps:
        raise ValueError("--maps: no map files given")
    return maps


def map_cycle(
    maps: Sequence[Map], fraction: float, seed: int, density: float, length: int = CYCLE
) -> list[Map]:
    """A shuffled cycle of ``length`` episodes' maps: ``round(fraction * length)`` of them the given
    ``maps`` in turn, the rest distinct random maps of ``density`` obstacles per m^2."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"--map-fraction must be in (0, 1], got {fraction}")
    if not maps:
        raise ValueError("map_cycle: no maps given")
    rng = np.random.default_rng([seed, 15])
    given = max(1, round(fraction * length))
    cycle = [maps[k % len(maps)] for k in range(given)]
    cycle += [random_map(int(rng.integers(2**31)), density=density) for _ in range(length - given)]
    order = rng.permutation(len(cycle))
    return [cycle[i] for i in order]
