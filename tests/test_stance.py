"""The stance network and its shield (hexsandbox.controllers.stance_net, .shield): the network
chooses among whole stances, the shield only refuses what the world would, and the policy file
carries the shield's margins."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hexsandbox.controllers.ablation import AblatedPolicy
from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.controllers.networks import obs_scaling
from hexsandbox.controllers.shield import ShieldConfig
from hexsandbox.controllers.stance_checks import Margins, passing_stances, robot_contacts
from hexsandbox.controllers.stance_net import CHOICES, REFUSED, TOP, StanceActor, _proposals
from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from hexsandbox.core.families import family_map
from hexsandbox.core.obs import OBS_SLICES
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.env import HexapodNavVectorEnv


@pytest.fixture(scope="module")
def actor() -> StanceActor:
    """A stance network whose per-leg scores are the shipped cloned network's, stance score 0."""
    shipped = LearnedPolicy.load(POLICY_DIR / "hlc.pt")
    cells = shipped.actor.legs if isinstance(shipped.actor, StanceActor) else shipped.actor
    net = StanceActor((256, 256), *obs_scaling(), low_gain=5.0)
    net.legs.load_state_dict(cells.state_dict())
    with torch.no_grad():  # a stance score that is not 0, so that the tests see it
        net.combo[-1].weight.normal_(0.0, 0.3)
    return net.eval()


@pytest.fixture(scope="module")
def observations(actor: StanceActor) -> np.ndarray:
    """Observations along the network's own walk on maps with tall and low obstacles."""
    maps = [family_map(f, 5002) for f in ("forest", "wall_gaps", "low_field", "dead_end")]
    env = HexapodNavVectorEnv(4, maps=maps, leg_controller="exact", seed=1)
    obs, _ = env.reset(seed=1)
    seen = []
    with torch.inference_mode():
        for _ in range(10):
            seen.append(obs)
            obs, *_ = env.step(actor.act_numpy(obs))
    env.close()
    return np.concatenate(seen)


def test_every_chosen_stance_passes_the_shield_or_steps_in_place(actor, observations) -> None:
    """The footholds acted on are a stance the shield's checks pass (recomputed here with
    ``stance_checks`` directly), or stepping in place where it passes none."""
    o = observations
    props = actor.propose(o)
    choice = actor.choose(o, props)
    chosen = actor.footholds_of(o, props, choice).astype(np.float64)
    sh = actor.shield
    b = len(o)
    feet = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2).astype(np.float64)
    swing = sh.cells.swing[props.phase]
    standing = np.ones((b, 6), dtype=bool)
    standing[np.arange(b)[:, None], swing] = False
    stance = feet[standing].reshape(b, 3, 2)
    centre = (stance.sum(1) + chosen.sum(1)) / 6.0
    _, w, _, t1, yaw1 = passing_stances(feet, swing, stance, chosen[:, None], centre[:, None],
                                        np.ones((b, 1), bool), sh.robot)  # fmt: skip
    acted = np.flatnonzero(choice >= 0)
    assert len(acted) > 0.8 * b
    assert set(acted) <= set(w)
    at = np.searchsorted(w, acted)
    heights = sh.obstacle_heights(o)
    contacts = robot_contacts(feet[acted], swing[acted], chosen[acted], heights[acted], sh.robot, sh.world,
                              None, (t1[at], yaw1[at]))  # fmt: skip
    assert (contacts == 0).all()
    # where none passes, the swing feet stay where they stand (or the range's nearest point)
    for i in np.flatnonzero(choice < 0):
        np.testing.assert_allclose(chosen[i], props.footholds[i, :, -1])


def test_the_shield_does_not_read_the_target(actor, observations) -> None:
    """With every score 0 (``--ablate zero``) what is left is the shield, which never reads the
    target: moving the target changes no action; the network's own choice does change."""
    o = observations[:16].copy()
    moved = o.copy()
    moved[:, OBS_SLICES["goal"]] = moved[:, OBS_SLICES["goal"]][:, ::-1] * np.array([-1.0, 1.0], np.float32)
    with torch.inference_mode():
        np.testing.assert_array_equal(actor.act_numpy(o, "zero"), actor.act_numpy(moved, "zero"))
        assert not np.array_equal(actor.act_numpy(o), actor.act_numpy(moved))


