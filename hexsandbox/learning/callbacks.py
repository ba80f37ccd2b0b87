"""Callbacks of the training loop (SB3's ``BaseCallback`` shape): everything a run writes besides
the learner's updates.

:class:`hexsandbox.learning.train.Trainer` calls the hooks of its callbacks in their order, and
``on_training_end`` in reverse order (the first one started ends last, so the logger writes the
``end`` line after every file is saved):

- ``on_training_start(loop)``: before the first step;
- ``on_episode_end(loop, line)``: for each finished episode, with its ``"episode"`` metrics line;
- ``on_new_best_return(loop)``: after a step whose finished episodes raised ``loop.best_mean``,
  the best mean training return over the last ``best_window`` episodes;
- ``on_update(loop, losses)``: after each gradient update, with the losses it returned;
- ``on_step(loop)``: after each vector step and its updates; False from any callback stops the
  session (``stopped = "callback"``);
- ``on_training_end(loop)``: when the session stops.

The run's callbacks: :class:`MetricsLogger` (metrics.jsonl's episode, train and end lines),
:class:`ProgressBar`, :class:`Validator` (eval lines, best.pt by validation) and
:class:`Checkpointer` (checkpoint.pt, final.pt, best.pt by training return). Every metrics line
goes through one :class:`RunLog`: metrics.jsonl, the caller's ``on_metrics``, and a TensorBoard
event file beside them (``tensorboard --logdir runs/``). What a callback may read of the loop is
:class:`TrainingLoop`; the checkpoint.pt format is :func:`save_training` / :func:`load_training`.
"""

from __future__ import annotations

import copy
import json
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.controllers.safety import SafePolicy
from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint
from hexsandbox.core.maps import Map
from hexsandbox.evaluation.evaluate import evaluate
from hexsandbox.learning.buffer import ReplayBuffer
from hexsandbox.learning.config import TrainConfig
from hexsandbox.learning.learner import HLCLearner

TRAIN_KIND = "hlc-train"  # checkpoint.pt format tag: hexsandbox.hlc-train, version 1
TRAIN_META = ("config", "reward", "seed", "leg_controller", "density", "max_steps", "episodes", "env_steps",
              "wall_s", "best_mean_return", "recent_returns")  # fmt: skip
MetricsCallback = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Budget:
    """When a session stops: at the first of its limits that the run reaches (None: no limit).
    Episodes and env steps count the whole run, earlier sessions included, so a seed and a step or
    episode budget reproduce a run on any machine; minutes count this session's wall clock."""

    episodes: int | None = None  # finished episodes of the run
    steps: int | None = None  # env steps of the run, all worlds together
    minutes: float | None = None  # [min] this session's wall clock


def now_iso() -> str:
    """The local time to the second, as the run's files record it."""
    return datetime.now().isoformat(timespec="seconds")


class RunLog:
    """The run's metrics lines: appended to ``metrics.jsonl`` (flushed per line, so a reader can
    stream them), handed to ``on_metrics``, and the numbers of the ``episode``, ``train`` and
    ``eval`` lines written as TensorBoard scalars (``episode/return``, ``train/critic_loss``,
    ``eval/success_rate``, ...) at the line's ``env_steps``, to an event file in the same directory.
    An episode's ``clash`` is 1 or 0 there, and ``episode/success`` is 1 if it reached a target."""

    CURVES = ("episode", "train", "eval")  # the line types with scalars
    COUNTERS = frozenset({"type", "episode", "episodes", "train_episodes", "env_steps", "world", "wall_s"})

    def __init__(self, out: Path, on_metrics: MetricsCallback | None) -> None:
        self.file = (out / "metrics.jsonl").open("a", encoding="utf-8")
        self.on_metrics = on_metrics
        self.board = SummaryWriter(log_dir=str(out))

    def write(self, line: dict[str, Any]) -> None:
        self.file.write(json.dumps(line) + "\n")
        self.file.flush()
        if self.on_metrics is not None:
            self.on_metrics(line)
        kind = line["type"]
        if kind not in self.CURVES:
            return
        scalars = {k: v for k, v in line.items() if k not in self.COUNTERS}
        if kind == "episode":
            scalars["clash"] = scalars["clash"] is not None
            scalars["success"] = scalars["targets_reached"] >= 1
        for key, value in scalars.items():
            if isinstance(value, int | float):  # bools too
                self.board.add_scalar(f"{kind}/{key}", float(value), line["env_steps"])
        if kind == "train":  # every log_every_s: the curves keep up with the losses
            self.board.flush()

    def close(self) -> None:
        self.file.close()
        self.board.close()


