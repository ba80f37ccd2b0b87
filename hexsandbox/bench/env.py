"""``hexsandbox bench env``: HLC steps per second of the world.

Each HLC step includes all its leg-controller ticks, the clash tests, the body fits and the next
observation's height map. Worlds are random maps at the env's default density, walked by the greedy
baseline (its steps are the gait's usual ones), with same-step autoreset. The time split comes
from a second, instrumented pass that wraps the step's parts with timers.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.env import HexapodNavVectorEnv
from hexsandbox.env import nav as env_nav
from hexsandbox.world import geometry, heightmap
from hexsandbox.world import step as world_step


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--sizes", default="1,64", help="comma-separated numbers of worlds (default 1,64)")
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per size (default 3)")
    parser.add_argument(
        "--leg-controller", default="exact", help="'exact' (default, the issue's figure) or 'learned'"
    )
    parser.add_argument("--seed", type=int, default=0)


def _run_steps(env: HexapodNavVectorEnv, seconds: float, seed: int) -> tuple[int, float]:
    policy = Greedy(env.core.robot)
    obs, _ = env.reset(seed=seed)
    for _ in range(3):  # warm-up
        obs, *_ = env.step(policy.act(obs))
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        obs, *_ = env.step(policy.act(obs))
        steps += env.num_envs
    return steps, time.perf_counter() - t0


@contextmanager
def _timed(parts: dict[str, float]) -> Iterator[None]:
    """Wrap the world step's parts with timers for the duration of the block."""
    targets: list[tuple[Any, str, str]] = [
        (world_step, "run_track", "leg controller (closed loop with FK)"),
        (world_step, "fit_rigid", "body fit"),
        (world_step, "robot_hits", "clash tests"),
        (geometry, "segment_hits", "clash tests"),
        (world_step, "_plan_checks", "gait plan checks"),
        (heightmap, "height_map", "height map"),
    ]
    targets.append((env_nav, "height_map", "height map"))
    saved = []
    depth = defaultdict(int)

    def wrap(fn: Callable, label: str) -> Callable:
        def inner(*args: Any, **kwargs: Any) -> Any:
            depth[label] += 1
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[label] -= 1
                if depth[label] == 0:  # count nested calls of one part once
                    parts[label] += time.perf_counter() - t

        return inner

    for module, name, label in targets:
        fn = getattr(module, name)
        saved.append((module, name, fn))
        setattr(module, name, wrap(fn, label))
    try:
        yield
    finally:
        for module, name, fn in saved:
            setattr(module, name, fn)


def bench(sizes: list[int], seconds: float, leg_controller: str, seed: int) -> dict[str, Any]:
    result: dict[str, Any] = {"leg_controller": leg_controller, "sizes": {}}
    for n in sizes:
        env = HexapodNavVectorEnv(n, leg_controller=leg_controller, seed=seed)
        steps, wall = _run_steps(env, seconds, seed)
        parts: dict[str, float] = defaultdict(float)
        with _timed(parts):
            t0 = time.perf_counter()
            _run_steps(env, max(1.0, seconds / 2), seed + 1)
            iwall = time.perf_counter() - t0
        parts["other (gait plan, bookkeeping, obs)"] = iwall - sum(parts.values())
        result["sizes"][str(n)] = {
            "steps_per_s": steps / wall,
            "steps": steps,
            "wall_s": wall,
            "split": {k: v / iwall for k, v in sorted(parts.items(), key=lambda kv: -kv[1])},
        }
    return result


def run(args: argparse.Namespace) -> int:
    sizes = [int(s) for s in args.sizes.split(",")]
    result = bench(sizes, args.seconds, args.leg_controller, args.seed)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"hexsandbox bench env — leg controller: {result['leg_controller']}")
    for n, r in result["sizes"].items():
        print(f"\nN = {n}: {r['steps_per_s']:,.0f} HLC steps/s ({r['steps']} steps in {r['wall_s']:.1f} s)")
        for part, share in r["split"].items():
            print(f"  {part:<38} {100 * share:5.1f} %")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
