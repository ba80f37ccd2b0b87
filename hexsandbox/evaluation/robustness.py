"""``hexsandbox robustness``: how far each controller's figures fall as the world stops being the
model (issue 35, the sim-to-real gap), one perturbation at a time at each end of its range, all of
them at once, and nominal.

Two groups of conditions, each on the same maps and episode seeds for every policy:

- **physics** (MuJoCo, ``hexsandbox.physics``): ``nominal`` (the default ``PhysicsConfig``, no
  randomization); for each range of :class:`~hexsandbox.physics.randomize.PhysicsRandomization`
  (masses, friction, servo stiffness and damping, force limit, latency, contact softness), the
  world with that one parameter at its range's low end and at its high end and every other one
  nominal (an end equal to the nominal value is left out: it is the nominal row); and ``all at
  once``, every parameter drawn per episode from its whole range (``--randomize``'s draws).
- **perception** (the kinematic world, ``hexsandbox.world.perception``): ``exact`` (the true height
  map); each part of the noisy perception alone at its default (the pose estimate's drift, the depth
  noise, the occlusion behind taller cells with a 360° view, the camera's field of view, and the
  field of view with a single frame, no memory of what the camera saw before); and ``noisy``, all of
  them (``--perception noisy``).

A range's end is reached by a range of one value (``(v, v)``): the condition is a
``PhysicsRandomization`` like any other, so a row is what ``hexsandbox eval --world physics
--randomize`` would measure with those ranges. The defaults are the issue's bar: the suite's first
24 maps, 100 steps. Physics runs at some 15-20 HLC steps per second per core, so the whole physics
group (14 conditions) of one policy takes about 25 minutes on one core at the defaults; ``--episodes``
cuts it, ``--jobs 2`` runs two conditions side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

from tqdm import tqdm

GROUPS = ("physics", "perception")
DEFAULT_POLICIES = "shipped,rules,planner-step-local"
KEYS = ("success_rate", "targets_per_episode", "clash_rate", "fall_rate")


@dataclass(frozen=True)
class Condition:
    """One row: a world kind, its physics ranges (None: none drawn) and its perception."""

    group: str
    name: str
    world: str
    randomize: Any = None  # a PhysicsRandomization, or None
    perception: Any = "exact"  # "exact", or a PerceptionConfig


def _nominal_ranges() -> dict[str, tuple[float, float]]:
    """Each randomized parameter's nominal value, as a range of one value."""
    from hexsandbox.physics.config import PhysicsConfig

    base = PhysicsConfig()
    nominal = {
        "body_mass_scale": 1.0, "leg_mass_scale": 1.0, "friction": base.friction, "stiffness_scale": 1.0,
        "damping_scale": 1.0, "force_limit": base.force_limit,
        "latency": base.latency_ticks * base.control_period, "contact_timeconst": base.contact_solref[0],
    }  # fmt: skip
    return {k: (v, v) for k, v in nominal.items()}


def _value_text(field: str, value: float) -> str:
    if field == "force_limit":
        return f"{value / 1e3:g} kN"
    if field in ("latency", "contact_timeconst"):
        return f"{value * 1e3:g} ms"
    return f"{value:g}" if field == "friction" else f"x{value:g}"


def physics_conditions() -> list[Condition]:
    """The physics group (module docstring), in order: nominal, each end, all at once."""
    from hexsandbox.physics.randomize import PhysicsRandomization

    full = PhysicsRandomization()
    nominal = _nominal_ranges()
    if set(nominal) != {f.name for f in dataclasses.fields(full)}:  # a range added without its nominal value
        raise RuntimeError("robustness: every PhysicsRandomization range needs its nominal value here")
    out = [Condition("physics", "nominal", "physics", None)]
    for field in (f.name for f in dataclasses.fields(full)):
        for end, value in zip(("low", "high"), getattr(full, field), strict=True):
            if math.isclose(value, nominal[field][0]):
                continue
            ranges = PhysicsRandomization(**{**nominal, field: (value, value)})
            name = f"{field} {end} ({_value_text(field, value)})"
            out.append(Condition("physics", name, "physics", ranges))
    out.append(Condition("physics", "all at once (drawn per episode)", "physics", full))
    return out


