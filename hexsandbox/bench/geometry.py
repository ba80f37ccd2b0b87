"""``hexsandbox bench geometry``: the world's batched numpy clash tests against pymunk doing the same.

The workload is real: N worlds (1 and 64) on random maps at the env's default density, walked by
the greedy baseline with exact IK; after a few warm-up steps, every call the world makes to
``geometry.segment_hits``, ``disc_hits`` and ``footprint_hits`` during ``--steps`` HLC steps is
recorded with its arguments (the obstacles as the world culled them). One query is one capsule,
one body disc or one foothold. Then both sides answer the recorded queries, in alternating rounds
of the same process (``--seconds`` each in all):

- numpy: the recorded calls replayed, batched as the world makes them;
- pymunk: each recorded world's obstacles as a pymunk ``Space``, built outside the timing (as a
  pymunk world would build them once per map); per query one Space query (``shape_query`` with the
  capsule's ground projection, ``point_query`` within the foot margin or body radius) and, for a
  candidate whose top + radius the capsule rises above, the part below re-tested against that
  shape (``point_query`` and ``segment_query``), the same geometry as geometry.py's docstring.

Queries/s are per wall-clock second, and the ratio also per CPU second of this process (steadier
when other work shares the machine). It also reports on how many queries the two answered
differently: none are expected, except on contact to within rounding
(``tests/test_geometry_oracle.py`` holds the exact comparison).
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexsandbox.controllers.greedy import Greedy
from hexsandbox.env import HexapodNavVectorEnv
from hexsandbox.world import geometry
from hexsandbox.world.obstacles import CYLINDER, Obstacles

try:
    import pymunk
except ImportError:  # pymunk is in the test extra only: --help works without it, run() says what is missing
    pymunk = None

NEEDS_PYMUNK = "hexsandbox bench geometry needs pymunk: pip install pymunk (it is in the test extra)"

FUNCTIONS = ("segment_hits", "disc_hits", "footprint_hits")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--sizes", default="1,64", help="comma-separated numbers of worlds (default 1,64)")
    parser.add_argument(
        "--steps", type=int, default=3, help="HLC steps whose queries are recorded (default 3)"
    )
    parser.add_argument(
        "--seconds", type=float, default=3.0, help="timed seconds per side and size (default 3)"
    )
    parser.add_argument("--seed", type=int, default=0)


@dataclass
class Call:
    """One recorded call of a geometry function: its name, arguments and answer."""

    name: str
    args: tuple[Any, ...]
    answer: np.ndarray

    @property
    def queries(self) -> int:
        return int(self.answer.size)


def record(n: int, steps: int, seed: int, warmup: int = 3) -> list[Call]:
    """The clash-test calls of ``steps`` HLC steps of ``n`` worlds, after ``warmup`` steps."""
    env = HexapodNavVectorEnv(n, leg_controller="exact", seed=seed)
    policy = Greedy(env.core.robot)
    obs, _ = env.reset(seed=seed)
    for _ in range(warmup):
        obs, *_ = env.step(policy.act(obs))
    calls: list[Call] = []
    saved = {name: getattr(geometry, name) for name in FUNCTIONS}

    def wrap(name: str, fn: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
        signature = inspect.signature(fn)

        def inner(*args: Any, **kwargs: Any) -> np.ndarray:
            out = fn(*args, **kwargs)
            bound = signature.bind(*args, **kwargs)  # positional, in the signature's order
            calls.append(Call(name, tuple(bound.arguments.values()), out))
            return out

        return inner

    for name, fn in saved.items():
        setattr(geometry, name, wrap(name, fn))
    try:
        for _ in range(steps):
            action = policy.act(obs)
            obs, *_ = env.step(action)
    finally:
        for name, fn in saved.items():
            setattr(geometry, name, fn)
    return calls


class PymunkWorlds:
    """The obstacles of each row of recorded ``Obstacles`` as a pymunk Space (identical rows share
    one), and the clash tests answered one query at a time with pymunk's queries."""

    def __init__(self) -> None:
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)  # carries the query shapes
        self.everything = pymunk.ShapeFilter()
        self._spaces: dict[bytes, pymunk.Space] = {}
        self.meta: dict[pymunk.Shape, tuple[int, float]] = {}  # shape -> (source index, height)

    def spaces(self, obs: Obstacles) -> list[pymunk.Space]:
        """One Space per world of ``obs``, built on first sight of its obstacles."""
        out = []
        for i in range(obs.n):
            used = obs.valid[i]
            key = b"".join(
                a[i][used].tobytes()
                for a in (obs.kind, obs.source, obs.center, obs.yaw, obs.half, obs.height)
            )
            if key not in self._spaces:
                space = pymunk.Space()
                for m in np.flatnonzero(used):
                    x, y = obs.center[i, m]
                    hx, hy = obs.half[i, m]
                    if obs.kind[i, m] == CYLINDER:
                        shape = pymunk.Circle(space.static_body, float(hx), (float(x), float(y)))
                    else:
                        place = pymunk.Transform.translation(float(x), float(y)).rotated(float(obs.yaw[i, m]))
                        box = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
                        shape = pymunk.Poly(space.static_body, [(float(u), float(v)) for u, v in box], place)
                    space.add(shape)
                    self.meta[shape] = (int(obs.source[i, m]), float(obs.height[i, m]))
                self._spaces[key] = space
            out.append(self._spaces[key])
        return out

    def _capsule(self, p: tuple[float, float], q: tuple[float, float], r: float) -> pymunk.Shape:
        if p == q:
            return pymunk.Circle(self.body, r, p)
        return pymunk.Segment(self.body, p, q, r)

    def segment(self, space: pymunk.Space, a: np.ndarray, b: np.ndarray, r: float) -> int:
        """The lowest source index of an obstacle the capsule ``a -> b`` ``(3,)`` of radius ``r``
        touches, or -1."""
        p, q = (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
        best = -1
        for info in space.shape_query(self._capsule(p, q, r)):
            source, height = self.meta[info.shape]
            if best != -1 and source > best:
                continue
            top = height + r
            za, zb = float(a[2]), float(b[2])
            if max(za, zb) <= top:  # all of it below the top: the plan test was the whole test
                best = source
            elif min(za, zb) <= top:  # the part below the top, re-tested against this shape
                t = (top - za) / (zb - za)
                c = (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))
                lo, hi = (p, c) if za <= top else (c, q)
                shape = info.shape
                if shape.point_query(lo).distance <= r or shape.segment_query(lo, hi, r) is not None:
                    best = source
        return best

    def within(self, space: pymunk.Space, xy: np.ndarray, distance: float, above: float = -np.inf) -> int:
        """The lowest source index of an obstacle taller than ``above`` whose footprint is within
        ``distance`` of the ground point ``xy`` ``(2,)``, or -1."""
        best = -1
        for info in space.point_query((float(xy[0]), float(xy[1])), distance, self.everything):
            source, height = self.meta[info.shape]
            if height > above and (best == -1 or source < best):
                best = source
        return best

    def answer(self, call: Call, spaces: list[pymunk.Space]) -> np.ndarray:
        """The recorded ``call`` answered query by query; same shape as its answer."""
        out = np.empty_like(call.answer)
        if call.name == "segment_hits":
            obs, a, b, radius = call.args
            r = np.broadcast_to(np.asarray(radius, dtype=float), (a.shape[1],))
            for i, space in enumerate(spaces):
                for j in range(a.shape[1]):
                    out[i, j] = self.segment(space, a[i, j], b[i, j], float(r[j]))
        elif call.name == "disc_hits":
            obs, centre, radius, z_bottom = call.args
            for i, space in enumerate(spaces):
                out[i] = self.within(space, centre[i], float(radius), float(z_bottom[i]))
        else:
            obs, xy, margin = call.args
            for i, space in enumerate(spaces):
                for j in range(xy.shape[1]):
                    out[i, j] = self.within(space, xy[i, j], float(margin))
        return out


