"""The sweep's runner: each trial one ``hexsandbox train`` run, scored by ``hexsandbox eval``, on
Ray Tune; resuming an interrupted sweep from its own records."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hexsandbox.controllers.policies import load_policy
from hexsandbox.core.checkpoint import load_checkpoint
from hexsandbox.core.provenance import command_line
from hexsandbox.evaluation.evaluate import evaluate, resolve_maps
from hexsandbox.evaluation.parallel import import_ray, init_ray
from hexsandbox.evaluation.plot import read_metrics
from hexsandbox.learning.command import train_command
from hexsandbox.learning.config import get_config, override
from hexsandbox.learning.sweep.spec import SPEC_KEYS, make_trials
from hexsandbox.learning.sweep.summary import summarize
from hexsandbox.learning.train import TRAIN_KIND, train

# --- one trial (runs on a Ray worker) -----------------------------------------------------------


def trial_command(trial: dict[str, Any], resume: str | None = None) -> list[str]:
    """The ``hexsandbox train`` command that is this trial (or its resumed session, whose settings
    come from the checkpoint): the provenance its run records."""
    budget = {"minutes": trial["minutes"], "episodes": trial["episodes"]}
    if resume is not None:
        return train_command(trial["dir"], resume=resume, **budget)
    return train_command(
        trial["dir"],
        config=trial["config"],
        reward=trial["reward"],
        seed=trial["seed"],
        density=trial["density"],
        leg_controller=trial["leg_controller"],
        max_steps=trial["max_steps"],
        overrides=trial["set"],
        **budget,
    )


def trial_state(run: Path) -> str:
    """``"scored"`` (score.json written), ``"trained"`` (the last session ended by its budget),
    ``"resumable"`` (a checkpoint.pt) or ``"fresh"``."""
    if (run / "score.json").is_file():
        return "scored"
    lines = read_metrics(run) if (run / "metrics.jsonl").is_file() else []
    starts = [k for k, line in enumerate(lines) if line.get("type") == "start"]
    ended = [line for line in lines[starts[-1] :] if line.get("type") == "end"] if starts else []
    if ended and ended[-1]["stopped"] in ("minutes", "episodes") and (run / "final.pt").is_file():
        return "trained"
    return "resumable" if (run / "checkpoint.pt").is_file() else "fresh"


def _drop_after_checkpoint(run: Path, env_steps: int) -> int:
    """Remove the metrics lines written after the checkpoint (their work is redone on resume);
    the number removed. Written atomically."""
    lines = (run / "metrics.jsonl").read_text(encoding="utf-8").splitlines()
    keep = []
    for text in lines:
        try:
            line = json.loads(text)
        except json.JSONDecodeError:
            continue  # a line torn by the kill
        if line.get("type") == "start" or line.get("env_steps", 0) <= env_steps:
            keep.append(text)
    tmp = run / "metrics.jsonl.tmp"
    tmp.write_text("".join(t + "\n" for t in keep), encoding="utf-8")
    os.replace(tmp, run / "metrics.jsonl")
    return len(lines) - len(keep)


def run_trial(trial: dict[str, Any], report: Any = None) -> dict[str, Any]:
    """Train (fresh, resumed or not at all, by :func:`trial_state`), score, write score.json; its
    contents. ``report(dict)`` (Tune's) gets the progress every training log line."""
    run = Path(trial["dir"])
    run.mkdir(parents=True, exist_ok=True)
    state = trial_state(run)
    if state == "scored":
        return json.loads((run / "score.json").read_text())
    (run / "trial.json").write_text(json.dumps(trial, indent=2) + "\n")
    t0 = time.monotonic()

    def on_metrics(line: dict[str, Any]) -> None:
        if report is not None and line.get("type") == "train":
            report(
                {
                    "episodes": line["episodes"],
                    "env_steps": line["env_steps"],
                    "minutes": line["wall_s"] / 60.0,
                }
            )

    if state != "trained":
        _train(trial, run, state == "resumable", on_metrics)
    score = {**_score(trial, run), "trial_minutes": (time.monotonic() - t0) / 60.0, "dir": str(run)}
    tmp = run / "score.json.tmp"
    tmp.write_text(json.dumps(score, indent=2) + "\n")
    os.replace(tmp, run / "score.json")
    return score


def _train(trial: dict[str, Any], run: Path, resume: bool, on_metrics: Callable[[dict], None]) -> None:
    """Train the trial in ``run``: on from its checkpoint.pt with what is left of its budget
    (the metrics lines after that checkpoint dropped), or afresh."""
    config = override(get_config(trial["config"]), trial["set"])
    argv = sys.argv
    try:
        if resume:
            ckpt = run / "checkpoint.pt"
            meta = load_checkpoint(ckpt, TRAIN_KIND)["meta"]
            _drop_after_checkpoint(run, meta["env_steps"])
            minutes = None
            if trial["minutes"] is not None:
                minutes = max(trial["minutes"] - meta["wall_s"] / 60.0, 1.0 / 60.0)
            sys.argv = trial_command(trial, str(ckpt))  # the run's provenance: its own command
            train(
                config,
                trial["reward"],
                trial["seed"],
                run,
                trial["episodes"],
                minutes,
                resume=ckpt,
                on_metrics=on_metrics,
                progress=False,
            )
        else:
            for name in ("metrics.jsonl", "config.json", "best.pt", "final.pt"):  # a start torn before
                (run / name).unlink(missing_ok=True)  # its first checkpoint
            sys.argv = trial_command(trial)
            train(
                config,
                trial["reward"],
                trial["seed"],
                run,
                trial["episodes"],
                trial["minutes"],
                leg_controller=trial["leg_controller"],
                density=trial["density"],
                max_steps=trial["max_steps"],
                on_metrics=on_metrics,
                progress=False,
            )
    finally:
        sys.argv = argv


def _score(trial: dict[str, Any], run: Path) -> dict[str, Any]:
    """The trained run's evaluation on the scoring maps (with the step limit, density and leg
    controller it trained with) and its training record."""
    torch.set_num_threads(1)
    start = next(line for line in read_metrics(run) if line.get("type") == "start")
    maps = resolve_maps(trial["score_maps"], trial["score_episodes"], trial["score_seed"], start["density"])
    policy = load_policy(run / trial["score_policy"])
    metrics = evaluate(
        policy,
        maps,
        trial["score_episodes"],
        seed=trial["score_seed"],
        leg_controller=start["leg_controller"],
        max_steps=start["max_steps"],  # the step limit the run trained with
    ).metrics()
    lines = read_metrics(run)
    episodes = [line for line in lines if line.get("type") == "episode"]
    curve = [e[trial["curve"]] for e in episodes[-trial["window"] :]]
    end = [line for line in lines if line.get("type") == "end"][-1]
    return {
        "id": trial["id"],
        "arm": trial["arm"],
        "seed": trial["seed"],
        "eval": metrics,
        "curve_mean": float(np.mean(curve)) if curve else None,
        "episodes": end["episodes"],
        "env_steps": end["env_steps"],
        "train_minutes": end["wall_s"] / 60.0,
    }


def _tune_trial(config: dict[str, Any], trials: dict[str, dict[str, Any]]) -> None:
    """Tune's function trainable: one trial (``config["trial"]`` its id, so that Tune's table shows
    the id), its progress and final score reported to Tune."""
    from ray import tune

    score = run_trial(trials[config["trial"]], tune.report)
    tune.report(
        {
            "done": True,
            "episodes": score["episodes"],
            "env_steps": score["env_steps"],
            "minutes": score["train_minutes"],
            "curve_mean": score["curve_mean"],
            **{f"eval_{k}": v for k, v in score["eval"].items()},
        }
    )


# --- the sweep ----------------------------------------------------------------------------------


def prepare(spec: dict[str, Any], out: Path, command: str) -> list[dict[str, Any]]:
    """Write (or check) ``sweep.json``; the trials. A different spec in the same directory is
    refused, naming the keys that differ."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sweep.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        differ = [k for k in SPEC_KEYS if json.dumps(saved["spec"].get(k)) != json.dumps(spec.get(k))]
        if differ:
            raise ValueError(
                f"{out} holds a sweep with another spec (differing in {differ}); "
                "resume it with its own command (sweep.json) or give another --out"
            )
    else:
        path.write_text(json.dumps({"spec": spec, "command": command, "created": _now()}, indent=2) + "\n")
    return make_trials(spec, out)


def _now() -> str:
    return datetime.now().isoformat(timespec="seconds")


def run_sweep(
    spec: dict[str, Any],
    out: str | os.PathLike,
    concurrent: int | None = None,
    address: str | None = None,
    cpus_per_trial: float = 1.0,
    verbose: int = 1,
    command: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) the sweep in ``out``; its summary (:func:`summarize`). Trials that fail are
    listed in ``summary["failed"]``; running the sweep again retries them."""
    ray = import_ray()
    from ray import tune

    out = Path(out).resolve()
    trials = prepare(spec, out, command or command_line())
    states = {t["id"]: trial_state(Path(t["dir"])) for t in trials}
    todo = [t for t in trials if states[t["id"]] != "scored"]
    counts = {s: sum(v == s for v in states.values()) for s in ("scored", "trained", "resumable", "fresh")}
    print(
        f"sweep {out}: {len(trials)} trials ({len(trials) // len(spec['seeds'])} arms x "
        f"{len(spec['seeds'])} seeds): {counts['scored']} done, {counts['trained']} to score, "
        f"{counts['resumable']} to resume, {counts['fresh']} to start",
        file=sys.stderr,
    )
    failed: list[str] = []
    if todo:
        concurrent = concurrent or max(1, int((os.cpu_count() or 1) // cpus_per_trial))
        started = init_ray(address, math.ceil(concurrent * cpus_per_trial))
        try:
            tuner = tune.Tuner(
                tune.with_resources(
                    tune.with_parameters(_tune_trial, trials={t["id"]: t for t in todo}),
                    {"cpu": cpus_per_trial},
                ),
                param_space={"trial": tune.grid_search([t["id"] for t in todo])},
                tune_config=tune.TuneConfig(
                    max_concurrent_trials=concurrent,
                    trial_name_creator=lambda t: t.config["trial"],
                    trial_dirname_creator=lambda t: t.config["trial"],
                ),
                run_config=tune.RunConfig(
                    name=f"session-{datetime.now():%Y%m%d-%H%M%S}",
                    storage_path=str(out / "ray"),
                    verbose=verbose,
                    failure_config=tune.FailureConfig(max_failures=0),
                ),
            )
            grid = tuner.fit()
            failed = [str(r.config["trial"]) for r in grid if r.error is not None]
        finally:
            if started:
                ray.shutdown()
    summary = summarize(out)
    unscored = {t["id"] for t in trials if not (Path(t["dir"]) / "score.json").is_file()}
    summary["failed"] = sorted(set(failed) | unscored)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
