"""The HLC learner: configs, replay buffer, DDPG/TD3 learner, OU noise, train / resume / Ctrl-C,
policy checkpoints and learning-curve plots."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from hexsandbox import cli
from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.controllers.networks import obs_scaling
from hexsandbox.core.checkpoint import CheckpointError, save_checkpoint
from hexsandbox.core.obs import ACT_SIZE, OBS_SIZE, OBS_SLICES
from hexsandbox.evaluation.evaluate import METRIC_KEYS
from hexsandbox.evaluation.plot import plot_runs, smooth
from hexsandbox.evaluation.suite import VALIDATION_SEED, suite_maps, validation_maps
from hexsandbox.learning.buffer import ReplayBuffer
from hexsandbox.learning.config import CONFIGS, TrainConfig, get_config, override
from hexsandbox.learning.ddpg import Learner, OUNoise
from hexsandbox.learning.train import train

torch.set_num_threads(1)
SMALL = TrainConfig(name="small").with_fields(buffer_size=256, batch_size=32, hidden=(32, 32, 32),
                                              learning_starts=32)  # fmt: skip


def linear_layers(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


# --- configs ----------------------------------------------------------------------------------


def test_paper_config_is_the_paper() -> None:
    c = get_config("paper")
    assert (c.algo.batch_size, c.algo.buffer_size, c.algo.gamma) == (128, 10_000, 0.99)
    assert (c.algo.actor_lr, c.algo.critic_lr, c.algo.adam_betas) == (1e-4, 1e-3, (0.9, 0.999))
    assert (c.algo.ou_mu, c.algo.ou_theta, c.algo.ou_sigma) == (0.0, 0.15, 0.2)
    assert (c.algo.input_noise, c.algo.output_noise) == (0.01, 0.01)
    a = c.algo
    assert (a.twin_critics, a.policy_delay, a.target_noise, c.runner.num_envs) == (False, 1, 0.0, 1)
    assert c.algo.updates_per_transition == 1.0 and len(c.policy.hidden) + 1 == 4


def test_config_round_trip_and_errors() -> None:
    fast = CONFIGS["fast"]
    assert TrainConfig.from_dict(json.loads(json.dumps(fast.to_dict()))) == fast
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(name="x").with_fields(buffer_size=10, batch_size=20, learning_starts=5)
    with pytest.raises(ValueError, match="tau"):
        TrainConfig(name="x").with_fields(tau=0.0)
    with pytest.raises(ValueError, match=r"no field 'algo\.lr'"):
        TrainConfig.from_dict({"name": "x", "algo": {"lr": 1.0}})
    with pytest.raises(ValueError, match="paper"):
        get_config("nope")


# --- replay buffer ------------------------------------------------------------------------------


def test_buffer_ring_wraps_and_keeps_the_newest() -> None:
    buf = ReplayBuffer(5, obs_size=3, act_size=2)
    for start in (0, 3):  # 3 then 4 transitions: the ring wraps once
        n = 3 if start == 0 else 4
        ids = np.arange(start, start + n, dtype=np.float32)
        buf.add(
            np.repeat(ids[:, None], 3, 1),
            np.zeros((n, 2)),
            ids,
            np.repeat(ids[:, None] + 0.5, 3, 1),
            np.zeros(n, dtype=bool),
        )
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.rewards.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]  # 0 and 1 were overwritten
    np.testing.assert_array_equal(buf.next_obs[:, 0], buf.obs[:, 0] + 0.5)


def test_buffer_sample_shapes_and_done_handling() -> None:
    buf = ReplayBuffer(100, obs_size=OBS_SIZE, act_size=ACT_SIZE)
    rng = np.random.default_rng(0)
    n = 4
    terminated = np.array([True, False, False, False])  # world 1 is truncated: not a terminal
    buf.add(
        rng.normal(size=(n, OBS_SIZE)),
        rng.uniform(-1, 1, (n, ACT_SIZE)),
        np.arange(n),
        rng.normal(size=(n, OBS_SIZE)),
        terminated,
    )
    batch = buf.sample(64, rng)
    assert batch.obs.shape == batch.next_obs.shape == (64, OBS_SIZE)
    assert batch.actions.shape == (64, ACT_SIZE) and batch.rewards.shape == batch.dones.shape == (64,)
    assert all(t.dtype == torch.float32 for t in batch) and batch.taught.sum() == 0
    np.testing.assert_array_equal(batch.dones.numpy(), (batch.rewards.numpy() == 0).astype(np.float32))
    with pytest.raises(ValueError, match="next_obs has shape"):
        buf.add(np.zeros((2, OBS_SIZE)), np.zeros((2, 6)), np.zeros(2), np.zeros((3, OBS_SIZE)), np.zeros(2))


# --- learner ------------------------------------------------------------------------------------


def test_ddpg_and_td3_flags_build_the_expected_networks() -> None:
    ddpg, td3 = Learner(CONFIGS["paper"]), Learner(CONFIGS["fast"])
    assert len(ddpg.critics) == 1 and len(td3.critics) == 2
    for learner in (ddpg, td3):
        actor, critic = linear_layers(learner.actor), linear_layers(learner.critics[0])
        assert [layer.out_features for layer in actor] == [256, 256, 256, ACT_SIZE]
        assert [layer.out_features for layer in critic] == [256, 256, 256, 1]
        assert actor[0].in_features == OBS_SIZE and critic[0].in_features == OBS_SIZE + ACT_SIZE
    obs = np.random.default_rng(0).normal(0, 3, (16, OBS_SIZE)).astype(np.float32)
    action = ddpg.act(obs, explore=False)
    assert action.shape == (16, ACT_SIZE) and np.abs(action).max() <= 1.0
    np.testing.assert_array_equal(action, ddpg.act(obs, explore=False))  # deterministic without explore


def test_obs_scaling_covers_every_slice() -> None:
    offset, scale = obs_scaling()
    assert offset.shape == scale.shape == (OBS_SIZE,)
    phase = OBS_SLICES["phase"]
    np.testing.assert_allclose((np.array([0.0, 1.0]) - offset[phase]) * scale[phase], [-1.0, 1.0])
    assert np.all(scale > 0)


def fixed_batch(learner: Learner, rng: np.random.Generator):
    buf = ReplayBuffer(256, learner.obs_size, learner.act_size)
    obs = rng.normal(size=(256, learner.obs_size))
    actions = rng.uniform(-1, 1, (256, learner.act_size))
    rewards = obs[:, 0] - actions[:, 0]  # a learnable value function
    buf.add(obs, actions, rewards, rng.normal(size=(256, learner.obs_size)), rng.random(256) < 0.5)
    return buf.sample(128, rng)


@pytest.mark.parametrize("twin", [False, True])
def test_update_lowers_the_critic_loss_on_a_fixed_batch(twin: bool) -> None:
    config = SMALL.with_fields(twin_critics=twin, policy_delay=2 if twin else 1)
    learner = Learner(config, seed=0, obs_size=8, act_size=2)
    batch = fixed_batch(learner, np.random.default_rng(0))
    first = learner.update(batch)
    for _ in range(150):
        last = learner.update(batch)
    assert last["critic_loss"] < 0.5 * first["critic_loss"]


def test_policy_delay_updates_the_actor_every_other_step() -> None:
    learner = Learner(SMALL.with_fields(twin_critics=True, policy_delay=2), obs_size=8, act_size=2)
    batch = fixed_batch(learner, np.random.default_rng(1))
    before = [p.clone() for p in learner.actor.parameters()]
    assert "actor_loss" not in learner.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(before, learner.actor.parameters(), strict=True))
    assert "actor_loss" in learner.update(batch)
    assert learner.actor_updates == 1


def test_mirror_replaces_about_half_of_a_batch_by_its_mirror_image() -> None:
    from hexsandbox.core.obs import mirror_layout
    from hexsandbox.learning.buffer import ReplaySample

    learner = Learner(SMALL.with_fields(mirror=True), obs_size=OBS_SIZE, act_size=ACT_SIZE)
    g = torch.Generator().manual_seed(0)
    obs, nxt = torch.rand(256, OBS_SIZE, generator=g), torch.rand(256, OBS_SIZE, generator=g)
    act, teacher = torch.rand(256, ACT_SIZE, generator=g), torch.rand(256, ACT_SIZE, generator=g)
    batch = ReplaySample(obs, act, torch.zeros(256), nxt, torch.zeros(256), teacher, torch.ones(256))
    out = learner._mirrored(batch)
    perm, sign, shift, act_sign = (torch.as_tensor(m) for m in mirror_layout())
    flipped = ~(out.obs == obs).all(1)
    assert 80 < int(flipped.sum()) < 176
    torch.testing.assert_close(out.obs[flipped], obs[flipped][:, perm] * sign + shift)
    torch.testing.assert_close(out.next_obs[flipped], nxt[flipped][:, perm] * sign + shift)
    torch.testing.assert_close(out.actions[flipped], act[flipped] * act_sign)
    torch.testing.assert_close(out.teacher[flipped], teacher[flipped] * act_sign)
    assert torch.equal(out.next_obs[~flipped], nxt[~flipped])
    assert torch.equal(out.actions[~flipped], act[~flipped])
    with pytest.raises(ValueError, match="mirror"):
        Learner(SMALL.with_fields(mirror=True), obs_size=8, act_size=2)


def test_learner_state_round_trip() -> None:
    a = Learner(SMALL, seed=0, obs_size=8, act_size=2)
    a.update(fixed_batch(a, np.random.default_rng(2)))
    b = Learner(SMALL, seed=5, obs_size=8, act_size=2)
    state = a.state_dict()
    b.load_state_dict(state)
    obs = np.random.default_rng(3).normal(size=(1, 8))
    from_b = b.act(obs, explore=True)
    torch.set_rng_state(state["rng"]["torch"])  # the training noise draws from torch's global generator
    np.testing.assert_array_equal(a.act(obs, explore=True), from_b)  # same weights, same noise
    assert b.updates == 1
    c = Learner(SMALL.with_fields(hidden=(16, 16, 16)), obs_size=8, act_size=2)
    with pytest.raises(ValueError, match="shape"):
        c.load_state_dict(a.state_dict())


def test_ou_noise_statistics() -> None:
    theta, sigma = 0.15, 0.2
    ou = OUNoise(8, 6, 0.0, theta, sigma, np.random.default_rng(0))
    for _ in range(200):  # burn in to the stationary distribution
        ou.sample()
    xs = np.stack([ou.sample() for _ in range(5000)])  # (T, 8, 6)
    sd = sigma / np.sqrt(1 - (1 - theta) ** 2)
    assert abs(xs.mean()) < 0.05
    assert xs.std() == pytest.approx(sd, rel=0.05)
    lag1 = np.mean(xs[1:] * xs[:-1]) / np.mean(xs * xs)
    assert lag1 == pytest.approx(1 - theta, abs=0.02)
    ou.reset(np.array([True] + [False] * 7))
    assert np.all(ou.x[0] == 0.0) and np.all(ou.x[1:] != 0.0)


# --- train, resume, policy, plot ----------------------------------------------------------------

SMOKE = CONFIGS["paper"].with_fields(batch_size=32, learning_starts=32, log_every_s=0.5)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    lines: list[dict] = []
    result = train(
        SMOKE,
        "paper",
        seed=3,
        out=out,
        episodes=6,
        leg_controller="exact",
        max_steps=8,
        on_metrics=lines.append,
        progress=False,
        threads=1,
    )
    assert result.episodes >= 6 and result.stopped == "episodes"
    assert lines[0]["type"] == "start" and lines[-1]["type"] == "end"
    return out


def read_lines(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_train_writes_metrics_checkpoints_and_policies(smoke_run: Path) -> None:
    for name in ("config.json", "checkpoint.pt", "best.pt", "final.pt"):
        assert (smoke_run / name).is_file(), name
    episodes = [line for line in read_lines(smoke_run) if line["type"] == "episode"]
    assert [e["episode"] for e in episodes] == list(range(1, len(episodes) + 1))
    keys = {
        "env_steps",
        "wall_s",
        "return",
        "return_paper",
        "return_deeploco",
        "targets_reached",
        "clash",
        "steps",
    }
    assert all(keys <= set(e) for e in episodes)
    assert all(e["steps"] <= 8 and (e["clash"] is not None or e["steps"] == 8) for e in episodes)
    assert all(e["return"] == e["return_paper"] for e in episodes)  # trained on eq. 1
    assert json.loads((smoke_run / "config.json").read_text())["config"]["name"] == "paper"
    ckpt = torch.load(smoke_run / "checkpoint.pt", weights_only=True)
    assert ckpt["meta"]["env_steps"] == episodes[-1]["env_steps"]
    starts = SMOKE.algo.learning_starts
    assert ckpt["counters"]["updates"] == ckpt["meta"]["env_steps"] - starts + 1  # one update per step


def test_policy_checkpoint_loads_and_acts(smoke_run: Path) -> None:
    from hexsandbox.env import HexapodNavVectorEnv

    policy = LearnedPolicy.load(smoke_run / "final.pt")
    assert policy.config == "paper" and policy.reward == "paper" and policy.run["episodes"] >= 6
    env = HexapodNavVectorEnv(2, leg_controller="exact", seed=0)
    obs, _ = env.reset(seed=0)
    action = policy.act(obs, env.state)
    assert action.shape == (2, ACT_SIZE) and np.abs(action).max() <= 1.0
    np.testing.assert_array_equal(action, policy.act(obs, env.state))


def test_policy_loader_refuses_bad_files(smoke_run: Path, tmp_path: Path) -> None:
    other = tmp_path / "llc.pt"
    save_checkpoint(other, "llc", {"w": torch.zeros(2)}, {})
    with pytest.raises(CheckpointError, match="format"):
        LearnedPolicy.load(other)
    with pytest.raises(CheckpointError, match=r"hexsandbox\.hlc"):
        LearnedPolicy.load(smoke_run / "checkpoint.pt")  # the training checkpoint is not a policy
    policy = LearnedPolicy.load(smoke_run / "best.pt")
    wrong = tmp_path / "wrong.pt"
    save_policy(wrong, policy.actor, (64, 64, 64), "paper", "paper", {})  # meta disagrees with the weights
    with pytest.raises(CheckpointError, match="shape"):
        LearnedPolicy.load(wrong)
    with pytest.raises(ValueError, match="1759"):
        policy.act(np.zeros((1, 12)))


def test_resume_continues_the_run(smoke_run: Path) -> None:
    before = [line for line in read_lines(smoke_run) if line["type"] == "episode"]
    result = train(
        None, resume=smoke_run / "checkpoint.pt", episodes=len(before) + 3, progress=False, threads=1
    )
    assert result.out == smoke_run and result.episodes >= len(before) + 3
    lines = read_lines(smoke_run)
    starts = [line for line in lines if line["type"] == "start"]
    assert starts[-1]["resumed_from"] is not None and starts[-1]["episodes"] == len(before)
    assert starts[-1]["leg_controller"] == "exact" and starts[-1]["max_steps"] == 8
    episodes = [line["episode"] for line in lines if line["type"] == "episode"]
    assert episodes == list(range(1, len(episodes) + 1))
    with pytest.raises(ValueError, match="config"):
        train(CONFIGS["fast"], resume=smoke_run / "checkpoint.pt", episodes=100, progress=False)


def test_a_new_run_refuses_a_directory_that_holds_one(smoke_run: Path) -> None:
    """A second run into the same --out would append its curves to the first one's metrics.jsonl."""
    before = (smoke_run / "metrics.jsonl").read_bytes()
    with pytest.raises(ValueError, match=r"already holds a run.*--resume"):
        train(CONFIGS["fast"], "paper", seed=0, out=smoke_run, episodes=1, progress=False)
    assert (smoke_run / "metrics.jsonl").read_bytes() == before


