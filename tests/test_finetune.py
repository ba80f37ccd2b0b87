"""``hexsandbox train --init-from POLICY --maps FILE ... --map-fraction F``: a run that starts from
a policy and trains on given maps; mismatched policies and bad maps are refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from hexsandbox.cli import main
from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.core.maps import builtin_map, save_map
from hexsandbox.learning.config import CONFIGS
from hexsandbox.learning.ddpg import Learner
from hexsandbox.learning.finetune import check_compatible, init_from_policy, map_cycle
from hexsandbox.learning.train import train

SMALL = CONFIGS["fast"].with_fields(num_envs=2, buffer_size=256, batch_size=16, hidden=(16, 16, 16),
                                    learning_starts=16, log_every_s=0.0)  # fmt: skip


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small trained-from-nothing policy of the SMALL config."""
    out = tmp_path_factory.mktemp("base")
    train(SMALL, "paper", seed=1, out=out, episodes=2, leg_controller="exact", max_steps=6, progress=False)
    return out / "final.pt"


def test_init_from_loads_the_actor_and_refuses_another_make(policy_file: Path) -> None:
    learner = Learner(SMALL, seed=5)
    init_from_policy(learner, policy_file, SMALL)
    saved = LearnedPolicy.load(policy_file).actor.state_dict()
    for key, value in learner.actor.state_dict().items():
        assert torch.equal(value, saved[key]), key
        assert torch.equal(learner.actor_target.state_dict()[key], saved[key]), key
    policy = LearnedPolicy.load(policy_file)
    for change, field in ((dict(hidden=(16, 16)), "policy.hidden"), (dict(low_gain=5.0), "policy.low_gain"),
                          (dict(foothold_correction=0.12), "policy.foothold_correction")):  # fmt: skip
        with pytest.raises(ValueError, match=field):
            check_compatible(policy, SMALL.with_fields(**change), str(policy_file))


def test_shipped_policy_fits_the_shipped_recipe() -> None:
    from hexsandbox.core.paths import POLICY_DIR

    if not (POLICY_DIR / "hlc.pt").exists():
        pytest.skip("no shipped policy in this checkout")
    shipped = LearnedPolicy.load(POLICY_DIR / "hlc.pt")
    check_compatible(shipped, CONFIGS[shipped.config], "hlc.pt")  # the preset its file names
    with pytest.raises(ValueError, match=r"policy\.(low_gain|arch)"):
        check_compatible(LearnedPolicy.load(POLICY_DIR / "hlc.pt"), CONFIGS["dagger"], "hlc.pt")


def test_map_cycle_mixes_the_given_maps_by_fraction() -> None:
    given = builtin_map("demo")
    cycle = map_cycle([given], 0.25, seed=3, density=0.08, length=200)
    assert len(cycle) == 200 and sum(m is given for m in cycle) == 50
    randoms = [m.name for m in cycle if m is not given]
    assert len(set(randoms)) == len(randoms)  # distinct random maps
    assert map_cycle([given], 0.25, seed=3, density=0.08, length=200) == cycle  # seeded
    assert all(m is given for m in map_cycle([given], 1.0, seed=3, density=0.08, length=20))
    with pytest.raises(ValueError, match="map-fraction"):
        map_cycle([given], 0.0, seed=3, density=0.08)


def test_fine_tune_on_a_map_validates_before_and_after(policy_file: Path, tmp_path: Path) -> None:
    map_file = tmp_path / "mine.json"
    save_map(builtin_map("demo"), map_file)
    config = SMALL.with_fields(eval_every_s=1e-6, eval_episodes=2, pretrain_updates=50, demo_transitions=16)
    lines: list[dict] = []
    out = tmp_path / "run"
    train(config, "paper", seed=2, out=out, episodes=2, leg_controller="exact", max_steps=6,
          on_metrics=lines.append, progress=False, init_from=policy_file, maps=[map_file],
          map_fraction=0.5)  # fmt: skip
    start = lines[0]
    assert start["init_from"] == str(policy_file) and start["maps"] == [str(map_file)]
    assert start["map_fraction"] == 0.5
    evals = [line for line in lines if line["type"] == "eval"]
    assert evals[0]["train_episodes"] == 0 and evals[0]["env_steps"] == 0  # the policy it started from
    assert len(evals) >= 2 and all(line["episodes"] == 2 for line in evals)
    assert not any(line["type"] == "pretrain" for line in lines)  # a trained policy skips pretraining
    assert json.loads((out / "config.json").read_text())["init_from"] == str(policy_file)


def test_cli_refuses_bad_fine_tunes_clearly(policy_file: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    base = ["train", "--config", "fast", "--episodes", "1", "--out", str(tmp_path / "r"), "--no-progress"]
    assert main([*base, "--init-from", str(policy_file)]) == 2  # fast's 256-wide net, not 16
    assert "policy.hidden" in capsys.readouterr().err
    assert main([*base, "--maps", str(tmp_path / "nothere.json")]) == 2
    assert "nothere.json" in capsys.readouterr().err
    assert main([*base, "--map-fraction", "0.5"]) == 2
    assert "--map-fraction needs --maps" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**builtin_map("demo").to_dict(), "obstacles": [{"kind": "cone"}]}))
    assert main([*base, "--maps", str(bad)]) == 2
    assert "obstacles[0]" in capsys.readouterr().err
