"""The sweep's spec: the searched fields (a grid and random draws), its arms and trials, spec files
and the checks that refuse, before anything runs, what would fail in every trial.

An *arm* is one setting of the searched fields; every arm runs once per seed, each run a *trial*.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from hexsandbox.evaluation.evaluate import METRIC_KEYS, resolve_maps
from hexsandbox.evaluation.plot import EPISODE_METRICS
from hexsandbox.learning.config import CONFIGS, field_of, get_config, override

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
    resolve_maps(spec["score_maps"], spec["score_episodes"], spec["score_seed"], 0.12)
    return spec


def spec_hash(spec: dict[str, Any]) -> str:
    return hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:8]