def test_train_needs_a_budget(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["train", "--config", "paper"]) == 2
    assert "budget" in capsys.readouterr().err


def test_plot_writes_a_png(smoke_run: Path, tmp_path: Path) -> None:
    out = plot_runs(
        [smoke_run, smoke_run / "metrics.jsonl"], tmp_path / "curves.png", metric="return_deeploco", window=3
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="metric"):
        plot_runs([smoke_run], tmp_path / "x.png", metric="nope")
    steps = plot_runs([smoke_run], tmp_path / "steps.png", window=3, x_axis="steps")  # env steps along x
    assert steps.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="x axis"):
        plot_runs([smoke_run], tmp_path / "x.png", x_axis="hours")
    assert cli.main(["plot", str(smoke_run), "--x", "steps", "--out", str(tmp_path / "cli.png")]) == 0
    np.testing.assert_allclose(smooth(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])


def test_sigint_stops_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "hexsandbox.cli",
        "train",
        "--config",
        "paper",
        "--minutes",
        "2",
        "--out",
        str(out),
        "--leg-controller",
        "exact",
        "--max-steps",
        "8",
        "--threads",
        "1",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            metrics = out / "metrics.jsonl"
            if metrics.is_file() and '"type": "episode"' in metrics.read_text():
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert read_lines(out)[-1]["stopped"] == "interrupted"
    assert (out / "checkpoint.pt").is_file() and (out / "final.pt").is_file()
    LearnedPolicy.load(out / "final.pt")


