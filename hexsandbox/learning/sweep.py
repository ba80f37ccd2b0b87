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

Resuming is this module's own bookkeeping, not Tune's restore: the same command again (the spec
must be the same, or it is refused) skips the trials with a ``score.json``, scores those that
finished training, resumes the others from their ``checkpoint.pt`` with what is left of their
budget (the metrics lines written after that checkpoint are dropped, since that work is redone)
and starts the rest afresh.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import re
import shlex
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from hexsandbox.controllers.leg import LEG_CONTROLLERS
from hexsandbox.core.provenance import command_line
from hexsandbox.evaluation.evaluate import METRIC_KEYS
from hexsandbox.evaluation.plot import EPISODE_METRICS, read_metrics, smooth
from hexsandbox.learning.config import CONFIGS, field_of, get_config, override

# Fields that are arguments of ``train`` rather than of the TrainConfig, and how they are typed.
TRAIN_ARGS: dict[str, type] = {
    "config": str,
    "reward": str,
    "density": float,
    "leg_controller": str,
    "max_steps": int,
}
DISTRIBUTIONS = ("choice", "uniform", "loguniform", "randint")
SPEC_KEYS = (
    "config",
    "grid",
    "sample",
    "samples",
    "sample_seed",
    "seeds",
    "set",
    "minutes",
    "episodes",
    "density",
    "leg_controller",
    "max_steps",
    "score_maps",
    "score_episodes",
    "score_metric",
    "score_policy",
    "score_seed",
    "curve",
    "window",
)
DEFAULTS: dict[str, Any] = {
    "config": "paper",
    "grid": {},
    "sample": {},
    "samples": 1,
    "sample_seed": 0,
    "seeds": [0],
    "set": [],
    "minutes": None,
    "episodes": None,
    "density": None,
    "leg_controller": None,
    "max_steps": None,
    "score_maps": ["suite"],
    "score_episodes": 20,
    "score_metric": "success_rate",
    "score_policy": "best.pt",
    "score_seed": 0,
    "curve": "return",
    "window": 50,
}


# --- the spec: arms and trials ------------------------------------------------------------------


def _values(text: str) -> list[str]:
    """``a,b,c``, or ``a;b`` where a value holds commas itself (``hidden=256,256;512,512``)."""
    parts = text.split(";") if ";" in text else text.split(",")
    values = [p.strip() for p in parts if p.strip()]
    if not values:
        raise ValueError(f"no values in {text!r}")
    return values


def _check_value(field: str, value: Any) -> Any:
    """``value`` (text or JSON) as the field's type; unknown fields and bad values are refused, by
    name, before anything runs."""
    if field in TRAIN_ARGS:
        kind = TRAIN_ARGS[field]
        if field == "config" and value not in CONFIGS:
            raise ValueError(f"config: unknown preset {value!r}; choose from {sorted(CONFIGS)}")
        if kind is str:
            return str(value)
        parsed = json.loads(value) if isinstance(value, str) else value
        if (
            not isinstance(parsed, int | float)
            or isinstance(parsed, bool)
            or (kind is int and parsed != int(parsed))
        ):
            raise ValueError(f"{field} must be {'an integer' if kind is int else 'a number'}, got {value!r}")
        return kind(parsed)
    text = value if isinstance(value, str) else json.dumps(value)
    config = override(get_config("paper"), [f"{field}={text}"])  # refuses unknown fields and bad values
    section, name = field_of(field)
    got = getattr(getattr(config, section), name)
    return list(got) if isinstance(got, tuple) else got


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["reward=paper,deeploco", "actor_lr=1e-4,1e-3"]`` as ``{field: [values]}``, typed."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        field, sep, text = item.partition("=")
        field = field.strip()
        if not sep or not field:
            raise ValueError(f"--grid expects FIELD=V1,V2,..., got {item!r}")
        if field in grid:
            raise ValueError(f"--grid: {field} is given twice")
        grid[field] = [_check_value(field, v) for v in _values(text)]
    return grid


def parse_sample(items: list[str]) -> dict[str, str]:
    """``["actor_lr=loguniform:1e-5,1e-3"]`` as ``{field: "dist:args"}``, each checked."""
    out: dict[str, str] = {}
    for item in items:
        field, sep, text = item.partition("=")
        field = field.strip()
        if not sep or not field:
            raise ValueError(f"--sample expects FIELD=DIST:ARGS, got {item!r}")
        _draw(field, text.strip(), np.random.default_rng(0))  # refuses a bad distribution now
        out[field] = text.strip()
    return out


