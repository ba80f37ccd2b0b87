"""``hexsandbox train``: train the high-level controller on the toy world (paper §IV, §VI).

One loop serves every preset of ``hexsandbox.learning.config``: N worlds (``HexapodNavVectorEnv`` with
random maps) step together; each vector step stores N transitions and earns
``N * updates_per_transition`` gradient updates, once the replay memory holds
``learning_starts`` transitions. The actor acts from the first step, with the paper's exploration
noise (as in the original DDPG): uniform random footholds almost always make the robot unsafe
within a step or two, so they would fill the memory with one kind of ending only.

A run directory holds:

- ``metrics.jsonl``: one JSON object per line, told apart by ``type``: ``"start"`` (the session's
  settings), ``"episode"`` (one per finished episode: episode, env_steps, wall_s, return (the
  training reward), return_paper, return_deeploco, targets_reached, clash (the ending event or
  null), steps, world), ``"train"`` (every ``log_every_s``: losses, q_mean, steps/s, buffer size)
  ``"eval"`` (with ``eval_every_s``, see best.pt) and ``"end"`` (why the session stopped);
- ``config.json``: the learner config and the run's settings;
- ``checkpoint.pt``: everything needed to resume (networks, targets, optimisers, counters, RNG
  states), written every ``checkpoint_every_s`` and at the end. The replay memory is not saved (up
  to GBs): a resumed run refills it from the current actor, with its exploration noise, before
  updating again;
- ``best.pt``: the policy with the highest mean training return over the last ``best_window``
  finished episodes (noisy training episodes, no separate evaluation: it costs no extra env steps);
  if the run ends before a full window, the final policy. With ``eval_every_s``, instead the
  policy of the best validation: every ``eval_every_s`` the noise-free actor runs
  ``eval_episodes`` episodes on held-out suite-like maps (``hexsandbox.evaluation.suite.validation_maps``),
  logged as an ``"eval"`` line (the ``hexsandbox eval --json`` keys), scored by success rate minus
  clash rate;
- ``final.pt``: the policy when the session stops.

Budgets: ``episodes`` counts all episodes of the run, earlier sessions included (so resuming an
interrupted run with the same command finishes it); ``minutes`` counts this session's wall clock.
SIGINT (Ctrl-C) or SIGTERM stops cleanly after the current step: checkpoint, final policy, exit 0.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.controllers.leg import LEG_CONTROLLERS
from hexsandbox.controllers.policies import load_policy
from hexsandbox.controllers.safety import SafePolicy
from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE
from hexsandbox.core.provenance import command_line, git_commit
from hexsandbox.core.threads import set_threads
from hexsandbox.env import EnvConfig, HexapodNavVectorEnv
from hexsandbox.evaluation.evaluate import evaluate
from hexsandbox.evaluation.suite import validation_maps
from hexsandbox.learning.buffer import ReplayBuffer, ReplaySample, mixed_sample
from hexsandbox.learning.clone import CloneLearner
from hexsandbox.learning.config import (
    CONFIGS,
    CONTINUING,
    FIELD_DOCS,
    TEACHERS,
    TrainConfig,
    get_config,
    override,
)
from hexsandbox.learning.ddpg import Learner
from hexsandbox.learning.demos import collect_demonstrations
from hexsandbox.learning.finetune import init_from_policy, load_maps, map_cycle
from hexsandbox.world.rewards import REWARDS

TRAIN_KIND = "hlc-train"  # checkpoint.pt format tag: hexsandbox.hlc-train, version 1
MetricsCallback = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class TrainResult:
    """What a training session did."""

    out: Path  # the run directory
    episodes: int  # finished episodes of the run, all sessions
    env_steps: int  # transitions collected, all sessions
    stopped: str  # "episodes" | "minutes" | "interrupted"
    best_mean_return: float | None  # the best window mean of the training return, if a window filled


def default_out(config: str, reward: str, seed: int) -> Path:
    """``runs/<config>-<reward>-<seed>-<YYYYmmdd-HHMMSS>``."""
    return Path("runs") / f"{config}-{reward}-{seed}-{datetime.now():%Y%m%d-%H%M%S}"


class _StopOnSignal:
    """While active (main thread only), SIGINT/SIGTERM set ``requested`` instead of killing the
    loop mid-update; a second SIGINT interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> _StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class _MetricsLog:
    """Appends JSON lines to ``metrics.jsonl`` (flushed per line, so a reader can stream them) and
    hands each line to the callback."""

    def __init__(self, path: Path, callback: MetricsCallback | None) -> None:
        self.file = path.open("a", encoding="utf-8")
        self.callback = callback

    def write(self, line: dict[str, Any]) -> None:
        self.file.write(json.dumps(line) + "\n")
        self.file.flush()
        if self.callback is not None:
            self.callback(line)

    def close(self) -> None:
        self.file.close()


