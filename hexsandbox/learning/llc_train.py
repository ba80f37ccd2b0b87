"""Training the learned LLC (paper §V-B) from the kinematics alone: ``hexsandbox train-llc``.

Data (:func:`generate_data`, seeded). Every sample is one leg in its own frame:

- a feasible foot ``p`` (stroke and joint limits, ``feasible_leg``), drawn from a mixture of the
  whole feasible workspace (rejection sampling in a box around it), the region the gait uses
  (the reference stance feet of all six legs, shifted in BCS) and states near a limit (within
  ``limit_band`` of a stroke end or ``limit_band_deg`` of a joint limit), which are oversampled;
- a foot move ``d`` in a uniformly random direction with a log-uniform length between
  ``move_min`` and ``move_max``: the gait's waypoints move a swing foot up to ~0.15 m (its lift)
  and a stance foot a few cm, and the last ticks of a waypoint correct ~1 mm errors;
- the label ``dl = ik(p + d) - ik(p)`` from exact IK. A target beyond the stroke gets the lengths
  clipped to the stroke (the world clips there too), so the network learns to push into the
  limit, not past it. Where a component of ``dl`` exceeds ``DL_MAX`` the whole label is scaled
  down to keep its direction: the foot then moves straight towards the waypoint and the next tick
  finishes the move.

Loss: the foot-position error the predicted change causes, to first order, relative to the move
the label makes, with a floor: ``|J_fk (dl_pred - dl)|^2 / (|J_fk dl|^2 + eps^2)``, where ``J_fk``
is the forward-kinematics Jacobian at ``p`` and ``eps`` = 2 cm. The leg is about five times more
sensitive to actuator changes across the leg than along it, and a loss in ``dl`` would ignore
exactly the errors that move the foot most. Above ``eps`` the loss is relative (a 0.1 m swing
waypoint must land within the tolerance in one tick, i.e. to ~2 %); below it, absolute (a 3 mm
correction only has to halve the error). In a short trial (200k samples, 5 epochs) a purely
relative loss (``eps`` 0.2 mm) needed about 30 % more ticks per waypoint.

Evaluation (:func:`gait_motions`, :func:`evaluate`): held-out tripod-gait waypoint sequences
(swing rectangles, stance lines under a moving body) run through the closed loop exactly as the
world runs it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from hexsandbox.controllers.llc import DL_MAX, KIND, LearnedLLC, LLCNet, input_normalisation
from hexsandbox.core.checkpoint import save_checkpoint
from hexsandbox.core.provenance import command_line, git_commit
from hexsandbox.core.robot import Robot, body_to_leg, feasible_leg, ik_leg, load_robot
from hexsandbox.world.track import LegController, run_track

# --- data --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DataConfig:
    """How training samples are drawn."""

    samples: int = 1_000_000  # number of (state, move, label) samples
    seed: int = 0  # seed of the numpy generator
    move_min: float = 1e-3  # shortest foot move [m] (final-convergence corrections)
    move_max: float = 0.15  # longest foot move [m] (the gait lifts a swing foot 0.14 m in one waypoint)
    frac_gait: float = 0.4  # share of states around the reference stance (the gait's region)
    frac_limits: float = 0.3  # share of states near a stroke end or joint limit (rest: whole workspace)
    limit_band: float = 0.02  # "near a stroke end": this close to it [m]
    limit_band_deg: float = 3.0  # "near a joint limit": this close to it [deg]


class LLCData(NamedTuple):
    """Training arrays, one row per sample."""

    x: np.ndarray  # (N, 6) float32 network input [l1, l2, l3, dx, dy, dz], leg frame [m]
    y: np.ndarray  # (N, 3) float32 label dl [m], |dl_i| <= DL_MAX
    jac: np.ndarray  # (N, 3, 3) float32 forward-kinematics Jacobian d(foot)/d(lengths) at the state


# Box in the leg frame that holds the whole feasible workspace of a leg [m] (found by sampling:
# x in [0.65, 1.22], |y|, |z| < 0.7), with a margin.
_WORKSPACE_BOX = (np.array([0.6, -0.75, -0.7]), np.array([1.3, 0.75, 0.7]))
# Offsets from the reference stance feet in BCS for the gait region [m]: footholds ahead of and
# behind the stance foot, a body a little lower or higher, a swing foot lifted.
_GAIT_BOX = (np.array([-0.35, -0.25, -0.12]), np.array([0.35, 0.25, 0.25]))


def _limit_margin(robot: Robot, p: np.ndarray, cfg: DataConfig) -> np.ndarray:
    """How far feet ``(N, 3)`` are from the nearest limit, in units of the limit bands ``(N,)``."""
    sol = ik_leg(robot, p)
    ext = sol.lengths - robot.home
    stroke = np.minimum(ext, robot.stroke - ext).min(-1) / cfg.limit_band
    joint = (robot.joint_limit - np.abs(sol.angles)).min((-1, -2)) / np.deg2rad(cfg.limit_band_deg)
    return np.minimum(stroke, joint)


def _feasible_in_box(
    robot: Robot, rng: np.random.Generator, n: int, near_limits: bool, cfg: DataConfig
) -> np.ndarray:
    """``n`` feasible feet ``(n, 3)`` uniform in the workspace box, or only those near a limit."""
    out, have = [], 0
    while have < n:
        p = rng.uniform(*_WORKSPACE_BOX, size=(max(4 * n, 1000), 3))
        p = p[feasible_leg(robot, ik_leg(robot, p))]
        if near_limits:
            p = p[_limit_margin(robot, p, cfg) < 1.0]
        out.append(p)
        have += len(p)
    return np.concatenate(out)[:n]


def _feasible_gait(robot: Robot, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` feasible feet ``(n, 3)`` in the leg frame around the reference stance of random legs."""
    out, have = [], 0
    while have < n:
        m = max(2 * n, 1000)
        body = np.repeat(robot.reference_feet[None], m, 0) + rng.uniform(*_GAIT_BOX, size=(m, 6, 3))
        p = body_to_leg(robot, body)[np.arange(m), rng.integers(0, 6, m)]
        p = p[feasible_leg(robot, ik_leg(robot, p))]
        out.append(p)
        have += len(p)
    return np.concatenate(out)[:n]