def _draw(field: str, dist: str, rng: np.random.Generator) -> Any:
    """One draw of ``dist`` (``choice:a,b``, ``uniform:lo,hi``, ``loguniform:lo,hi``,
    ``randint:lo,hi`` with hi included) for ``field``, typed as the field."""
    kind, sep, args = dist.partition(":")
    if kind not in DISTRIBUTIONS or not sep:
        raise ValueError(
            f"--sample {field}: expected one of {', '.join(DISTRIBUTIONS)} as DIST:ARGS, got {dist!r}"
        )
    values = _values(args)
    if kind == "choice":
        return _check_value(field, values[int(rng.integers(len(values)))])
    if len(values) != 2:
        raise ValueError(f"--sample {field}: {kind} takes LO,HI, got {args!r}")
    lo, hi = (float(v) for v in values)
    if not lo < hi or (kind == "loguniform" and lo <= 0):
        raise ValueError(f"--sample {field}: {kind} needs 0 < LO < HI (LO < HI for uniform), got {args!r}")
    if kind == "randint":
        return _check_value(field, int(rng.integers(int(lo), int(hi) + 1)))
    if kind == "uniform":
        return _check_value(field, float(rng.uniform(lo, hi)))
    return _check_value(field, float(np.exp(rng.uniform(np.log(lo), np.log(hi)))))


def make_arms(spec: dict[str, Any]) -> list[dict[str, Any]]:
    """The arms: every combination of the grid, each drawn ``samples`` times for the sampled fields
    (from ``sample_seed``, so the same spec gives the same arms)."""
    grid, sample = spec["grid"], spec["sample"]
    overlap = set(grid) & set(sample)
    if overlap:
        raise ValueError(f"{sorted(overlap)} are both in the grid and sampled")
    rng = np.random.default_rng(spec["sample_seed"])
    arms = []
    for combo in itertools.product(*grid.values()):
        for _ in range(spec["samples"] if sample else 1):
            arm = dict(zip(grid, combo, strict=True))
            arm.update({field: _draw(field, dist, rng) for field, dist in sample.items()})
            arms.append(arm)
    return arms


def arm_label(arm: dict[str, Any]) -> str:
    """``reward=paper actor_lr=0.001``, or ``(base)`` for a sweep of seeds only."""
    return " ".join(f"{k}={_fmt(v)}" for k, v in arm.items()) or "(base)"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return ",".join(_fmt(v) for v in value)
    return str(value)


def _slug(arm: dict[str, Any]) -> str:
    text = "_".join(f"{k.rpartition('.')[2]}-{_fmt(v)}" for k, v in arm.items()) or "base"
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text)[:60]


def make_trials(spec: dict[str, Any], sweep_dir: Path) -> list[dict[str, Any]]:
    """One trial per arm and seed: its id, directory and everything ``_trial`` needs."""
    trials = []
    for a, arm in enumerate(make_arms(spec)):
        fixed = {k: spec[k] for k in ("config", "density", "leg_controller", "max_steps")}
        train_args = {**fixed, **{k: v for k, v in arm.items() if k in TRAIN_ARGS}}
        sets = list(spec["set"]) + [
            f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in arm.items() if k not in TRAIN_ARGS
        ]
        for seed in spec["seeds"]:
            tid = f"a{a:02d}-{_slug(arm)}-s{seed}"
            trials.append(
                {
                    "id": tid,
                    "arm": a,
                    "arm_label": arm_label(arm),
                    "arm_values": arm,
                    "seed": seed,
                    "dir": str((sweep_dir / "trials" / tid).resolve()),
                    "reward": arm.get("reward", "paper"),
                    **{k: v for k, v in train_args.items() if k != "reward"},
                    "set": sets,
                    **{
                        k: spec[k]
                        for k in (
                            "minutes",
                            "episodes",
                            "score_maps",
                            "score_episodes",
                            "score_policy",
                            "score_seed",
                            "curve",
                            "window",
                        )
                    },
                }
            )
    return trials