class EpisodeStats:
    """Running sums of the N worlds' current episodes and a window of the last finished ones."""

    def __init__(self, n: int, window: int, recent_returns: list[float]) -> None:
        self.sums = {key: np.zeros(n) for key in ("return", "return_paper", "return_deeploco")}
        self.returns: deque[float] = deque(recent_returns, maxlen=window)  # training return
        self.targets: deque[int] = deque(maxlen=window)
        self.clashes: deque[bool] = deque(maxlen=window)

    def add(self, reward: np.ndarray, info: dict[str, Any]) -> None:
        """Accumulate one vector step: training rewards ``(N,)`` and the info's reward terms."""
        self.sums["return"] += reward
        self.sums["return_paper"] += info["reward_terms"]["paper"]
        self.sums["return_deeploco"] += info["reward_terms"]["deeploco"]

    def finish(self, i: int, terminated: bool, info: dict[str, Any]) -> dict[str, Any]:
        """Close world i's episode; its metrics line fields."""
        line: dict[str, Any] = {key: float(total[i]) for key, total in self.sums.items()}
        line["targets_reached"] = int(info["targets_reached"][i])
        line["clash"] = info["event"][i] if terminated else None
        line["steps"] = int(info["steps"][i])
        for total in self.sums.values():
            total[i] = 0.0
        self.returns.append(line["return"])
        self.targets.append(line["targets_reached"])
        self.clashes.append(line["clash"] is not None)
        return line

    def window_mean(self) -> float | None:
        """Mean training return over the window, once it is full."""
        full = len(self.returns) == self.returns.maxlen
        return float(np.mean(self.returns)) if full else None

    def recent_mean(self) -> float | None:
        """Mean training return over the window as far as it is filled (None before any episode)."""
        return float(np.mean(self.returns)) if self.returns else None

    def summary(self) -> dict[str, str]:
        """Progress-bar fields: return of the last 20 episodes, targets and clash rate of the window."""
        if not self.returns:
            return {}
        return {
            "ret": f"{np.mean(list(self.returns)[-20:]):.2f}",
            "tgt": f"{np.mean(self.targets):.2f}" if self.targets else "-",
            "clash": f"{np.mean(self.clashes):.2f}" if self.clashes else "-",
        }


class TrainingLoop(Protocol):
    """What a callback reads of the loop that calls it (:class:`hexsandbox.learning.train.Trainer`)."""

    config: TrainConfig
    learner: HLCLearner
    buffer: ReplayBuffer  # the replay memory
    stats: EpisodeStats
    log: RunLog
    out: Path  # the run directory
    run_info: dict[str, Any]  # config.json: the config, reward, seed and world settings
    episodes: int  # finished episodes of the run, all sessions
    env_steps: int  # transitions collected, all sessions
    best_mean: float | None  # the best window mean of the training return (None: no window filled)
    best_score: float | None  # the best validation score (None: no validation yet)
    budget: Budget  # this session's
    stopped: str  # why the session stopped; "" while it runs
    lookahead: Any  # the lookahead teacher (hexsandbox.learning.lookahead.Lookahead), or None

    @property
    def learning(self) -> bool:
        """Whether the memory holds enough transitions for updates."""
        ...

    def wall_s(self) -> float:
        """Wall-clock seconds of the run, all sessions."""
        ...


