"""``hexsandbox.learning.command.train_command``: the one builder of ``hexsandbox train`` command
lines, for the sandbox's runs and the sweep's trials. Each command is read back by ``hexsandbox
train``'s own parser, so a misspelt flag or a value in the wrong form fails here."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from hexsandbox.app.runs import RunError, RunRequest
from hexsandbox.app.runs import train_command as run_command
from hexsandbox.cli import build_parser
from hexsandbox.learning.command import THIS_PYTHON, train_command
from hexsandbox.learning.sweep import check_spec, make_trials, trial_command
from hexsandbox.learning.sweep.spec import DEFAULTS


def _parse(argv: list[str]) -> dict:
    """``argv`` from ``train`` on, as ``hexsandbox train`` reads it."""
    return vars(build_parser("train").parse_args(argv))


def test_only_the_options_given_and_train_s_defaults_for_the_rest(tmp_path: Path) -> None:
    assert train_command(tmp_path) == ["hexsandbox", "train", "--out", str(tmp_path)]
    args, defaults = _parse(train_command(tmp_path)[1:]), _parse(["train"])
    assert args == {**defaults, "out": str(tmp_path)}


def test_every_option_reaches_train(tmp_path: Path) -> None:
    argv = train_command(
        tmp_path / "run",
        config="fast",
        reward="deeploco",
        seed=3,
        density=0.123456789,  # kept whole: the maps of the run depend on it
        leg_controller="exact",
        max_steps=15,
        init_from="policies/hlc.pt",
        maps=[tmp_path / "a.json", "b.json"],
        map_fraction=0.5,
        overrides=["actor_lr=1e-3", "hidden=32,32"],
        minutes=2.5,
        episodes=40,
        steps=5000,
    )
    args = _parse(argv[1:])
    assert {k: args[k] for k in ("config", "reward", "seed", "density", "leg_controller", "max_steps")} == {
        "config": "fast",
        "reward": "deeploco",
        "seed": 3,
        "density": 0.123456789,
        "leg_controller": "exact",
        "max_steps": 15,
    }
    assert args["init_from"] == "policies/hlc.pt" and args["maps"] == [str(tmp_path / "a.json"), "b.json"]
    assert args["map_fraction"] == 0.5 and args["set"] == ["actor_lr=1e-3", "hidden=32,32"]
    assert (args["minutes"], args["episodes"], args["steps"]) == (2.5, 40, 5000)
    assert args["out"] == str(tmp_path / "run")


def test_a_sandbox_run_is_this_python_s_trainer(tmp_path: Path) -> None:
    request = RunRequest(config="fast", reward="deeploco", minutes=2.0, init_from="policies/hlc.pt",
                         train_map={"format": "hexsandbox.map/1"}, map_fraction=0.5,
                         overrides=("eval_every_s=120",))  # fmt: skip
    argv = run_command(request, tmp_path)
    assert tuple(argv[:3]) == THIS_PYTHON and argv[0] == sys.executable and argv[3] == "train"
    args = _parse(argv[3:])
    assert (args["config"], args["reward"], args["minutes"]) == ("fast", "deeploco", 2.0)
    assert args["out"] == str(tmp_path)
    assert args["init_from"] == "policies/hlc.pt" and args["maps"] == [str(tmp_path / "map.json")]
    assert args["map_fraction"] == 0.5 and args["set"] == ["eval_every_s=120"]
    plain = _parse(run_command(RunRequest(), tmp_path)[3:])  # from scratch, on random maps
    assert plain["init_from"] is None and plain["maps"] is None and plain["map_fraction"] == 1.0
    assert plain["config"] == "paper" and plain["density"] is None  # the env's own density
    open_ground = _parse(run_command(RunRequest(density=0.0), tmp_path)[3:])
    assert open_ground["density"] == 0.0
    with pytest.raises(RunError, match="density"):
        RunRequest(density=-0.1).check()


def test_a_sweep_trial_is_the_command_a_user_types(tmp_path: Path) -> None:
    spec = check_spec({**DEFAULTS, "config": "fast", "grid": {"reward": ["deeploco"]}, "seeds": [2],
                       "set": ["num_envs=2"], "episodes": 4, "leg_controller": "exact", "max_steps": 15,
                       "density": 0.2, "score_maps": ["behind_wall"]})  # fmt: skip
    (trial,) = make_trials(spec, tmp_path)
    assert trial_command(trial) == [
        "hexsandbox", "train", "--config", "fast", "--reward", "deeploco", "--seed", "2",
        "--density", "0.2", "--leg-controller", "exact", "--max-steps", "15", "--set", "num_envs=2",
        "--episodes", "4", "--out", trial["dir"],
    ]  # fmt: skip
    resumed = trial_command(trial, "/r/checkpoint.pt")  # the settings come from the checkpoint
    assert resumed == [
        "hexsandbox", "train", "--resume", "/r/checkpoint.pt", "--episodes", "4", "--out", trial["dir"]
    ]  # fmt: skip
