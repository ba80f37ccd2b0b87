"""The Training panel's curves: a run's ``metrics.jsonl`` read as it grows and drawn as uPlot plots.

:class:`RunCurves` turns the trainer's lines into one array per quantity (headless, so the numbers
are tested without a browser); :class:`CurvePlots` owns the four plots and the smoothing slider:

- *Return per episode*: the training return, labelled with its reward (eq. 1 or eq. 2-3);
- *Rates*: success (the first target reached) and clashes per episode on a fixed 0-1 axis, and the
  validation success when the run validates (``eval`` lines, drawn at the episode they were taken);
- *Targets per episode*: a count, on its own axis;
- *Losses* against gradient updates, the critic's on the left axis, the actor's on the right.

Episode curves are trailing means over the slider's window. Every plot always holds at least two
x values: viser's plot keeps the user's zoom as a fraction of the data's x range, and a plot that
starts with no points stores that fraction as NaN and never draws a line again.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import viser

CURVE_POINTS = 2000  # points sent per curve; longer runs are decimated (after smoothing)
CLASH_EVENTS = ("collision", "fall", "unsafe")
EPISODE_KEYS = ("return", "success", "clash", "targets")
LOSS_SUFFIX = "_loss"  # a train line's losses: every key that ends so (critic / actor, clone / stance, ...)
LOSSES_DRAWN = 2  # the Losses chart's two axes: the first two a run logs


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean of the last ``window`` finite values at each index (NaN until the first one)."""
    finite = np.isfinite(values)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, values, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - max(1, window), 0)
    n = counts[idx] - counts[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (sums[idx] - sums[lo]) / np.maximum(n, 1), np.nan)


def _decimate(n: int) -> np.ndarray:
    return np.arange(n) if n <= CURVE_POINTS else np.unique(np.linspace(0, n - 1, CURVE_POINTS).astype(int))


