"""The learned low-level controller: data, training, closed loop, strict loading, the command."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from hexsandbox.controllers.leg import make_leg_controller
from hexsandbox.controllers.llc import (
    DEFAULT_WEIGHTS,
    DL_MAX,
    KIND,
    LearnedLLC,
    LLCNet,
    input_normalisation,
    load_llc,
)
from hexsandbox.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from hexsandbox.core.robot import body_to_leg, feasible_leg, ik_leg, load_robot
from hexsandbox.learning import llc_train
from hexsandbox.world.track import track


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def shipped(robot):
    return load_llc(None, robot)


def _random_net(robot, seed: int = 0) -> LLCNet:
    torch.manual_seed(seed)
    return LLCNet(*input_normalisation(robot))


# --- data ------------------------------------------------------------------------------------


def test_data_is_seeded_feasible_and_bounded(robot):
    cfg = llc_train.DataConfig(samples=3000, seed=3)
    a, b = llc_train.generate_data(robot, cfg), llc_train.generate_data(robot, cfg)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)
    assert a.x.shape == (3000, 6) and a.y.shape == (3000, 3) and a.jac.shape == (3000, 3, 3)
    assert np.abs(a.y).max() <= DL_MAX + 1e-6
    lengths = a.x[:, :3].astype(np.float64)
    ext = lengths - robot.home
    assert ext.min() >= -1e-6 and ext.max() <= robot.stroke + 1e-6
    moves = np.linalg.norm(a.x[:, 3:], axis=-1)
    assert moves.min() >= cfg.move_min * 0.999 and moves.max() <= cfg.move_max * 1.001
    # Oversampled limits: some states sit within 2 cm of a stroke end.
    near_end = np.minimum(ext, robot.stroke - ext).min(-1) < 0.02
    assert near_end.mean() > 0.1


def test_label_is_exact_ik_scaled_and_clipped(robot):
    p = body_to_leg(robot, robot.reference_feet)[:1]  # (1, 3) left_front at its reference stance
    lengths = ik_leg(robot, p).lengths
    small = p + np.array([[0.0, 0.01, -0.01]])
    np.testing.assert_allclose(llc_train.label(robot, lengths, small), ik_leg(robot, small).lengths - lengths)
    # A move along the leg needing more than DL_MAX keeps its direction, scaled to DL_MAX.
    far = p * 1.15
    exact = ik_leg(robot, far).lengths - lengths
    dl = llc_train.label(robot, lengths, far)
    assert np.abs(exact).max() > DL_MAX
    assert np.isclose(np.abs(dl).max(), DL_MAX)
    np.testing.assert_allclose(dl / np.linalg.norm(dl), exact / np.linalg.norm(exact))
    # Near the top of the stroke, a target far beyond it: the label stops at the stroke.
    top = p * (1 + 0.18 / np.linalg.norm(p))
    assert feasible_leg(robot, ik_leg(robot, top)).all()
    top_lengths = ik_leg(robot, top).lengths
    dl = llc_train.label(robot, top_lengths, p * 1.4)
    assert np.abs(dl).max() < DL_MAX  # the stroke, not the step bound, limits this move
    assert np.all(top_lengths + dl <= robot.home + robot.stroke + 1e-12)
    np.testing.assert_allclose(
        top_lengths + dl, np.clip(ik_leg(robot, p * 1.4).lengths, 0, robot.home + robot.stroke)
    )


def test_gait_motions_are_feasible_and_gait_sized(robot):
    m = llc_train.gait_motions(robot, 60, seed=1)
    assert feasible_leg(robot, ik_leg(robot, m.start)).all()
    assert feasible_leg(robot, ik_leg(robot, m.waypoints[m.mask])).all()
    path = np.concatenate([m.start[:, None], m.waypoints], 1)
    steps = np.linalg.norm(np.diff(path, axis=1), axis=-1)[m.mask]
    assert steps.max() <= 0.15 + 1e-9 and steps.min() > 0


# --- network and training --------------------------------------------------------------------


def test_network_shape_range_and_backends_agree(robot):
    net = _random_net(robot)
    assert sum(isinstance(m, torch.nn.Linear) for m in net.layers) == 4
    rng = np.random.default_rng(0)
    lengths = robot.home + rng.uniform(0, robot.stroke, (50, 3))
    feet = np.zeros((50, 3))
    targets = rng.normal(scale=1.0, size=(50, 3))  # large errors drive the output to its bound
    torch_ctrl = LearnedLLC(net, robot, backend="torch")
    numpy_ctrl = LearnedLLC(net, robot, backend="numpy")
    a, b = torch_ctrl.delta(lengths, feet, targets), numpy_ctrl.delta(lengths, feet, targets)
    assert a.shape == (50, 3) and np.abs(a).max() <= DL_MAX
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(torch_ctrl.tick(lengths, feet, targets), lengths + a)


def test_bad_inputs_are_refused(robot):
    ctrl = LearnedLLC(_random_net(robot), robot)
    with pytest.raises(ValueError, match="shape"):
        ctrl.tick(np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="tolerance"):
        LearnedLLC(_random_net(robot), robot, tolerance=0.0)
    with pytest.raises(ValueError, match="backend"):
        LearnedLLC(_random_net(robot), robot, backend="jax")


def test_bad_configs_are_refused(robot):
    with pytest.raises(ValueError, match="samples"):
        llc_train.generate_data(robot, llc_train.DataConfig(samples=0))
    with pytest.raises(ValueError, match="move_min"):
        llc_train.generate_data(robot, llc_train.DataConfig(samples=10, move_min=0.2))
    data = llc_train.generate_data(robot, llc_train.DataConfig(samples=100))
    with pytest.raises(ValueError, match="epochs"):
        llc_train.train(_random_net(robot), data, data, llc_train.TrainConfig(epochs=0), progress=False)


def test_training_smoke_lowers_the_loss(robot):
    data = llc_train.generate_data(robot, llc_train.DataConfig(samples=8000, seed=1))
    val = llc_train.generate_data(robot, llc_train.DataConfig(samples=2000, seed=2))
    net = _random_net(robot)
    cfg = llc_train.TrainConfig(epochs=3, batch_size=256, minutes=1.0)
    vx, vy, vj = (torch.from_numpy(a) for a in val)
    with torch.no_grad():
        before = llc_train.relative_foot_loss(net(vx), vy, vj, cfg.loss_eps).item()
    curves = llc_train.train(net, data, val, cfg, progress=False)
    assert len(curves["val_loss"]) == 3
    assert curves["val_loss"][-1] < 0.5 * before


# --- the shipped network in the closed loop --------------------------------------------------


def test_make_leg_controller_learned_is_the_shipped_network(robot):
    ctrl = make_leg_controller("learned", robot)
    assert isinstance(ctrl, LearnedLLC)
    assert ctrl.tolerance > 0 and ctrl.max_ticks >= 1


def test_shipped_network_converges_on_random_feasible_targets(robot, shipped):
    rng = np.random.default_rng(7)
    body = robot.reference_feet + rng.uniform(-0.1, 0.1, (300, 6, 3))
    start = body_to_leg(robot, body).reshape(-1, 3)
    d = rng.normal(size=start.shape)
    target = start + d / np.linalg.norm(d, axis=-1, keepdims=True) * rng.uniform(0.002, 0.08, (len(d), 1))
    ok = feasible_leg(robot, ik_leg(robot, start)) & feasible_leg(robot, ik_leg(robot, target))
    start, target = start[ok][:384], target[ok][:384]
    trace = track(shipped, robot, ik_leg(robot, start).lengths, start, target[None])
    error = trace.error[0]
    assert error.mean() <= 0.005
    assert np.quantile(error, 0.95) <= 0.010


def test_closed_loop_trace_is_consistent(robot, shipped):
    """Per tick: the legs that did not move keep their lengths and feet, the feet are the FK of the
    lengths, and the trace's IK is that of the feet (also for legs that wait in the first tick)."""
    motions = llc_train.gait_motions(robot, 64, seed=5)
    start, waypoints = motions.start, motions.waypoints.transpose(1, 0, 2).copy()
    waypoints[0, :5] = start[:5]  # these legs have arrived already: they wait in the first tick
    lengths = ik_leg(robot, start).lengths
    trace = track(shipped, robot, lengths, start, waypoints)
    assert not trace.moved[0, :5].any() and trace.moved[0, 5:].all()
    before_l = np.concatenate([lengths[None], trace.lengths[:-1]])
    before_f = np.concatenate([start[None], trace.feet[:-1]])
    np.testing.assert_array_equal(trace.lengths[~trace.moved], before_l[~trace.moved])
    np.testing.assert_array_equal(trace.feet[~trace.moved], before_f[~trace.moved])
    np.testing.assert_allclose(ik_leg(robot, trace.feet).lengths, trace.lengths, atol=1e-6)
    ref = ik_leg(robot, trace.feet)
    for name in ("lengths", "thigh", "s2", "s3"):
        np.testing.assert_allclose(getattr(trace.ik, name), getattr(ref, name), atol=1e-12)
    np.testing.assert_allclose(trace.ik.angles, ref.angles, atol=1e-12)