# --- demonstrations -----------------------------------------------------------------------------


def test_mixed_sample_draws_the_demo_share_with_its_teacher_actions() -> None:
    from hexsandbox.learning.buffer import mixed_sample

    rng = np.random.default_rng(0)
    memory, demos = ReplayBuffer(64, 4, 2), ReplayBuffer(64, 4, 2)
    memory.add(np.zeros((8, 4)), np.zeros((8, 2)), np.zeros(8), np.zeros((8, 4)), np.zeros(8, bool))
    demos.add(np.ones((8, 4)), np.ones((8, 2)), np.ones(8), np.ones((8, 4)), np.zeros(8, bool),
              teacher=np.full((8, 2), 0.5))  # fmt: skip
    batch = mixed_sample(memory, demos, 32, 0.25, rng)
    assert batch.taught.sum() == 8 and batch.obs.shape == (32, 4)
    torch.testing.assert_close(batch.actions[batch.taught.bool()], torch.ones(8, 2))
    torch.testing.assert_close(batch.teacher[batch.taught.bool()], torch.full((8, 2), 0.5))
    torch.testing.assert_close(batch.actions[~batch.taught.bool()], torch.zeros(24, 2))
    # Before the agent has collected anything, the batch is all demonstrations.
    only = mixed_sample(ReplayBuffer(64, 4, 2), demos, 16, 0.25, rng)
    assert only.taught.sum() == 16