def build_spec(args: argparse.Namespace) -> dict[str, Any]:
    """The spec from a ``--spec`` file (JSON or YAML) with the command line's options over it."""
    spec = dict(DEFAULTS)
    if args.spec:
        spec.update(load_spec_file(args.spec))
    given = {
        "config": args.config,
        "samples": args.samples,
        "sample_seed": args.sample_seed,
        "minutes": args.minutes,
        "episodes": args.episodes,
        "density": args.density,
        "leg_controller": args.leg_controller,
        "max_steps": args.max_steps,
        "score_maps": args.score_maps,
        "score_episodes": args.score_episodes,
        "score_metric": args.score_metric,
        "score_policy": args.score_policy,
        "score_seed": args.score_seed,
        "curve": args.curve,
        "window": args.window,
    }
    spec.update({k: v for k, v in given.items() if v is not None})
    if args.seeds is not None:
        spec["seeds"] = [int(s) for s in _values(args.seeds)]
    if args.grid:
        spec["grid"] = {**spec["grid"], **parse_grid(args.grid)}
    if args.sample:
        spec["sample"] = {**spec["sample"], **parse_sample(args.sample)}
    if args.set:
        spec["set"] = [*spec["set"], *args.set]
    return check_spec(spec)


def load_spec_file(path: str | os.PathLike) -> dict[str, Any]:
    """A spec file: a JSON or YAML mapping of the keys of :data:`SPEC_KEYS` (the long options'
    names with ``_``), e.g. ``{"config": "demo", "grid": {"reward": ["paper", "deeploco"]},
    "seeds": [0, 1, 2], "minutes": 5}``."""
    text = Path(path).read_text(encoding="utf-8")
    if str(path).endswith((".yaml", ".yml")):
        import yaml

        data = yaml.safe_load(text)
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a spec is a mapping of {', '.join(SPEC_KEYS)}")
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown}; a spec has {', '.join(SPEC_KEYS)}")
    grid = data.get("grid", {})
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise ValueError(f"{path}: grid maps each field to a list of values")
    data["grid"] = {k: [_check_value(k, v) for v in vs] for k, vs in grid.items()}
    if "sample" in data:
        data["sample"] = parse_sample([f"{k}={v}" for k, v in data["sample"].items()])
    return data


def check_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """Refuse, before anything runs, what would fail in every trial."""
    if spec["minutes"] is None and spec["episodes"] is None:
        raise ValueError("give each trial a budget: --minutes and/or --episodes")
    if not spec["seeds"] or len(set(spec["seeds"])) != len(spec["seeds"]):
        raise ValueError(f"seeds must be distinct and at least one, got {spec['seeds']}")
    if spec["score_metric"] not in METRIC_KEYS:
        raise ValueError(f"score_metric must be one of {METRIC_KEYS}, got {spec['score_metric']!r}")
    if spec["curve"] not in EPISODE_METRICS:
        raise ValueError(f"curve must be one of {EPISODE_METRICS}, got {spec['curve']!r}")
    if int(spec["samples"]) < 1:
        raise ValueError(f"samples must be >= 1, got {spec['samples']}")
    _check_value("config", spec["config"])
    # Trials run in their own directories (Tune's): map files are named by absolute path.
    spec["score_maps"] = [str(Path(m).resolve()) if Path(m).is_file() else m for m in spec["score_maps"]]
    for trial in make_trials(spec, Path("sweeps")):  # every trial's config is built once, here
        override(get_config(trial["config"]), trial["set"])
    from hexsandbox.evaluation.evaluate import resolve_maps

    resolve_maps(spec["score_maps"], spec["score_episodes"], spec["score_seed"], 0.12)
    return spec


def spec_hash(spec: dict[str, Any]) -> str:
    return hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:8]


# --- one trial (runs on a Ray worker) -----------------------------------------------------------