def test_the_torch_scores_are_the_numpy_ones(actor, observations) -> None:
    """Training scores a stored choice set again in torch (``logits``); at the weights that made it,
    the scores are the acting ones up to float32 rounding, so PPO's ratio starts at 1."""
    o = observations[:12]
    props = actor.propose(o)
    with torch.no_grad():
        parts = (o, props.cells, props.combos, props.features, props.phase)
        again = actor.logits(*(torch.from_numpy(a) for a in parts)).numpy()
    live = props.offered
    assert (props.shielded <= props.offered).all()
    for i in range(len(o)):  # every stance of the set once
        combos = props.combos[i][props.offered[i]]
        assert len({tuple(c) for c in combos}) == len(combos)
    np.testing.assert_allclose(again[live], props.logits[live], rtol=1e-4, atol=1e-3)
    assert props.combos.shape == (12, CHOICES + REFUSED, 3) and props.cells.shape == (12, 3, TOP)


def test_all_three_legs_in_place_is_never_offered(actor, observations) -> None:
    """The stance that leaves every swing foot where it stands leaves the observation as it was, so
    a network that reads only the observation would take it for ever: it is not in the set (the robot
    steps in place only where the shield refuses everything)."""
    props = actor.propose(observations)
    in_place = (props.combos == TOP).all(-1)
    assert not (in_place & props.offered).any()
    assert ((props.combos == TOP) & props.offered[..., None]).any()  # one or two legs in place are


def test_proposals_are_the_peaks_of_the_scores() -> None:
    """Non-maximum suppression: the best cell, then the best one more than SEPARATION cells away."""
    masked = np.full((1, 3, 187), -1e9, np.float32)
    masked[0, :, 20] = 5.0
    masked[0, :, 21] = 4.9  # next to the best: suppressed
    masked[0, :, 120] = 1.0
    idx, top = _proposals(masked)
    assert list(idx[0, 0, :2]) == [20, 120]
    assert (top[0, :, 2:] < -1e8).all()  # nothing else allowed, not even the suppressed neighbour
    masked[0, :, 120] = -1e9
    idx, top = _proposals(masked)
    assert top[0, 0, 0] == 5.0 and (top[0, :, 1:] < -1e8).all()


def test_the_policy_file_carries_the_shield(tmp_path, actor, observations) -> None:
    """A stance policy file acts as the network it was saved from, with its shield's margins; a
    file with bad margins is refused naming them."""
    wide = StanceActor((256, 256), *obs_scaling(), low_gain=5.0,
                       shield=ShieldConfig(plan=dataclasses.replace(Margins(), stability=0.07)))  # fmt: skip
    wide.load_state_dict(actor.state_dict())
    path = save_policy(tmp_path / "p.pt", wide, (256, 256), "stance-ppo", "paper", {})
    loaded = LearnedPolicy.load(path)
    assert loaded.actor.shield.config.plan.stability == 0.07
    np.testing.assert_allclose(
        loaded.act(observations[:8]), wide.eval().act_numpy(observations[:8]), atol=1e-5
    )
    ckpt = load_checkpoint(path, "hlc", version=1)
    ckpt["meta"]["arch"]["shield"]["plan"]["stability"] = -1.0
    save_checkpoint(tmp_path / "bad.pt", "hlc", ckpt["state_dict"], ckpt["meta"], version=1)
    with pytest.raises(CheckpointError, match="shield margins must be numbers >= 0"):
        LearnedPolicy.load(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="exactly"):
        ShieldConfig.from_dict({"margin_cells": 1})


def test_ablations_take_a_stance_policy(actor, observations) -> None:
    """``--ablate`` and ``--no-shield`` act on a stance policy too; without the shield the stance
    acted on may be one the shield refuses."""
    policy = LearnedPolicy(actor, "stance", "stance-ppo", "paper", {})
    o = observations[:20]
    for ablate, joint in (("zero", True), ("random", True), (None, False)):
        out = AblatedPolicy(policy, ablate, joint, seed=0).act(o)
        assert out.shape == (20, 6) and np.isfinite(out).all() and np.abs(out).max() <= 1.0