def _save_training(path: Path, learner: Learner, meta: dict[str, Any]) -> None:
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


TRAIN_META = ("config", "reward", "seed", "leg_controller", "density", "max_steps", "episodes", "env_steps",
              "wall_s", "best_mean_return", "recent_returns")  # fmt: skip


def _load_training(path: str | os.PathLike) -> dict[str, Any]:
    ckpt = load_checkpoint(path, TRAIN_KIND)
    missing = [k for k in ("optimizers", "counters", "rng") if k not in ckpt]
    missing += [f"meta.{k}" for k in TRAIN_META if k not in ckpt["meta"]]
    if missing:
        raise CheckpointError(f"{path}: training checkpoint lacks {missing}")
    return ckpt


@dataclass(frozen=True)
class _Settings:
    """One session's settings: the caller's, with defaults filled in or taken from the checkpoint."""

    config: TrainConfig
    reward: str
    seed: int
    out: Path
    leg_controller: str
    density: float | None  # obstacles per m^2 of the random maps; None: the env's default
    max_steps: int | None  # episode step limit; None: the env's default


def _settings(
    config: TrainConfig | None,
    reward: str | None,
    seed: int | None,
    out: str | os.PathLike | None,
    leg_controller: str | None,
    density: float | None,
    max_steps: int | None,
    resume: str | os.PathLike | None,
    ckpt: dict[str, Any] | None,
) -> _Settings:
    if ckpt is None:
        if config is None:
            raise ValueError("config is required for a fresh run")
        reward, seed = reward or "paper", 0 if seed is None else seed
        out = out if out is not None else default_out(config.name, reward, seed)
        settings = _Settings(config, reward, seed, Path(out), leg_controller or "learned", density, max_steps)
    else:
        meta = ckpt["meta"]
        config, reward = _resolve_resume(ckpt, config, reward, str(resume))
        settings = _Settings(
            config,
            reward,
            meta["seed"] if seed is None else seed,
            Path(out) if out is not None else Path(resume).parent,
            leg_controller or meta["leg_controller"],
            meta["density"] if density is None else density,
            meta["max_steps"] if max_steps is None else max_steps,
        )
    if settings.reward not in REWARDS:
        raise ValueError(f"reward must be one of {REWARDS}, got {settings.reward!r}")
    if settings.leg_controller not in LEG_CONTROLLERS:
        raise ValueError(f"leg_controller must be one of {LEG_CONTROLLERS}, got {settings.leg_controller!r}")
    return settings


def _resolve_resume(
    ckpt: dict[str, Any], config: TrainConfig | None, reward: str | None, source: str
) -> tuple[TrainConfig, str]:
    """The resumed run's config and reward; a different one asked for is refused (only the number
    of worlds may change)."""
    saved = TrainConfig.from_dict(ckpt["meta"]["config"])
    if config is not None:
        asked = config.with_fields(num_envs=saved.runner.num_envs).to_dict()
        differ = [f"{section}.{k}" for section, values in saved.to_dict().items() if isinstance(values, dict)
                  for k, v in values.items() if asked[section][k] != v]  # fmt: skip
        if asked["name"] != saved.name:
            differ.insert(0, "name")
        if differ:
            raise ValueError(
                f"{source} was trained with config {saved.name!r}; the config asked for differs in "
                f"{differ} (only num_envs may change on resume)"
            )
        saved = saved.with_fields(num_envs=config.runner.num_envs)
    if reward is not None and reward != ckpt["meta"]["reward"]:
        raise ValueError(f"{source} was trained with reward {ckpt['meta']['reward']!r}, not {reward!r}")
    return saved, ckpt["meta"]["reward"]


class _EpisodeStats:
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

    def summary(self) -> dict[str, str]:
        """Progress-bar fields: return of the last 20 episodes, targets and clash rate of the window."""
        if not self.returns:
            return {}
        return {
            "ret": f"{np.mean(list(self.returns)[-20:]):.2f}",
            "tgt": f"{np.mean(self.targets):.2f}" if self.targets else "-",
            "clash": f"{np.mean(self.clashes):.2f}" if self.clashes else "-",
        }


