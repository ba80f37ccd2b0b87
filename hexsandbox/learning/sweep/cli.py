"""``hexsandbox sweep``: its options and what it prints."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from hexsandbox.controllers.leg import LEG_CONTROLLERS
from hexsandbox.evaluation.evaluate import METRIC_KEYS
from hexsandbox.evaluation.parallel import RayMissingError
from hexsandbox.evaluation.plot import EPISODE_METRICS
from hexsandbox.learning.config import CONFIGS
from hexsandbox.learning.sweep.runner import run_sweep
from hexsandbox.learning.sweep.spec import build_spec, spec_hash
from hexsandbox.learning.sweep.summary import summarize, summary_table

EPILOG = """\
examples:
  hexsandbox sweep --config demo --grid reward=paper,deeploco --grid actor_lr=1e-4,1e-3 \\
      --seeds 0,1,2 --minutes 5 --out sweeps/lr
  hexsandbox sweep --config fast --sample actor_lr=loguniform:1e-5,1e-3 --samples 6 --episodes 300
  hexsandbox sweep --spec sweep.yaml          (a JSON or YAML mapping of the options, with _)

fields: --grid and --sample take the training arguments config, reward, density, leg_controller,
max_steps, or any TrainConfig field (hexsandbox train --fields), bare or as section.field; values
are parsed by the field's type. Values are comma-separated, or ;-separated when a value holds
commas itself (--grid 'hidden=256,256;512,512'). Distributions: choice:A,B,...  uniform:LO,HI
loguniform:LO,HI  randint:LO,HI (HI included), drawn from --sample-seed, so the same command
gives the same arms.

Each trial is one 'hexsandbox train' run in OUT/trials/<trial>/ (its metrics.jsonl records that
command), then scored by 'hexsandbox eval' of its --score-policy on --score-maps (with the step
limit it trained with). OUT/summary.md
gives each arm's mean ± 95 % t-interval across seeds, OUT/summary.png the training curves and the
scores; the best trial's directory is printed for 'hexsandbox ship'. Interrupted, the same command
resumes: finished trials are kept, unfinished ones continue from their checkpoint.pt.
Needs Ray: pip install 'hexsandbox[sweep]'. --address (or RAY_ADDRESS) runs it on a cluster, whose
nodes have hexsandbox[sweep] installed and OUT at the same path (a shared file system)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("--spec", metavar="FILE", help="a JSON or YAML spec; the options below override it")
    parser.add_argument("--config", choices=sorted(CONFIGS), help="the training preset (default paper)")
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="FIELD=V1,V2,...",
        help="a grid axis (repeatable): every combination is an arm",
    )
    parser.add_argument(
        "--sample",
        action="append",
        default=[],
        metavar="FIELD=DIST:ARGS",
        help="a randomly drawn field (repeatable): --samples draws per grid point",
    )
    parser.add_argument("--samples", type=int, help="random draws (arms) per grid point (default 1)")
    parser.add_argument("--sample-seed", type=int, help="seed of the random draws (default 0)")
    parser.add_argument(
        "--seeds", metavar="S1,S2,...", help="training seeds, each arm runs once per seed (default 0)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a fixed override for every trial, as hexsandbox train --set",
    )
    parser.add_argument("--minutes", type=float, help="budget of each trial: minutes of training")
    parser.add_argument("--episodes", type=int, help="budget of each trial: training episodes")
    parser.add_argument("--density", type=float, help="obstacles per m^2 of the training maps")
    parser.add_argument("--leg-controller", choices=LEG_CONTROLLERS, help="leg controller (default learned)")
    parser.add_argument("--max-steps", type=int, help="HLC steps before a training episode is truncated")
    parser.add_argument(
        "--score-maps",
        nargs="+",
        metavar="MAP",
        help="maps that score each trial, as hexsandbox eval --maps (default suite)",
    )
    parser.add_argument("--score-episodes", type=int, help="scoring episodes per trial (default 20)")
    parser.add_argument(
        "--score-metric",
        choices=METRIC_KEYS,
        help="the eval metric that ranks arms and trials (default success_rate)",
    )
    parser.add_argument(
        "--score-policy", choices=("best.pt", "final.pt"), help="the policy scored (default best.pt)"
    )
    parser.add_argument("--score-seed", type=int, help="seed of the scoring episodes (default 0)")
    parser.add_argument(
        "--curve",
        choices=EPISODE_METRICS,
        help="training-episode metric of the curves and the table (default return)",
    )
    parser.add_argument(
        "--window", type=int, help="episodes of the curves' moving average and the table (default 50)"
    )
    parser.add_argument("--out", help="the sweep directory (default sweeps/<config>-<hash of the spec>)")
    parser.add_argument("--concurrent", type=int, help="trials at a time (default: CPUs / --cpus-per-trial)")
    parser.add_argument(
        "--cpus-per-trial", type=float, default=1.0, help="CPUs Ray reserves per trial (default 1)"
    )
    parser.add_argument("--address", help="Ray cluster to run on (default: RAY_ADDRESS, else a local Ray)")
    parser.add_argument(
        "--summary", action="store_true", help="only (re)write the summary of OUT; run nothing"
    )
    parser.add_argument("--quiet", action="store_true", help="no Tune status table")


def run(args: argparse.Namespace) -> int:
    try:
        if args.summary:
            if not args.out:
                raise ValueError("--summary needs --out")
            summary = summarize(args.out)
        else:
            spec = build_spec(args)
            out = Path(args.out or Path("sweeps") / f"{spec['config']}-{spec_hash(spec)}")
            summary = run_sweep(
                spec, out, args.concurrent, args.address, args.cpus_per_trial, verbose=0 if args.quiet else 1
            )
    except (ValueError, OSError, RayMissingError) as err:
        print(f"hexsandbox sweep: {err}", file=sys.stderr)
        return 2
    print(summary_table(summary))
    print(f"\nsweep directory: {summary['sweep']} (summary.md, summary.json, summary.png)")
    if summary["best_trial"]:
        best = summary["best_trial"]
        print(f"best trial: {best}\n  ship it: hexsandbox ship {shlex.quote(best)}")
    failed = summary.get("failed", [])
    if failed:
        print(
            f"{len(failed)} trials did not finish: {', '.join(failed)}; run the same command again to "
            "resume them",
            file=sys.stderr,
        )
        return 1
    return 0
