"""The sweep's summary: each arm's mean and 95 % t-interval across its seeds, as summary.md (a
table), summary.json (the numbers) and summary.png (the training curves and the scores)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from hexsandbox.evaluation.plot import read_metrics, smooth
from hexsandbox.learning.sweep.spec import arm_label, make_arms, make_trials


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