def train(
    config: TrainConfig | None = None,
    reward: str | None = None,
    seed: int | None = None,
    out: str | os.PathLike | None = None,
    episodes: int | None = None,
    minutes: float | None = None,
    resume: str | os.PathLike | None = None,
    leg_controller: str | None = None,
    density: float | None = None,
    max_steps: int | None = None,
    on_metrics: MetricsCallback | None = None,
    progress: bool = True,
    threads: int = 1,
    init_from: str | os.PathLike | None = None,
    maps: list[str | os.PathLike] | None = None,
    map_fraction: float = 1.0,
) -> TrainResult:
    """Train (or resume training) an HLC; see the module docstring for what is written.

    Args:
        config: learner preset (required unless resuming; on resume only ``num_envs`` may differ).
        reward: ``"paper"`` (eq. 1, default) or ``"deeploco"`` (eq. 2-3).
        seed: seeds networks, noise and maps (default 0; on resume the saved one).
        out: run directory (default ``runs/<config>-<reward>-<seed>-<time>``; on resume the
            checkpoint's directory).
        episodes: stop when the run has this many finished episodes.
        minutes: stop after this many minutes of this session.
        resume: a ``checkpoint.pt`` to continue from.
        leg_controller: ``"learned"`` (default) or ``"exact"``.
        density, max_steps: random-map obstacle density [1/m^2] and episode step limit; None keeps
            the env's defaults (or, on resume, the saved values).
        on_metrics: called with every metrics line as it is written.
        progress: show a tqdm progress bar (stderr).
        threads: torch and BLAS CPU threads (1 or 2). 1 is the default: on a busy 2-core machine two threads
            made an update 3-15x slower, not faster (measured).
        init_from: a policy file to start the actor from (``hexsandbox.learning.finetune``); its
            network, low_gain and safety layer must be the config's. The demonstrations are still
            collected, the updates on them alone skipped: the policy has learned from them already.
            With validation, the policy is validated before the first step, so best.pt is never worse
            than the policy it started from, and the first ``eval`` line is the "before".
        maps: map files to train on for a share ``map_fraction`` of the episodes (random maps for
            the rest); with validation, these maps are the validation set.
    """
    if episodes is None and minutes is None:
        raise ValueError("give a budget: episodes and/or minutes")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if minutes is not None and minutes <= 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    if threads not in (1, 2):
        raise ValueError(f"threads must be 1 or 2, got {threads}")
    if init_from is not None and resume is not None:
        raise ValueError("give either --init-from (a new run from a policy) or --resume, not both")
    if maps is None and map_fraction != 1.0:
        raise ValueError("--map-fraction needs --maps")
    given = load_maps(maps) if maps is not None else None
    ckpt = _load_training(resume) if resume is not None else None
    s = _settings(config, reward, seed, out, leg_controller, density, max_steps, resume, ckpt)
    c, n = s.config, s.config.runner.num_envs
    if c.name in CONTINUING and init_from is None and ckpt is None:
        raise ValueError(
            f"config {c.name!r} continues a trained policy: give --init-from POLICY "
            "(e.g. the best.pt of a --config cells run) or --resume a run of it"
        )
    set_threads(threads)  # torch's and numpy's products' (hexsandbox.core.threads)
    s.out.mkdir(parents=True, exist_ok=True)

    learner = Learner(c, seed=s.seed) if c.algo.method == "ddpg" else CloneLearner(c, seed=s.seed)
    episode, env_steps, wall_before, best_mean, recent = 0, 0, 0.0, None, []
    best_score: float | None = None  # the best validation's success rate minus clash rate
    if ckpt is not None:
        learner.load_state_dict(
            {"networks": ckpt["state_dict"], **{k: ckpt[k] for k in ("optimizers", "counters", "rng")}}
        )
        meta = ckpt["meta"]
        episode, env_steps, wall_before = meta["episodes"], meta["env_steps"], meta["wall_s"]
        best_mean, recent = meta["best_mean_return"], meta["recent_returns"]
        best_score = meta.get("best_eval_score")
    elif init_from is not None:
        init_from_policy(learner, init_from, c)
    stats = _EpisodeStats(n, c.runner.best_window, recent)
    # A resumed session draws other maps than the first one did.
    env_seed = int(np.random.SeedSequence([s.seed, episode]).generate_state(1)[0])
    density = EnvConfig().density if s.density is None else s.density
    train_maps = c.runner.maps if given is None else map_cycle(given, map_fraction, env_seed, density)
    env = HexapodNavVectorEnv(n, maps=train_maps, reward=s.reward, leg_controller=s.leg_controller,
                              density=s.density, max_steps=s.max_steps, seed=env_seed)  # fmt: skip
    run_info = {"config": c.to_dict(), "reward": s.reward, "seed": s.seed, "leg_controller": s.leg_controller,
                "density": env.core.config.density, "max_steps": env.core.config.max_steps,
                "init_from": None if init_from is None else str(init_from),
                "maps": None if maps is None else [str(m) for m in maps],
                "map_fraction": None if maps is None else map_fraction}  # fmt: skip
    (s.out / "config.json").write_text(json.dumps(run_info, indent=2) + "\n")
    buffer = ReplayBuffer(c.algo.buffer_size, OBS_SIZE, ACT_SIZE)
    log = _MetricsLog(s.out / "metrics.jsonl", on_metrics)
    log.write({"type": "start", **run_info, "num_envs": n, "episodes": episode, "env_steps": env_steps,
               "resumed_from": None if resume is None else str(resume), "time": _now(),
               "command": command_line(), "git_commit": git_commit()})  # fmt: skip
    t0 = time.monotonic()

    def budget_used() -> float:
        """The share of this session's budget used so far: the larger of minutes and episodes."""
        used = 0.0 if minutes is None else (time.monotonic() - t0) / (60.0 * minutes)
        return max(used, 0.0 if episodes is None else episode / episodes)

    def wall_s() -> float:
        return wall_before + time.monotonic() - t0

    def save_policy_as(name: str, mean_return: float | None, **extra: float) -> None:
        run = {**run_info, "config": c.name, "episodes": episode, "env_steps": env_steps,
               "mean_return": mean_return, "saved": _now(), **extra}  # fmt: skip
        correction = None if learner.correction is None else learner.correction.config
        save_policy(s.out / name, learner.actor, c.policy.hidden, c.name, s.reward, run, correction)

    def save_state() -> None:
        meta = {**run_info, "episodes": episode, "env_steps": env_steps, "wall_s": wall_s(),
                "best_mean_return": best_mean, "recent_returns": list(stats.returns),
                "best_eval_score": best_score}  # fmt: skip
        _save_training(s.out / "checkpoint.pt", learner, meta)

    demos = None
    if c.teacher.demo_transitions > 0:  # not saved in checkpoints (like the replay memory): collected anew
        t_demo = time.monotonic()
        t = c.teacher
        demos, summary = collect_demonstrations(t.name, t.demo_transitions, n, t.demo_noise,
                                                env_seed + 1, s.reward, s.leg_controller, s.density,
                                                s.max_steps, maps=c.runner.maps)  # fmt: skip
        log.write({"type": "demos", **summary, "wall_s": time.monotonic() - t_demo})
        if ckpt is None and init_from is None:
            for _ in range(c.teacher.pretrain_updates):
                learner.update(demos.sample(c.algo.batch_size, learner.rng))
            log.write({"type": "pretrain", "updates": c.teacher.pretrain_updates, "wall_s": wall_s()})

    def batch() -> ReplaySample:
        if demos is None:
            return buffer.sample(c.algo.batch_size, learner.rng)
        return mixed_sample(buffer, demos, c.algo.batch_size, c.teacher.demo_fraction, learner.rng)

    validation = None
    if c.validation.eval_every_s > 0:
        validation = validation_maps(c.validation.eval_episodes) if given is None else given

    def validate() -> None:
        nonlocal best_score
        t_eval = time.monotonic()
        policy = LearnedPolicy(copy.deepcopy(learner.actor), "validation", c.name, s.reward, {})
        if learner.correction is not None:
            policy = SafePolicy(policy, learner.correction)
        episodes_ = max(c.validation.eval_episodes, len(validation))
        m = evaluate(policy, validation, episodes_, leg_controller=s.leg_controller).metrics()
        score = m["success_rate"] - m["clash_rate"]
        log.write({"type": "eval", "env_steps": env_steps, "train_episodes": episode, "wall_s": wall_s(),
                   **m, "score": score, "eval_s": time.monotonic() - t_eval})  # fmt: skip
        if best_score is None or score > best_score:
            best_score = score
            save_policy_as("best.pt", stats.window_mean(), validation_score=score)

    if validation is not None and init_from is not None and ckpt is None:
        validate()  # the policy it starts from: the "before", and best.pt until beaten
    teacher = load_policy(c.teacher.name) if c.teacher.label_every > 0 else None
    obs, _ = env.reset(seed=env_seed)
    vector_steps = 0
    update_from = max(c.algo.batch_size, c.algo.learning_starts)
    credit = 0.0  # gradient updates earned and not yet done
    losses: dict[str, list[float]] = {}
    last_log = last_ckpt = last_bar = last_eval = time.monotonic()
    steps_at_log, sps = env_steps, 0.0
    stopped = ""
    bar = tqdm(total=episodes, initial=episode, unit="ep", disable=not progress, dynamic_ncols=True)
    try:
        with _StopOnSignal() as stop:
            while not stopped:
                action = learner.act(obs, explore=True)
                labels = None
                if teacher is not None and vector_steps % c.teacher.label_every == 0:
                    labels = teacher.act(obs, env.state)
                    if c.teacher.mix > 0.0:  # DAgger's beta: the teacher acts in these worlds
                        led = learner.rng.random(n) < c.teacher.mix
                        action = np.where(led[:, None], labels, action).astype(np.float32)
                next_obs, rew, terminated, truncated, info = env.step(action)
                buffer.add(obs, action, rew, info["final_obs"], terminated, teacher=labels)
                vector_steps += 1
                obs = next_obs
                env_steps += n
                stats.add(rew, info)
                done = terminated | truncated
                for i in np.flatnonzero(done):
                    episode += 1
                    line = stats.finish(i, bool(terminated[i]), info)
                    log.write({"type": "episode", "episode": episode, "env_steps": env_steps,
                               "wall_s": wall_s(), **line, "world": int(i)})  # fmt: skip
                    bar.update(1)
                if done.any():
                    learner.reset_exploration(done)
                    mean = stats.window_mean()
                    if mean is not None and (best_mean is None or mean > best_mean):
                        best_mean = mean
                        if validation is None:
                            save_policy_as("best.pt", best_mean)

                credit += n * c.algo.updates_per_transition
                if len(buffer) >= update_from:
                    if c.algo.actor_lr_final >= 0.0:
                        learner.decay_lr(budget_used())
                    while credit >= 1.0:
                        for key, value in learner.update(batch()).items():
                            losses.setdefault(key, []).append(value)
                        credit -= 1.0
                else:
                    credit = 0.0

                now = time.monotonic()
                if now - last_log >= c.runner.log_every_s:
                    sps = (env_steps - steps_at_log) / (now - last_log)
                    log.write({"type": "train", "env_steps": env_steps, "episodes": episode, "sps": sps,
                               "wall_s": wall_s(), "updates": learner.updates, "buffer": len(buffer),
                               "taught": float(buffer.taught[: len(buffer)].mean()),
                               "actor_lr": learner.actor_opt.param_groups[0]["lr"],
                               **{k: float(np.mean(v)) for k, v in losses.items()}})  # fmt: skip
                    losses.clear()
                    last_log, steps_at_log = now, env_steps
                if now - last_bar >= 1.0:
                    bar.set_postfix(**stats.summary(), sps=f"{sps:.0f}")
                    last_bar = now
                learning = len(buffer) >= update_from
                if validation is not None and learning and now - last_eval >= c.validation.eval_every_s:
                    validate()
                    last_eval = time.monotonic()
                if now - last_ckpt >= c.runner.checkpoint_every_s:
                    save_state()
                    last_ckpt = now

                if stop.requested:
                    stopped = "interrupted"
                elif episodes is not None and episode >= episodes:
                    stopped = "episodes"
                elif minutes is not None and now - t0 >= 60.0 * minutes:
                    stopped = "minutes"
    finally:
        bar.close()
        env.close()
    save_state()
    final_mean = float(np.mean(stats.returns)) if stats.returns else None
    save_policy_as("final.pt", final_mean)
    if validation is not None and stopped != "interrupted":
        validate()  # the final policy competes for best.pt too
    if (best_score if validation is not None else best_mean) is None:
        save_policy_as("best.pt", final_mean)  # nothing to choose from: the final policy
    log.write({"type": "end", "stopped": stopped, "episodes": episode, "env_steps": env_steps,
               "wall_s": wall_s(), "best_mean_return": best_mean})  # fmt: skip
    log.close()
    return TrainResult(s.out, episode, env_steps, stopped, best_mean)