def perception_conditions() -> list[Condition]:
    """The perception group (module docstring), in order: exact, each part alone, all of them."""
    from hexsandbox.world.perception import PerceptionConfig

    full = PerceptionConfig()
    quiet = PerceptionConfig(pose_sd_xy=0.0, pose_sd_yaw=0.0, depth_sd_2m=0.0, hfov=2 * math.pi,
                             occlusion=False)  # fmt: skip
    fov = f"field of view ({math.degrees(full.hfov):.0f} deg)"
    parts = {
        f"pose drift ({full.pose_sd_xy * 100:g} cm, {math.degrees(full.pose_sd_yaw):g} deg per step)":
            replace(quiet, pose_sd_xy=full.pose_sd_xy, pose_sd_yaw=full.pose_sd_yaw),
        f"depth noise ({full.depth_sd_2m * 100:g} cm at 2 m)": replace(quiet, depth_sd_2m=full.depth_sd_2m),
        "occlusion (a 360 deg view)": replace(quiet, occlusion=True),
        fov: replace(quiet, hfov=full.hfov),
        f"{fov}, no memory": replace(quiet, hfov=full.hfov, memory=False),
    }  # fmt: skip
    out = [Condition("perception", "exact", "kinematic")]
    out += [Condition("perception", name, "kinematic", perception=cfg) for name, cfg in parts.items()]
    out.append(Condition("perception", "noisy (all at once)", "kinematic", perception=full))
    return out


def conditions(groups: tuple[str, ...] = GROUPS) -> list[Condition]:
    """The conditions of ``groups``, physics first."""
    out = []
    if "physics" in groups:
        out += physics_conditions()
    if "perception" in groups:
        out += perception_conditions()
    return out


def _run_one(policy: str, cond: Condition, episodes: int, max_steps: int, seed: int,
             leg_controller: str) -> dict[str, Any]:  # fmt: skip
    """One policy in one condition: its figures (``KEYS`` and the rest of ``EvalResult.metrics``)."""
    from hexsandbox.controllers.policies import load_policy
    from hexsandbox.core.threads import set_threads
    from hexsandbox.evaluation.evaluate import evaluate
    from hexsandbox.evaluation.suite import suite_maps

    set_threads(1)
    t0 = time.perf_counter()
    result = evaluate(load_policy(policy), suite_maps(episodes), episodes, seed=seed, max_steps=max_steps,
                      leg_controller=leg_controller, world=cond.world,
                      randomize=cond.randomize if cond.randomize is not None else False,
                      perception=cond.perception)  # fmt: skip
    return {**result.metrics(), "wall_s": time.perf_counter() - t0}