def test_teacher_labels_are_kept_per_transition_and_overwritten_with_the_ring() -> None:
    buf = ReplayBuffer(4, 3, 2)
    buf.add(np.zeros((2, 3)), np.zeros((2, 2)), np.zeros(2), np.zeros((2, 3)), np.zeros(2, bool),
            teacher=np.ones((2, 2)))  # fmt: skip
    buf.add(np.zeros((3, 3)), np.zeros((3, 2)), np.zeros(3), np.zeros((3, 3)), np.zeros(3, bool))
    # The third add wrapped round: slot 0 now holds an unlabelled transition, slot 1 a labelled one.
    np.testing.assert_array_equal(buf.taught, [0, 1, 0, 0])
    with pytest.raises(ValueError, match="teacher"):
        buf.add(np.zeros((1, 3)), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 3)), np.zeros(1, bool),
                teacher=np.ones((1, 3)))  # fmt: skip


def test_train_with_a_teacher_labels_the_learners_own_transitions(tmp_path: Path) -> None:
    config = CONFIGS["dagger"].with_fields(num_envs=2, buffer_size=512, batch_size=16,
                                 hidden=(16, 16, 16), demo_transitions=32, pretrain_updates=4,
                                 learning_starts=16, log_every_s=0.0, label_every=2,
                                 updates_per_transition=2.0, policy_delay=1)  # fmt: skip
    lines: list[dict] = []
    train(config, "paper", seed=1, out=tmp_path, episodes=2, leg_controller="exact", max_steps=10,
          on_metrics=lines.append, progress=False)  # fmt: skip
    demos = next(line for line in lines if line["type"] == "demos")
    assert demos["transitions"] == 32 and demos["episodes"] >= 1
    logs = [line for line in lines if line["type"] == "train"]
    # Every second vector step is labelled by the teacher; the BC term then covers them.
    assert logs[-1]["buffer"] == 20 and logs[-1]["taught"] == 0.5
    assert any("bc_loss" in line for line in logs)
    with pytest.raises(ValueError, match=r"TeacherConfig\.name"):
        config.with_fields(teacher="oracle")