def test_shipped_network_meets_the_bars_on_gait_motions(robot, shipped):
    figures = llc_train.evaluate(shipped, robot, llc_train.gait_motions(robot, 400, seed=4242))
    assert figures["error_mean_m"] <= 0.005
    assert figures["error_p95_m"] <= 0.010
    assert figures["within_tolerance"] > 0.99


# --- strict loading --------------------------------------------------------------------------


def test_shipped_weights_load_with_weights_only():
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    assert obj["format"] == f"hexsandbox.{KIND}" and obj["version"] == 1
    meta = json.loads((DEFAULT_WEIGHTS.with_suffix(".json")).read_text())
    assert meta["closed_loop"]["error_mean_m"] == pytest.approx(obj["meta"]["closed_loop"]["error_mean_m"])


def test_missing_file_is_refused(robot, tmp_path):
    path = tmp_path / "nothing.pt"
    with pytest.raises(CheckpointError, match=r"nothing\.pt.*no such"):
        load_llc(path, robot)


def test_corrupt_and_truncated_files_are_refused(robot, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pt.*not a readable checkpoint"):
        load_llc(junk, robot)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(DEFAULT_WEIGHTS.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match=r"cut\.pt"):
        load_llc(cut, robot)


def test_wrong_shapes_kind_and_values_are_refused(robot, tmp_path):
    net = _random_net(robot)
    state = net.state_dict()
    wide = dict(state, **{"layers.2.weight": torch.zeros(64, 128)})
    save_checkpoint(tmp_path / "wide.pt", KIND, wide, {})
    with pytest.raises(CheckpointError, match=r"wide.pt.*layers\.2\.weight.*\(64, 128\)"):
        load_llc(tmp_path / "wide.pt", robot)
    missing = {k: v for k, v in state.items() if k != "layers.6.bias"}
    save_checkpoint(tmp_path / "short.pt", KIND, missing, {})
    with pytest.raises(CheckpointError, match=r"short.pt.*missing \['layers\.6\.bias'\]"):
        load_llc(tmp_path / "short.pt", robot)
    save_checkpoint(tmp_path / "hlc.pt", "hlc", state, {})
    with pytest.raises(CheckpointError, match=r"hlc\.pt.*format"):
        load_llc(tmp_path / "hlc.pt", robot)
    nan = dict(state, **{"layers.0.bias": torch.full((128,), float("nan"))})
    save_checkpoint(tmp_path / "nan.pt", KIND, nan, {})
    with pytest.raises(CheckpointError, match=r"nan\.pt.*NaN"):
        load_llc(tmp_path / "nan.pt", robot)
    save_checkpoint(tmp_path / "ok.pt", KIND, state, {"note": "fine"})
    assert isinstance(load_llc(tmp_path / "ok.pt", robot), LearnedLLC)


class _Payload:
    """An arbitrary class: weights_only loading must refuse to unpickle it."""


def test_pickled_objects_are_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "hexsandbox.llc", "version": 1, "state_dict": {}, "meta": _Payload()}, path)
    with pytest.raises(CheckpointError, match=r"evil\.pt.*not a readable checkpoint"):
        load_checkpoint(path, KIND)


# --- the command -----------------------------------------------------------------------------


def test_train_llc_command_writes_weights_json_and_plot(robot, tmp_path):
    parser = argparse.ArgumentParser()
    llc_train.add_arguments(parser)
    out = tmp_path / "llc.pt"
    args = parser.parse_args(
        ["--samples", "4000", "--epochs", "2", "--out", str(out), "--eval-motions", "30", "--quiet"]
    )
    assert llc_train.run(args) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    for key in ("command", "seed", "samples", "epochs_run", "train_minutes", "git_commit", "torch_version"):
        assert key in meta
    assert meta["samples"] == 4000 and meta["epochs_run"] == 2
    assert {"error_mean_m", "error_p95_m", "error_max_m", "ticks_mean"} <= set(meta["closed_loop"])
    assert (tmp_path / "llc_loss.png").stat().st_size > 1000
    assert isinstance(load_llc(out, robot), LearnedLLC)