def fk_jacobian(robot: Robot, p: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Forward-kinematics Jacobian d(foot)/d(lengths) ``(N, 3, 3)`` at feet ``(N, 3)`` (leg frame),
    the inverse of the IK Jacobian by forward differences."""
    probe = np.concatenate([p[None], p[None] + eps * np.eye(3)[:, None, :]], 0)
    lp = ik_leg(robot, probe).lengths
    jac_ik = ((lp[1:] - lp[0]) / eps).transpose(1, 2, 0)  # (N, lengths, coords)
    return np.linalg.inv(jac_ik)


def label(robot: Robot, lengths: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """The actuator change ``(N, 3)`` [m] that takes a leg at ``lengths`` towards ``targets``
    ``(N, 3)`` (leg frame): exact IK clipped to the stroke, scaled down as a whole so that no
    component exceeds ``DL_MAX``. NaN where the target is unreachable by any lengths."""
    goal = np.clip(ik_leg(robot, targets).lengths, robot.home, robot.home + robot.stroke)
    dl = goal - lengths
    biggest = np.abs(dl).max(-1, keepdims=True)
    return dl * np.minimum(1.0, DL_MAX / np.maximum(biggest, 1e-12))


def generate_data(robot: Robot, cfg: DataConfig) -> LLCData:
    """Draw ``cfg.samples`` samples (see the module docstring); deterministic given ``cfg.seed``."""
    if cfg.samples < 1:
        raise ValueError(f"DataConfig.samples must be >= 1, got {cfg.samples}")
    if not 0 < cfg.move_min < cfg.move_max:
        raise ValueError(f"DataConfig: need 0 < move_min < move_max, got {cfg.move_min}, {cfg.move_max}")
    if cfg.frac_gait < 0 or cfg.frac_limits < 0 or cfg.frac_gait + cfg.frac_limits > 1:
        raise ValueError(f"DataConfig: frac_gait + frac_limits must lie in [0, 1], got {cfg}")
    rng = np.random.default_rng(cfg.seed)
    n_gait = round(cfg.samples * cfg.frac_gait)
    n_lim = round(cfg.samples * cfg.frac_limits)
    # A few spare rows: targets no lengths can reach (NaN labels) are dropped below.
    n_all = cfg.samples - n_gait - n_lim + max(16, cfg.samples // 50)
    p = np.concatenate(
        [
            _feasible_gait(robot, rng, n_gait),
            _feasible_in_box(robot, rng, n_lim, True, cfg),
            _feasible_in_box(robot, rng, n_all, False, cfg),
        ]
    )
    direction = rng.normal(size=p.shape)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    size = np.exp(rng.uniform(math.log(cfg.move_min), math.log(cfg.move_max), size=(len(p), 1)))
    d = direction * size
    lengths = ik_leg(robot, p).lengths
    dl = label(robot, lengths, p + d)
    ok = np.all(np.isfinite(dl), -1)
    keep = np.flatnonzero(ok)[: cfg.samples]
    if len(keep) < cfg.samples:
        raise RuntimeError(f"generate_data: only {len(keep)} usable samples of {cfg.samples}")
    perm = rng.permutation(keep)
    x = np.concatenate([lengths[perm], d[perm]], -1)
    return LLCData(
        x=x.astype(np.float32),
        y=dl[perm].astype(np.float32),
        jac=fk_jacobian(robot, p[perm]).astype(np.float32),
    )


# --- held-out gait motions and closed-loop evaluation ----------------------------------------------


class Motions(NamedTuple):
    """Waypoint sequences of single legs, in the leg frame; shorter ones padded (mask False)."""

    start: np.ndarray  # (N, 3) start foot [m], feasible
    waypoints: np.ndarray  # (N, K, 3) waypoints [m]
    mask: np.ndarray  # (N, K) bool, which waypoints are real


def _pieces(a: np.ndarray, b: np.ndarray, step: float) -> list[np.ndarray]:
    """Points from ``a`` (excluded) to ``b`` (included) ``(3,)`` in equal pieces of at most ``step``."""
    k = max(1, math.ceil(np.linalg.norm(b - a) / step - 1e-9))
    return [a + (b - a) * (i / k) for i in range(1, k + 1)]


def gait_motions(
    robot: Robot, n: int, seed: int, swing_piece: float = 0.15, stance_piece: float = 0.05
) -> Motions:
    """``n`` random tripod-gait leg motions (half swing, half stance), every waypoint feasible.

    Swing: from a foot near its reference stance (BCS offsets up to 0.12 m forward, 0.08 m
    sideways, hip height 0.88-1.04 m), up by a lift of 0.06-0.15 m, across to a foothold up to
    0.4 m away, down to the ground; pieces of at most ``swing_piece`` [m] (the world's gait lifts
    0.14 m in one waypoint, so a lift is one piece as there). Stance: the body moves up
    to 0.25 m and turns up to 0.15 rad; the foot, fixed in the world, moves the other way in BCS
    along the interpolated body pose, in pieces of at most ``stance_piece`` [m].
    """
    rng = np.random.default_rng(seed)
    starts, seqs = [], []
    while len(seqs) < n:
        leg = int(rng.integers(0, 6))
        foot = robot.reference_feet[leg].copy()
        foot[:2] += rng.uniform([-0.12, -0.08], [0.12, 0.08])
        foot[2] = -rng.uniform(0.88, 1.04)
        if len(seqs) % 2 == 0:
            lift = np.array([0.0, 0.0, rng.uniform(0.06, 0.15)])
            r, a = 0.4 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
            hold = foot + np.array([r * math.cos(a), r * math.sin(a), 0.0])
            path = _pieces(foot, foot + lift, swing_piece)
            path += _pieces(foot + lift, hold + lift, swing_piece)
            path += _pieces(hold + lift, hold, swing_piece)
        else:
            r, a = 0.25 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
            move, turn = np.array([r * math.cos(a), r * math.sin(a)]), rng.uniform(-0.15, 0.15)

            def in_body(s: float, move=move, turn=turn, foot=foot) -> np.ndarray:
                c, si = math.cos(-turn * s), math.sin(-turn * s)
                xy = foot[:2] - s * move
                return np.array([c * xy[0] - si * xy[1], si * xy[0] + c * xy[1], foot[2]])

            length = np.linalg.norm(in_body(1.0) - foot) + abs(turn) * np.linalg.norm(foot[:2])
            k = max(1, math.ceil(length / stance_piece))
            path = [in_body(i / k) for i in range(1, k + 1)]
        pts = np.stack([foot, *path])
        pts_leg = body_to_leg(robot, np.repeat(pts[:, None], 6, 1))[:, leg]
        if feasible_leg(robot, ik_leg(robot, pts_leg)).all():
            starts.append(pts_leg[0])
            seqs.append(pts_leg[1:])
    k_max = max(len(s) for s in seqs)
    waypoints = np.zeros((n, k_max, 3))
    mask = np.zeros((n, k_max), dtype=bool)
    for i, s in enumerate(seqs):
        waypoints[i, : len(s)] = s
        waypoints[i, len(s) :] = s[-1]
        mask[i, : len(s)] = True
    return Motions(start=np.stack(starts), waypoints=waypoints, mask=mask)


def evaluate(controller: LegController, robot: Robot, motions: Motions, batch: int = 384) -> dict[str, float]:
    """Run ``motions`` through the world's closed loop (``leg.run_track``), ``batch`` legs at a time
    (384 = 64 worlds of 6 legs, as the env runs them: ticks are shared by the legs of a batch).

    Returns the final foot-to-waypoint error mean / p95 / max [m], the ticks each leg spends per
    waypoint (mean / p95 / max), the batch's ticks per waypoint (what the world pays for), the
    share of waypoints that ended within tolerance, and the number of waypoints.
    """
    errors, leg_ticks, batch_ticks = [], [], []
    for lo in range(0, len(motions.start), batch):
        start = motions.start[lo : lo + batch]
        wps = motions.waypoints[lo : lo + batch].transpose(1, 0, 2)  # (K, M, 3)
        mask = motions.mask[lo : lo + batch].T  # (K, M)
        trace = run_track(controller, robot, ik_leg(robot, start).lengths, start, wps)
        # A leg works in a tick when it was farther than the tolerance before it.
        before = np.concatenate([start[None], trace.feet[:-1]], 0)
        active = np.linalg.norm(wps[trace.waypoint] - before, axis=-1) > controller.tolerance  # (T, M)
        ticks = np.zeros(mask.shape)
        np.add.at(ticks, trace.waypoint, active)
        errors.append(trace.error[mask])
        leg_ticks.append(ticks[mask])
        batch_ticks.append(np.bincount(trace.waypoint, minlength=len(wps))[mask.any(1)])
    err, tk, bt = np.concatenate(errors), np.concatenate(leg_ticks), np.concatenate(batch_ticks)
    return {
        "error_mean_m": float(err.mean()),
        "error_p95_m": float(np.quantile(err, 0.95)),
        "error_max_m": float(err.max()),
        "ticks_mean": float(tk.mean()),
        "ticks_p95": float(np.quantile(tk, 0.95)),
        "ticks_max": float(tk.max()),
        "batch_ticks_per_waypoint": float(bt.mean()),
        "within_tolerance": float((err <= controller.tolerance).mean()),
        "waypoints": len(err),
    }


# --- training ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """How the network is fitted."""

    epochs: int = 60  # passes over the data (fewer if the time budget runs out first)
    batch_size: int = 1024  # samples per Adam step
    lr: float = 1e-3  # initial Adam learning rate, decayed to lr_final on a cosine
    lr_final: float = 1e-5  # learning rate at the end of training
    # Wall-time budget of the fit [min]. The cosine schedule follows whichever of steps and time is
    # used up faster, so a run is bit-reproducible only while it stays ahead of the time budget
    # (the shipped run, these defaults, took 5.2 of its 8.5 minutes).
    minutes: float = 8.5
    loss_eps: float = 0.02  # move length [m] below which the loss weighs absolute foot error
    threads: int = 1  # torch threads (the machines are shared)
    seed: int = 0  # torch seed: initial weights and batch order


def relative_foot_loss(pred: torch.Tensor, y: torch.Tensor, jac: torch.Tensor, eps: float) -> torch.Tensor:
    """Mean of ``|J (pred - y)|^2 / (|J y|^2 + eps^2)``: first-order foot error of the predicted
    change relative to the labelled foot move; ``pred``, ``y`` ``(B, 3)`` [m], ``jac`` ``(B, 3, 3)``."""
    err = torch.einsum("bij,bj->bi", jac, pred - y)
    move = torch.einsum("bij,bj->bi", jac, y)
    return ((err**2).sum(-1) / ((move**2).sum(-1) + eps**2)).mean()


def train(
    net: LLCNet, data: LLCData, val: LLCData, cfg: TrainConfig, progress: bool = True
) -> dict[str, list]:
    """Fit ``net`` on ``data`` with Adam; returns the per-epoch curves ``epoch``, ``train_loss``,
    ``val_loss`` and ``minutes``."""
    from tqdm import tqdm

    if cfg.epochs < 1 or cfg.batch_size < 1 or cfg.minutes <= 0 or cfg.threads < 1:
        raise ValueError(f"TrainConfig: need epochs, batch_size, threads >= 1 and minutes > 0, got {cfg}")
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    x, y, jac = (torch.from_numpy(a) for a in data)
    vx, vy, vjac = (torch.from_numpy(a) for a in val)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    steps_per_epoch = math.ceil(len(x) / cfg.batch_size)
    total = cfg.epochs * steps_per_epoch
    budget = cfg.minutes * 60.0
    curves: dict[str, list] = {"epoch": [], "train_loss": [], "val_loss": [], "minutes": []}
    t0, step, done = time.perf_counter(), 0, False
    bar = tqdm(total=total, desc="train-llc", unit="step", disable=not progress, mininterval=1.0)
    for epoch in range(cfg.epochs):
        perm = torch.randperm(len(x))
        running, count = 0.0, 0
        for i in range(steps_per_epoch):
            # Cosine decay over whichever budget (steps or wall time) is used up faster.
            frac = min(1.0, max(step / total, (time.perf_counter() - t0) / budget))
            if frac >= 1.0:
                done = True
                break
            for group in opt.param_groups:
                group["lr"] = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * frac))
            idx = perm[i * cfg.batch_size : (i + 1) * cfg.batch_size]
            loss = relative_foot_loss(net(x[idx]), y[idx], jac[idx], cfg.loss_eps)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            running, count, step = running + loss.item(), count + 1, step + 1
            if step % 50 == 0:
                bar.set_postfix(loss=f"{running / count:.2e}", refresh=False)
            bar.update(1)
        if count:
            with torch.no_grad():
                v = relative_foot_loss(net(vx), vy, vjac, cfg.loss_eps).item()
            curves["epoch"].append(epoch + 1)
            curves["train_loss"].append(running / count)
            curves["val_loss"].append(v)
            curves["minutes"].append((time.perf_counter() - t0) / 60.0)
            bar.write(f"epoch {epoch + 1}: train {running / count:.3e}  val {v:.3e}")
        if done:
            break
    bar.close()
    return curves


def plot_losses(curves: dict[str, list], path: Path) -> None:
    """Training and validation loss per epoch, log scale, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(curves["epoch"], curves["train_loss"], label="train")
    ax.semilogy(curves["epoch"], curves["val_loss"], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("relative foot-error loss")
    ax.set_title("LLC training")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --- command -----------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d, t = DataConfig(), TrainConfig()
    parser.add_argument("--samples", type=int, default=d.samples, help="training samples")
    parser.add_argument("--epochs", type=int, default=t.epochs, help="passes over the data")
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of data, weights and batch order")
    parser.add_argument("--out", type=Path, default=Path("policies/llc.pt"), help="weights file to write")
    parser.add_argument("--minutes", type=float, default=t.minutes, help="wall-time budget of the fit [min]")
    parser.add_argument("--batch-size", type=int, default=t.batch_size, help="samples per Adam step")
    parser.add_argument("--threads", type=int, default=t.threads, help="torch threads")
    parser.add_argument("--eval-motions", type=int, default=2000, help="held-out gait motions to evaluate")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Generate data, train, evaluate on held-out gait motions, write weights, json and loss plot."""
    start = time.perf_counter()
    robot = load_robot()
    data_cfg = DataConfig(samples=args.samples, seed=args.seed)
    train_cfg = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        minutes=args.minutes,
        threads=args.threads,
        seed=args.seed,
    )
    data = generate_data(robot, data_cfg)
    # Held-out validation data: another seed, so no sample is shared with training.
    val = generate_data(robot, DataConfig(samples=min(20_000, args.samples), seed=args.seed + 10_000))
    print(f"data: {len(data.x)} samples in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    net = LLCNet(*input_normalisation(robot))
    fit_start = time.perf_counter()
    curves = train(net, data, val, train_cfg, progress=not args.quiet)
    fit_minutes = (time.perf_counter() - fit_start) / 60.0

    controller = LearnedLLC(net.eval(), robot)
    figures = evaluate(controller, robot, gait_motions(robot, args.eval_motions, seed=args.seed + 20_000))
    meta = {
        "command": command_line(),
        "seed": args.seed,
        "samples": len(data.x),
        "epochs_run": len(curves["epoch"]),
        "epochs_requested": args.epochs,
        "train_minutes": round(fit_minutes, 3),
        "total_minutes": round((time.perf_counter() - start) / 60.0, 3),
        "git_commit": git_commit(),
        "torch_version": str(torch.__version__),
        "data_config": asdict(data_cfg),
        "train_config": asdict(train_cfg),
        "final_train_loss": curves["train_loss"][-1] if curves["train_loss"] else None,
        "final_val_loss": curves["val_loss"][-1] if curves["val_loss"] else None,
        "closed_loop": {
            "tolerance_m": controller.tolerance,
            "max_ticks": controller.max_ticks,
            "motions": args.eval_motions,
            **figures,
        },
        "input": "[l1, l2, l3, dx, dy, dz]: actuator lengths and waypoint minus foot, leg frame [m]",
        "output": f"[dl1, dl2, dl3] in [-{DL_MAX}, {DL_MAX}] [m]",
    }
    out = Path(args.out)
    save_checkpoint(out, KIND, net.state_dict(), meta)
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    plot_losses(curves, out.with_name(out.stem + "_loss.png"))
    print(json.dumps(meta["closed_loop"], indent=1))
    print(
        f"wrote {out}, {out.with_suffix('.json')}, {out.with_name(out.stem + '_loss.png')}", file=sys.stderr
    )
    return 0
