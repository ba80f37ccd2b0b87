"""PPO on the stance network (hexsandbox.learning.ppo, ``--config stance-ppo``): a run from a
cloned start, counted in env steps, reproduces itself, and its update does what PPO's does."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.learning.config import get_config, override
from hexsandbox.learning.ppo import PPOLearner
from hexsandbox.learning.train import train

START = POLICY_DIR / "hlc-cells.pt"  # a cloned cells policy: its network becomes the per-leg scores
TINY = (
    "num_envs=2",
    "log_every_s=0",
    "rollout=8",
    "minibatch=8",
    "value_warmup=1",
    "eval_every_steps=0",
    "eval_every_s=0",
)


def _tiny():
    return override(get_config("stance-ppo"), list(TINY))


def _run(tmp_path, name: str):
    return train(
        _tiny(), seed=3, steps=64, out=tmp_path / name, progress=False, init_from=START, max_steps=30
    )


@pytest.mark.skipif(not START.exists(), reason="no shipped policy in this checkout")
def test_a_seed_and_a_step_budget_reproduce_a_run(tmp_path) -> None:
    """Two runs of the same seed and step budget write the same policy, tensor for tensor; the run
    starts from its start.pt (the cloned start as given), learns on its rollouts and logs PPO's
    figures."""
    first, second = _run(tmp_path, "a"), _run(tmp_path, "b")
    assert first.env_steps == second.env_steps == 64
    a = LearnedPolicy.load(first.out / "final.pt").actor.state_dict()
    b = LearnedPolicy.load(second.out / "final.pt").actor.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    start = LearnedPolicy.load(first.out / "start.pt").actor.legs.state_dict()
    given = LearnedPolicy.load(START).actor.state_dict()
    assert all(torch.equal(start[k], given[k]) for k in given)
    start = LearnedPolicy.load(first.out / "start.pt").actor.state_dict()
    assert any(not torch.equal(a[k], start[k]) for k in a)  # it learned
    lines = [json.loads(line) for line in (first.out / "metrics.jsonl").read_text().splitlines()]
    updates = [line for line in lines if line["type"] == "train"]
    assert updates and {"policy_loss", "value_loss", "entropy", "approx_kl"} <= set(updates[-1])


def test_the_update_raises_the_chosen_stances_with_positive_advantage() -> None:
    """On a rollout where one world's choices earn reward and the other's do not, the update makes
    the rewarded world's chosen stances more likely."""
    config = get_config("stance-ppo").with_fields(num_envs=2, rollout=6, minibatch=12, epochs=8,
                                                  value_warmup=0, target_kl=1.0, stance_lr=3e-3)  # fmt: skip
    learner = PPOLearner(config, seed=0)
    if START.exists():
        learner.actor.legs.load_state_dict(LearnedPolicy.load(START).actor.state_dict())
    from hexsandbox.core.families import family_map
    from hexsandbox.env import HexapodNavVectorEnv

    env = HexapodNavVectorEnv(2, maps=[family_map("open", 5003)] * 2, leg_controller="exact", seed=0)
    obs, _ = env.reset(seed=0)
    steps = []
    for _ in range(6):
        learner.act(obs, explore=True)
        steps.append(learner._pending)
        nxt, *_ = env.step(np.zeros((2, 6), np.float32))
        figures = learner.observe(nxt, np.array([1.0, 0.0]), np.zeros(2, bool), np.zeros(2, bool), nxt)
        obs = nxt
    env.close()
    assert len(figures) == 1 and learner.rollouts == 1

    def logp(step, world):
        i = np.array([world])
        with torch.no_grad():
            parts = (step.obs, step.cells, step.combos, step.features, step.phase)
            logits = learner.actor.logits(*(torch.from_numpy(a[i]) for a in parts))
            logits = logits.masked_fill(~torch.from_numpy(step.allowed[i]), -1e9)
            return torch.log_softmax(logits, -1)[0, step.choice[world]].item()

    rewarded = [logp(s, 0) - s.logp[0] for s in steps if s.choice[0] >= 0 and s.allowed[0].sum() > 1]
    assert rewarded and np.mean(rewarded) > 0.0


@pytest.mark.skipif(not START.exists(), reason="no shipped policy in this checkout")
def test_ship_puts_the_start_beside_the_policy(tmp_path) -> None:
    """Shipping a run that started from a policy ships that start beside it (``hlc-start.pt``) with
    where it came from, and evaluates the start and the unshielded network beside the policy."""
    from hexsandbox.evaluation.ship import ship

    run = _run(tmp_path, "run")
    out = tmp_path / "policies" / "hlc.pt"
    meta = ship(run.out, "final.pt", out, episodes=1, command=None, baselines=False)
    assert (out.parent / "hlc-start.pt").read_bytes() == (run.out / "start.pt").read_bytes()
    start = json.loads((out.parent / "hlc-start.json").read_text())
    assert start["started_from_file"] == str(START) and start["figures"]["suite"]["episodes"] == 1
    assert meta["training"]["started_from"] == "hlc-start.pt"
    assert meta["training"]["command"].startswith("hexsandbox") or "pytest" in meta["training"]["command"]
    assert {"learned", "learned-no-shield", "start"} <= set(meta["evaluation"]["figures"])
