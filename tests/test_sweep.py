"""Issue 17: ``hexsandbox sweep`` on Ray Tune and ``hexsandbox eval --workers``.

One local Ray (2 CPUs, no dashboard) serves every test of this module that needs one: starting it
takes ~10 s. The sweeps train tiny networks for a few short episodes with exact IK, so that a
trial takes seconds; the slow test kills a running sweep and resumes it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hexsandbox.cli import main
from hexsandbox.evaluation.parallel import split_episodes
from hexsandbox.learning import sweep
from hexsandbox.learning.sweep import runner

# A trial of seconds: two worlds, small networks, 15-step episodes, exact IK, 1-episode score.
TINY = [
    "num_envs=2",
    "buffer_size=2000",
    "learning_starts=100",
    "batch_size=32",
    "hidden=32,32",
    "log_every_s=1",
    "checkpoint_every_s=1",
]


def tiny_spec(**changes: object) -> dict:
    spec = {
        **sweep.DEFAULTS,
        "config": "fast",
        "grid": {"reward": ["paper", "deeploco"]},
        "seeds": [0],
        "set": TINY,
        "episodes": 4,
        "leg_controller": "exact",
        "max_steps": 15,
        "score_maps": ["behind_wall"],
        "score_episodes": 1,
        "score_metric": "reward_deeploco",
        "window": 5,
    }
    spec.update(changes)
    return sweep.check_spec(spec)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=200 * 2**20)
    yield ray
    ray.shutdown()


def _lines(run: Path) -> list[dict]:
    return [json.loads(t) for t in (run / "metrics.jsonl").read_text().splitlines() if t.strip()]


# --- no Ray needed ------------------------------------------------------------------------------


def test_grid_values_are_typed_and_checked():
    grid = sweep.parse_grid(
        ["reward=paper,deeploco", "actor_lr=1e-4,1e-3", "hidden=64,64;128", "density=0.1"]
    )
    assert grid == {
        "reward": ["paper", "deeploco"],
        "actor_lr": [1e-4, 1e-3],
        "hidden": [[64, 64], [128]],
        "density": [0.1],
    }
    with pytest.raises(ValueError, match="no field 'actor_rate'"):
        sweep.parse_grid(["actor_rate=1"])
    with pytest.raises(ValueError, match="integer"):
        sweep.parse_grid(["batch_size=2.5"])
    with pytest.raises(ValueError, match="unknown preset"):
        sweep.parse_grid(["config=nope"])


def test_random_arms_are_reproducible_and_in_range():
    spec = {
        **sweep.DEFAULTS,
        "grid": {"reward": ["paper", "deeploco"]},
        "samples": 3,
        "sample": sweep.parse_sample(["actor_lr=loguniform:1e-5,1e-3", "batch_size=randint:16,64"]),
    }
    arms = sweep.make_arms(spec)
    assert len(arms) == 6 and arms == sweep.make_arms(spec)
    assert all(1e-5 <= a["actor_lr"] <= 1e-3 and 16 <= a["batch_size"] <= 64 for a in arms)
    assert len({a["actor_lr"] for a in arms}) == 6
    with pytest.raises(ValueError, match="loguniform needs"):
        sweep.parse_sample(["actor_lr=loguniform:0,1"])


def test_t_interval():
    mean, half = sweep.t_interval([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.302653 / 3**0.5, rel=1e-6)  # t(0.975, 2) * s / sqrt(n)
    assert sweep.t_interval([5.0])[1] != sweep.t_interval([5.0])[1]  # nan: no interval from one seed


def test_trials_record_their_train_command(tmp_path):
    trials = sweep.make_trials(tiny_spec(), tmp_path)
    assert [t["id"] for t in trials] == ["a00-reward-paper-s0", "a01-reward-deeploco-s0"]
    cmd = sweep.trial_command(trials[1])
    assert cmd[:8] == ["hexsandbox", "train", "--config", "fast", "--reward", "deeploco", "--seed", "0"]
    assert cmd[-2:] == ["--out", trials[1]["dir"]]


def test_spec_file_with_options_over_it(tmp_path):
    import argparse

    path = tmp_path / "spec.yaml"
    path.write_text(
        "config: demo\ngrid:\n  reward: [paper, deeploco]\n  hidden: [[64, 64]]\nseeds: [0, 1, 2]\n"
        "minutes: 5\nscore_maps: [behind_wall]\n"
    )
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    spec = sweep.build_spec(
        parser.parse_args(["--spec", str(path), "--seeds", "3,4", "--set", "actor_lr=1e-3"])
    )
    assert spec["config"] == "demo" and spec["seeds"] == [3, 4] and spec["minutes"] == 5
    assert spec["grid"] == {"reward": ["paper", "deeploco"], "hidden": [[64, 64]]} and spec["set"] == [
        "actor_lr=1e-3"
    ]
    assert len(sweep.make_trials(spec, tmp_path)) == 4
    path.write_text("grid: {reward: [paper]}\nminute: 5\n")
    with pytest.raises(ValueError, match="unknown keys \\['minute'\\]"):
        sweep.build_spec(parser.parse_args(["--spec", str(path)]))


def test_another_spec_in_the_same_directory_is_refused(tmp_path):
    sweep.prepare(tiny_spec(), tmp_path, "first")
    with pytest.raises(ValueError, match="differing in \\['seeds'\\]"):
        sweep.prepare(tiny_spec(seeds=[0, 1]), tmp_path, "second")


def test_split_episodes_covers_every_episode_once():
    for episodes, workers, envs in ((100, 2, 16), (12, 2, 4), (10, 4, 16), (7, 3, 1)):
        parts = split_episodes(episodes, workers, envs)
        assert [k for a, b in parts for k in range(a, b)] == list(range(episodes))
        assert len(parts) <= 2 * workers
    assert len(split_episodes(12, 2, 4)) == 3


def test_one_trial_without_ray_then_only_scored_again(tmp_path):
    """A trial's own code path (train, score, score.json) and the summary, without Ray; a trial that
    finished training but lost its score.json is scored again, not trained again."""
    spec = tiny_spec(grid={"reward": ["deeploco"]}, episodes=2, max_steps=8)
    (trial,) = sweep.prepare(spec, tmp_path, "test")
    run = Path(trial["dir"])
    score = sweep.run_trial(trial)
    assert sweep.trial_state(run) == "scored" and score["episodes"] >= 2 and score["eval"]["mean_steps"] <= 8
    start = _lines(run)[0]
    assert start["command"] == " ".join(sweep.trial_command(trial)) and start["reward"] == "deeploco"
    (run / "score.json").unlink()
    assert sweep.trial_state(run) == "trained"
    assert sweep.run_trial(trial)["eval"] == score["eval"]
    assert [line["type"] for line in _lines(run)].count("start") == 1
    summary = sweep.summarize(tmp_path)
    (arm,) = summary["arms"]
    assert arm["reward_deeploco"] == {"mean": score["eval"]["reward_deeploco"], "ci95": None, "n": 1}
    assert summary["best_trial"] == str(run) and "reward=deeploco" in (tmp_path / "summary.md").read_text()


def test_checkpoint_resume_drops_the_lines_after_it(tmp_path):
    lines = [
        {"type": "start", "env_steps": 0},
        {"type": "episode", "episode": 1, "env_steps": 10},
        {"type": "train", "env_steps": 20},
        {"type": "episode", "episode": 2, "env_steps": 30},
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines) + '{"type": "epi')
    assert runner._drop_after_checkpoint(tmp_path, 20) == 2
    assert _lines(tmp_path) == lines[:3]


# --- on a local Ray -----------------------------------------------------------------------------


def test_eval_workers_json_equals_one_process(local_ray, capsys):
    """The bar: ``eval --workers 2 --json`` prints what the one-process run prints."""
    argv = [
        "eval",
        "--policy",
        "shipped",
        "--maps",
        "suite",
        "--episodes",
        "6",
        "--num-envs",
        "2",
        "--max-steps",
        "12",
        "--leg-controller",
        "exact",
        "--json",
    ]
    assert main(argv) == 0
    alone = capsys.readouterr().out
    assert main([*argv, "--workers", "2"]) == 0
    spread = capsys.readouterr().out
    assert json.loads(alone)["episodes"] == 6 and spread == alone


@pytest.mark.slow
def test_two_trial_sweep(local_ray, tmp_path):
    out = tmp_path / "sw"
    summary = sweep.run_sweep(tiny_spec(), out, concurrent=2, verbose=0, command="test")
    assert summary["failed"] == [] and summary["trials_scored"] == 2
    for trial in sweep.make_trials(tiny_spec(), out):
        run = Path(trial["dir"])
        assert {"metrics.jsonl", "checkpoint.pt", "best.pt", "final.pt", "config.json", "score.json"} <= {
            p.name for p in run.iterdir()
        }
        start = _lines(run)[0]
        assert start["reward"] == trial["reward"] and start["command"].startswith(
            "hexsandbox train --config fast"
        )
        assert _lines(run)[-1]["type"] == "end" and _lines(run)[-1]["episodes"] >= 4
    arms = {a["label"]: a for a in summary["arms"]}
    assert set(arms) == {"reward=paper", "reward=deeploco"} and all(a["seeds"] == [0] for a in arms.values())
    score = json.loads((out / "trials" / "a01-reward-deeploco-s0" / "score.json").read_text())
    assert arms["reward=deeploco"]["reward_deeploco"]["mean"] == score["eval"]["reward_deeploco"]
    assert summary["best_trial"] in {
        str((out / "trials" / t).resolve()) for t in ("a00-reward-paper-s0", "a01-reward-deeploco-s0")
    }
    assert (out / "summary.png").stat().st_size > 0 and "reward=deeploco" in (out / "summary.md").read_text()
    # Run again: every trial is done, nothing is trained or scored anew.
    stamp = {p: p.stat().st_mtime_ns for p in out.glob("trials/*/score.json")}
    again = sweep.run_sweep(tiny_spec(), out, concurrent=2, verbose=0, command="test")
    assert json.dumps(again["arms"]) == json.dumps(summary["arms"])
    assert {p: p.stat().st_mtime_ns for p in out.glob("trials/*/score.json")} == stamp


# --- slow ---------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["shipped", "planner"])
def test_eval_workers_equal_one_process_at_16_worlds(local_ray, name):
    """40 suite episodes of up to 100 steps in 16 worlds (torch splits that batch over its threads),
    exact IK: the parts on two workers give the one-process episodes exactly."""
    from hexsandbox.controllers.policies import load_policy
    from hexsandbox.evaluation.evaluate import evaluate, resolve_maps
    from hexsandbox.evaluation.parallel import EvalPool

    maps, kwargs = resolve_maps(["suite"], 40, 3, 0.12), {"num_envs": 16, "max_steps": 100, "seed": 3}
    alone = evaluate(load_policy(name), maps, 40, leg_controller="exact", **kwargs)
    with EvalPool(2, progress=False) as pool:
        spread = pool.evaluate(evaluate, load_policy(name), maps, 40, leg_controller="exact", **kwargs)
    assert spread.episodes == alone.episodes and spread.metrics() == alone.metrics()


@pytest.mark.slow
def test_sweep_resumes_after_a_kill(tmp_path):
    """Kill a sweep (SIGKILL, Ray and all) while its second trial trains: the same command again
    keeps the first trial, resumes the second from its checkpoint.pt and finishes it."""
    pytest.importorskip("ray")
    out = tmp_path / "sw"
    cmd = [
        sys.executable,
        "-m",
        "hexsandbox.cli",
        "sweep",
        "--config",
        "fast",
        "--grid",
        "reward=paper,deeploco",
        "--seeds",
        "0",
        "--episodes",
        "150",
        "--leg-controller",
        "exact",
        "--max-steps",
        "15",
        *[a for item in TINY for a in ("--set", item)],
        "--score-maps",
        "behind_wall",
        "--score-episodes",
        "1",
        "--concurrent",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    first, second = out / "trials" / "a00-reward-paper-s0", out / "trials" / "a01-reward-deeploco-s0"
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 400
    try:
        while not ((first / "score.json").is_file() and (second / "checkpoint.pt").is_file()):
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline, "no checkpoint of the second trial in time"
            time.sleep(0.5)
        time.sleep(2.0)  # a few more episodes after the checkpoint, to be dropped on resume
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not (second / "score.json").exists()
    score_before = (first / "score.json").read_text()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "1 done, 0 to score, 1 to resume, 0 to start" in done.stderr
    assert (first / "score.json").read_text() == score_before
    assert [line["type"] for line in _lines(first)].count("start") == 1
    lines = _lines(second)
    starts = [line for line in lines if line["type"] == "start"]
    assert len(starts) == 2 and starts[1]["resumed_from"] == str(second / "checkpoint.pt")
    assert starts[1]["command"].startswith("hexsandbox train --resume")
    assert starts[1]["episodes"] > 0  # it went on from the checkpoint, not from scratch
    numbers = [line["episode"] for line in lines if line["type"] == "episode"]
    assert numbers == list(range(1, len(numbers) + 1)) and numbers[-1] >= 150
    assert (second / "score.json").is_file()