def _now() -> str:
    return datetime.now().isoformat(timespec="seconds")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        choices=sorted(CONFIGS),
        default=None,
        help="learner preset (default: paper; on --resume the checkpoint's)",
    )
    parser.add_argument(
        "--reward", choices=REWARDS, default=None, help="training reward: eq. 1 or eq. 2-3 (default: paper)"
    )
    parser.add_argument("--seed", type=int, default=None, help="seed of networks, noise and maps (default 0)")
    parser.add_argument("--episodes", type=int, default=None, help="stop when the run has this many episodes")
    parser.add_argument("--minutes", type=float, default=None, help="stop after this many minutes")
    parser.add_argument(
        "--out", default=None, help="run directory (default runs/<config>-<reward>-<seed>-<time>)"
    )
    parser.add_argument("--resume", default=None, metavar="CHECKPOINT", help="continue from a checkpoint.pt")
    parser.add_argument(
        "--leg-controller",
        choices=LEG_CONTROLLERS,
        default=None,
        help="leg controller inside the world (default: learned)",
    )
    parser.add_argument("--density", type=float, default=None, help="obstacles per m^2 of the random maps")
    parser.add_argument(
        "--num-envs", type=int, default=None, help="worlds stepping in parallel: the same as --set num_envs=N"
    )
    parser.add_argument(
        "--teacher",
        choices=TEACHERS,
        default=None,
        help="the baseline that makes demonstrations and labels: the same as --set teacher=NAME",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override one field of the preset (repeatable), by its name or section.name, the value "
        "parsed by the field's type: --set actor_lr=1e-3 --set hidden=512,512,512 --set mirror=false; "
        "--fields lists them all; the run's config.json records the result",
    )
    parser.add_argument("--fields", action="store_true", help="list every config field with its preset value")
    parser.add_argument(
        "--max-steps", type=int, default=None, help="HLC steps before an episode is truncated"
    )
    parser.add_argument(
        "--threads",
        type=int,
        choices=(1, 2),
        default=1,
        help="torch and BLAS CPU threads (default 1: best on a busy machine)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--init-from",
        default=None,
        metavar="POLICY",
        help="start the actor from a policy file (e.g. policies/hlc.pt); its network, low_gain and "
        "safety layer must match the config",
    )
    parser.add_argument(
        "--maps",
        nargs="+",
        default=None,
        metavar="FILE",
        help="map files to train on (and validate on, with validation); see --map-fraction",
    )
    parser.add_argument(
        "--map-fraction",
        type=float,
        default=1.0,
        help="share of the episodes on the --maps (the rest on random maps); default 1",
    )


