"""``hexsandbox bench hlc``: the per-step compute of each high-level controller.

Per-step compute is the wall time of the controller's ``act(obs, state)`` call alone (not the
world step), in one process, for one robot (N = 1, as in the sandbox and on a real robot) and
batched (N robots in one call). The controllers:

- ``learned+safety``: the learned HLC as shipped (``policies/hlc.pt`` or ``--policy FILE``), the
  network and the foothold correction its file names (``load_policy(name, correction=True)``);
- ``learned``: the network alone (``correction=False``);
- the baselines of ``hexsandbox.controllers.policies.BASELINES`` (``planner-step-local``,
  ``planner``, ``greedy`` by default).

All of them are timed on the same real observations and world states: first ``--driver``
(default ``planner-step-local``) walks ``--steps`` HLC steps in max(``--batch``, ``--robots``)
worlds on the evaluation suite's maps (``hexsandbox.evaluation.suite.suite_maps``, same-step
autoreset, exact IK), and every step's (observation, world state) is kept. Then, per batch size
N, the worlds are taken N at a time (as many groups of N as ``--robots`` allows, at least one),
and each group's snapshots are replayed in the order they were recorded, as evaluation calls the
controllers: the planners keep a path per world, keyed by its obstacles and target, and re-plan
when the body strays from it, so a replay in order re-plans exactly where the rollout did (each
pass starts from fresh controllers). The controllers take turns snapshot by snapshot, so that a
change in the machine's load falls on all of them alike; each controller is called once, untimed,
before the first pass (lazy set-up).

Reported per controller and N: the median, 90th percentile and mean ms per call, the median ms
per robot (per call / N), and the ratio of its median to ``planner-step-local``'s, measured in
the same process (the project's rule: on a shared machine only ratios against a baseline run
beside it mean something). The issue's bar: ``learned+safety`` at N = 1 costs at most 1/5 of
``planner-step-local``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.policies import BASELINES, load_policy
from hexsandbox.controllers.safety import SafePolicy
from hexsandbox.env import HexapodNavVectorEnv
from hexsandbox.evaluation.suite import suite_maps
from hexsandbox.world.step import WorldState

BASELINE = "planner-step-local"
LEARNED = ("learned+safety", "learned")
DEFAULT_CONTROLLERS = ("learned+safety", "learned", "planner-step-local", "planner", "greedy")
BAR = 0.2  # learned+safety / planner-step-local at N = 1, at most


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.description = (__doc__ or "").split("\n\n", 1)[1]
    add = parser.add_argument
    add("--json", action="store_true", help="print one JSON object instead of a table")
    add("--batch", default="1,8,64", help="comma-separated numbers of robots per call (default 1,8,64)")
    add("--repeats", type=int, default=3, help="passes over the snapshots (default 3)")
    add("--steps", type=int, default=12, help="HLC steps recorded per world (default 12)")
    add(
        "--robots",
        type=int,
        default=8,
        help="worlds timed per batch size: groups of N up to this many, at least one group (default 8)",
    )
    add("--policy", default="shipped", help="learned HLC file (default: the shipped policies/hlc.pt)")
    add(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        help=f"comma-separated: learned+safety, learned and any of {', '.join(BASELINES)} (default "
        f"{','.join(DEFAULT_CONTROLLERS)}); the ratios need {BASELINE}",
    )
    add("--driver", default=BASELINE, help=f"who walks the recorded episodes (default {BASELINE})")
    add("--threads", type=int, default=0, help="torch threads (default 0: torch's own choice)")
    add("--seed", type=int, default=0, help="seed of the rollout's targets")  # fmt: skip


def make_controller(name: str, policy: str | Path) -> Policy:
    """A fresh controller of ``name`` (one of :data:`LEARNED` or ``BASELINES``)."""
    if name == "learned+safety":
        return load_policy(policy, correction=True)
    if name == "learned":
        return load_policy(policy, correction=False)
    if name in BASELINES:
        return load_policy(name)
    raise ValueError(f"unknown controller {name!r}: learned+safety, learned or one of {', '.join(BASELINES)}")


def record(driver: Policy, worlds: int, steps: int, seed: int) -> list[tuple[np.ndarray, WorldState]]:
    """``steps`` snapshots (observations ``(worlds, 1759)``, world state) of ``driver`` walking
    ``worlds`` worlds on the suite's maps, each taken before the step's ``act``."""
    env = HexapodNavVectorEnv(worlds, maps=suite_maps(), leg_controller="exact", seed=seed)
    obs, _ = env.reset(seed=seed)
    every = np.arange(worlds)
    snaps = []
    for _ in range(steps):
        snaps.append((obs.copy(), env.state.take(every)))
        obs, *_ = env.step(driver.act(obs, env.state))
    return snaps


def _stats(times: list[float], n: int) -> dict[str, float]:
    t = np.asarray(times) * 1e3
    median = float(np.median(t))
    return {"calls": len(t), "median_ms": median, "p90_ms": float(np.percentile(t, 90)),
            "mean_ms": float(t.mean()), "median_ms_per_robot": median / n}  # fmt: skip


def time_batch(
    names: list[str],
    policy: str | Path,
    snaps: list[tuple[np.ndarray, WorldState]],
    n: int,
    robots: int,
    repeats: int,
) -> dict[str, dict[str, float]]:
    """Per controller, the statistics of its ``act`` calls on groups of ``n`` worlds (see the module
    docstring)."""
    worlds = len(snaps[0][0])
    groups = [np.arange(g * n, (g + 1) * n) for g in range(max(1, min(robots, worlds) // n))]
    # Sliced beforehand, so that only the act calls are timed.
    seqs = [[(obs[idx].copy(), state.take(idx)) for obs, state in snaps] for idx in groups]
    for name in names:  # lazy set-up (first torch calls, imports), untimed
        make_controller(name, policy).act(*seqs[0][0])
    times: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeats):
        for seq in seqs:
            controllers = {name: make_controller(name, policy) for name in names}
            for obs, state in seq:
                for name, controller in controllers.items():
                    t = time.perf_counter()
                    controller.act(obs, state)
                    times[name].append(time.perf_counter() - t)
    out = {name: _stats(times[name], n) for name in names}
    if BASELINE in out:
        for name in names:
            out[name]["ratio"] = out[name]["median_ms"] / out[BASELINE]["median_ms"]
    return out


def bench(
    batches: list[int],
    names: list[str],
    policy: str | Path = "shipped",
    repeats: int = 3,
    steps: int = 12,
    robots: int = 8,
    driver: str = BASELINE,
    seed: int = 0,
) -> dict[str, Any]:
    if not batches or min(batches) < 1 or repeats < 1 or steps < 1 or robots < 1:
        raise ValueError("bench hlc: --batch sizes, --repeats, --steps and --robots must be >= 1")
    for name in names:
        make_controller(name, policy)  # refuses an unknown name before the rollout
    safe = isinstance(make_controller("learned+safety", policy), SafePolicy)
    worlds = max(max(batches), robots)
    t0 = time.perf_counter()
    snaps = record(make_controller(driver, policy), worlds, steps, seed)
    result: dict[str, Any] = {
        "policy": str(policy), "safety_layer": safe, "driver": driver, "steps": steps, "worlds": worlds,
        "repeats": repeats, "robots": robots, "torch_threads": torch.get_num_threads(),
        "load_average": list(os.getloadavg()), "rollout_s": time.perf_counter() - t0, "batches": {},
    }  # fmt: skip
    for n in batches:
        result["batches"][str(n)] = time_batch(names, policy, snaps, n, robots, repeats)
    result["load_average_end"] = list(os.getloadavg())
    one = result["batches"].get("1", {})
    if "learned+safety" in one and "ratio" in one["learned+safety"]:
        result["bar"] = {"ratio": one["learned+safety"]["ratio"], "at_most": BAR,
                         "met": one["learned+safety"]["ratio"] <= BAR}  # fmt: skip
    return result


def run(args: argparse.Namespace) -> int:
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    names = [s.strip() for s in args.controllers.split(",") if s.strip()]
    result = bench([int(s) for s in args.batch.split(",")], names, args.policy, args.repeats, args.steps,
                   args.robots, args.driver, args.seed)  # fmt: skip
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    load = ", ".join(f"{x:.2f}" for x in result["load_average"])
    safety = "yes" if result["safety_layer"] else "none"
    print(f"hexsandbox bench hlc — policy {result['policy']} (safety layer: {safety}), "
          f"{result['steps']} steps of {result['driver']} in {result['worlds']} worlds of the suite, "
          f"{result['repeats']} passes, torch threads {result['torch_threads']}, "
          f"load average {load}")  # fmt: skip
    for n, rows in result["batches"].items():
        print(f"\nN = {n} ({next(iter(rows.values()))['calls']} calls each)")
        print(f"  {'controller':<20} {'median ms':>10} {'p90 ms':>10} {'mean ms':>10} {'ms/robot':>10} "
              f"{'vs ' + BASELINE:>22}")  # fmt: skip
        for name, r in rows.items():
            ratio = f"{r['ratio']:.3f}" if "ratio" in r else "-"
            print(f"  {name:<20} {r['median_ms']:10.3f} {r['p90_ms']:10.3f} {r['mean_ms']:10.3f} "
                  f"{r['median_ms_per_robot']:10.4f} {ratio:>22}")  # fmt: skip
    if "bar" in result:
        b = result["bar"]
        print(f"\nbar: learned+safety / {BASELINE} at N = 1 = {b['ratio']:.3f} "
              f"(at most {b['at_most']:g}): {'met' if b['met'] else 'NOT met'}")  # fmt: skip
    return 0