def _replay_numpy(calls: list[Call]) -> None:
    for call in calls:
        getattr(geometry, call.name)(*call.args)


def bench_size(n: int, steps: int, seconds: float, seed: int, rounds: int = 4) -> dict[str, Any]:
    """Queries/s of both sides on the recorded queries of ``steps`` HLC steps of ``n`` worlds."""
    calls = record(n, steps, seed)
    worlds = PymunkWorlds()
    spaces = [worlds.spaces(call.args[0]) for call in calls]  # built once, outside the timing
    answers = [worlds.answer(call, s) for call, s in zip(calls, spaces, strict=True)]
    differ = sum(int((ans != call.answer).sum()) for ans, call in zip(answers, calls, strict=True))
    hits = sum(int((call.answer >= 0).sum()) for call in calls)
    queries = sum(call.queries for call in calls)
    by_kind = {name: sum(c.queries for c in calls if c.name == name) for name in FUNCTIONS}

    def pymunk_pass() -> None:
        for call, s in zip(calls, spaces, strict=True):
            worlds.answer(call, s)

    timed = {"numpy": [0, 0.0, 0.0], "pymunk": [0, 0.0, 0.0]}  # passes, wall seconds, CPU seconds
    for _ in range(rounds):  # alternate, so that both sides see the same machine load
        for side, run_pass in (("numpy", lambda: _replay_numpy(calls)), ("pymunk", pymunk_pass)):
            t0, c0 = time.perf_counter(), time.process_time()
            while True:
                run_pass()
                timed[side][0] += 1
                if time.perf_counter() - t0 >= seconds / rounds:
                    break
            timed[side][1] += time.perf_counter() - t0
            timed[side][2] += time.process_time() - c0
    rate = {side: passes * queries / wall for side, (passes, wall, _) in timed.items()}
    cpu_rate = {side: passes * queries / cpu for side, (passes, _, cpu) in timed.items()}
    return {
        "queries_per_step": queries / steps,
        "queries_per_step_by_function": {k: v / steps for k, v in by_kind.items()},
        "calls_per_step": len(calls) / steps,
        "numpy_queries_per_s": rate["numpy"],
        "pymunk_queries_per_s": rate["pymunk"],
        "ratio": rate["numpy"] / rate["pymunk"],
        "ratio_cpu": cpu_rate["numpy"] / cpu_rate["pymunk"],  # per CPU second: steadier on a shared machine
        "answers_differ": differ,
        "hits": hits,
        "queries": queries,
        "timed_s": {side: wall for side, (_, wall, _) in timed.items()},
    }


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _machine() -> dict[str, Any]:
    return {
        "date": datetime.date.today().isoformat(),
        "cpu": _cpu_name(),
        "cpu_cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pymunk": pymunk.version,
    }