def print_fields(config: TrainConfig) -> None:
    """Every field of ``config``: section.name, type, value, and what it is."""
    for section, values in config.to_dict().items():
        if not isinstance(values, dict):
            continue
        for name, value in values.items():
            print(f"{section}.{name} = {json.dumps(value)}\n    {FIELD_DOCS.get((section, name), '')}")


def run(args: argparse.Namespace) -> int:
    try:
        if args.fields:
            print_fields(get_config(args.config or "paper"))
            return 0
        config = get_config(args.config or "paper") if args.config or not args.resume else None
        items = list(args.set)
        if args.num_envs is not None:
            items.append(f"num_envs={args.num_envs}")
        if args.teacher is not None:
            items.append(f"teacher={args.teacher}")
        if config is None and items:
            saved = TrainConfig.from_dict(_load_training(args.resume)["meta"]["config"])
            if [item.partition("=")[0].strip() for item in items] != ["num_envs"]:
                raise ValueError("a resumed run keeps its config: only --num-envs may change")
            config = saved
        if items:
            config = override(config, items)
        result = train(
            config,
            args.reward,
            args.seed,
            args.out,
            args.episodes,
            args.minutes,
            args.resume,
            args.leg_controller,
            args.density,
            args.max_steps,
            progress=not args.no_progress,
            threads=args.threads,
            init_from=args.init_from,
            maps=args.maps,
            map_fraction=args.map_fraction,
        )
    except (ValueError, CheckpointError) as err:
        print(f"hexsandbox train: {err}", file=sys.stderr)
        return 2
    best = "none" if result.best_mean_return is None else f"{result.best_mean_return:.3f}"
    print(
        f"{result.stopped}: {result.episodes} episodes, {result.env_steps} env steps; "
        f"best mean return {best}; run in {result.out}"
    )
    return 0
