"""The foothold correction as a safety layer: its geometry against the world's exact footprints,
its named settings, the policy files that carry them, and the wrappers round policies and envs."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import ndimage

import hexsandbox
from hexsandbox.controllers.greedy import Greedy
from hexsandbox.controllers.learned import LearnedPolicy, save_policy
from hexsandbox.controllers.networks import LOW_KNEE
from hexsandbox.controllers.policies import load_policy
from hexsandbox.controllers.safety import FootholdCorrection, FootholdCorrectionConfig, SafePolicy
from hexsandbox.core.checkpoint import CheckpointError
from hexsandbox.core.maps import random_map
from hexsandbox.core.obs import (
    ACT_SIZE,
    COARSE_CELLS,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
    OBS_SIZE,
    OBS_SLICES,
)
from hexsandbox.core.robot import load_robot
from hexsandbox.env import NavCore
from hexsandbox.env.wrappers import FootholdCorrectionWrapper
from hexsandbox.evaluation.suite import suite_maps
from hexsandbox.learning.config import TrainConfig
from hexsandbox.learning.ddpg import Learner
from hexsandbox.world import geometry
from hexsandbox.world.gait import stability_margin

SMALL = TrainConfig(name="small").with_fields(num_envs=2, buffer_size=256, batch_size=16, hidden=(32, 32),
                                              learning_starts=16)  # fmt: skip


def _world_footholds(state, footholds: np.ndarray) -> np.ndarray:
    """BCS footholds ``(N, 3, 2)`` of the worlds in ``state`` in the world frame."""
    c, s = state.rotation[:, 0, 0, None], state.rotation[:, 1, 0, None]
    fx, fy = footholds[..., 0], footholds[..., 1]
    return state.position[:, None, :2] + np.stack([c * fx - s * fy, s * fx + c * fy], -1)


def test_foothold_correction_moves_feet_off_every_obstacle_the_world_knows() -> None:
    n, rng = 64, np.random.default_rng(1)
    core = NavCore(n, "exact", "paper")
    core.reset_worlds(range(n), [random_map(s, density=0.25) for s in range(n)],
                      [np.random.default_rng(s) for s in range(n)])  # fmt: skip
    corr = FootholdCorrection(FootholdCorrectionConfig(margin=0.12, tall_margin=0.25, spacing=0.18))
    term = corr.geometry
    before, after, moved, kept = [], [], 0, 0
    for _ in range(20):
        obs = torch.from_numpy(core.observe())
        action = torch.from_numpy(rng.uniform(-1, 1, (n, ACT_SIZE)).astype(np.float32))
        fixed = corr(obs, action)
        assert fixed.abs().max() <= 1.0
        st = core.state
        fh0, fh1 = term.footholds(obs, action), term.footholds(obs, fixed)
        ok = corr.clear(obs, fh1).all(-1).numpy()  # the steps it could make clear
        changed = (fixed != action).reshape(n, 3, 2).any(-1).numpy()  # moved feet only: others exact
        moved += changed.sum()
        kept += (~changed).sum()
        # Unneeded moves are none: a foot that was clear and apart stays where the network put it.
        feet = obs[:, OBS_SLICES["feet"]].reshape(-1, 6, 2)
        stance = feet.gather(1, term.stance[term.phase(obs)][..., None].expand(-1, -1, 2))
        near = torch.cdist(fh0, torch.cat([fh0, stance], 1)) + torch.eye(3, 6) * 1e3
        fine = (corr.clear(obs, fh0) & (near.min(-1).values >= 0.18)).numpy()
        assert fine.sum() > 100 and not (changed & fine).any()
        world = _world_footholds(st, fh1.numpy().astype(np.float64))
        on_map = (np.abs(fh1.numpy()) < 0.9).all(-1)
        # 0.12 m from the nearest marked cell's centre is 0.085 m from the footprint at least
        hit = geometry.footprint_hits(st.obstacles, world, 0.08) >= 0
        before.append((geometry.footprint_hits(st.obstacles, _world_footholds(st, fh0.numpy()), 0.03) >= 0)
                      [on_map & ok[:, None]])  # fmt: skip
        after.append(hit[on_map & ok[:, None]])
        # every corrected step keeps the footholds apart and the body's target inside the triangles
        six = torch.cat([fh1, stance], 1)[ok & changed.any(1)]
        if len(six):
            d = torch.cdist(six, six) + torch.eye(6) * 10
            assert d.min() >= 0.18 - 1e-5
            centre = (six.mean(1) - term.stance_mean).numpy()
            for tri in (six[:, :3], six[:, 3:]):
                assert stability_margin(centre, tri.numpy()).min() >= corr.STABLE - 1e-5
        core.step(np.tile([0.6, 0.0], (n, 3)))
    before, after = np.concatenate(before), np.concatenate(after)
    assert before.sum() >= 30 and not after.any()
    assert moved >= 30 and kept > moved


def _block_under_first_foot() -> tuple[torch.Tensor, torch.Tensor]:
    """An observation of the nominal stance with a low block under group A's first swing foot, and
    the zero action (the nominal footholds)."""
    obs = torch.zeros(1, OBS_SIZE)
    stance = load_robot().reference_feet[:, :2].ravel()
    obs[0, OBS_SLICES["feet"]] = torch.as_tensor(stance, dtype=torch.float32)
    action = torch.zeros(1, ACT_SIZE, requires_grad=True)
    first = FootholdCorrection().geometry.footholds(obs, action)[0, 0].detach()
    i, j = int((first[0] + 1) / 0.05), int((first[1] + 1) / 0.05)
    obs[0, :1600].view(40, 40)[i - 2 : i + 3, j - 2 : j + 3] = 0.06
    return obs, action


def test_foothold_correction_passes_the_gradient_through() -> None:
    obs, action = _block_under_first_foot()
    fixed = FootholdCorrection()(obs, action)
    assert (fixed[0, :2] != 0).any() and torch.equal(fixed[0, 2:], torch.zeros(4))
    (grad,) = torch.autograd.grad((fixed * torch.arange(6.0)).sum(), action)
    torch.testing.assert_close(grad, torch.arange(6.0)[None])  # straight through


def test_correction_settings_are_named_and_checked() -> None:
    c = FootholdCorrectionConfig(margin=0.1, tall_margin=0.2, spacing=0.16)
    assert FootholdCorrectionConfig.from_dict(c.to_dict()) == c
    assert c.to_dict() == {"margin": 0.1, "tall_margin": 0.2, "spacing": 0.16}
    for bad, field in (({"margin": 0.1, "tall_margin": 0.2}, "spacing"),
                       ({**c.to_dict(), "extra": 1.0}, "extra"),
                       ({**c.to_dict(), "margin": "0.1"}, "margin"),
                       ({**c.to_dict(), "spacing": True}, "spacing")):  # fmt: skip
        with pytest.raises(ValueError, match=field):
            FootholdCorrectionConfig.from_dict(bad)
    with pytest.raises(ValueError, match="tall_margin"):
        FootholdCorrectionConfig(tall_margin=0.5)  # beyond the clearance's reach
    with pytest.raises(ValueError, match="margin"):
        FootholdCorrectionConfig(margin=0.0)


def test_the_learner_trains_inside_the_correction_and_the_file_names_its_margins(tmp_path: Path) -> None:
    cfg = SMALL.with_fields(foothold_correction=0.12)
    learner = Learner(cfg, obs_size=OBS_SIZE, act_size=ACT_SIZE)
    assert learner.correction.config == FootholdCorrectionConfig(margin=0.12, tall_margin=0.25, spacing=0.18)
    assert Learner(SMALL, obs_size=OBS_SIZE, act_size=ACT_SIZE).correction is None
    assert not any("correction" in k for k in learner.actor.state_dict())  # the network holds no rule

    obs, _ = _block_under_first_foot()
    noisy = learner.act(obs.repeat(cfg.runner.num_envs, 1).numpy(), explore=True)  # noise, then correction
    geo = learner.correction.geometry
    assert learner.correction.clear(obs, geo.footholds(obs, torch.from_numpy(noisy)[:1]))[0, 0]

    path = save_policy(tmp_path / "p.pt", learner.actor, SMALL.policy.hidden, "demo", "paper", {},
                       learner.correction.config)  # fmt: skip
    meta = torch.load(path, weights_only=True)["meta"]
    assert meta["safety"] == {"foothold_correction": {"margin": 0.12, "tall_margin": 0.25, "spacing": 0.18}}
    raw = LearnedPolicy.load(path)
    assert raw.correction == learner.correction.config
    safe = load_policy(path)
    assert isinstance(safe, SafePolicy) and safe.policy.correction == raw.correction
    assert isinstance(load_policy(path, correction=False), LearnedPolicy)
    probe = obs.repeat(3, 1).numpy()
    with torch.no_grad():
        own = learner.actor.eval()(torch.from_numpy(probe))
        expected = learner.correction(torch.from_numpy(probe), own).numpy()
    np.testing.assert_allclose(raw.act(probe), own.numpy(), rtol=1e-6)
    np.testing.assert_allclose(safe.act(probe), expected, rtol=1e-6)
    assert not np.allclose(raw.act(probe), safe.act(probe))  # the block under the foot moved it

    state = torch.load(path, weights_only=True)
    state["meta"]["safety"] = {"foothold_correction": {"margin": 0.12, "tall_margin": 0.9, "spacing": 0.18}}
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="tall_margin"):
        LearnedPolicy.load(tmp_path / "bad.pt")


def test_files_from_before_the_named_settings_keep_their_margins_in_their_places(tmp_path: Path) -> None:
    learner = Learner(SMALL, obs_size=OBS_SIZE, act_size=ACT_SIZE)
    path = save_policy(tmp_path / "old.pt", learner.actor, SMALL.policy.hidden, "demo", "paper", {})
    state = torch.load(path, weights_only=True)
    state["state_dict"]["correction"] = torch.tensor([0.12, 0.25, 0.18])  # (margin, tall, spacing)
    torch.save(state, tmp_path / "old.pt")
    loaded = LearnedPolicy.load(tmp_path / "old.pt")
    assert loaded.correction == FootholdCorrectionConfig(margin=0.12, tall_margin=0.25, spacing=0.18)
    state["state_dict"]["correction"] = torch.tensor([0.12, 0.9, 0.18])
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="correction"):
        LearnedPolicy.load(tmp_path / "bad.pt")
    previous = LearnedPolicy.load(tmp_path / "old.pt")  # such a file runs inside its margins
    assert isinstance(load_policy(str(tmp_path / "old.pt")), SafePolicy) and previous.correction is not None


def test_any_policy_can_run_inside_the_correction_and_so_can_an_env() -> None:
    obs, _ = _block_under_first_foot()
    greedy = Greedy()
    safe = SafePolicy(greedy, FootholdCorrection())
    raw, fixed = greedy.act(obs.numpy()), safe.act(obs.numpy())
    assert safe.name == greedy.name and not np.allclose(raw, fixed)
    np.testing.assert_array_equal(fixed, FootholdCorrection().correct(obs.numpy(), raw))

    # A low cylinder 0.12 m ahead of the left front foot: its nominal foothold (action 0) is too close.
    x, y = load_robot().reference_feet[0, :2]
    block = {"kind": "cylinder", "x": float(x) + 0.12, "y": float(y), "radius": 0.05, "height": 0.05}
    world = {"format": "hexsandbox.map/1", "name": "block", "start": {"x": 0.0, "y": 0.0, "yaw": 0.0},
             "targets": [{"x": 4.0, "y": 0.0}], "obstacles": [block]}  # fmt: skip
    env = FootholdCorrectionWrapper(gym.make(hexsandbox.ENV_ID, leg_controller="exact"))
    obs, _ = env.reset(seed=0, options={"map": world})
    nominal = np.zeros(6, dtype=np.float32)
    moved = env.action(nominal)
    assert np.abs(moved[:2]).max() > 0.1 and not moved[2:].any()  # only the left front foot moves
    np.testing.assert_array_equal(moved, FootholdCorrection().correct(obs[None], nominal[None])[0])
    _, _, terminated, _, info = env.step(nominal)
    assert not terminated and info["event"] is None
    with pytest.raises(RuntimeError, match="reset"):
        FootholdCorrectionWrapper(gym.make(hexsandbox.ENV_ID, leg_controller="exact")).action(np.zeros(6))


class _Reference(FootholdCorrection):
    """The foothold correction as it was before its numpy fast path (commit c1170d4): torch
    throughout, a distance transform of the whole fine map per observation. Kept to check that the
    fast path gives the same answers."""

    def _coarse_ok_ref(self, obs: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        c = self.config
        ok = torch.ones(points.shape[:2], dtype=torch.bool)
        half, edge = COARSE_CELLS * COARSE_RES / 2, FINE_CELLS * FINE_RES / 2
        if not (points.abs() > edge - max(c.margin, c.tall_margin)).any():
            return ok
        for above, margin in ((0.0, c.margin), (LOW_KNEE, c.tall_margin)):
            for corner in self.corners:
                pts = points + corner * margin
                off = (pts.abs() > edge).any(-1)
                if not off.any():
                    continue
                ij = torch.floor((pts + half) / COARSE_RES).long().clamp(0, COARSE_CELLS - 1)
                flat = (ij * torch.tensor([COARSE_CELLS, 1])).sum(-1)
                coarse = obs[:, FINE_SIZE:HEIGHT_MAP_SIZE].gather(1, flat.reshape(len(obs), -1))
                ok &= ~off | (coarse.reshape(flat.shape) <= above)
        return ok

    def clear_ref(self, obs: torch.Tensor, footholds: torch.Tensor) -> torch.Tensor:
        c, geo = self.config, self.geometry
        low = geo.clearance(obs, footholds) >= c.margin
        clear = low & (geo.clearance(obs, footholds, above=LOW_KNEE) >= c.tall_margin)
        return clear & self._coarse_ok_ref(obs, footholds)

    def _clear_cells_ref(self, obs: torch.Tensor) -> torch.Tensor:
        c = self.config
        fine = obs[:, :FINE_SIZE].reshape(-1, FINE_CELLS, FINE_CELLS).numpy()
        out = np.ones((len(fine), FINE_SIZE), dtype=bool)
        for i, hm in enumerate(fine):
            for above, margin in ((0.0, c.margin), (LOW_KNEE, c.tall_margin)):
                bare = hm <= above
                if not bare.all():
                    out[i] &= (ndimage.distance_transform_edt(bare) * FINE_RES >= margin - 1e-6).ravel()
        return torch.from_numpy(out) & self._coarse_ok_ref(obs, self.cells.expand(len(obs), -1, -1))

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        geo, spacing = self.geometry, self.config.spacing
        with torch.no_grad():
            fh = geo.footholds(obs, action)  # (B, 3, 2)
            phase = geo.phase(obs)
            stance = geo.stance_feet(obs)
            near = torch.cdist(fh, torch.cat([fh, stance], 1)) + torch.eye(3, 6) * 1e3
            need = ~self.clear_ref(obs, fh) | (near.min(-1).values < spacing)
            if not need.any():
                return action
            moved = torch.zeros_like(need)
            some = need.any(1).nonzero()[:, 0]
            clear = torch.zeros(len(obs), FINE_SIZE, dtype=torch.bool)
            clear[some] = self._clear_cells_ref(obs[some])
            for k in range(3):
                rows = need[:, k].nonzero()[:, 0]
                if len(rows) == 0:
                    continue
                idx = self.reach[phase[rows], k]
                cells = self.cells[idx.clamp_min(0)]
                swing = fh[rows][:, [j for j in range(3) if j != k]]
                good = (idx >= 0) & clear[rows].gather(1, idx.clamp_min(0))
                good &= torch.cdist(cells, torch.cat([swing, stance[rows]], 1)).min(-1).values >= spacing
                good &= self._stable(cells, swing, stance[rows])
                dist = (cells - fh[rows, k][:, None]).norm(dim=-1).masked_fill(~good, float("inf"))
                best = dist.argmin(-1)
                found = good.any(-1)
                fh[rows[found], k] = cells[found, best[found]]
                moved[rows[found], k] = True
            corrected = action.detach().clone().reshape(-1, 3, 2)
            corrected[moved] = geo.to_action(obs, fh).reshape(-1, 3, 2)[moved]
        return action + (corrected.reshape(-1, 6) - action).detach()


def _real_observations(worlds: int = 32, steps: int = 6) -> np.ndarray:
    """Real observations ``(worlds * steps, 1759)``: the greedy baseline walking the suite's four
    hand-made maps and dense random ones (it walks into obstacles: many footholds need moving)."""
    core, greedy, out = NavCore(worlds, "exact", "paper"), Greedy(), []
    maps = suite_maps(4) + [random_map(s, density=0.4) for s in range(worlds - 4)]
    core.reset_worlds(range(worlds), maps, [np.random.default_rng(s) for s in range(worlds)])
    for _ in range(steps):
        obs = core.observe()
        out.append(obs)
        core.step(greedy.act(obs))
    return np.concatenate(out).astype(np.float32)


OTHER_MARGINS = FootholdCorrectionConfig(margin=0.05, tall_margin=0.3, spacing=0.25)


@pytest.mark.parametrize("config", [None, OTHER_MARGINS])
def test_the_fast_correction_answers_as_the_reference_does(config: FootholdCorrectionConfig | None) -> None:
    obs = _real_observations()
    rng = np.random.default_rng(3)
    net = load_policy("shipped", correction=False).act(obs).astype(np.float32)
    fast, ref, moved = FootholdCorrection(config), _Reference(config), 0
    for action in (net, rng.uniform(-1, 1, net.shape).astype(np.float32)):
        expected = ref(torch.from_numpy(obs), torch.from_numpy(action)).numpy()
        moved += int((expected != action).any(-1).sum())
        np.testing.assert_allclose(fast.correct(obs, action), expected, rtol=0, atol=1e-6)  # batched
        for i in range(0, len(obs), 3):  # one robot at a time (N = 1)
            np.testing.assert_allclose(fast.correct(obs[i : i + 1], action[i : i + 1]), expected[i : i + 1],
                                       rtol=0, atol=1e-6)  # fmt: skip
        # The torch path and the rule for the feet themselves (FootholdGeometry's clearance).
        obs_t, act_t = torch.from_numpy(obs), torch.from_numpy(action)
        np.testing.assert_allclose(fast(obs_t, act_t).numpy(), expected, rtol=0, atol=1e-6)
        fh = fast.geometry.footholds(obs_t, act_t)
        assert torch.equal(fast.clear(obs_t, fh), ref.clear_ref(obs_t, fh))
        cells = fast.cells.expand(len(obs), -1, -1)
        assert torch.equal(fast._coarse_ok(obs_t, cells), ref._coarse_ok_ref(obs_t, cells))
    assert moved > 40  # the test moves feet