def test_the_robot_checks_refusals_are_the_stances_ranked_above_the_choice() -> None:
    """``best_allowed``'s ``refused``: exactly the stances that pass the stance rules, score above the
    one chosen (all of them, where the shield passes none) and fail the robot check -- what acting
    without the robot check would have taken, taught as refusals with ``algo.shield_robot``. Along
    the shipped network's walk, where such stances come up."""
    actor = LearnedPolicy.load(POLICY_DIR / "hlc.pt").actor
    maps = [family_map(f, 5002) for f in ("forest", "wall_gaps", "low_field", "dead_end")]
    env = HexapodNavVectorEnv(4, maps=maps, leg_controller="exact", seed=1)
    obs, _ = env.reset(seed=1)
    seen = 0
    with torch.inference_mode():
        for _ in range(60):
            props = actor.propose(obs)
            refused = np.zeros_like(props.shielded)
            choice = actor.best_allowed(obs, props, 1, refused)[:, 0]
            np.testing.assert_array_equal(choice, actor.choose(obs, props))  # recording changes nothing
            for b in range(len(obs)):
                bar = props.logits[b, choice[b]] if choice[b] >= 0 else -np.inf
                above = props.shielded[b] & (props.logits[b] > bar)
                np.testing.assert_array_equal(refused[b], above)
                k = np.flatnonzero(above)
                if len(k):
                    seen += 1
                    assert not actor.robot_ok(obs, props, np.full(len(k), b), k).any()
            obs, *_ = env.step(actor.act_numpy(obs))
    env.close()
    assert seen >= 2  # states where the robot check refused the network's first choices


def test_a_sample_where_nothing_passes_leaves_the_stance_loss_and_its_gradients_finite(observations) -> None:
    """With ``algo.shield_robot`` a sample can lose every stance (the robot check refuses all that the
    stance rules pass: the robot steps in place). It has no cloning target; its NaN once reached
    every weight through the backward pass and ended a run's learning (``runs/dist-4``)."""
    import dataclasses as dc

    from hexsandbox.learning.clone import CloneLearner
    from hexsandbox.learning.config import CONFIGS

    learner = CloneLearner(CONFIGS["stance-distill"].with_fields(shield_weight=10.0, shield_robot=True))
    o = observations[:8]
    propose = learner.actor.propose

    def nothing_passes_in_the_first(obs, *args, **kwargs):
        props = propose(obs, *args, **kwargs)
        shielded = props.shielded.copy()
        shielded[0] = False
        return dc.replace(props, shielded=shielded)

    learner.actor.propose = nothing_passes_in_the_first
    target = torch.from_numpy(learner.actor.footholds_of(o, propose(o), learner.actor.choose(o, propose(o))))
    loss, figures = learner._stance_loss(torch.from_numpy(o), target)
    loss.backward()
    assert np.isfinite(loss.item()) and all(np.isfinite(v) for v in figures.values())
    assert all(bool(torch.isfinite(p.grad).all()) for p in learner.actor.parameters() if p.grad is not None)


def test_unshielded_acting_in_training_is_the_no_shield_choice(observations) -> None:
    """``algo.unshielded``: in that share of the worlds the learner acts as ``--no-shield`` does."""
    from hexsandbox.learning.clone import CloneLearner
    from hexsandbox.learning.config import CONFIGS

    o = observations  # 40
    for share, unshielded in ((0.0, 0), (1.0, len(o)), (0.5, None)):
        learner = CloneLearner(CONFIGS["stance-distill"].with_fields(unshielded=share), seed=3)
        calls: list[bool] = []
        act_numpy = learner.actor.act_numpy

        def marked(obs, ablate=None, joint=True, rng=None, act_numpy=act_numpy, calls=calls):
            calls.append(joint)
            return np.full((len(obs), 6), 0.5 if joint else -0.5, dtype=np.float32)

        learner.actor.act_numpy = marked
        action = learner.act(o, explore=True)
        own = int((action[:, 0] == -0.5).sum())
        if unshielded is not None:
            assert own == unshielded
        else:
            assert 8 < own < 32  # about half, drawn per world
    with pytest.raises(ValueError, match="unshielded"):
        CONFIGS["stance-distill"].with_fields(unshielded=1.5)