def test_behaviour_cloning_pulls_the_actor_to_the_demonstrations() -> None:
    config = SMALL.with_fields(bc_weight=2.5, actor_lr=1e-3)
    learner = Learner(config, seed=0, obs_size=8, act_size=2)
    rng = np.random.default_rng(2)
    demo = ReplayBuffer(256, 8, 2)
    obs = rng.normal(size=(128, 8)).astype(np.float32)
    act = np.tanh(obs[:, :2]).astype(np.float32)  # the demonstrator: a fixed function of the state
    noisy = act + rng.normal(0, 0.3, act.shape).astype(np.float32)  # executed: the teacher's, with noise
    demo.add(obs, noisy, np.zeros(128), obs, np.zeros(128, bool), teacher=act)

    def error() -> float:
        with torch.no_grad():
            return float(((learner.actor.eval()(torch.from_numpy(obs)) - torch.from_numpy(act)) ** 2).mean())

    before = error()
    for _ in range(300):
        learner.update(demo.sample(64, rng))
    assert error() < 0.25 * before
    assert get_config("demo").algo.bc_weight > 0 and get_config("paper").algo.bc_weight == 0


def test_ship_copies_the_policy_with_its_provenance(smoke_run: Path, tmp_path: Path) -> None:
    from hexsandbox.evaluation.ship import ship

    out = tmp_path / "hlc.pt"
    meta = ship(smoke_run, "best.pt", out, episodes=1, command="hexsandbox train --test", baselines=False)
    assert out.read_bytes() == (smoke_run / "best.pt").read_bytes()
    saved = json.loads(out.with_suffix(".json").read_text())
    assert saved == json.loads(json.dumps(meta))
    assert saved["training"]["command"] == "hexsandbox train --test" and saved["training"]["seed"] == 3
    snapshot = LearnedPolicy.load(smoke_run / "best.pt").run
    assert saved["training"]["policy_saved"]["env_steps"] == snapshot["env_steps"]
    assert saved["training"]["policy_saved"]["saved"] == snapshot["saved"]
    suite = saved["evaluation"]["figures"]["learned"]["suite"]
    assert set(suite) >= {"episodes", "success_rate", "clash_rate", "reward_paper", "llc_error_mean"}
    assert set(saved["evaluation"]["figures"]["learned"]) == {"suite", "low_barriers", "wall_gap",
                                                              "cylinder_forest", "behind_wall"}  # fmt: skip
    with pytest.raises(CheckpointError):
        ship(smoke_run, "checkpoint.pt", tmp_path / "bad.pt", 1, "x", False)  # a training state, not a policy
    assert not (tmp_path / "bad.pt").exists()
    assert "more" not in saved["evaluation"]
    also = ship(smoke_run, "best.pt", tmp_path / "also.pt", 1, "x", False, also={"open": "empty-7 empty-8"})
    more = also["evaluation"]["more"]["open"]  # the shipped policy on more maps, as eval --maps names them
    assert more["maps"] == "empty-7 empty-8" and more["figures"]["episodes"] == 2
    assert set(more["figures"]["families"]) == {"empty"}
    with pytest.raises(ValueError, match="map"):
        ship(smoke_run, "best.pt", tmp_path / "bad.pt", 1, "x", False, also={"x": "nowhere-map"})
    assert not (tmp_path / "bad.pt").exists()