def _at_least_two(x: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """Pad to two x values (NaN y): see the module docstring."""
    if len(x) >= 2:
        return (x, *ys)
    x = np.array([0.0, 1.0]) if len(x) == 0 else np.array([x[0], x[0] + 1.0])
    return (x, *(np.array([y[0] if len(y) else math.nan, math.nan]) for y in ys))


class RunCurves:
    """One run's metrics as arrays: per finished episode, per validation, per ``train`` line."""

    def __init__(self) -> None:
        self.episode: dict[str, list[float]] = {k: [] for k in EPISODE_KEYS}
        self.evals: list[tuple[int, float, float]] = []  # (train episodes, success rate, clash rate)
        self.scores: list[float] = []  # each validation's score, as the trainer ranks them for best.pt
        self.eval_steps: list[int] = []  # each validation's env steps into the run
        self.updates: list[float] = []
        self.losses: dict[str, list[float]] = {}  # the first LOSSES_DRAWN losses the run logs, in order
        self.reward = "paper"  # the run's training reward, from its start line

    @property
    def episodes(self) -> int:
        return len(self.episode["return"])

    @property
    def last_eval(self) -> tuple[int, float, float] | None:
        return self.evals[-1] if self.evals else None

    @property
    def kept(self) -> int | None:
        """The validation whose policy is the run's best.pt (the trainer keeps the first and replaces
        it only by a higher score), or None before the first."""
        return max(range(len(self.scores)), key=self.scores.__getitem__, default=None)  # the first best

    def add(self, lines: Iterable[dict[str, Any]]) -> bool:
        """Take in metrics lines; True when a curve changed."""
        changed = False
        for line in lines:
            kind = line.get("type")
            if kind == "start":
                self.reward = str(line.get("reward", self.reward))
            elif kind == "episode":
                ep = self.episode
                clash = line.get("clash", line.get("event"))
                targets = _num(line.get("targets_reached"))
                ep["return"].append(_num(line.get("return")))
                ep["targets"].append(targets)
                ep["success"].append(float(targets >= 1) if math.isfinite(targets) else math.nan)
                ep["clash"].append(float(clash in CLASH_EVENTS))
                changed = True
            elif kind == "eval":
                self.evals.append((int(line.get("train_episodes", self.episodes)),
                                   _num(line.get("success_rate")), _num(line.get("clash_rate"))))  # fmt: skip
                self.scores.append(_num(line.get("score", self.evals[-1][1] - self.evals[-1][2])))
                self.eval_steps.append(int(line.get("env_steps", 0)))
                changed = True
            elif kind == "train" and any(k.endswith(LOSS_SUFFIX) for k in line):
                for k in line:
                    if k.endswith(LOSS_SUFFIX) and k not in self.losses and len(self.losses) < LOSSES_DRAWN:
                        self.losses[k] = [math.nan] * len(self.updates)  # a loss that starts later
                self.updates.append(_num(line.get("updates", len(self.updates))))
                for k, values in self.losses.items():
                    values.append(_num(line.get(k)))
                changed = True
        return changed

    def episode_series(self, window: int) -> dict[str, np.ndarray]:
        """``x`` (episode number, from 1) and every episode quantity smoothed over ``window``, plus
        ``validation`` (the success rate at the x nearest each evaluation, NaN elsewhere)."""
        n = min(len(v) for v in self.episode.values())  # the slider's thread may read mid-line
        keep = _decimate(n)
        out = {k: smooth(np.array(v[:n], dtype=float), window)[keep] for k, v in self.episode.items()}
        out["x"] = (keep + 1).astype(float)
        validation = np.full(len(keep), math.nan)
        for at, success, _ in self.evals:
            if len(keep):
                validation[int(np.argmin(np.abs(out["x"] - at)))] = success
        out["validation"] = validation
        return out

    def loss_series(self) -> dict[str, np.ndarray]:
        """``x`` (gradient updates) and each loss the run logs (:attr:`losses`' names)."""
        n = min([len(self.updates), *(len(v) for v in self.losses.values())])  # a run with no loss yet too
        keep = _decimate(n)
        out = {k: np.array(v[:n], dtype=float)[keep] for k, v in self.losses.items()}
        out["x"] = np.array(self.updates[:n], dtype=float)[keep]
        return out


def _num(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan


def run_status_text(
    name: str, status: str, episodes: int, last_eval: tuple[int, float, float] | None, error: str | None,
    losses: str = "",
) -> str:  # fmt: skip
    """The Training panel's markdown: the run, its state and episodes, its latest validation (runs
    trained with ``eval_every_s``) and the tail of its error."""
    text = f"**{name}**: {status} · {episodes} episodes"
    if last_eval is not None:
        at, success, clash = last_eval
        text += f"\n\nvalidation at episode {at}: success {success:.2f}, clash {clash:.2f}"
    if losses:
        text += f"\n\n{losses}"
    if error:
        text += f"\n\n```\n{error[-600:]}\n```"
    return text


class CurvePlots:
    """The plots of one run at a time, in the GUI container they are built in."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.smoothing = gui.add_slider("Smoothing [episodes]", min=1, max=200, step=1, initial_value=20)
        self.smoothing.on_update(lambda _: self.redraw())

        def plot(title: str, x: str, *lines: dict[str, Any], **kw: Any) -> viser.GuiUplotHandle:
            series = ({"label": x}, *({"width": 2, **line} for line in lines))
            empty = _at_least_two(np.zeros(0), *(np.zeros(0) for _ in lines))
            return gui.add_uplot(empty, series, title=title, aspect=1.8, **kw)  # type: ignore[arg-type]

        xs: Any = {"x": {"time": False}}
        self.returns = plot("Return per episode", "episode", _return_series("paper"), scales=xs)
        self.rates = plot(
            "Rates per episode", "episode", {"label": "success", "stroke": "green"},
            {"label": "clash", "stroke": "red"},
            {"label": "validation success", "stroke": "purple", "spanGaps": True, "points": {"show": True}},
            scales={**xs, "y": {"auto": False, "range": [0.0, 1.0]}},
        )  # fmt: skip
        self.targets = plot("Targets reached per episode", "episode", {"label": "targets", "stroke": "teal"},
                            scales=xs)  # fmt: skip
        self.losses = plot(
            "Losses", "update", *_loss_series(),
            scales={**xs, "y": {"auto": True}, "second": {"auto": True}},
            axes=({}, {"scale": "y"}, {"scale": "second", "side": 1, "grid": {"show": False}}),
        )  # fmt: skip
        self.curves = RunCurves()
        self._reward = "paper"

    def show(self, curves: RunCurves) -> None:
        """Draw ``curves`` (a new run, or the same one grown)."""
        self.curves = curves
        self.redraw()

    def redraw(self) -> None:
        c = self.curves
        if c.reward != self._reward:  # the return is the training reward's: say which
            self._reward = c.reward
            self.returns.series = (self.returns.series[0], _return_series(c.reward))
        ep = c.episode_series(int(self.smoothing.value))
        self.returns.data = _at_least_two(ep["x"], ep["return"])
        self.rates.data = _at_least_two(ep["x"], ep["success"], ep["clash"], ep["validation"])
        self.targets.data = _at_least_two(ep["x"], ep["targets"])
        # The series stay as built (their labels generic; the status text names the losses drawn):
        # a chart whose series change while a run streams in stopped drawing in the browser.
        loss = c.loss_series()
        drawn = [loss[k] for k in c.losses]
        drawn += [np.full(len(loss["x"]), math.nan)] * (LOSSES_DRAWN - len(drawn))  # a series not logged
        self.losses.data = _at_least_two(loss["x"], *drawn)


def _loss_series() -> tuple[dict[str, Any], dict[str, Any]]:
    """The Losses chart's two series: the run's first loss on the left axis, its second on the right
    (:func:`losses_text` names them)."""
    return ({"label": "first loss", "stroke": "red", "width": 2},
            {"label": "second loss (right)", "stroke": "blue", "scale": "second", "width": 2})  # fmt: skip


def losses_text(curves: RunCurves) -> str:
    """What the Losses chart draws, named: ``Losses: clone loss (red, left axis), stance loss (blue,
    right axis)``."""
    names = [n.replace("_", " ") for n in curves.losses]
    if not names:
        return ""
    sides = ("red, left axis", "blue, right axis")
    return "Losses: " + ", ".join(f"{n} ({side})" for n, side in zip(names, sides, strict=False))


def _return_series(reward: str) -> dict[str, Any]:
    label = "return (eq. 1)" if reward == "paper" else "return (eq. 2-3)"
    return {"label": label, "stroke": "blue", "width": 2}
