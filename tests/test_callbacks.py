"""The training loop's callbacks (hexsandbox.learning.callbacks): the TensorBoard curves beside
metrics.jsonl, a callback that stops a session, and the order in which a callback list calls."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from hexsandbox.core.maps import builtin_map, save_map
from hexsandbox.learning.callbacks import Callback, CallbackList, TrainingLoop
from hexsandbox.learning.config import CONFIGS
from hexsandbox.learning.train import train

QUICK = CONFIGS["paper"].with_fields(batch_size=16, learning_starts=16, log_every_s=0.0)


def read_lines(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_train_writes_tensorboard_curves_beside_metrics(tmp_path: Path) -> None:
    result = train(QUICK, "paper", seed=2, out=tmp_path, episodes=4, leg_controller="exact", max_steps=8,
                   progress=False)  # fmt: skip
    assert result.stopped == "episodes"
    assert len(list(tmp_path.glob("events.out.tfevents.*"))) == 1
    board = EventAccumulator(str(tmp_path))
    board.Reload()
    tags = set(board.Tags()["scalars"])
    assert {"episode/return", "episode/clash", "episode/success", "train/critic_loss", "train/sps"} <= tags
    lines = read_lines(tmp_path)
    episodes = [line for line in lines if line["type"] == "episode"]
    returns = board.Scalars("episode/return")
    assert [e.step for e in returns] == [line["env_steps"] for line in episodes]
    assert [e.value for e in returns] == pytest.approx([line["return"] for line in episodes])
    clashes = [e.value for e in board.Scalars("episode/clash")]
    assert clashes == [float(line["clash"] is not None) for line in episodes]
    losses = [line for line in lines if line["type"] == "train" and "critic_loss" in line]
    assert [e.value for e in board.Scalars("train/critic_loss")] == pytest.approx(
        [line["critic_loss"] for line in losses]
    )


class StopAfter(Callback):
    """Stops the session after ``steps`` vector steps; counts what the loop told it."""

    def __init__(self, steps: int) -> None:
        self.steps, self.seen, self.episodes, self.updates, self.ended = steps, 0, 0, 0, ""

    def on_episode_end(self, loop: TrainingLoop, line: dict[str, Any]) -> None:
        self.episodes += 1

    def on_update(self, loop: TrainingLoop, losses: dict[str, float]) -> None:
        self.updates += 1

    def on_step(self, loop: TrainingLoop) -> bool:
        self.seen += 1
        return self.seen < self.steps

    def on_training_end(self, loop: TrainingLoop) -> None:
        self.ended = loop.stopped


def test_a_callback_stops_the_session_cleanly(tmp_path: Path) -> None:
    stop = StopAfter(30)
    result = train(QUICK, "paper", seed=1, out=tmp_path, episodes=1000, leg_controller="exact", max_steps=8,
                   progress=False, callbacks=[stop])  # fmt: skip
    assert result.stopped == stop.ended == "callback" and stop.seen == 30
    assert result.env_steps == 30 and result.episodes == stop.episodes < 1000
    lines = read_lines(tmp_path)
    assert lines[-1]["type"] == "end" and lines[-1]["stopped"] == "callback"
    assert stop.updates == 30 - QUICK.algo.learning_starts + 1  # one update per transition once learning
    for name in ("checkpoint.pt", "final.pt", "best.pt"):
        assert (tmp_path / name).is_file(), name


def test_callback_list_asks_every_callback_and_ends_in_reverse() -> None:
    calls: list[str] = []

    class Named(Callback):
        def __init__(self, name: str, going: bool) -> None:
            self.name, self.going = name, going

        def on_step(self, loop: TrainingLoop) -> bool:
            calls.append(f"step {self.name}")
            return self.going

        def on_training_end(self, loop: TrainingLoop) -> None:
            calls.append(f"end {self.name}")

    both = CallbackList([Named("a", False), Named("b", True)])
    loop: Any = object()  # these hooks read nothing of it
    assert both.on_step(loop) is False
    both.on_training_end(loop)
    assert calls == ["step a", "step b", "end b", "end a"]


def test_a_step_budget_reproduces_the_run(tmp_path: Path) -> None:
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        result = train(QUICK, "paper", seed=3, out=out, steps=40, leg_controller="exact", max_steps=8,
                       progress=False)  # fmt: skip
        assert result.stopped == "steps"
        assert 40 <= result.env_steps < 40 + QUICK.runner.num_envs
        runs.append(torch.load(out / "final.pt", weights_only=True))
    a, b = runs
    tensors = [k for k, v in a["state_dict"].items() if isinstance(v, torch.Tensor)]
    assert tensors
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in tensors)


def test_validation_every_so_many_env_steps(tmp_path: Path) -> None:
    config = QUICK.with_fields(eval_every_steps=20, eval_episodes=1)
    maps_dir = tmp_path / "maps"
    maps_dir.mkdir()
    save_map(builtin_map("demo"), maps_dir / "demo.json")
    train(config, "paper", seed=1, out=tmp_path / "run", steps=70, leg_controller="exact", max_steps=8,
          progress=False, maps=[maps_dir / "demo.json"])  # fmt: skip
    evals = [line["env_steps"] for line in read_lines(tmp_path / "run") if line["type"] == "eval"]
    periodic = evals[:-1]  # the last one is the session's end
    assert len(periodic) >= 2
    assert all(later - earlier >= 20 for earlier, later in itertools.pairwise(periodic))


def test_a_budget_is_required_and_positive(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="give a budget"):
        train(QUICK, "paper", seed=0, out=tmp_path, leg_controller="exact", progress=False)
    with pytest.raises(ValueError, match="steps must be >= 1"):
        train(QUICK, "paper", seed=0, out=tmp_path, steps=0, leg_controller="exact", progress=False)
