"""``hexsandbox sim2sim``: the controllers in the physics world beside the kinematic one (SPEC §7,
the paper's V-REP step before the real robot).

Each policy (the shipped HLC and the baselines) runs the same episodes, on the same maps with the
same seeds, once in the kinematic world and once in MuJoCo (``hexsandbox.physics``), with the same
leg controller (the shipped LLC by default). Printed side by side: success, targets per episode,
clash rate by cause, the share of episodes with the same outcome (the first target reached or not,
and how the episode ended: the clash's cause or the step limit), and what only physics measures
(``hexsandbox.evaluation.physics_metrics``): stance-foot slip per step, the body's height and pose
error against the kinematic world's prediction from the same state, the LLC's tracking error under
load (beside the toy world's LLC error and the paper's 0.0403 m from V-REP), the peak actuator
force, and the CPU time per HLC step in each world. Then each episode whose outcome differs, with
what ended it in physics and how far each world's body was from the target it pursued at the end.

Physics is about 25 times slower than the kinematic world, so the default is a part of the suite:
its first 12 maps (the four hand-made ones and eight random ones), 60 steps each.

``--randomize``: the physics episodes with randomized physics (``hexsandbox.physics.randomize``:
episode ``k``'s parameters drawn from ``(seed, k)``), listed in the JSON under ``physics_draws``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from typing import Any

from hexsandbox.controllers.leg import LEG_CONTROLLERS, make_leg_controller
from hexsandbox.controllers.policies import load_policy
from hexsandbox.core.robot import load_robot
from hexsandbox.evaluation.episodes import EpisodeSummary
from hexsandbox.evaluation.evaluate import EvalResult, evaluate
from hexsandbox.evaluation.suite import suite_maps
from hexsandbox.physics.randomize import episode_draws

PAPER_LLC_ERROR = 0.0403  # the paper's mean LLC error in V-REP [m]
DEFAULT_POLICIES = "shipped,planner,greedy"


def outcome(e: EpisodeSummary) -> str:
    """How an episode went, for comparing worlds: first target reached or not, and how it ended."""
    first = "target" if e.targets >= 1 else "no target"
    return f"{first}, {e.cause if e.event else 'step limit'}"


def compare(kin: EvalResult, phys: EvalResult, cpu: dict[str, float]) -> dict[str, Any]:
    """The figures of one policy in both worlds (module docstring), as one JSON-ready dict; ``cpu``:
    each world's CPU seconds per HLC step over its whole run (policy, world and task)."""
    pairs = list(zip(kin.episodes, phys.episodes, strict=True))
    same = [outcome(a) == outcome(b) for a, b in pairs]
    rows = {
        name: {
            **result.metrics(),
            "clashes_by_cause": dict(Counter(e.cause for e in result.episodes if e.event)),
            "run_cpu_per_step_s": cpu[name],
        }
        for name, result in (("kinematic", kin), ("physics", phys))
    }
    differing = [
        {"episode": k, "map": a.map_name, "kinematic": outcome(a), "physics": outcome(b),
         "physics_detail": b.detail, "kinematic_steps": a.steps, "physics_steps": b.steps,
         "kinematic_distance_m": a.distance, "physics_distance_m": b.distance}
        for k, ((a, b), s) in enumerate(zip(pairs, same, strict=True)) if not s
    ]  # fmt: skip
    return {**rows, "same_outcome": sum(same) / len(same), "differing": differing}


def timed_evaluate(*args: Any, **kwargs: Any) -> tuple[EvalResult, float]:
    """:func:`evaluate`'s result and the CPU seconds per HLC step of the whole run."""
    t = time.process_time()
    result = evaluate(*args, **kwargs)
    return result, (time.process_time() - t) / max(sum(e.steps for e in result.episodes), 1)