def test_validation_picks_best_pt_by_held_out_episodes(tmp_path: Path) -> None:
    config = CONFIGS["fast"].with_fields(num_envs=2, buffer_size=256, batch_size=16,
                                 hidden=(16, 16, 16), learning_starts=16, log_every_s=0.0,
                                 eval_every_s=1e-6, eval_episodes=2)  # fmt: skip
    lines: list[dict] = []
    train(config, "paper", seed=3, out=tmp_path, episodes=2, leg_controller="exact", max_steps=12,
          on_metrics=lines.append, progress=False)  # fmt: skip
    evals = [line for line in lines if line["type"] == "eval"]
    assert len(evals) >= 2  # during the run, and once more for the final policy
    for line in evals:
        assert set(METRIC_KEYS) <= set(line) and line["episodes"] == 2
        assert line["score"] == pytest.approx(line["success_rate"] - line["clash_rate"])
    best = LearnedPolicy.load(tmp_path / "best.pt")
    assert best.run["validation_score"] == max(line["score"] for line in evals)
    assert validation_maps(3)[0].name == f"open-{VALIDATION_SEED}"  # the families, round robin
    assert {m.name for m in validation_maps(32)}.isdisjoint(m.name for m in suite_maps())
    # The learning curves get a fourth panel, the validations (PNG height: IHDR bytes 20-24).
    png = plot_runs([tmp_path], tmp_path / "curves.png", window=1).read_bytes()
    assert int.from_bytes(png[20:24], "big") == 1200


