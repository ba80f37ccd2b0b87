"""``hexsandbox bench TARGET``: benchmarks, each in its own module with ``add_arguments`` and ``run``.

Figures are wall-clock on the machine that runs them; where a comparison matters, both sides run
in the same process, one after the other, so that the ratio is meaningful on a noisy machine.
"""

from __future__ import annotations

import argparse
import importlib
import sys

TARGETS = {
    "env": ("hexsandbox.bench.env", "HLC steps per second of the world at N = 1 and 64, and the time split"),
    "llc": ("hexsandbox.bench.llc", "learned leg controller: foot error, ticks, cost, steps/s vs exact IK"),
    "serve": ("hexsandbox.bench.serve", "web app: scene update rate and step latency with clients connected"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # Only the chosen target's module is imported (the serve benchmark pulls in the web stack).
    chosen = next((a for a in sys.argv[1:] if a in TARGETS), None)
    sub = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    for name, (module, help_text) in TARGETS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            importlib.import_module(module).add_arguments(p)


def run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(TARGETS[args.target][0]).run(args) or 0)
