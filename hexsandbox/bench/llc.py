"""``hexsandbox bench llc``: the learned leg controller against the bars of its issue.

Three figures, all from one process so that the ratios mean something on a shared machine:

- closed-loop accuracy on held-out tripod-gait waypoint sequences (``llc_train.gait_motions``, run
  exactly as the world runs them): final foot error mean / p95 / max [m], ticks per waypoint;
- the cost of one batched tick (all rows through the network in one call) at M = 6, 64 and 384
  rows, with the torch forward pass (the default) and the numpy one [us];
- HLC env steps/s at N worlds with the learned LLC and with exact IK, measured in alternating
  rounds on the same random maps walked by the greedy baseline, with the env's own
  ``info["llc_error"]`` (mean final foot-to-waypoint distance over a step) and the world's ticks
  per waypoint (calls of ``controller.tick`` per waypoint).

Bars (issue): error mean <= 0.005 m, p95 <= 0.010 m; learned env throughput >= 50 % of exact IK.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.controllers.leg import ExactIK
from hexsandbox.controllers.llc import LearnedLLC, load_llc
from hexsandbox.core.robot import Robot, feasible_leg, ik_leg, load_robot
from hexsandbox.env import HexapodNavVectorEnv
from hexsandbox.learning.llc_train import evaluate, gait_motions
from hexsandbox.world import step as world_step

ERROR_MEAN_BAR = 0.005  # [m]
ERROR_P95_BAR = 0.010  # [m]
THROUGHPUT_BAR = 0.5  # learned / exact env steps per second


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--motions", type=int, default=2000, help="held-out gait motions (default 2000)")
    parser.add_argument("--weights", type=Path, default=None, help="LLC weights (default: policies/llc.pt)")
    parser.add_argument("--envs", type=int, default=64, help="worlds in the env comparison (default 64)")
    parser.add_argument("--seconds", type=float, default=4.0, help="timed seconds per controller (default 4)")
    parser.add_argument("--seed", type=int, default=12345, help="seed of the motions and maps")


def tick_cost(
    controller: LearnedLLC, robot: Robot, rows: int, seed: int, repeats: int = 200
) -> dict[str, float]:
    """Median wall time [us] of one ``tick`` with each forward-pass backend (``torch``, the
    default, and ``numpy``) on ``rows`` random feasible leg states with ~5 cm foot errors."""
    rng = np.random.default_rng(seed)
    # Around the reference stance foot in the leg frame (about (1.01, -0.02, 0) for every leg).
    feet = np.array([1.0, 0.0, 0.0]) + rng.uniform(-0.15, 0.15, size=(8 * rows, 3))
    feet = feet[feasible_leg(robot, ik_leg(robot, feet))][:rows]
    if len(feet) < rows:
        raise RuntimeError(f"tick_cost: found only {len(feet)} feasible states of {rows}")
    lengths = ik_leg(robot, feet).lengths
    targets = feet + rng.normal(scale=0.03, size=feet.shape)
    out = {}
    for backend in ("torch", "numpy"):
        ctrl = LearnedLLC(controller.net, robot, controller.tolerance, controller.max_ticks, backend=backend)
        for _ in range(20):
            ctrl.tick(lengths, feet, targets)
        times = np.empty(repeats)
        for i in range(repeats):
            t = time.perf_counter()
            ctrl.tick(lengths, feet, targets)
            times[i] = time.perf_counter() - t
        out[f"{backend}_us"] = float(np.median(times) * 1e6)
    return out


@contextmanager
def _counting_ticks(counts: dict[str, int]) -> Iterator[None]:
    """Count the world's closed-loop ticks and waypoints (``counts["ticks"]``, ``["waypoints"]``)
    by wrapping ``world.step.run_track`` for the duration of the block."""
    original = world_step.run_track

    def counted(*args: Any, **kwargs: Any) -> Any:
        trace = original(*args, **kwargs)
        counts["ticks"] += len(trace.waypoint)
        counts["waypoints"] += len(trace.error)
        return trace

    world_step.run_track = counted
    try:
        yield
    finally:
        world_step.run_track = original


def env_throughput(
    weights: Path | None, n: int, seconds: float, seed: int, rounds: int = 4
) -> dict[str, Any]:
    """HLC steps/s of ``HexapodNavVectorEnv(n)`` with the learned LLC and exact IK, in alternating
    rounds of ``seconds / rounds`` each, by wall clock and by this process's CPU time (steadier on
    a shared machine); also the env's ``info["llc_error"]`` and the world's ticks per waypoint."""
    robot = load_robot()
    runs = {}
    for name, ctrl in (("learned", load_llc(weights, robot)), ("exact", ExactIK(robot))):
        env = HexapodNavVectorEnv(n, leg_controller=ctrl, seed=seed)
        obs, _ = env.reset(seed=seed)
        stats = {"steps": 0, "wall_s": 0.0, "cpu_s": 0.0, "ticks": 0, "waypoints": 0, "llc_error": []}
        runs[name] = (env, Greedy(robot), [obs], stats)
    for _ in range(rounds):
        for env, policy, holder, s in runs.values():
            with _counting_ticks(s):
                t0, c0 = time.perf_counter(), time.process_time()
                while time.perf_counter() - t0 < seconds / rounds:
                    holder[0], _, _, _, info = env.step(policy.act(holder[0]))
                    s["steps"] += n
                    s["llc_error"].append(np.asarray(info["llc_error"]))
                s["wall_s"] += time.perf_counter() - t0
                s["cpu_s"] += time.process_time() - c0
    out: dict[str, Any] = {"envs": n}
    for name, (_, _, _, s) in runs.items():
        err = np.concatenate(s["llc_error"])
        out[name] = {
            "steps_per_s": s["steps"] / s["wall_s"],
            "steps_per_cpu_s": s["steps"] / s["cpu_s"],
            "llc_error_mean_m": float(err.mean()),
            "llc_error_p95_m": float(np.quantile(err, 0.95)),
            "ticks_per_waypoint": s["ticks"] / max(s["waypoints"], 1),
        }
    out["ratio"] = out["learned"]["steps_per_s"] / out["exact"]["steps_per_s"]
    out["ratio_cpu"] = out["learned"]["steps_per_cpu_s"] / out["exact"]["steps_per_cpu_s"]
    return out


def bench(args: argparse.Namespace) -> dict[str, Any]:
    robot = load_robot()
    controller = load_llc(args.weights, robot)
    closed = evaluate(controller, robot, gait_motions(robot, args.motions, seed=args.seed))
    cost = {str(m): tick_cost(controller, robot, m, args.seed) for m in (6, 64, 384)}
    env = env_throughput(args.weights, args.envs, args.seconds, args.seed)
    return {
        "weights": str(args.weights or "policies/llc.pt"),
        "tolerance_m": controller.tolerance,
        "max_ticks": controller.max_ticks,
        "motions": args.motions,
        "closed_loop": closed,
        "tick_cost_us": cost,
        "env": env,
        "bars": {
            "error_mean": closed["error_mean_m"] <= ERROR_MEAN_BAR,
            "error_p95": closed["error_p95_m"] <= ERROR_P95_BAR,
            "throughput": env["ratio"] >= THROUGHPUT_BAR,
        },
    }


def run(args: argparse.Namespace) -> int:
    result = bench(args)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    c, e = result["closed_loop"], result["env"]
    ok = {k: "ok" if v else "FAILS" for k, v in result["bars"].items()}
    print(f"hexsandbox bench llc — {result['weights']}, tolerance {1000 * result['tolerance_m']:.1f} mm, "
          f"at most {result['max_ticks']} ticks per waypoint")  # fmt: skip
    print(f"\nclosed loop, {c['waypoints']} waypoints of {result['motions']} held-out gait motions")
    print(f"  final foot error  mean {1000 * c['error_mean_m']:6.2f} mm   (bar <= 5 mm: {ok['error_mean']})")
    print(f"                    p95  {1000 * c['error_p95_m']:6.2f} mm   (bar <= 10 mm: {ok['error_p95']})")
    print(f"                    max  {1000 * c['error_max_m']:6.2f} mm")
    print(f"  ticks per leg and waypoint  mean {c['ticks_mean']:.2f}, p95 {c['ticks_p95']:.0f}, "
          f"max {c['ticks_max']:.0f}; {100 * c['within_tolerance']:.1f} % end within tolerance")  # fmt: skip
    print(f"  ticks per waypoint of a batch of 384 legs (64 worlds): {c['batch_ticks_per_waypoint']:.2f}")
    print("\none batched tick [us]      torch    numpy")
    for m, t in result["tick_cost_us"].items():
        print(f"  M = {m:>4} rows         {t['torch_us']:7.1f}  {t['numpy_us']:7.1f}")
    print(
        f"\nenv, N = {e['envs']} worlds   steps/s  steps/CPU-s   llc_error mean / p95 [mm]   ticks/waypoint"
    )
    for name in ("learned", "exact"):
        r = e[name]
        print(f"  {name:<17} {r['steps_per_s']:8.0f} {r['steps_per_cpu_s']:10.0f}        "
              f"{1000 * r['llc_error_mean_m']:6.2f} / {1000 * r['llc_error_p95_m']:6.2f}"
              f"          {r['ticks_per_waypoint']:.2f}")  # fmt: skip
    print(f"  learned / exact   {100 * e['ratio']:7.1f} % {100 * e['ratio_cpu']:9.1f} %   "
          f"(bar >= 50 %: {ok['throughput']})")  # fmt: skip
    return 0
