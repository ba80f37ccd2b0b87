"""Policy improvement by lookahead (hexsandbox.learning.lookahead, ``--config stance-improve``): the
label is the network's own stance unless another one's branch earns more of eq. 1, and a run's
seed and step budget reproduce it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.controllers.networks import CellActor, obs_scaling
from hexsandbox.controllers.stance_net import StanceActor
from hexsandbox.core.families import family_map
from hexsandbox.core.obs import action_to_footholds
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.env.nav import NavCore
from hexsandbox.learning.config import get_config, override
from hexsandbox.learning.lookahead import Lookahead
from hexsandbox.learning.train import train
from hexsandbox.world.rewards import reward_terms

CELLS = POLICY_DIR / "hlc-cells.pt"  # a cloned cells policy: its network becomes the per-leg scores
pytestmark = pytest.mark.skipif(not CELLS.exists(), reason="no shipped cells policy in this checkout")


@pytest.fixture(scope="module")
def actor() -> StanceActor:
    cells = LearnedPolicy.load(CELLS).actor
    assert isinstance(cells, CellActor)
    net = StanceActor((256, 256), *obs_scaling(), low_gain=5.0)
    net.legs.load_state_dict(cells.state_dict())
    with torch.no_grad():  # a stance score that is not 0
        net.combo[-1].weight.normal_(0.0, 0.3)
    return net.eval()


@pytest.fixture(scope="module")
def core(actor: StanceActor) -> NavCore:
    """Four worlds a few steps into their episodes, on maps with tall and low obstacles."""
    maps = [family_map(f, 5003) for f in ("forest", "wall_gaps", "low_field", "open")]
    core = NavCore(4, leg_controller="exact")
    core.reset_worlds(range(4), maps, [np.random.default_rng(k) for k in range(4)])
    for _ in range(3):
        core.step(actor.act_numpy(core.observe()))
    return core


def test_without_a_better_branch_the_label_is_the_networks_own_stance(actor, core) -> None:
    obs = core.observe()
    teacher = Lookahead(actor, core, candidates=4, horizon=3, margin=1e9, gamma=0.99)
    np.testing.assert_array_equal(teacher.act(obs, core.state), actor.act_numpy(obs))
    assert teacher.steps > 0 and teacher.switched == 0


def test_with_an_anchor_the_label_without_a_better_branch_is_the_anchors(actor, core) -> None:
    obs = core.observe()
    anchor = LearnedPolicy.load(CELLS)
    teacher = Lookahead(actor, core, candidates=4, horizon=2, margin=1e9, gamma=0.99, anchor=anchor)
    np.testing.assert_array_equal(teacher.act(obs, core.state), anchor.act(obs, core.state))


def test_the_label_earns_at_least_what_the_networks_own_stance_earns(actor, core) -> None:
    """With a one-step horizon the label is the tried stance of the best eq. 1 reward: stepping a
    copy of the world with it earns no less than with the network's own choice (checked here with
    the world and the reward directly)."""
    obs = core.observe()
    teacher = Lookahead(actor, core, candidates=4, horizon=1, margin=0.0, gamma=0.99)
    label, own = teacher.act(obs, core.state), actor.act_numpy(obs)

    def reward(action: np.ndarray) -> np.ndarray:
        s0 = core.state
        feet = action_to_footholds(core.robot, action.astype(np.float64), s0.phase)
        s1, info = core.world(core.robot, s0, feet, core.controller, core.config.world, False)
        d_prev = np.linalg.norm(core.target - s0.position[:, :2], axis=-1)
        d_new = np.linalg.norm(core.target - s1.position[:, :2], axis=-1)
        toward = (core.target - s0.position[:, :2]) / d_prev[:, None]
        clash = info.event != None  # noqa: E711 (an object array)
        terms = reward_terms(d_prev, d_new, core.d_best, clash, s1.position[:, :2] - s0.position[:, :2],
                             toward, core.config.rewards)  # fmt: skip
        return terms["paper"]

    assert (reward(label) >= reward(own) - 1e-9).all()
    assert teacher.switched > 0  # one of four worlds at least has a better first step


def test_a_seed_and_a_step_budget_reproduce_a_lookahead_run(tmp_path) -> None:
    config = override(get_config("stance-improve"), ["num_envs=2", "log_every_s=0", "eval_every_steps=0",
                                                     "lookahead_horizon=3", "batch_size=16"])  # fmt: skip
    runs = [train(config, seed=5, steps=24, out=tmp_path / name, progress=False, init_from=CELLS,
                  max_steps=30) for name in "ab"]  # fmt: skip
    a, b = (LearnedPolicy.load(r.out / "final.pt").actor.state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    start = LearnedPolicy.load(runs[0].out / "start.pt").actor.state_dict()
    assert any(not torch.equal(a[k], start[k]) for k in a)  # it learned
    lines = [json.loads(line) for line in (runs[0].out / "metrics.jsonl").read_text().splitlines()]
    rows = [line for line in lines if line["type"] == "train" and "lookahead_steps" in line]
    assert rows and rows[-1]["lookahead_steps"] > 0 and any("stance_loss" in line for line in rows)
