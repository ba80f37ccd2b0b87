"""``hexsandbox bench physics``: HLC steps per second per CPU core in the physics world (MuJoCo),
and its real-time factor.

Worlds are random maps at the env's default density, walked by the greedy baseline with the shipped
LLC (or exact IK), reset by hand when an episode ends, ``N`` at a time in one process (one core).
Per core: steps over the process's CPU seconds, so that other work on a shared machine does not
count. Each step includes the policy, the physics world's step (planning, every controller tick,
MuJoCo at 2 ms, the events, the kinematic prediction it runs for the pose errors) and the next
observation; ``env_only`` leaves the policy out. The real-time factor is simulated seconds over the
env steps' CPU seconds. ``--randomize`` draws each episode's physics (``hexsandbox.physics.randomize``),
as ``hexsandbox eval --world physics --randomize`` does.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.core.maps import random_map
from hexsandbox.env import EnvConfig, NavCore


def _walk(core: NavCore, seconds: float, rng: np.random.Generator) -> dict[str, float]:
    """Step ``core`` for about ``seconds`` of CPU time; steps, CPU, wall, simulated and world time."""
    policy = Greedy()
    steps, sim_time, env_cpu = 0, 0.0, 0.0
    cpu0, wall0 = time.process_time(), time.perf_counter()
    while time.process_time() - cpu0 < seconds:
        actions = policy.act(core.observe(), core.state)
        t = time.process_time()
        _, _, terminated, truncated, info = core.step(actions)
        env_cpu += time.process_time() - t
        steps += core.n
        sim_time += float(info["physics"]["sim_time"].sum())
        ended = np.flatnonzero(terminated | truncated)
        maps = [random_map(int(rng.integers(2**31)), density=core.config.density) for _ in ended]
        core.reset_worlds(ended, maps, [np.random.default_rng(int(rng.integers(2**31))) for _ in ended])
    return {"steps": steps, "cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
            "sim_s": sim_time, "env_cpu_s": env_cpu}  # fmt: skip


def bench(
    sizes: list[int], seconds: float, leg_controller: str, seed: int, randomize: bool = False
) -> dict[str, Any]:
    result: dict[str, Any] = {"leg_controller": leg_controller, "randomize": randomize, "sizes": {}}
    for n in sizes:
        rng = np.random.default_rng(seed)
        core = NavCore(n, leg_controller, "paper", EnvConfig(), world_kind="physics", randomize=randomize)
        maps = [random_map(int(rng.integers(2**31)), density=core.config.density) for _ in range(n)]
        rngs = [np.random.default_rng(int(rng.integers(2**31))) for _ in range(n)]
        core.reset_worlds(np.arange(n), maps, rngs)
        _walk(core, 0.5, rng)  # builds the MuJoCo models, warms the caches
        r = _walk(core, seconds, rng)
        result["sizes"][str(n)] = {
            "steps_per_s_per_core": r["steps"] / r["cpu_s"],
            "steps_per_s_wall": r["steps"] / r["wall_s"],
            "env_only_steps_per_s_per_core": r["steps"] / r["env_cpu_s"],
            "real_time_factor": r["sim_s"] / r["env_cpu_s"],
            "steps": r["steps"],
            "cpu_s": r["cpu_s"],
        }
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--sizes", default="1,8", help="comma-separated numbers of worlds (default 1,8)")
    parser.add_argument("--seconds", type=float, default=10.0, help="CPU seconds per size (default 10)")
    parser.add_argument("--leg-controller", default="learned", help="'learned' (default) or 'exact'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--randomize", action="store_true",
        help="draw each episode's masses, friction, servos, latency and contacts",
    )


def run(args: argparse.Namespace) -> int:
    from hexsandbox.physics import require_mujoco

    try:
        require_mujoco()
    except ImportError as err:
        print(f"hexsandbox bench physics: {err}")
        return 2
    sizes = [int(s) for s in args.sizes.split(",")]
    result = bench(sizes, args.seconds, args.leg_controller, args.seed, args.randomize)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    randomized = ", randomized physics" if result["randomize"] else ""
    print(f"hexsandbox bench physics — leg controller: {result['leg_controller']}{randomized}")
    for n, r in result["sizes"].items():
        print(f"N = {n}: {r['steps_per_s_per_core']:.1f} HLC steps/s per core "
              f"({r['steps_per_s_wall']:.1f} wall), env step only {r['env_only_steps_per_s_per_core']:.1f}; "
              f"real-time factor {r['real_time_factor']:.1f}")  # fmt: skip
    return 0
