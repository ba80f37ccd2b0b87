"""``hexsandbox plot``: learning curves of training runs (paper Fig. 5) as one PNG.

Three panels against the episode number: an episode metric (default the training return;
``--metric`` picks another column of the ``"episode"`` lines of ``metrics.jsonl``), the targets
reached per episode, and the clash rate (the share of episodes that ended in a clash). Curves are
trailing moving averages over ``--smooth`` episodes, the raw values drawn faintly beneath; one
colour per run, labelled config/reward/seed. Runs trained with validation (``eval_every_s``) get
a fourth panel: the noise-free policy's success rate (solid, dots) and clash rate (dashed) on the
held-out validation maps, at the training episode of each validation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

EPISODE_METRICS = ("return", "return_paper", "return_deeploco", "targets_reached", "steps")


def metrics_path(run: str | os.PathLike) -> Path:
    """The ``metrics.jsonl`` of a run directory (or the file itself)."""
    path = Path(run)
    path = path / "metrics.jsonl" if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(f"{run}: no metrics.jsonl (give a run directory or its metrics.jsonl)")
    return path


def read_metrics(run: str | os.PathLike) -> list[dict[str, Any]]:
    """All lines of a run's ``metrics.jsonl``; a torn last line (a run still writing) is skipped."""
    lines = metrics_path(run).read_text(encoding="utf-8").splitlines()
    out = []
    for k, text in enumerate(lines):
        try:
            out.append(json.loads(text))
        except json.JSONDecodeError as err:
            if k != len(lines) - 1:
                raise ValueError(f"{run}: metrics.jsonl line {k + 1} is not JSON: {err}") from err
    return out


def run_label(lines: list[dict[str, Any]], fallback: str) -> str:
    """config/reward/seed from the run's first ``"start"`` line."""
    start = next((line for line in lines if line.get("type") == "start"), None)
    if start is None:
        return fallback
    return f"{start['config']['name']}/{start['reward']}/seed {start['seed']}"


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average ``(len(values),)``; the first points average what exists so far."""
    csum = np.concatenate([[0.0], np.cumsum(values, dtype=np.float64)])
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


X_AXES = {
    "episodes": ("episode", "train_episodes", "episode"),
    "steps": ("env_steps", "env_steps", "env steps"),
}
"""The x axis: each episode's key, each validation's key, the axis label. Env steps compare learners
whose episodes differ in length (a run of 16 worlds, one whose episodes end early)."""


def plot_runs(
    runs: list[str | os.PathLike], out: str | os.PathLike, metric: str = "return", window: int = 50,
    x_axis: str = "episodes",
) -> Path:  # fmt: skip
    """Draw the learning curves of ``runs`` (run directories or metrics.jsonl files) into ``out``,
    against episodes or env steps (``x_axis``: ``episodes`` or ``steps``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if metric not in EPISODE_METRICS:
        raise ValueError(f"metric must be one of {EPISODE_METRICS}, got {metric!r}")
    if window < 1:
        raise ValueError(f"smoothing window must be >= 1, got {window}")
    if x_axis not in X_AXES:
        raise ValueError(f"x axis must be one of {tuple(X_AXES)}, got {x_axis!r}")
    episode_key, eval_key, x_label = X_AXES[x_axis]
    if not runs:
        raise ValueError("give at least one run")
    panels = (
        (metric, metric.replace("_", " ")),
        ("targets_reached", "targets reached"),
        ("clash", "clash rate"),
    )
    all_lines = [read_metrics(run) for run in runs]
    validated = any(line.get("type") == "eval" for lines in all_lines for line in lines)
    if validated:
        panels += (("validation", "validation success (-)\nand clash (--)"),)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 3 * len(panels)), sharex=True)
    labels = [run_label(lines, str(run)) for run, lines in zip(runs, all_lines, strict=True)]
    # Runs of the same config/reward/seed are told apart by their directory.
    labels = [f"{label} ({metrics_path(run).parent.name})" if labels.count(label) > 1 else label
              for label, run in zip(labels, runs, strict=True)]  # fmt: skip
    for k, (run, lines, label) in enumerate(zip(runs, all_lines, labels, strict=True)):
        episodes = [line for line in lines if line.get("type") == "episode"]
        if not episodes:
            raise ValueError(f"{run}: no finished episodes in metrics.jsonl yet")
        x = np.array([e[episode_key] for e in episodes])
        colour = f"C{k % 10}"
        for ax, (key, _) in zip(axes, panels, strict=True):
            if key == "validation":
                evals = [line for line in lines if line.get("type") == "eval"]
                ex = [e[eval_key] for e in evals]
                ax.plot(ex, [e["success_rate"] for e in evals], color=colour, marker="o", markersize=3)
                ax.plot(ex, [e["clash_rate"] for e in evals], color=colour, linestyle="--")
                continue
            if key == "clash":
                y = np.array([e["clash"] is not None for e in episodes], dtype=float)
            else:
                y = np.array([e[key] for e in episodes], dtype=float)
                ax.plot(x, y, color=colour, alpha=0.15, linewidth=0.8)
            ax.plot(
                x,
                smooth(y, window),
                color=colour,
                linewidth=1.8,
                label=label if ax is axes[0] else None,
            )
    for ax, (key, title) in zip(axes, panels, strict=True):
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
        if key in ("clash", "validation"):  # rates
            ax.set_ylim(-0.02, 1.02)
    axes[-1].set_xlabel(x_label)
    axes[0].set_title(f"HLC learning curves (moving average over {window} episodes)")
    axes[0].legend(loc="best", fontsize="small")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", metavar="RUN", help="run directories (or their metrics.jsonl)")
    parser.add_argument(
        "--out", default="learning_curves.png", help="PNG to write (default learning_curves.png)"
    )
    parser.add_argument(
        "--metric",
        choices=EPISODE_METRICS,
        default="return",
        help="episode metric of the first panel (default: the training return)",
    )
    parser.add_argument("--smooth", type=int, default=50, help="moving-average window [episodes]")
    parser.add_argument(
        "--x", choices=tuple(X_AXES), default="episodes", dest="x_axis",
        help="the x axis: episodes (default) or env steps, which compares learners whose episodes differ "
        "in length",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    try:
        out = plot_runs(args.runs, args.out, args.metric, args.smooth, args.x_axis)
    except (ValueError, FileNotFoundError) as err:
        print(f"hexsandbox plot: {err}", file=sys.stderr)
        return 2
    print(out)
    return 0