def train_command(trial: dict[str, Any], resume: str | None = None) -> list[str]:
    """The ``hexsandbox train`` command that is this trial (or its resumed session)."""
    cmd = ["hexsandbox", "train"]
    if resume is not None:
        cmd += ["--resume", resume]
    else:
        cmd += ["--config", trial["config"], "--reward", trial["reward"], "--seed", str(trial["seed"])]
        for key in ("density", "leg_controller", "max_steps"):
            if trial[key] is not None:
                cmd += [f"--{key.replace('_', '-')}", str(trial[key])]
        for item in trial["set"]:
            cmd += ["--set", item]
    if trial["minutes"] is not None:
        cmd += ["--minutes", f"{trial['minutes']:g}"]
    if trial["episodes"] is not None:
        cmd += ["--episodes", str(trial["episodes"])]
    return [*cmd, "--out", trial["dir"]]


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
    import torch

    from hexsandbox.controllers.policies import load_policy
    from hexsandbox.core.checkpoint import load_checkpoint
    from hexsandbox.evaluation.evaluate import evaluate, resolve_maps
    from hexsandbox.learning.train import TRAIN_KIND, train

    run = Path(trial["dir"])
    run.mkdir(parents=True, exist_ok=True)
    state = trial_state(run)
    if state == "scored":
        return json.loads((run / "score.json").read_text())
    (run / "trial.json").write_text(json.dumps(trial, indent=2) + "\n")
    config = override(get_config(trial["config"]), trial["set"])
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

    argv = sys.argv
    try:
        if state == "resumable":
            ckpt = run / "checkpoint.pt"
            meta = load_checkpoint(ckpt, TRAIN_KIND)["meta"]
            _drop_after_checkpoint(run, meta["env_steps"])
            minutes = None
            if trial["minutes"] is not None:
                minutes = max(trial["minutes"] - meta["wall_s"] / 60.0, 1.0 / 60.0)
            sys.argv = train_command(trial, str(ckpt))  # the run's provenance: its own command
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
        elif state == "fresh":
            for name in ("metrics.jsonl", "config.json", "best.pt", "final.pt"):  # a start torn before
                (run / name).unlink(missing_ok=True)  # its first checkpoint
            sys.argv = train_command(trial)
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
    score = {
        "id": trial["id"],
        "arm": trial["arm"],
        "seed": trial["seed"],
        "eval": metrics,
        "curve_mean": float(np.mean(curve)) if curve else None,
        "episodes": end["episodes"],
        "env_steps": end["env_steps"],
        "train_minutes": end["wall_s"] / 60.0,
        "trial_minutes": (time.monotonic() - t0) / 60.0,
        "dir": str(run),
    }
    tmp = run / "score.json.tmp"
    tmp.write_text(json.dumps(score, indent=2) + "\n")
    os.replace(tmp, run / "score.json")
    return score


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
    from hexsandbox.evaluation.parallel import import_ray, init_ray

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


# --- the summary --------------------------------------------------------------------------------