class Callback:
    """A training callback: override the hooks it needs (see the module docstring); each does
    nothing by default, and ``on_step`` keeps the session going."""

    def on_training_start(self, loop: TrainingLoop) -> None:
        """Before the first step."""

    def on_episode_end(self, loop: TrainingLoop, line: dict[str, Any]) -> None:
        """A world's episode ended; ``line`` is its ``"episode"`` metrics line."""

    def on_new_best_return(self, loop: TrainingLoop) -> None:
        """``loop.best_mean`` rose with this step's finished episodes."""

    def on_update(self, loop: TrainingLoop, losses: dict[str, float]) -> None:
        """A gradient update returned ``losses``."""

    def on_step(self, loop: TrainingLoop) -> bool:
        """After a vector step and its updates; False stops the session."""
        return True

    def on_training_end(self, loop: TrainingLoop) -> None:
        """The session stopped (``loop.stopped`` says why)."""


class CallbackList(Callback):
    """Several callbacks as one: each hook calls them in order, ``on_training_end`` in reverse;
    ``on_step`` asks every one (none is skipped) and is False if any is."""

    def __init__(self, callbacks: Sequence[Callback]) -> None:
        self.callbacks = list(callbacks)

    def on_training_start(self, loop: TrainingLoop) -> None:
        for cb in self.callbacks:
            cb.on_training_start(loop)

    def on_episode_end(self, loop: TrainingLoop, line: dict[str, Any]) -> None:
        for cb in self.callbacks:
            cb.on_episode_end(loop, line)

    def on_new_best_return(self, loop: TrainingLoop) -> None:
        for cb in self.callbacks:
            cb.on_new_best_return(loop)

    def on_update(self, loop: TrainingLoop, losses: dict[str, float]) -> None:
        for cb in self.callbacks:
            cb.on_update(loop, losses)

    def on_step(self, loop: TrainingLoop) -> bool:
        return all([cb.on_step(loop) for cb in self.callbacks])

    def on_training_end(self, loop: TrainingLoop) -> None:
        for cb in reversed(self.callbacks):
            cb.on_training_end(loop)


class MetricsLogger(Callback):
    """metrics.jsonl's ``episode`` lines; a ``train`` line every ``every_s`` [s] with the mean
    losses of the updates since the last one, steps/s, the updates, the memory's size and taught
    share, the actor's learning rate; the ``end`` line (why the session stopped)."""

    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self.losses: dict[str, list[float]] = {}
        self.sps = 0.0  # env steps per second over the last train line's interval

    def on_training_start(self, loop: TrainingLoop) -> None:
        self.last, self.steps_at = time.monotonic(), loop.env_steps

    def on_episode_end(self, loop: TrainingLoop, line: dict[str, Any]) -> None:
        loop.log.write(line)

    def on_update(self, loop: TrainingLoop, losses: dict[str, float]) -> None:
        for key, value in losses.items():
            self.losses.setdefault(key, []).append(value)

    def on_step(self, loop: TrainingLoop) -> bool:
        now = time.monotonic()
        if now - self.last >= self.every_s:
            self.sps = (loop.env_steps - self.steps_at) / (now - self.last)
            memory, learner, ahead = loop.buffer, loop.learner, loop.lookahead
            extra = {} if ahead is None else {  # its branches' world steps; its labels not the network's
                "lookahead_steps": ahead.steps, "lookahead_switched": ahead.switched / max(ahead.labelled, 1)}
            loop.log.write({"type": "train", "env_steps": loop.env_steps, "episodes": loop.episodes,
                            "sps": self.sps, "wall_s": loop.wall_s(), "updates": learner.updates,
                            "buffer": len(memory), "taught": float(memory.taught[: len(memory)].mean()),
                            "actor_lr": learner.actor_opt.param_groups[0]["lr"],
                            **extra, **{k: float(np.mean(v)) for k, v in self.losses.items()}})  # fmt: skip
            self.losses.clear()
            self.last, self.steps_at = now, loop.env_steps
        return True

    def on_training_end(self, loop: TrainingLoop) -> None:
        loop.log.write({"type": "end", "stopped": loop.stopped, "episodes": loop.episodes,
                        "env_steps": loop.env_steps, "wall_s": loop.wall_s(),
                        "best_mean_return": loop.best_mean})  # fmt: skip


