"""The ``hexsandbox`` command. Each subcommand lives in its own module, which provides
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only when needed so that
``hexsandbox --help`` is instant and ``serve`` does not pay for the trainer's imports."""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("hexsandbox.app.server", "run the browser sandbox: world, 3-D scene, editing, training"),
    "train": ("hexsandbox.learning.train",
              "train a high-level controller: the paper's DDPG or TD3 on the reward, DAgger from a teacher "
              "(the cell and stance networks), PPO or lookahead policy iteration on the stance network"),
    "eval": ("hexsandbox.evaluation.evaluate",
             "evaluate a policy on maps; print a table and how the episodes went (which clashes, "
             "which ran out of steps, how many low obstacles it stepped over, whether it shuffled in "
             "place) or JSON, draw a top view"),
    "plot": ("hexsandbox.evaluation.plot", "draw learning curves of training runs as PNG"),
    "ship": ("hexsandbox.evaluation.ship",
             "make a training run's policy the shipped one, with its evaluation"),
    "sweep": ("hexsandbox.learning.sweep", "grid or random search over training settings x seeds (Ray Tune)"),
    "sim2sim": ("hexsandbox.evaluation.sim2sim",
                "the controllers in the physics world (MuJoCo) beside the kinematic one, same episodes"),
    "robustness": ("hexsandbox.evaluation.robustness",
                   "how far each controller falls as the world stops being the model: randomized physics, "
                   "noisy perception"),
    "train-llc": ("hexsandbox.learning.llc_train", "train the learned low-level (leg) controller"),
    "bench": ("hexsandbox.bench", "benchmarks: env, geometry, hlc, llc, physics, serve"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hexsandbox",
        description="A hexapod with parallel legs that learns to walk to targets through obstacles. "
        "Run 'hexsandbox COMMAND --help' for the options of a command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == only:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if a in COMMANDS), None)
    args = build_parser(command).parse_args(argv)
    return int(importlib.import_module(COMMANDS[args.command][0]).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