def t_interval(values: list[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and half-width of the ``level`` t-interval of the mean (nan half-width for one value)."""
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    if len(x) < 2:
        return float(x.mean()), float("nan")
    half = stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(half)


def summarize(out: str | os.PathLike) -> dict[str, Any]:
    """Every arm's mean and 95 % t-interval across its scored seeds (score metric, success, clash,
    the training curve's last-window mean), the best arm and trial; writes summary.md and
    summary.png beside sweep.json."""
    out = Path(out)
    saved = json.loads((out / "sweep.json").read_text())
    spec = saved["spec"]
    trials = make_trials(spec, out)
    scores = {
        t["id"]: json.loads((Path(t["dir"]) / "score.json").read_text())
        for t in trials
        if (Path(t["dir"]) / "score.json").is_file()
    }
    metric = spec["score_metric"]
    arms = []
    for a, arm in enumerate(make_arms(spec)):
        mine = [scores[t["id"]] for t in trials if t["arm"] == a and t["id"] in scores]
        row: dict[str, Any] = {
            "arm": a,
            "label": arm_label(arm),
            "values": arm,
            "seeds": [s["seed"] for s in mine],
        }
        for key in dict.fromkeys((metric, "success_rate", "clash_rate")):
            row[key] = _cell([s["eval"][key] for s in mine])
        row["curve"] = _cell([s["curve_mean"] for s in mine if s["curve_mean"] is not None])
        row["episodes"] = float(np.mean([s["episodes"] for s in mine])) if mine else None
        arms.append(row)
    scored = [a for a in arms if a[metric] is not None]
    best_arm = max(scored, key=lambda a: a[metric]["mean"]) if scored else None
    best_trial = max(scores.values(), key=lambda s: s["eval"][metric]) if scores else None
    summary = {
        "sweep": str(out),
        "command": saved["command"],
        "score_metric": metric,
        "score_maps": spec["score_maps"],
        "score_episodes": spec["score_episodes"],
        "curve": spec["curve"],
        "window": spec["window"],
        "arms": arms,
        "best_arm": None if best_arm is None else best_arm["label"],
        "best_trial": None if best_trial is None else best_trial["dir"],
        "trials_scored": len(scores),
        "trials": len(trials),
    }
    (out / "summary.md").write_text(summary_table(summary) + "\n")
    if scores:
        plot_sweep(out, trials, scores, summary)
    return summary


def _cell(values: list[float]) -> dict[str, Any] | None:
    """``{"mean", "ci95" (the t-interval's half-width; None from one seed), "n"}``, None if empty."""
    if not values:
        return None
    mean, half = t_interval(values)
    return {"mean": mean, "ci95": None if math.isnan(half) else half, "n": len(values)}


def _ci(cell: dict[str, Any] | None, fmt: str = ".2f") -> str:
    if cell is None:
        return "-"
    half = "" if cell["ci95"] is None else f" ± {cell['ci95']:{fmt}}"
    return f"{cell['mean']:{fmt}}{half}"


def summary_table(summary: dict[str, Any]) -> str:
    """The arms as a markdown table: mean ± 95 % CI (t-interval) across seeds."""
    metric, curve = summary["score_metric"], summary["curve"]
    maps = " ".join(summary["score_maps"])
    head = [
        "arm",
        "seeds",
        f"{metric} on {maps} ({summary['score_episodes']} ep.)",
        "success",
        "clash",
        f"training {curve}, last {summary['window']} ep.",
        "training episodes",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in summary["arms"]:
        rate = ".2f"
        lines.append(
            "| "
            + " | ".join(
                [
                    a["label"],
                    f"{len(a['seeds'])}",
                    _ci(a[metric], ".3g" if "rate" not in metric else rate),
                    _ci(a["success_rate"], rate),
                    _ci(a["clash_rate"], rate),
                    _ci(a["curve"], ".3g"),
                    "-" if a["episodes"] is None else f"{a['episodes']:.0f}",
                ]
            )
            + " |"
        )
    lines.append("")
    lines.append("mean ± half-width of the 95 % t-interval across seeds")
    if summary["best_trial"]:
        lines.append(f"best arm: {summary['best_arm']}; best trial: {summary['best_trial']}")
    return "\n".join(lines)


def plot_sweep(out: Path, trials: list[dict[str, Any]], scores: dict[str, dict], summary: dict) -> Path:
    """summary.png: per arm, the training curve (``curve``, moving average over ``window``) as the
    mean across seeds with its 95 % t-band, on the episodes every seed reached; and the score per
    arm, mean with 95 % CI and each seed as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    metric, curve, window = summary["score_metric"], summary["curve"], summary["window"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    for k, arm in enumerate(summary["arms"]):
        colour = f"C{k % 10}"
        runs = [t for t in trials if t["arm"] == arm["arm"] and t["id"] in scores]
        ys = []
        for t in runs:
            eps = [line for line in read_metrics(t["dir"]) if line.get("type") == "episode"]
            if eps:
                ys.append(smooth(np.array([e[curve] for e in eps], dtype=float), window))
        if ys:
            length = min(len(y) for y in ys)
            y = np.stack([y[:length] for y in ys])
            x = np.arange(1, length + 1)
            mean = y.mean(0)
            ax.plot(x, mean, color=colour, label=f"{arm['label']} (n={len(ys)})")
            if len(ys) > 1:
                half = stats.t.ppf(0.975, len(ys) - 1) * y.std(0, ddof=1) / math.sqrt(len(ys))
                ax.fill_between(x, mean - half, mean + half, color=colour, alpha=0.2)
        values = [scores[t["id"]]["eval"][metric] for t in runs]
        if values:
            m, half = arm[metric]["mean"], arm[metric]["ci95"]
            bx.errorbar([k], [m], yerr=None if half is None else [half], fmt="o", color=colour, capsize=6)
            bx.scatter(np.full(len(values), k + 0.12), values, color=colour, s=12, alpha=0.6)
    ax.set_xlabel("training episode")
    ax.set_ylabel(f"{curve} (moving average over {window})")
    ax.set_title("training curves: mean ± 95 % CI across seeds")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # no curves before the first training episode
        ax.legend(fontsize="small")
    bx.set_xticks(
        range(len(summary["arms"])),
        [a["label"] for a in summary["arms"]],
        rotation=20,
        ha="right",
        fontsize="small",
    )
    bx.set_ylabel(f"{metric} on {' '.join(summary['score_maps'])}")
    bx.set_title("score: mean ± 95 % CI, seeds as dots")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "summary.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _now() -> str:
    return datetime.now().isoformat(timespec="seconds")


# --- the command --------------------------------------------------------------------------------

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
    parser.add_argument(
        "--leg-controller", choices=LEG_CONTROLLERS, help="leg controller (default learned)"
    )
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
    from hexsandbox.evaluation.parallel import RayMissingError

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
