"""``hexsandbox train``: train the high-level controller on the toy world (paper §IV, §VI).

One loop serves every preset of ``hexsandbox.learning.config`` (SB3's shape: a learner, a loop,
callbacks). :class:`Trainer` is the off-policy loop: N worlds (``HexapodNavVectorEnv`` with random
maps) step together; each vector step stores N transitions and earns
``N * updates_per_transition`` gradient updates of the learner, once the replay memory holds
``learning_starts`` transitions. The learner (a :class:`hexsandbox.learning.learner.HLCLearner`:
DDPG / TD3 or the cloning learner, by ``algo.method``) acts from the first step with its own
exploration: uniform random footholds almost always make the robot unsafe within a step or two,
so they would fill the memory with one kind of ending only. What the run writes is done by the
callbacks of ``hexsandbox.learning.callbacks``.

A run directory holds:

- ``metrics.jsonl``: one JSON object per line, told apart by ``type``: ``"start"`` (the session's
  settings), ``"episode"`` (one per finished episode: episode, env_steps, wall_s, return (the
  training reward), return_paper, return_deeploco, targets_reached, clash (the ending event or
  null), steps, world), ``"train"`` (every ``log_every_s``: losses, q_mean, steps/s, buffer size)
  ``"eval"`` (with ``eval_every_s`` or ``eval_every_steps``, see best.pt) and ``"end"`` (why the
  session stopped);
- ``events.out.tfevents.*``: the same curves for TensorBoard (``tensorboard --logdir runs/``):
  ``episode/*``, ``train/*``, ``eval/*`` against env steps;
- ``config.json``: the learner config and the run's settings;
- ``checkpoint.pt``: everything needed to resume (networks, targets, optimisers, counters, RNG
  states), written every ``checkpoint_every_s`` and at the end. The replay memory is not saved (up
  to GBs): a resumed run refills it from the current actor, with its exploration noise, before
  updating again;
- ``best.pt``: the policy with the highest mean training return over the last ``best_window``
  finished episodes (noisy training episodes, no separate evaluation: it costs no extra env steps);
  if the run ends before a full window, the final policy. With validation, instead the policy of
  the best validation: every ``eval_every_s`` (or ``eval_every_steps``) the noise-free actor runs
  ``eval_episodes`` episodes on held-out suite-like maps (``hexsandbox.evaluation.suite.validation_maps``),
  logged as an ``"eval"`` line (the ``hexsandbox eval --json`` keys), scored by success rate minus
  clash rate;
- ``final.pt``: the policy when the session stops.

Budgets (:class:`hexsandbox.learning.callbacks.Budget`, the first reached stops the session):
``steps`` counts the env steps of the run and ``episodes`` its episodes, earlier sessions included
(so resuming an interrupted run with the same command finishes it); with a seed they reproduce a
run on any machine (validate with ``eval_every_steps`` for the same best.pt too). ``minutes``
counts this session's wall clock, which no other machine repeats.
SIGINT (Ctrl-C) or SIGTERM stops cleanly after the current step: checkpoint, final policy, exit 0.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.learned import save_policy
from hexsandbox.controllers.leg import LEG_CONTROLLERS
from hexsandbox.controllers.policies import load_policy
from hexsandbox.core.checkpoint import CheckpointError
from hexsandbox.core.maps import Map
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE
from hexsandbox.core.provenance import command_line, git_commit
from hexsandbox.core.threads import set_threads
from hexsandbox.env import EnvConfig, HexapodNavVectorEnv
from hexsandbox.evaluation.suite import validation_maps
from hexsandbox.learning.buffer import ReplayBuffer, ReplaySample, mixed_sample
from hexsandbox.learning.callbacks import (
    TRAIN_KIND,
    Budget,
    Callback,
    CallbackList,
    Checkpointer,
    EpisodeStats,
    MetricsCallback,
    MetricsLogger,
    ProgressBar,
    RunLog,
    Validator,
    load_training,
    now_iso,
)
from hexsandbox.learning.clone import CloneLearner
from hexsandbox.learning.config import (
    CONFIGS,
    CONTINUING,
    FIELD_DOCS,
    LOOKAHEAD,
    TEACHERS,
    TrainConfig,
    get_config,
    override,
)
from hexsandbox.learning.ddpg import Learner
from hexsandbox.learning.demos import collect_demonstrations
from hexsandbox.learning.finetune import init_from_policy, load_maps, map_cycle
from hexsandbox.learning.learner import HLCLearner
from hexsandbox.learning.lookahead import Lookahead
from hexsandbox.learning.ppo import PPOLearner
from hexsandbox.world.rewards import REWARDS

__all__ = ["LEARNERS", "TRAIN_KIND", "TrainResult", "Trainer", "add_arguments", "default_out", "run", "train"]

# by ``algo.method``
LEARNERS: dict[str, type[HLCLearner]] = {"ddpg": Learner, "clone": CloneLearner, "ppo": PPOLearner}


@dataclass(frozen=True)
class TrainResult:
    """What a training session did."""

    out: Path  # the run directory
    episodes: int  # finished episodes of the run, all sessions
    env_steps: int  # transitions collected, all sessions
    stopped: str  # "episodes" | "minutes" | "interrupted" | "callback" (a callback's on_step said stop)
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


@dataclass(frozen=True)
class RunSettings:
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
) -> RunSettings:
    if ckpt is None:
        if config is None:
            raise ValueError("config is required for a fresh run")
        reward, seed = reward or "paper", 0 if seed is None else seed
        out = out if out is not None else default_out(config.name, reward, seed)
        leg_controller = leg_controller or "learned"
        settings = RunSettings(config, reward, seed, Path(out), leg_controller, density, max_steps)
    else:
        meta = ckpt["meta"]
        config, reward = _resolve_resume(ckpt, config, reward, str(resume))
        settings = RunSettings(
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


class Trainer:
    """The off-policy loop of one session: the learner acts in N worlds with its exploration (and,
    with ``teacher.label_every``, the teacher labels the states, acting itself in a share
    ``teacher.mix`` of them: DAgger); the transitions go to the replay memory; each earns
    ``updates_per_transition`` updates once the memory holds enough, on batches mixed with the
    demonstrations if the config collects any. The callbacks write everything else. Its attributes
    are what :class:`hexsandbox.learning.callbacks.TrainingLoop` lists; ``resumed`` is the meta of
    the checkpoint it continues (the run's counters), ``pretrain`` whether to update on the
    demonstrations alone before the first step."""

    def __init__(
        self,
        settings: RunSettings,
        learner: HLCLearner,
        env: HexapodNavVectorEnv,
        env_seed: int,
        log: RunLog,
        run_info: dict[str, Any],
        resumed: dict[str, Any] | None = None,
        pretrain: bool = True,
    ) -> None:
        c = self.config = settings.config
        self.settings, self.learner, self.env, self.env_seed = settings, learner, env, env_seed
        self.log, self.run_info, self.out, self.pretrain = log, run_info, settings.out, pretrain
        self.buffer = ReplayBuffer(c.algo.buffer_size, OBS_SIZE, ACT_SIZE)
        self.demos: ReplayBuffer | None = None  # not saved in checkpoints (like the memory): collected anew
        meta = resumed or {}
        self.episodes: int = meta.get("episodes", 0)
        self.env_steps: int = meta.get("env_steps", 0)
        self.wall_before: float = meta.get("wall_s", 0.0)
        self.best_mean: float | None = meta.get("best_mean_return")
        self.best_score: float | None = meta.get("best_eval_score")  # success rate minus clash rate
        self.stats = EpisodeStats(c.runner.num_envs, c.runner.best_window, meta.get("recent_returns", []))
        self.update_from = max(c.algo.batch_size, c.algo.learning_starts)
        self.vector_steps, self.credit = 0, 0.0  # credit: gradient updates earned and not yet done
        self.stopped = ""
        self.budget = Budget()
        self.callbacks = CallbackList([])
        self.lookahead: Lookahead | None = None  # the lookahead teacher, if the config's
        self.t0 = time.monotonic()

    @property
    def learning(self) -> bool:
        """Whether the memory holds enough transitions for updates."""
        return len(self.buffer) >= self.update_from

    def wall_s(self) -> float:
        """Wall-clock seconds of the run, all sessions."""
        return self.wall_before + time.monotonic() - self.t0

    def budget_used(self) -> float:
        """The share of the budget used so far: the largest of its episodes, env steps and minutes."""
        b = self.budget
        used = 0.0 if b.minutes is None else (time.monotonic() - self.t0) / (60.0 * b.minutes)
        used = max(used, 0.0 if b.steps is None else self.env_steps / b.steps)
        return max(used, 0.0 if b.episodes is None else self.episodes / b.episodes)

    def learn(self, budget: Budget, callbacks: Sequence[Callback] = ()) -> str:
        """Run the session until the run reaches the ``budget`` (the first of its limits), a
        callback stops it or a signal does; returns why it stopped (``stopped``)."""
        self.budget, self.callbacks = budget, CallbackList(callbacks)
        self._demonstrations()
        self.callbacks.on_training_start(self)
        c = self.config
        teacher = self._teacher() if c.teacher.label_every > 0 else None
        obs, _ = self.env.reset(seed=self.env_seed)
        try:
            with _StopOnSignal() as stop:
                while not self.stopped:
                    obs = self._step(obs, teacher)
                    self._update()
                    going = self.callbacks.on_step(self)
                    self.stopped = self._stop_reason(stop.requested, going)
        finally:
            self.env.close()
        self.callbacks.on_training_end(self)
        return self.stopped

    def _teacher(self) -> Policy:
        """The labelling teacher: a baseline or policy by name, or the learner's own lookahead."""
        t = self.config.teacher
        if t.name != LOOKAHEAD:
            return load_policy(t.name)
        anchor = load_policy(t.lookahead_anchor) if t.lookahead_anchor else None
        self.lookahead = Lookahead(
            self.learner.actor, self.env.core, t.lookahead_candidates, t.lookahead_horizon,
            t.lookahead_margin, self.config.algo.gamma, anchor,
        )  # fmt: skip
        return self.lookahead

    def _demonstrations(self) -> None:
        """The teacher's demonstrations, if the config asks for them, and the updates on them alone."""
        c, s, t = self.config, self.settings, self.config.teacher
        if t.demo_transitions <= 0:
            return
        start = time.monotonic()
        self.demos, summary = collect_demonstrations(
            t.name, t.demo_transitions, c.runner.num_envs, t.demo_noise, self.env_seed + 1, s.reward,
            s.leg_controller, s.density, s.max_steps, maps=c.runner.maps
        )  # fmt: skip
        self.log.write({"type": "demos", **summary, "wall_s": time.monotonic() - start})
        if self.pretrain:
            for _ in range(t.pretrain_updates):
                self.learner.update(self.demos.sample(c.algo.batch_size, self.learner.rng))
            self.log.write({"type": "pretrain", "updates": t.pretrain_updates, "wall_s": self.wall_s()})

    def _step(self, obs: np.ndarray, teacher: Policy | None) -> np.ndarray:
        """One vector step from ``obs`` ``(N, obs_size)``: act, store, close the finished episodes;
        the next observations."""
        c, n = self.config, self.config.runner.num_envs
        action = self.learner.act(obs, explore=True)
        labels = None
        if teacher is not None and self.vector_steps % c.teacher.label_every == 0:
            # With noisy perception the teacher is privileged: it sees the true observation, the
            # learner the noisy one (teacher-student training for the sim-to-real gap)
            core = self.env.core
            seen = obs if core.perception is None else core.true_observation()
            labels = teacher.act(seen, self.env.state)
            if c.teacher.mix > 0.0:  # DAgger's beta: the teacher acts in these worlds
                led = self.learner.rng.random(n) < c.teacher.mix
                action = np.where(led[:, None], labels, action).astype(np.float32)
        next_obs, rew, terminated, truncated, info = self.env.step(action)
        self.buffer.add(obs, action, rew, info["final_obs"], terminated, teacher=labels)
        for figures in self.learner.observe(next_obs, rew, terminated, truncated, info["final_obs"]):
            self.callbacks.on_update(self, figures)  # an on-policy learner's update on its rollout
        self.vector_steps += 1
        self.env_steps += n
        self.stats.add(rew, info)
        done = terminated | truncated
        for i in np.flatnonzero(done):
            self.episodes += 1
            line = self.stats.finish(i, bool(terminated[i]), info)
            self.callbacks.on_episode_end(self, {"type": "episode", "episode": self.episodes,
                                                 "env_steps": self.env_steps, "wall_s": self.wall_s(),
                                                 **line, "world": int(i)})  # fmt: skip
        if done.any():
            self.learner.reset_exploration(done)
            mean = self.stats.window_mean()
            if mean is not None and (self.best_mean is None or mean > self.best_mean):
                self.best_mean = mean
                self.callbacks.on_new_best_return(self)
        return next_obs

    def _update(self) -> None:
        """The step's earned gradient updates (none, and no credit kept, before learning starts)."""
        a = self.config.algo
        self.credit += self.config.runner.num_envs * a.updates_per_transition
        if not self.learning:
            self.credit = 0.0
            return
        self.learner.decay_lr(self.budget_used())
        while self.credit >= 1.0:
            self.callbacks.on_update(self, self.learner.update(self._batch()))
            self.credit -= 1.0

    def _batch(self) -> ReplaySample:
        """A batch of the memory, with the demonstrations' share if there are any."""
        a = self.config.algo
        if self.demos is None:
            return self.buffer.sample(a.batch_size, self.learner.rng)
        return mixed_sample(self.buffer, self.demos, a.batch_size, self.config.teacher.demo_fraction,
                            self.learner.rng)  # fmt: skip

    def _stop_reason(self, interrupted: bool, going: bool) -> str:
        """Why the session stops after this step ("" if it goes on): a signal, a callback, a budget."""
        b = self.budget
        if interrupted:
            return "interrupted"
        if not going:
            return "callback"
        if b.episodes is not None and self.episodes >= b.episodes:
            return "episodes"
        if b.steps is not None and self.env_steps >= b.steps:
            return "steps"
        if b.minutes is not None and time.monotonic() - self.t0 >= 60.0 * b.minutes:
            return "minutes"
        return ""


def _trainer(
    s: RunSettings,
    ckpt: dict[str, Any] | None,
    resume: str | os.PathLike | None,
    init_from: str | os.PathLike | None,
    maps: list[str | os.PathLike] | None,
    given: list[Map] | None,
    map_fraction: float,
    on_metrics: MetricsCallback | None,
) -> Trainer:
    """The session's learner (fresh, resumed or started from a policy), worlds and run log (its
    ``start`` line written, config.json beside it), as a :class:`Trainer`."""
    c, n = s.config, s.config.runner.num_envs
    learner = LEARNERS[c.algo.method](c, seed=s.seed)
    if ckpt is not None:
        learner.load_state_dict(
            {"networks": ckpt["state_dict"], **{k: ckpt[k] for k in ("optimizers", "counters", "rng")}}
        )
    elif init_from is not None:
        init_from_policy(learner, init_from, c)
        save_policy(s.out / "start.pt", learner.actor, c.policy.hidden, c.name, s.reward,
                    {"seed": s.seed, "init_from": str(init_from), "episodes": 0, "env_steps": 0})  # fmt: skip
    episodes = 0 if ckpt is None else ckpt["meta"]["episodes"]
    # A resumed session draws other maps than the first one did.
    env_seed = int(np.random.SeedSequence([s.seed, episodes]).generate_state(1)[0])
    density = EnvConfig().density if s.density is None else s.density
    train_maps = c.runner.maps if given is None else map_cycle(given, map_fraction, env_seed, density)
    env = HexapodNavVectorEnv(n, maps=train_maps, reward=s.reward, leg_controller=s.leg_controller,
                              density=s.density, max_steps=s.max_steps, seed=env_seed,
                              perception=c.runner.perception)  # fmt: skip
    run_info = {"config": c.to_dict(), "reward": s.reward, "seed": s.seed, "leg_controller": s.leg_controller,
                "density": env.core.config.density, "max_steps": env.core.config.max_steps,
                "init_from": None if init_from is None else str(init_from),
                "maps": None if maps is None else [str(m) for m in maps],
                "map_fraction": None if maps is None else map_fraction}  # fmt: skip
    (s.out / "config.json").write_text(json.dumps(run_info, indent=2) + "\n")
    log = RunLog(s.out, on_metrics)
    log.write({"type": "start", **run_info, "num_envs": n, "episodes": episodes,
               "env_steps": 0 if ckpt is None else ckpt["meta"]["env_steps"],
               "resumed_from": None if resume is None else str(resume), "time": now_iso(),
               "command": command_line(), "git_commit": git_commit()})  # fmt: skip
    resumed = None if ckpt is None else ckpt["meta"]
    pretrain = ckpt is None and init_from is None  # a policy started from has learned from them already
    return Trainer(s, learner, env, env_seed, log, run_info, resumed, pretrain)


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
    callbacks: Sequence[Callback] = (),
    steps: int | None = None,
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
        steps: stop when the run has taken this many env steps (all worlds, all sessions): the budget
            that reproduces a run on any machine (episodes too; minutes do not).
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
        callbacks: more :class:`hexsandbox.learning.callbacks.Callback` s, called after the run's own
            (metrics, progress bar, validation, checkpoints).
    """
    budget = Budget(episodes, steps, minutes)
    _check_arguments(budget, threads, init_from, resume, maps, map_fraction)
    given = load_maps(maps) if maps is not None else None
    ckpt = load_training(resume) if resume is not None else None
    s = _settings(config, reward, seed, out, leg_controller, density, max_steps, resume, ckpt)
    c = s.config
    if c.name in CONTINUING and init_from is None and ckpt is None:
        raise ValueError(
            f"config {c.name!r} continues a trained policy: give --init-from POLICY "
            "(e.g. the best.pt of a --config cells run) or --resume a run of it"
        )
    if ckpt is None and (s.out / "metrics.jsonl").exists():  # a new run would mix its curves with those
        raise ValueError(f"{s.out} already holds a run (metrics.jsonl): give another --out, or continue "
                         f"it with --resume {s.out / 'checkpoint.pt'}")  # fmt: skip
    set_threads(threads)  # torch's and numpy's products' (hexsandbox.core.threads)
    s.out.mkdir(parents=True, exist_ok=True)
    trainer = _trainer(s, ckpt, resume, init_from, maps, given, map_fraction, on_metrics)
    logger = MetricsLogger(c.runner.log_every_s)
    run_callbacks: list[Callback] = [logger, ProgressBar(budget, logger, progress)]
    v = c.validation
    validating = v.eval_every_s > 0 or v.eval_every_steps > 0
    if validating:
        validation = validation_maps(v.eval_episodes) if given is None else given
        before = init_from is not None and ckpt is None  # the policy it starts from: the "before"
        run_callbacks.append(Validator(validation, v.eval_episodes, v.eval_every_s, s.leg_controller, before,
                                       every_steps=v.eval_every_steps,
                                       perception=c.runner.perception))  # fmt: skip
    run_callbacks.append(Checkpointer(c.runner.checkpoint_every_s, best_by_return=not validating))
    try:
        stopped = trainer.learn(budget, [*run_callbacks, *callbacks])
    finally:
        trainer.log.close()
    return TrainResult(s.out, trainer.episodes, trainer.env_steps, stopped, trainer.best_mean)


def _check_arguments(
    budget: Budget,
    threads: int,
    init_from: str | os.PathLike | None,
    resume: str | os.PathLike | None,
    maps: list[str | os.PathLike] | None,
    map_fraction: float,
) -> None:
    """Refuse a session without a budget or with arguments that contradict each other."""
    episodes, steps, minutes = budget.episodes, budget.steps, budget.minutes
    if episodes is None and steps is None and minutes is None:
        raise ValueError("give a budget: steps, episodes and/or minutes")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if minutes is not None and minutes <= 0:
        raise ValueError(f"minutes must be > 0, got {minutes}")
    if threads not in (1, 2):
        raise ValueError(f"threads must be 1 or 2, got {threads}")
    if init_from is not None and resume is not None:
        raise ValueError("give either --init-from (a new run from a policy) or --resume, not both")
    if maps is None and map_fraction != 1.0:
        raise ValueError("--map-fraction needs --maps")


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
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="stop when the run has this many env steps (all worlds): a seed and a step budget "
        "reproduce a run on any machine",
    )
    parser.add_argument("--episodes", type=int, default=None, help="stop when the run has this many episodes")
    parser.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="stop after this many minutes (not reproducible across machines)",
    )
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
            saved = TrainConfig.from_dict(load_training(args.resume)["meta"]["config"])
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
            steps=args.steps,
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
