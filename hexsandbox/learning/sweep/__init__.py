"""``hexsandbox sweep``: a grid or random search over training settings x seeds, on Ray Tune.

Each trial is one ``hexsandbox train`` run (:func:`hexsandbox.learning.train.train`: the same
metrics, checkpoints and validation), then scored by ``hexsandbox eval`` on the scoring maps. An
*arm* is one setting of the searched fields; every arm runs once per seed, and the summary gives
each arm's mean and 95 % t-interval across its seeds. Ray is an optional extra
(``pip install 'hexsandbox[sweep]'``); ``--address`` (or ``RAY_ADDRESS``) runs the trials on a
cluster, otherwise a local Ray is started (``hexsandbox.evaluation.parallel.init_ray``).

The sweep directory holds everything:

- ``sweep.json``: the spec (arms, seeds, budget, scoring) and the command;
- ``trials/<trial>/``: each trial's run directory (metrics.jsonl, checkpoint.pt, best.pt, final.pt,
  config.json), its ``trial.json`` (settings) and, once done, ``score.json`` (its evaluation);
- ``summary.md``, ``summary.json``, ``summary.png``: the table, the numbers, the curves and scores;
- ``ray/``: Tune's own records, one experiment per session.

Resuming is the sweep's own bookkeeping, not Tune's restore: the same command again (the spec
must be the same, or it is refused) skips the trials with a ``score.json``, scores those that
finished training, resumes the others from their ``checkpoint.pt`` with what is left of their
budget (the metrics lines written after that checkpoint are dropped, since that work is redone)
and starts the rest afresh.

The parts: :mod:`~hexsandbox.learning.sweep.spec` (the searched fields, arms, trials, spec files),
:mod:`~hexsandbox.learning.sweep.runner` (a trial, resuming, Ray Tune),
:mod:`~hexsandbox.learning.sweep.summary` (statistics, table, plots) and
:mod:`~hexsandbox.learning.sweep.cli` (the command's options and output).
"""

from hexsandbox.learning.sweep.cli import add_arguments, run
from hexsandbox.learning.sweep.runner import prepare, run_sweep, run_trial, trial_command, trial_state
from hexsandbox.learning.sweep.spec import (
    DEFAULTS,
    SPEC_KEYS,
    build_spec,
    check_spec,
    load_spec_file,
    make_arms,
    make_trials,
    parse_grid,
    parse_sample,
)
from hexsandbox.learning.sweep.summary import summarize, summary_table, t_interval

__all__ = [
    "DEFAULTS",
    "SPEC_KEYS",
    "add_arguments",
    "build_spec",
    "check_spec",
    "load_spec_file",
    "make_arms",
    "make_trials",
    "parse_grid",
    "parse_sample",
    "prepare",
    "run",
    "run_sweep",
    "run_trial",
    "summarize",
    "summary_table",
    "t_interval",
    "trial_command",
    "trial_state",
]