def measure(policies: list[str], conds: list[Condition], episodes: int, max_steps: int, seed: int,
            leg_controller: str, jobs: int = 1, progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Every policy in every condition; JSON-ready: ``{"settings", "policies": {policy: {group:
    {condition: figures, with "success_vs_nominal"}}}}`` (the group's first row is its nominal)."""
    tasks = [(p, c) for p in policies for c in conds]
    args = [(p, c, episodes, max_steps, seed, leg_controller) for p, c in tasks]
    bar = tqdm(total=len(tasks), desc="robustness", unit="row", disable=not progress, file=sys.stderr)
    results: list[dict[str, Any]] = []
    if jobs <= 1:
        for a in args:
            results.append(_run_one(*a))
            bar.update()
    else:
        with ProcessPoolExecutor(jobs) as pool:
            for r in pool.map(_run_one, *zip(*args, strict=True)):
                results.append(r)
                bar.update()
    bar.close()
    out: dict[str, Any] = {p: {} for p in policies}
    for (p, c), r in zip(tasks, results, strict=True):
        rows = out[p].setdefault(c.group, {})
        nominal = next(iter(rows.values()), r)  # the group's first row
        ratio = r["success_rate"] / nominal["success_rate"] if nominal["success_rate"] > 0 else None
        rows[c.name] = {**r, "success_vs_nominal": ratio}
    settings = {"episodes": episodes, "max_steps": max_steps, "seed": seed,
                "maps": f"suite, first {episodes}", "leg_controller": leg_controller}  # fmt: skip
    return {"settings": settings, "policies": out}


def table(result: dict[str, Any]) -> str:
    """The result as Markdown: one table per group, a row per condition, per policy success /
    targets per episode / clash / fall."""
    policies = list(result["policies"])
    lines = []
    for group in GROUPS:
        if not any(group in result["policies"][p] for p in policies):
            continue
        names = list(next(result["policies"][p][group] for p in policies if group in result["policies"][p]))
        lines += ["", f"{group} (success / targets per episode / clash / fall):", "",
                  "| condition | " + " | ".join(policies) + " |",
                  "| --- |" + " --- |" * len(policies)]  # fmt: skip
        for name in names:
            cells = []
            for p in policies:
                m = result["policies"][p][group][name]
                cells.append(" / ".join(f"{m[k]:.2f}" for k in KEYS))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines).lstrip("\n")


def plot(result: dict[str, Any], path: str) -> None:
    """Success per condition, a bar per policy, one panel per group, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    policies = list(result["policies"])
    groups = [g for g in GROUPS if any(g in result["policies"][p] for p in policies)]
    fig, axes = plt.subplots(1, len(groups), figsize=(7 * len(groups), 5.5), squeeze=False)
    width = 0.8 / len(policies)
    for ax, group in zip(axes[0], groups, strict=True):
        names = list(result["policies"][policies[0]][group])
        for j, p in enumerate(policies):
            values = [result["policies"][p][group][n]["success_rate"] for n in names]
            ax.barh([i + j * width for i in range(len(names))], values, height=width, label=p)
        ax.set_yticks([i + width * (len(policies) - 1) / 2 for i in range(len(names))], names, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlim(0, 1.05)
        ax.set_xlabel("success (first target reached)")
        ax.set_title(group)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(policies), fontsize=9, frameon=False)
    s = result["settings"]
    fig.suptitle(f"robustness: {s['maps']} maps, {s['max_steps']} steps, seed {s['seed']}")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hexsandbox.controllers.leg import LEG_CONTROLLERS

    parser.description = (parser.description or "") + (
        ": each physics parameter at each end of its randomization range, all at once, and nominal (MuJoCo);"
        " each part of the noisy perception alone, all of them, and exact (the kinematic world)"
    )
    parser.add_argument(
        "--policies",
        default=DEFAULT_POLICIES,
        help=f"comma-separated policies (names as eval --policy takes; default {DEFAULT_POLICIES})",
    )
    parser.add_argument(
        "--groups",
        default=",".join(GROUPS),
        help="comma-separated: physics (needs the physics extra), perception (default both)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=24,
        help="episodes per row, on the suite's first maps (default 24, the issue's bar)",
    )
    parser.add_argument("--max-steps", type=int, default=100, help="HLC steps per episode (default 100)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the episodes' targets and draws (default 0)"
    )
    parser.add_argument("--leg-controller", choices=LEG_CONTROLLERS, default="learned")
    parser.add_argument(
        "--jobs", type=int, default=1, help="rows run side by side, one process each (default 1)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--plot", metavar="PNG", help="also draw success per condition to this file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from hexsandbox.controllers.policies import load_policy
    from hexsandbox.core.provenance import command_line

    groups = tuple(g.strip() for g in args.groups.split(",") if g.strip())
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        print(
            f"hexsandbox robustness: --groups takes {', '.join(GROUPS)}; got {args.groups!r}", file=sys.stderr
        )
        return 2
    if args.episodes < 1 or args.max_steps < 1 or args.jobs < 1:
        print("hexsandbox robustness: --episodes, --max-steps and --jobs must be >= 1", file=sys.stderr)
        return 2
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    for p in policies:  # refuse a bad name before any long run
        try:
            load_policy(p)
        except Exception as err:  # any failure to load is the user's to read
            print(f"hexsandbox robustness: policy {p!r}: {err}", file=sys.stderr)
            return 2
    if "physics" in groups:
        try:
            import mujoco  # noqa: F401
        except ImportError:
            print("hexsandbox robustness: the physics group needs MuJoCo: pip install 'hexsandbox[physics]' "
                  "(or --groups perception)", file=sys.stderr)  # fmt: skip
            return 2
    result = measure(policies, conditions(groups), args.episodes, args.max_steps, args.seed,
                     args.leg_controller, args.jobs, progress=not args.no_progress)  # fmt: skip
    result["command"] = command_line()
    if args.plot:
        plot(result, args.plot)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(table(result))
        if args.plot:
            print(f"\nplot: {args.plot}")
    return 0
