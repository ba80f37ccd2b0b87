"""``hexsandbox bench TARGET``: benchmarks, each in its own module with ``add_arguments`` and ``run``.

Figures are wall-clock on the machine that runs them; where a comparison matters, both sides run
in the same process, one after the other, so that the ratio is meaningful on a noisy machine.

The target's own options are parsed by the target's parser, built when it runs, so that only the
chosen target's module is imported (the serve benchmark pulls in the web stack) and the command
works the same from the shell and from code (``hexsandbox.cli.main(["bench", "env", "--json"])``).
"""

from __future__ import annotations

import argparse
import importlib

TARGETS = {
    "env": ("hexsandbox.bench.env", "HLC steps per second of the world at N = 1 and 64, and the time split"),
    "geometry": ("hexsandbox.bench.geometry", "clash tests, batched numpy vs pymunk: queries/s and ratio"),
    "physics": ("hexsandbox.bench.physics", "physics world (MuJoCo): HLC steps/s per core, real-time factor"),
    "hlc": ("hexsandbox.bench.hlc", "HLC policies: ms per act call (N = 1, batched) vs planner-step-local"),
    "llc": ("hexsandbox.bench.llc", "learned leg controller: foot error, ticks, cost, steps/s vs exact IK"),
    "serve": ("hexsandbox.bench.serve", "web app: scene update rate and step latency with clients connected"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    lines = "\n".join(f"  {name:<8} {help_text}" for name, (_, help_text) in TARGETS.items())
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = f"targets:\n{lines}\n\nRun 'hexsandbox bench TARGET --help' for a target's options."
    parser.add_argument("target", choices=sorted(TARGETS), metavar="TARGET", help="what to measure")
    parser.add_argument("options", nargs=argparse.REMAINDER, help="the target's options")


def target_parser(name: str) -> argparse.ArgumentParser:
    """The parser of one target's options (``hexsandbox bench NAME ...``)."""
    module, help_text = TARGETS[name]
    parser = argparse.ArgumentParser(prog=f"hexsandbox bench {name}", description=help_text)
    importlib.import_module(module).add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    options = target_parser(args.target).parse_args(args.options)
    return int(importlib.import_module(TARGETS[args.target][0]).run(options) or 0)