def table(rows: dict[str, dict[str, Any]]) -> str:
    """The markdown table of :func:`compare`'s rows, one line per policy and world."""
    head = ("policy", "world", "success", "targets/ep", "clash", "same outcome", "slip mean / p95 [mm]",
            "height err [mm]", "pose err mean / p95 [mm]", "tracking mean / p95 [mm]", "peak force [kN]",
            "CPU / HLC step [ms]")  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for policy, r in rows.items():
        for world in ("kinematic", "physics"):
            m = r[world]
            same = f"{r['same_outcome']:.0%}" if world == "physics" else ""
            cells = [policy, world, f"{m['success_rate']:.0%}", f"{m['targets_per_episode']:.2f}",
                     f"{m['clash_rate']:.0%}", same]  # fmt: skip
            if world == "physics":
                cells += [
                    f"{1e3 * m['slip_mean_m']:.1f} / {1e3 * m['slip_p95_m']:.1f}",
                    f"{1e3 * m['height_error_mean_m']:.2f}",
                    f"{1e3 * m['pose_error_mean_m']:.1f} / {1e3 * m['pose_error_p95_m']:.1f}",
                    f"{1e3 * m['tracking_mean_m']:.2f} / {1e3 * m['tracking_p95_m']:.2f}",
                    f"{m['peak_force_n'] / 1e3:.2f}",
                ]
            else:  # the toy world's LLC error beside physics' tracking; no slip, no forces
                llc = f"{1e3 * m['llc_error_mean']:.2f} (LLC error)"
                cells += ["0 (by construction)", "0", "0", llc, "—"]
            cells.append(f"{1e3 * m['run_cpu_per_step_s']:.1f}")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def details(rows: dict[str, dict[str, Any]]) -> str:
    """Clashes by cause in each world and the episodes whose outcome differs, as text."""
    out = []
    for policy, r in rows.items():
        out.append(f"{policy}:")
        for world in ("kinematic", "physics"):
            causes = ", ".join(f"{n} {c}" for c, n in sorted(r[world]["clashes_by_cause"].items())) or "none"
            out.append(f"  clashes, {world}: {causes}")
        for d in r["differing"]:
            why = f" ({d['physics_detail']})" if d["physics_detail"] else ""
            out.append(f"  episode {d['episode']} ({d['map']}): kinematic '{d['kinematic']}' in "
                       f"{d['kinematic_steps']} steps, {d['kinematic_distance_m']:.2f} m from its target; "
                       f"physics '{d['physics']}' in {d['physics_steps']} steps, "
                       f"{d['physics_distance_m']:.2f} m{why}")  # fmt: skip
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policies", default=DEFAULT_POLICIES,
        help=f"comma-separated policies, as eval's --policy (default {DEFAULT_POLICIES})",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=12, help="the suite's first N maps (default 12)")
    parser.add_argument("--max-steps", type=int, default=60, help="HLC steps per episode (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the random targets")
    parser.add_argument("--leg-controller", default="learned", choices=LEG_CONTROLLERS,
                        help="the learned LLC (default) or exact IK")  # fmt: skip
    parser.add_argument("--num-envs", type=int, default=12, help="worlds stepped together")
    parser.add_argument("--randomize", action="store_true",
                        help="randomized physics: each episode's parameters drawn from its seed")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    names = [n.strip() for n in args.policies.split(",") if n.strip()]
    try:
        policies = [load_policy(name) for name in names]
        controller = make_leg_controller(args.leg_controller, load_robot())
        maps = suite_maps(args.episodes)
        from hexsandbox.physics import require_mujoco

        require_mujoco()
    except (ValueError, OSError, ImportError) as err:
        print(f"hexsandbox sim2sim: {err}", file=sys.stderr)
        return 2
    rows = {}
    for name, policy in zip(names, policies, strict=True):
        runs = {
            world: timed_evaluate(
                policy, maps, args.episodes, seed=args.seed, leg_controller=controller,
                max_steps=args.max_steps, num_envs=args.num_envs, world=world,
                randomize=args.randomize and world == "physics",
            )
            for world in ("kinematic", "physics")
        }  # fmt: skip
        rows[name] = compare(runs["kinematic"][0], runs["physics"][0], {w: r[1] for w, r in runs.items()})
        if args.randomize:  # each episode's drawn physics, a function of its seed alone
            n = len(runs["physics"][0].episodes)
            rows[name]["physics_draws"] = episode_draws(args.seed, n)
        print(f"sim2sim: {name} done", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    randomized = ", randomized physics" if args.randomize else ""
    print(f"sim2sim: the suite's first {args.episodes} maps, up to {args.max_steps} steps, seed {args.seed}, "
          f"leg controller {args.leg_controller}{randomized}; CPU per HLC step over the whole run "
          f"(policy, world, task); "
          f"the paper's LLC error in V-REP: {1e3 * PAPER_LLC_ERROR:.1f} mm\n")  # fmt: skip
    print(table(rows))
    print()
    print(details(rows))
    return 0
