"""``hexsandbox ship RUN``: make a training run's policy the shipped one, with its provenance.

Copies the run's policy (``best.pt`` by default) to ``policies/hlc.pt`` after loading it strictly,
evaluates it on the standard suite (hand-made maps and map families, with per-family figures) and
on each hand-made map -- with its safety layer as shipped (``learned``) and, if it has one, the
network alone (``learned-network``); a stance policy also without its shield (``learned-no-shield``),
and the policy the run started from (``start``, a run's ``start.pt``, which ships beside it as
``policies/hlc-start.pt`` with ``hlc-start.json``: where it came from, run by run) -- and writes
``policies/hlc.json``:
the training command, config, reward, seed, git commit, wall time and episodes of the run, when
within it the policy was saved (``policy_saved``: time, episodes, transitions, the training return
and, with validation, the validation score that chose it), and the
evaluation figures (the keys of ``hexsandbox eval --json``), beside those of the baselines
(``hexsandbox.controllers.policies.BASELINES``: greedy and the planners) on the same episodes.
``--also NAME=MAPS`` evaluates the shipped policy on more maps (``eval --maps``'s names: the paper's
policy on open ground, ``empty=empty-1000..1099``), into ``evaluation.more``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from hexsandbox.controllers.ablation import AblatedPolicy
from hexsandbox.controllers.leg import make_leg_controller
from hexsandbox.controllers.policies import BASELINES, load_policy
from hexsandbox.controllers.safety import SafePolicy
from hexsandbox.controllers.stance_net import StanceActor
from hexsandbox.core.maps import builtin_map
from hexsandbox.core.paths import PACKAGE_DIR, SHIP_DIR
from hexsandbox.core.provenance import command_line, git_commit
from hexsandbox.core.robot import load_robot
from hexsandbox.evaluation.evaluate import evaluate, resolve_maps
from hexsandbox.evaluation.suite import HANDMADE, suite_maps

# The policy file's own record of the moment it was saved (``hexsandbox.learning.train``).
SNAPSHOT_KEYS = ("saved", "episodes", "env_steps", "mean_return", "validation_score")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="a training run directory (hexsandbox train --out)")
    parser.add_argument("--policy", default="best.pt", help="which policy of the run (default best.pt)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="suite episodes (default: the whole suite, one per map)")  # fmt: skip
    parser.add_argument(
        "--out",
        type=Path,
        default=None if SHIP_DIR is None else SHIP_DIR / "hlc.pt",
        help="where to ship it (default: the source checkout's policies/hlc.pt, or "
        "HEXSANDBOX_POLICIES/hlc.pt; required when hexsandbox is installed, not run from a checkout)",
    )
    parser.add_argument(
        "--train-command",
        default=None,
        help="the run's training command, for runs whose metrics do not record it",
    )
    parser.add_argument("--no-baselines", action="store_true", help="skip evaluating the baselines")
    parser.add_argument(
        "--also", action="append", default=[], metavar="NAME=MAPS",
        help="also evaluate the shipped policy on these maps (as eval --maps names them, space-separated), "
        "recorded under evaluation.more.NAME; repeatable: --also empty=empty-1000..1099 --also ho=held-out",
    )  # fmt: skip
    parser.add_argument("--baselines", default=",".join(BASELINES),
                        help="baselines to evaluate beside it, comma-separated (default: all of "
                             f"{','.join(BASELINES)}; also 'cells', the cell network with its joint "
                             "reading, policies/hlc-cells.pt)")  # fmt: skip


def _run_lines(run: Path) -> tuple[dict[str, Any], dict[str, Any] | None]:
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    starts = [line for line in lines if line["type"] == "start"]
    ends = [line for line in lines if line["type"] == "end"]
    if not starts:
        raise ValueError(f"{run / 'metrics.jsonl'} has no start line: not a training run")
    return starts[0], (ends[-1] if ends else None)


def _provenance(path: Path) -> dict[str, Any] | None:
    """Where a policy file came from: the start and end lines of its training run (when it lies in
    a run directory), else the metadata file beside it (a shipped policy's ``.json``), else None."""
    if (path.parent / "metrics.jsonl").exists():
        start, end = _run_lines(path.parent)
        keys = ("command", "config", "reward", "seed", "init_from", "git_commit", "time")
        before = Path(start["init_from"]) if start.get("init_from") else None
        return {"run": {k: start.get(k) for k in keys},
                "end": None if end is None else {k: end.get(k) for k in ("episodes", "env_steps", "wall_s")},
                "policy": path.name, "made_by": None if before is None else _provenance(before)}  # fmt: skip
    if path.with_suffix(".json").exists():
        return json.loads(path.with_suffix(".json").read_text())
    return None


# what may be evaluated beside a shipped policy: the baselines and the cell policy with its joint
# reading (``cells``, policies/hlc-cells.pt: the stance network's teacher)
COMPARED = (*BASELINES, "cells")


def ship(
    run: Path,
    policy_name: str,
    out: Path,
    episodes: int | None,
    command: str | None,
    baselines: bool | tuple[str, ...],
    also: dict[str, str] | None = None,
) -> dict:
    """Ship ``run / policy_name`` as ``out``; ``baselines``: True (all of ``BASELINES``), False
    (none) or the names to evaluate beside it; ``also``: name -> maps (``eval --maps``'s names,
    space-separated) the shipped policy is evaluated on too."""
    if baselines is True:
        baselines = BASELINES
    unknown = [b for b in baselines or () if b not in COMPARED]
    if unknown:
        raise ValueError(f"unknown baselines {unknown}; choose from {list(COMPARED)}")
    start, end = _run_lines(run)
    source = run / policy_name
    learned = load_policy(source)  # with its safety layer; refuses a bad file before anything is written
    command = command or start.get("command")
    if not command:
        raise ValueError(f"{run}: its metrics do not record the training command; pass --train-command")
    # each named map set resolved before anything runs, so that a bad name is refused at once
    more_maps = {name: (spec, resolve_maps(spec.split(), None, 0, 0.0))
                 for name, spec in (also or {}).items()}  # fmt: skip
    controller = make_leg_controller(start["leg_controller"], load_robot())
    started = run / "start.pt" if (run / "start.pt").exists() else None  # the policy the run started from
    rows: dict[str, Any] = {"learned": learned}
    if isinstance(learned, SafePolicy):  # the same file without its safety layer
        rows["learned-network"] = learned.policy
    if isinstance(getattr(learned, "actor", None), StanceActor):  # the network's own choice, unshielded
        rows["learned-no-shield"] = AblatedPolicy(learned, joint=False)
    if started is not None:
        rows["start"] = load_policy(started)
    rows.update({name: load_policy(name) for name in baselines or ()})
    suite, figures = suite_maps(episodes), {}
    episodes = len(suite)
    for name, policy in rows.items():
        row = {"suite": evaluate(policy, suite, episodes, leg_controller=controller).metrics(by_family=True)}
        for map_name in HANDMADE:
            row[map_name] = evaluate(policy, [builtin_map(map_name)], 1, leg_controller=controller).metrics()
        figures[name] = row
        m = row["suite"]
        print(f"{name}: suite success {m['success_rate']:.2f}, clash {m['clash_rate']:.2f}", file=sys.stderr)
    more = {}
    for name, (spec, maps) in more_maps.items():
        m = evaluate(learned, maps, leg_controller=controller).metrics(by_family=True)
        more[name] = {"maps": spec, "figures": m}
        print(f"learned on {name}: success {m['success_rate']:.2f}, clash {m['clash_rate']:.2f}",
              file=sys.stderr)  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    start_meta = None
    if started is not None:  # shipped beside it, with its own provenance, before hlc.json is replaced
        start_out = out.with_name(f"{out.stem}-start.pt")
        start_meta = {"policy": start_out.name, "started_from_file": start.get("init_from"),
                      "made_by": _provenance(Path(start["init_from"])) if start.get("init_from") else None,
                      "figures": figures.get("start")}  # fmt: skip
        shutil.copyfile(started, start_out)
        start_out.with_suffix(".json").write_text(json.dumps(start_meta, indent=1) + "\n")
    shutil.copyfile(source, out)
    meta = {
        "policy": out.name,
        "source": str(source),
        "training": {
            "command": command,
            "config": start["config"],
            "reward": start["reward"],
            "seed": start["seed"],
            "leg_controller": start["leg_controller"],
            "density": start["density"],
            "max_steps": start["max_steps"],
            "git_commit": start.get("git_commit"),
            "started": start.get("time"),
            "wall_minutes": None if end is None else round(end["wall_s"] / 60, 2),
            "episodes": None if end is None else end["episodes"],
            "env_steps": None if end is None else end["env_steps"],
            # When the shipped policy was saved within the run (best.pt: the best so far).
            "policy_saved": {k: learned.run[k] for k in SNAPSHOT_KEYS if k in learned.run},
            "started_from": None if start_meta is None else start_meta["policy"],
        },
        "evaluation": {
            "suite": f"hexsandbox.evaluation.suite: {episodes} episodes "
            "(the hand-made maps, then the map families in turn; 'families': per family)",
            "handmade": "one episode on each hand-made map",
            "figures": figures,
            **({"more": more} if more else {}),
            "shipped_by": command_line(),
            "shipped_at_commit": git_commit(),
        },
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def _also(item: str) -> tuple[str, str]:
    name, sep, maps = item.partition("=")
    if not sep or not name.strip() or not maps.strip():
        raise ValueError(f"--also expects NAME=MAPS, got {item!r}")
    return name.strip(), maps.strip()


def run(args: argparse.Namespace) -> int:
    if args.out is None:  # never into the installed package's own policies/ (site-packages)
        print(
            f"hexsandbox ship: hexsandbox is installed ({PACKAGE_DIR}), not run from a source checkout: "
            "pass --out FILE.pt, set HEXSANDBOX_POLICIES, or run it from a clone (pip install -e .)",
            file=sys.stderr,
        )
        return 2
    try:
        baselines = () if args.no_baselines else tuple(b for b in args.baselines.split(",") if b)
        also = dict(_also(item) for item in args.also)
        ship(args.run, args.policy, args.out, args.episodes, args.train_command, baselines, also)
    except (ValueError, OSError) as err:
        print(f"hexsandbox ship: {err}", file=sys.stderr)
        return 2
    print(f"shipped {args.run / args.policy} as {args.out} (metadata in {args.out.with_suffix('.json')})")
    return 0