class ProgressBar(Callback):
    """A tqdm bar (stderr) of the run's env steps towards the budget's ``steps`` if it has them,
    else of its episodes (towards ``episodes`` if given), showing every second the recent return,
    targets and clash rate, and the logger's steps/s."""

    def __init__(self, budget: Budget, logger: MetricsLogger, enabled: bool = True) -> None:
        self.budget, self.logger, self.enabled = budget, logger, enabled
        self.by_steps = budget.steps is not None and budget.episodes is None

    def on_training_start(self, loop: TrainingLoop) -> None:
        total, done = (
            (self.budget.steps, loop.env_steps) if self.by_steps else (self.budget.episodes, loop.episodes)
        )
        self.bar = tqdm(total=total, initial=done, unit="step" if self.by_steps else "ep",
                        disable=not self.enabled, dynamic_ncols=True)  # fmt: skip
        self.last = time.monotonic()
        self.steps_shown = loop.env_steps

    def on_episode_end(self, loop: TrainingLoop, line: dict[str, Any]) -> None:
        if not self.by_steps:
            self.bar.update(1)

    def on_step(self, loop: TrainingLoop) -> bool:
        if self.by_steps:
            self.bar.update(loop.env_steps - self.steps_shown)
            self.steps_shown = loop.env_steps
        now = time.monotonic()
        if now - self.last >= 1.0:
            self.bar.set_postfix(**loop.stats.summary(), sps=f"{self.logger.sps:.0f}")
            self.last = now
        return True

    def on_training_end(self, loop: TrainingLoop) -> None:
        self.bar.close()


def save_run_policy(loop: TrainingLoop, name: str, mean_return: float | None, **extra: float) -> None:
    """The learner's actor as policy file ``name`` of the run directory, with the run's record."""
    c, learner = loop.config, loop.learner
    run = {**loop.run_info, "config": c.name, "episodes": loop.episodes, "env_steps": loop.env_steps,
           "mean_return": mean_return, "saved": now_iso(), **extra}  # fmt: skip
    correction = None if learner.correction is None else learner.correction.config
    reward = loop.run_info["reward"]
    save_policy(loop.out / name, learner.actor, c.policy.hidden, c.name, reward, run, correction)


class Validator(Callback):
    """Every ``every_s`` [s] (or, with ``every_steps``, every that many env steps: reproducible on
    any machine) once the learner updates, and when the session stops (unless interrupted), the
    noise-free actor runs ``episodes`` episodes on the held-out ``maps`` (at least
    one each), logged as an ``eval`` line (the ``hexsandbox eval --json`` keys) with its ``score``,
    success rate minus clash rate (plus a thousandth of the targets per episode, which decides
    ties). best.pt is the policy of the best score, or the final policy if
    none was validated. With ``before``, also before the first step: the "before" of a run started
    from a policy, and its best.pt until beaten."""

    def __init__(
        self,
        maps: Sequence[Map],
        episodes: int,
        every_s: float,
        leg_controller: str,
        before: bool,
        every_steps: int = 0,
        perception: str = "exact",
    ) -> None:
        self.maps, self.episodes, self.every_s, self.every_steps = list(maps), episodes, every_s, every_steps
        self.leg_controller, self.before, self.perception = leg_controller, before, perception

    def on_training_start(self, loop: TrainingLoop) -> None:
        if self.before:
            self.validate(loop)
        self.last, self.last_steps = time.monotonic(), loop.env_steps

    def on_step(self, loop: TrainingLoop) -> bool:
        if self.every_steps > 0:
            due = loop.env_steps - self.last_steps >= self.every_steps
        else:
            due = time.monotonic() - self.last >= self.every_s
        if loop.learning and due:
            self.validate(loop)
            self.last, self.last_steps = time.monotonic(), loop.env_steps
        return True

    def on_training_end(self, loop: TrainingLoop) -> None:
        if loop.stopped != "interrupted":
            self.validate(loop)  # the final policy competes for best.pt too
        if loop.best_score is None:
            save_run_policy(loop, "best.pt", loop.stats.recent_mean())  # nothing to choose from

    def validate(self, loop: TrainingLoop) -> None:
        """One validation: the ``eval`` line, and best.pt if it is the best so far."""
        start = time.monotonic()
        learner = loop.learner
        policy = LearnedPolicy(copy.deepcopy(learner.actor), "validation", loop.config.name,
                               loop.run_info["reward"], {})  # fmt: skip
        if learner.correction is not None:
            policy = SafePolicy(policy, learner.correction)
        episodes = max(self.episodes, len(self.maps))
        m = evaluate(policy, self.maps, episodes, leg_controller=self.leg_controller,
                     perception=self.perception).metrics()
        # ties (in episodes, 1 / eval_episodes apart) go to the more targets per episode
        score = m["success_rate"] - m["clash_rate"] + 1e-3 * m["targets_per_episode"]
        loop.log.write({"type": "eval", "env_steps": loop.env_steps, "train_episodes": loop.episodes,
                        "wall_s": loop.wall_s(), **m, "score": score,
                        "eval_s": time.monotonic() - start})  # fmt: skip
        if loop.best_score is None or score > loop.best_score:
            loop.best_score = score
            save_run_policy(loop, "best.pt", loop.stats.window_mean(), validation_score=score)