def bench(sizes: list[int], steps: int, seconds: float, seed: int) -> dict[str, Any]:
    result: dict[str, Any] = {"machine": _machine(), "steps": steps, "seed": seed, "sizes": {}}
    for n in sizes:
        result["sizes"][str(n)] = bench_size(n, steps, seconds, seed)
    return result


def run(args: argparse.Namespace) -> int:
    if pymunk is None:
        raise SystemExit(NEEDS_PYMUNK)
    sizes = [int(s) for s in args.sizes.split(",")]
    result = bench(sizes, args.steps, args.seconds, args.seed)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    m = result["machine"]
    steps = f"{args.steps} HLC step{'s' * (args.steps != 1)}"
    print(f"hexsandbox bench geometry — clash queries of {steps} (greedy, exact IK), numpy batched vs pymunk")
    print(f"{m['date']}, {m['cpu']} ({m['cpu_cores']} cores), numpy {m['numpy']}, pymunk {m['pymunk']}")
    for n, r in result["sizes"].items():
        per = r["queries_per_step_by_function"]
        print(f"\nN = {n}: {r['queries_per_step']:,.0f} queries per HLC step in {r['calls_per_step']:.0f} "
              f"calls (capsules {per['segment_hits']:,.0f}, body discs {per['disc_hits']:,.0f}, "
              f"footholds {per['footprint_hits']:,.0f})")  # fmt: skip
        print(f"  numpy (batched)     {r['numpy_queries_per_s']:>12,.0f} queries/s")
        print(f"  pymunk (per query)  {r['pymunk_queries_per_s']:>12,.0f} queries/s")
        print(f"  ratio numpy / pymunk {r['ratio']:>10.1f} x   ({r['ratio_cpu']:.1f} x per CPU second)")
        print(f"  answers differ on {r['answers_differ']} of {r['queries']:,} queries ({r['hits']:,} hits)")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