def test_set_overrides_preset_fields_and_refuses_unknown_ones() -> None:
    config = override(CONFIGS["dagger"], ["actor_lr=1e-3", "hidden=[64,64]", "teacher=planner-step"])
    assert (config.algo.actor_lr, config.policy.hidden) == (1e-3, (64, 64))
    assert config.teacher.name == "planner-step"
    assert config.name == "dagger" and config.algo.bc_weight == CONFIGS["dagger"].algo.bc_weight
    for bad, match in (("nope=1", "nope"), ("label_every=-1", "label_every"), ("actor_lr", "FIELD=VALUE"),
                       ("name=x", "rename")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            override(CONFIGS["dagger"], [bad])


def test_foothold_term_knows_every_foothold_the_world_puts_on_an_obstacle() -> None:
    from hexsandbox.core.maps import random_map
    from hexsandbox.env import NavCore
    from hexsandbox.learning.ddpg import FootholdTerm
    from hexsandbox.world import geometry

    n, rng = 64, np.random.default_rng(0)
    core = NavCore(n, "exact", "paper")
    core.reset_worlds(range(n), [random_map(s, density=0.25) for s in range(n)],
                      [np.random.default_rng(s) for s in range(n)])  # fmt: skip
    term = FootholdTerm(margin=0.08, spacing=0.18)
    hits, clear = [], []
    for _ in range(25):
        obs = torch.from_numpy(core.observe())
        action = torch.from_numpy(rng.uniform(-1, 1, (n, ACT_SIZE)).astype(np.float32))
        footholds = term.geometry.footholds(obs, action).numpy().astype(np.float64)
        st = core.state
        c, s = st.rotation[:, 0, 0, None], st.rotation[:, 1, 0, None]
        fx, fy = footholds[..., 0], footholds[..., 1]
        world = st.position[:, None, :2] + np.stack([c * fx - s * fy, s * fx + c * fy], -1)
        on_fine_map = (np.abs(footholds) < 1.0).all(-1)
        hits.append((geometry.footprint_hits(st.obstacles, world, 0.03) >= 0)[on_fine_map])
        clear.append(term.geometry.clearance(obs, torch.from_numpy(footholds).float()).numpy()[on_fine_map])
        core.step(np.tile([0.6, 0.0], (n, 3)))  # walk on through the clutter
    hits, clear = np.concatenate(hits), np.concatenate(clear)
    assert hits.sum() >= 30
    assert clear[hits].max() < 0.065  # the foot's radius and half a cell's diagonal
    assert (clear[~hits] < 0.065).mean() < 0.05  # and it rarely cries wolf


def test_foothold_term_pushes_a_foothold_off_an_obstacle() -> None:
    from hexsandbox.learning.ddpg import FootholdTerm

    term = FootholdTerm(margin=0.08, spacing=0.18)
    obs = torch.zeros(1, OBS_SIZE)
    action = torch.zeros(1, ACT_SIZE, requires_grad=True)  # the nominal footholds of group A
    assert term(obs, action).item() == 0.0  # nothing on the map
    first = term.geometry.footholds(obs, action)[0, 0].detach()  # left_front, x forward, y left
    fine = obs[0, :1600].view(40, 40)
    i, j = int((first[0] + 1) / 0.05), int((first[1] + 1) / 0.05)
    fine[i - 2 : i + 3, j - 2 : j + 3] = 0.1  # a low block under the first foot
    assert term(obs, action).item() > 0.08
    for _ in range(40):
        loss = term(obs, action).sum()
        (grad,) = torch.autograd.grad(loss, action)
        with torch.no_grad():
            action -= 0.2 * grad
    assert term(obs, action).item() == 0.0
    assert action[0, 2:].abs().max() == 0.0  # the other two feet were left alone


def test_foothold_term_pays_for_feet_too_close_and_its_probes_put_a_block_under_a_foot() -> None:
    from hexsandbox.core.robot import load_robot
    from hexsandbox.learning.ddpg import FootholdTerm

    term = FootholdTerm(margin=0.08, spacing=0.18)
    obs = torch.zeros(4, OBS_SIZE)
    stance = load_robot().reference_feet[:, :2].ravel()
    obs[:, OBS_SLICES["feet"]] = torch.as_tensor(stance, dtype=torch.float32)
    obs[:, OBS_SLICES["phase"]] = torch.tensor([[0.0], [1.0], [0.0], [1.0]])
    action = torch.zeros(4, ACT_SIZE)
    assert torch.equal(term(obs, action), torch.zeros(4))  # the nominal stance: feet well apart
    together = action.clone()
    # The front swing foot 0.40 m back and 0.25 m out: 0.09 m from the middle foot, which stands.
    together[:, 0], together[:, 1] = -1.0, torch.tensor([1.0, -1.0, 1.0, -1.0])
    assert (term(obs, together) > 0.05).all()

    probes = term.probes(obs, action, np.random.default_rng(0))
    assert (term(probes, action) > 0.0).all()  # each probe has a block under one of the feet
    changed = probes != obs
    assert changed[:, :1600].any(1).all() and changed[:, 1600:1744].any(1).all()  # fine and coarse
    assert not changed[:, 1744:].any()  # feet, phase and goal untouched
    assert changed[:, :1600].sum(1).max() <= 11 * 11  # blocks of at most 0.4 m + a cell a side


def test_low_gain_lifts_the_low_obstacles_and_travels_with_the_policy(tmp_path: Path) -> None:
    from hexsandbox.controllers.networks import scaled

    learner = Learner(SMALL.with_fields(low_gain=5.0), obs_size=OBS_SIZE, act_size=ACT_SIZE)
    obs = torch.zeros(1, OBS_SIZE)
    obs[0, 0], obs[0, 1], obs[0, OBS_SLICES["goal"].start] = 0.05, 1.0, 4.0
    x = scaled(learner.actor, obs)[0]
    # heights scaled by 2 (1 / 0.5 m) after the gain: 0.05 m -> 0.6, 1 m -> 3; the goal is untouched
    torch.testing.assert_close(x[:3], torch.tensor([0.6, 3.0, 0.0]))
    assert x[OBS_SLICES["goal"].start] == pytest.approx(1.0)
    plain = Learner(SMALL, obs_size=OBS_SIZE, act_size=ACT_SIZE)
    assert scaled(plain.actor, obs)[0, 0] == pytest.approx(0.1) and "low_gain" not in plain.actor.state_dict()
    path = save_policy(tmp_path / "p.pt", learner.actor, SMALL.policy.hidden, "demo", "paper", {})
    loaded = LearnedPolicy.load(path)
    probe = np.random.default_rng(0).uniform(0, 0.3, (4, OBS_SIZE)).astype(np.float32)
    with torch.no_grad():
        expected = learner.actor.eval()(torch.from_numpy(probe)).numpy()
    np.testing.assert_allclose(loaded.act(probe), expected, rtol=1e-6)
    with pytest.raises(ValueError, match="low_gain"):
        Learner(SMALL.with_fields(low_gain=5.0), obs_size=8, act_size=2)