class Checkpointer(Callback):
    """checkpoint.pt every ``every_s`` [s] and when the session stops; final.pt when it stops. With
    ``best_by_return`` (no validation), best.pt is the policy at each new best window mean of the
    training return (noisy training episodes, no extra env steps), or the final policy if no window
    filled."""

    def __init__(self, every_s: float, best_by_return: bool) -> None:
        self.every_s, self.best_by_return = every_s, best_by_return

    def on_training_start(self, loop: TrainingLoop) -> None:
        self.last = time.monotonic()

    def on_new_best_return(self, loop: TrainingLoop) -> None:
        if self.best_by_return:
            save_run_policy(loop, "best.pt", loop.best_mean)

    def on_step(self, loop: TrainingLoop) -> bool:
        now = time.monotonic()
        if now - self.last >= self.every_s:
            self.save(loop)
            self.last = now
        return True

    def on_training_end(self, loop: TrainingLoop) -> None:
        self.save(loop)
        final_mean = loop.stats.recent_mean()
        save_run_policy(loop, "final.pt", final_mean)
        if self.best_by_return and loop.best_mean is None:
            save_run_policy(loop, "best.pt", final_mean)  # nothing to choose from

    def save(self, loop: TrainingLoop) -> None:
        """checkpoint.pt: the learner's state and the run's counters."""
        meta = {**loop.run_info, "episodes": loop.episodes, "env_steps": loop.env_steps,
                "wall_s": loop.wall_s(), "best_mean_return": loop.best_mean,
                "recent_returns": list(loop.stats.returns), "best_eval_score": loop.best_score}  # fmt: skip
        save_training(loop.out / "checkpoint.pt", loop.learner, meta)


def save_training(path: Path, learner: HLCLearner, meta: dict[str, Any]) -> None:
    """checkpoint.pt in the ``hexsandbox.core.checkpoint`` envelope: the networks as ``state_dict``,
    the run's counters as ``meta``, optimiser and RNG states beside them. Written atomically."""
    state = learner.state_dict()
    payload = {
        "format": f"hexsandbox.{TRAIN_KIND}",
        "version": 1,
        "state_dict": state["networks"],
        "meta": meta,
        "optimizers": state["optimizers"],
        "counters": state["counters"],
        "rng": state["rng"],
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_training(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint.pt that :func:`save_training` wrote (``CheckpointError`` if it lacks a part)."""
    ckpt = load_checkpoint(path, TRAIN_KIND)
    missing = [k for k in ("optimizers", "counters", "rng") if k not in ckpt]
    missing += [f"meta.{k}" for k in TRAIN_META if k not in ckpt["meta"]]
    if missing:
        raise CheckpointError(f"{path}: training checkpoint lacks {missing}")
    return ckpt
