"""Evaluation episodes spread over Ray workers (``hexsandbox eval --workers N``), and the one place
that connects to Ray (``hexsandbox sweep`` uses :func:`init_ray` too).

Ray is optional (``pip install 'hexsandbox[sweep]'``) and imported only here and in
``hexsandbox.learning.sweep``. Where it runs: ``--address`` (or Ray's own ``RAY_ADDRESS``) names a
running cluster; with neither, a private local Ray is started (``address="local"``, never one that
happens to run on the machine already) and stopped afterwards.

Why the merge is exact: episode ``k`` of an evaluation runs on map ``k % len(maps)`` with targets
from ``default_rng([seed, k])``, so the episodes can be cut into contiguous parts
(``evaluate(..., part=(a, b))``), run anywhere, and put back in order. torch's float32 matmul
rounds differently for other batch sizes (measured: the shipped actor's outputs differ by 3e-7 for
5 worlds against 12), so every part steps the whole run's ``min(num_envs, episodes)`` worlds, the
surplus idle; at a fixed batch size a world's numbers do not depend on the others. For the same
reason every worker runs torch with this process's thread count (the shipped actor's outputs
differ by 1e-7 between 1 and 2 threads at 16 worlds; 40 suite episodes then ended otherwise), so
identical results also need the same CPU kind and torch build on every node. The policy and
leg controller are pickled to the workers (a checkpoint needs no shared disk). This module takes
``evaluate`` as an argument instead of importing ``evaluate.py``, which imports it for ``--workers``.

The learned LLC (the default leg controller) is the exception: ``hexsandbox.world.track`` runs it
on the legs still moving in every world of the batch, a batch size that the other episodes shape,
so with it an episode's numbers depend on its batch-mates at float32 rounding, in one process as
on workers (measured: 40 suite episodes, seed 3, parts 0-19 and 20-39 of 16 worlds each, in one
process: the same success, targets and clashes, eq. 1 return 25.6355 against 25.6491). With
``--leg-controller exact`` every policy (the learned ones, greedy, the planners) gives identical
figures.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from tqdm import tqdm

INSTALL_HINT = "pip install 'hexsandbox[sweep]'"
LOCAL_OBJECT_STORE = 300 * 2**20  # [bytes] a local Ray's object store: policies and results are small


class RayMissingError(RuntimeError):
    """Ray is not installed: the message says how to install it."""


def import_ray() -> Any:
    """The ``ray`` module, or :class:`RayMissingError` naming the extra that installs it."""
    try:
        import ray
    except ImportError as err:
        raise RayMissingError(f"this needs Ray, an optional extra: {INSTALL_HINT}") from err
    return ray


def init_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Connect to the cluster at ``address`` (else ``RAY_ADDRESS``), or start a local Ray with
    ``num_cpus`` CPUs (default: the machine's) and no dashboard. Returns whether this call started
    or connected (the caller then shuts Ray down); a Ray already initialised in this process (a
    test's) is used as it is."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address)
    else:
        cpus = max(num_cpus or 1, os.cpu_count() or 1)
        ray.init(address="local", num_cpus=cpus, include_dashboard=False,
                 object_store_memory=LOCAL_OBJECT_STORE)  # fmt: skip
    return True


def split_episodes(episodes: int, workers: int, num_envs: int) -> list[tuple[int, int]]:
    """Contiguous parts ``(a, b)`` of ``range(episodes)``: two per worker (so that one slow part
    does not hold up the rest) but none shorter than a batch of worlds, which each part steps
    anyway."""
    if episodes < 1 or workers < 1:
        raise ValueError(f"episodes and workers must be >= 1, got {episodes}, {workers}")
    batch = min(num_envs, episodes)
    count = max(1, min(2 * workers, episodes // batch))
    size = math.ceil(episodes / count)
    return [(a, min(a + size, episodes)) for a in range(0, episodes, size)]


class _Worker:
    """One Ray actor: runs parts of evaluations (the policy arrives pickled with each call)."""

    def run(self, evaluate: Callable[..., Any], policy: Any, maps: list, episodes: int,
            part: tuple[int, int], kwargs: dict[str, Any], threads: int) -> tuple[int, Any]:  # fmt: skip
        import torch

        torch.set_num_threads(threads)  # the caller's: other thread counts round otherwise
        return part[0], evaluate(policy, maps, episodes, part=part, **kwargs)


class EvalPool:
    """``workers`` Ray actors that run the parts of an evaluation; :meth:`evaluate` merges them into
    the result of the whole run. Use as a context manager (it shuts down a Ray it started)."""

    def __init__(self, workers: int, address: str | None = None, progress: bool = True) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.ray = import_ray()
        self.workers = workers
        self.progress = progress
        self.warned = False  # about the learned LLC, once
        self.started = init_ray(address, workers)
        from ray.util import ActorPool

        remote = self.ray.remote(num_cpus=1)(_Worker)
        self.actors = [remote.remote() for _ in range(workers)]
        self.pool = ActorPool(self.actors)

    def evaluate(self, evaluate: Callable[..., Any], policy: Any, maps: Sequence[Any],
                 episodes: int | None = None, **kwargs: Any) -> Any:  # fmt: skip
        """``evaluate(policy, maps, episodes, **kwargs)`` (``hexsandbox.evaluation.evaluate.evaluate``),
        its episodes run in parts on the workers; the same ``EvalResult``, episode for episode."""
        maps = list(maps)
        episodes = len(maps) if episodes is None else episodes
        controller = kwargs.get("leg_controller", "learned")
        if getattr(controller, "name", controller) == "learned" and not self.warned:
            self.warned = True
            print("hexsandbox eval --workers: with the learned LLC the figures equal those of one process "
                  "only to float32 rounding (hexsandbox.evaluation.parallel); --leg-controller exact "
                  "gives identical ones", file=sys.stderr)  # fmt: skip
        parts = split_episodes(episodes, self.workers, kwargs.get("num_envs", 16))
        import torch

        threads = torch.get_num_threads()
        policy_ref, maps_ref = self.ray.put(policy), self.ray.put(maps)
        done: dict[int, Any] = {}
        bar = tqdm(total=episodes, unit="ep", desc=f"{policy.name} on {self.workers} workers",
                   disable=not self.progress, file=sys.stderr, dynamic_ncols=True)  # fmt: skip
        with bar:
            args = (evaluate, policy_ref, maps_ref, episodes)
            jobs = self.pool.map_unordered(
                lambda actor, part: actor.run.remote(*args, part, kwargs, threads), parts
            )
            for first, result in jobs:
                done[first] = result
                bar.update(len(result.episodes))
        ordered = [done[a] for a, _ in parts]
        records = None
        if ordered[0].records is not None:
            records = [r for result in ordered for r in result.records]
        summaries = [e for result in ordered for e in result.episodes]
        return dataclasses.replace(ordered[0], episodes=summaries, records=records)

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []
        if self.started:
            self.ray.shutdown()
            self.started = False

    def __enter__(self) -> EvalPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
