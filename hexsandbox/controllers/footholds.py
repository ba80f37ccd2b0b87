"""What an observation says about swing footholds: where an action puts them, which feet stand
during the step, and how far each foothold is from the obstacles its fine height map shows.

Shared by the foothold correction (``hexsandbox.controllers.safety``) and the learner's foothold
term (``hexsandbox.learning.ddpg.FootholdTerm``). Torch tensors, batched over observations ``(B, 1759)``.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt

from hexsandbox.core.maps import LOW_HEIGHTS
from hexsandbox.core.obs import (
    ACTION_SCALE,
    COARSE_CELLS,
    COARSE_RES,
    FINE_CELLS,
    FINE_RES,
    FINE_SIZE,
    HEIGHT_MAP_SIZE,
    OBS_SLICES,
)
from hexsandbox.core.robot import Robot, body_to_leg, feasible_leg, ik_leg, leg_points, load_robot, swing_legs
from hexsandbox.world.gait import fit_planar, rotate2, stability_margin, swing_path
from hexsandbox.world.heightmap import cell_centers
from hexsandbox.world.step import WorldConfig, legs_cross

PHASE = OBS_SLICES["phase"].start  # the observation's phase entry
LOW_KNEE = LOW_HEIGHTS[1]  # [m] the tallest low obstacle (stepped over); taller ones are walked round


class FootholdGeometry:
    """The footholds of actions and their clearance from the observation alone. The world's clash
    test puts a foothold on an obstacle when the foot's disc meets its footprint, and the fine
    height map marks every cell a footprint overlaps, so the clearance of a foothold is its distance
    to the nearest marked cell's centre (or, in a marked cell, minus the distance to the nearest
    bare one's, down to ``-REACH`` cells). A disc of the foot's 0.03 m radius meets a marked cell
    only within 0.03 + 0.025 sqrt(2) = 0.065 m of its centre. The clearance is differentiable in the
    foothold, with a gradient of unit length pointing off the obstacle. Only the cells within
    ``REACH`` of the foothold's cell are looked at (cells off the fine map count as bare)."""

    REACH = 6  # cells each way round the foothold's cell: 0.3 m

    def __init__(self, robot: Robot | None = None) -> None:
        robot = robot or load_robot()
        groups = [swing_legs(np.array([p]))[0] for p in (0, 1)]
        self.nominal = torch.as_tensor(
            np.stack([robot.reference_feet[g, :2] for g in groups]), dtype=torch.float32
        )  # (phase, 3, 2) fmt: skip
        self.swing = torch.as_tensor(np.stack(groups))  # (phase, 3) the legs that swing
        self.stance = torch.as_tensor(np.stack([groups[1], groups[0]]))  # (phase, 3) the legs that stay
        self.stance_mean = torch.as_tensor(robot.reference_feet[:, :2].mean(0), dtype=torch.float32)
        fine, coarse = (torch.as_tensor(c.reshape(-1, 2), dtype=torch.float32) for c in cell_centers())
        self.grids = ((slice(0, FINE_SIZE), fine, FINE_RES / 2),
                      (slice(FINE_SIZE, HEIGHT_MAP_SIZE), coarse, COARSE_RES / 2))  # fmt: skip
        self.scale = torch.as_tensor(ACTION_SCALE, dtype=torch.float32)
        k = torch.arange(-self.REACH, self.REACH + 1)
        self.window = torch.stack(torch.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)  # (W, 2)

    @staticmethod
    def phase(obs: torch.Tensor) -> torch.Tensor:
        """``(B,)`` long: the tripod group that swings next (0: A, 1: B; the observation's phase
        rounded, as the world writes 0 or 1)."""
        return (obs[:, PHASE] > 0.5).long()

    @staticmethod
    def phase_numpy(obs: np.ndarray) -> np.ndarray:
        """:meth:`phase` of numpy observations ``(B, 1759)``: ``(B,)`` int64."""
        return (obs[:, PHASE] > 0.5).astype(np.int64)

    def stance_feet(self, obs: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, 3, 2)`` [m]: the feet that stand during the next step, where they are (BCS).
        ``phase``: :meth:`phase` of ``obs``, if at hand (so for the other methods)."""
        phase = self.phase(obs) if phase is None else phase
        feet = obs[:, OBS_SLICES["feet"]].reshape(-1, 6, 2)
        return feet.gather(1, self.stance[phase][..., None].expand(-1, -1, 2))

    def footholds(
        self, obs: torch.Tensor, action: torch.Tensor, phase: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The swing footholds ``(B, 3, 2)`` in BCS [m] (as ``hexsandbox.core.obs.action_to_footholds``)."""
        phase = self.phase(obs) if phase is None else phase
        return self.nominal.index_select(0, phase) + action.clamp(-1.0, 1.0).reshape(-1, 3, 2) * self.scale

    def to_action(
        self, obs: torch.Tensor, footholds: torch.Tensor, phase: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Inverse of :meth:`footholds`: actions ``(B, 6)``, clipped to [-1, 1]."""
        phase = self.phase(obs) if phase is None else phase
        return (
            ((footholds - self.nominal.index_select(0, phase)) / self.scale).clamp(-1.0, 1.0).reshape(-1, 6)
        )

    def clearance(self, obs: torch.Tensor, footholds: torch.Tensor, above: float = 0.0) -> torch.Tensor:
        """``(B, K)`` [m]: each of the footholds ``(B, K, 2)``' signed distance to the obstacles
        taller than ``above`` [m] of the fine map, ``inf`` where none is within reach."""
        half = FINE_CELLS * FINE_RES / 2
        cell = torch.floor((footholds.detach() + half) / FINE_RES).long()  # (B, K, 2) the foothold's [i, j]
        ij = cell[:, :, None, :] + self.window  # (B, K, W, 2)
        on_map = ((ij >= 0) & (ij < FINE_CELLS)).all(-1)
        flat = (ij[..., 0] * FINE_CELLS + ij[..., 1]).clamp(0, FINE_SIZE - 1)
        heights = obs[:, :FINE_SIZE].gather(1, flat.reshape(len(obs), -1)).reshape(flat.shape)
        marked = on_map & (heights > above)
        centres = -half + FINE_RES * (ij + 0.5)
        d = ((footholds[:, :, None, :] - centres) ** 2).sum(-1).add(1e-12).sqrt()  # (B, K, W)
        to_marked = d.masked_fill(~marked, float("inf")).min(-1).values
        to_bare = d.masked_fill(marked, float("inf")).min(-1).values.clamp_max(self.REACH * FINE_RES)
        return torch.where(to_marked > to_bare, to_marked, -to_bare)


# --- candidate footholds -----------------------------------------------------------------------

CELL_REACH = (8, 5)  # candidate cells each way of a nominal foothold along x, y: +-0.40, +-0.25 m
CELL_PAD = 6  # cells round the fine map (from the coarse one), so that every candidate and its margins fit
# Where a leg's hip-to-foot line is checked against tall obstacles: fractions of the way from the
# hip (0.96 m up) to the foot, the line's part below 0.55 m (tall obstacles are 0.5 m or more).
LEG_SAMPLES = np.linspace(0.45, 0.9, 6)


def cells_round(points: np.ndarray, spot: np.ndarray) -> np.ndarray:
    """``(..., K)`` bool: which candidates ``points (..., K, 2)`` lie less than a cell from ``spot
    (..., 2)`` each way (one where the spot is a cell's centre, up to four where it lies between
    them): the cells whose mask margins together keep a foot at the spot as far from the obstacles
    as at a candidate's centre."""
    return (np.abs(points - spot[..., None, :]) < FINE_RES * (1 - 1e-4)).all(-1)


class FootholdCells:
    """Candidate footholds and which of them an observation allows.

    The candidates of a swing leg are the centres of a block of 17 x 11 fine-map cells (0.05 m)
    round its nominal foothold, the whole action range; the block is fixed by the leg and the phase
    (K = 187 candidates per leg, x-major). The fine map is padded with :data:`CELL_PAD` cells each
    side, bare for the networks (:meth:`padded`) and from the coarse map for the mask
    (:meth:`guarded`), since the middle legs reach past its edge. A candidate is refused (``False``
    in :meth:`feasible`) when a cell holding any obstacle lies within ``margin_cells`` cells of the
    candidate's cell (a square block: 1 cell keeps every foothold at least 0.05 m + a cell from a
    marked cell's edge), a cell of a tall obstacle (taller than ``LOW_KNEE``) within ``tall_cells``,
    or a standing foot closer than ``spacing`` [m]; and, with ``leg_check``, when the leg's line
    from its hip to the candidate passes over a tall obstacle's cell or its neighbours
    (:data:`LEG_SAMPLES` points of the line's lower part, below the tall obstacles' least height,
    where the actuators of a leg standing there would meet them). A candidate past the action's
    range (``in_range`` False), where the clipped action lands the foot off its centre, is refused
    also where a cell round that landing spot is. The blocks' counts of marked cells
    are products with band matrices (:meth:`_near`), read at the candidates' cells; in numpy, since
    at one robot a check is a few small operations and numpy's cost less than torch's."""

    def __init__(
        self, margin_cells: int, tall_cells: int, spacing: float, leg_check: bool = False,
        robot: Robot | None = None,
    ) -> None:  # fmt: skip
        if not 0 <= margin_cells <= tall_cells <= CELL_PAD:
            raise ValueError(
                f"FootholdCells: need 0 <= margin_cells <= tall_cells <= {CELL_PAD}, "
                f"got {margin_cells}, {tall_cells}"
            )
        self.margin_cells, self.tall_cells, self.spacing = margin_cells, tall_cells, spacing
        self.leg_check = leg_check
        robot = robot or load_robot()
        self.geometry = FootholdGeometry(robot)
        self.size = FINE_CELLS + 2 * CELL_PAD  # cells per side of the padded map
        first = -(self.size / 2 - 0.5) * FINE_RES  # centre of padded cell 0 [m]
        nominal = self.geometry.nominal.double().numpy()  # (phase, 3, 2)
        reach = np.array(CELL_REACH)
        start = np.rint((nominal - reach * FINE_RES - first) / FINE_RES).astype(int)  # (phase, 3, 2)
        di, dj = np.meshgrid(np.arange(2 * reach[0] + 1), np.arange(2 * reach[1] + 1), indexing="ij")
        ii = start[..., 0, None] + di.ravel()  # (phase, 3, K)
        jj = start[..., 1, None] + dj.ravel()
        self.index = torch.as_tensor(ii * self.size + jj, dtype=torch.long)  # into the padded map
        points = first + FINE_RES * np.stack([ii, jj], -1)  # (phase, 3, K, 2) [m]
        self.points = torch.as_tensor(points, dtype=torch.float32)
        self.points_np = self.points.numpy()  # the same in numpy, for acting
        # Where the action puts a foot sent to each candidate: the block is whole cells and the
        # action's range is not centred on them, so a middle leg's block runs 0.025 m past its
        # range's end (a front or rear leg's 0.005 m), and the clipped action lands a foot sent
        # to a cell there up to 0.025 m off it, nearer to what lies beside it than the mask
        # judged (traced on fresh maps, stepping-34060: a middle leg sent to x = 0.425 m landed
        # at 0.4 m, 0.051 m from a 0.076 m wall, and its shank, which leans from the foot toward
        # the body, touched it). Such a cell is allowed only with every cell round its landing
        # spot (those whose centres lie less than a cell from it each way, itself among them):
        # ``_round`` (phase, 3 K 4), each candidate's up to four such cells (itself repeated),
        # as indices into its phase's 3 K candidates.
        scale = self.geometry.scale.double().numpy()
        # For acting in numpy: the swing legs (phase, 3), and the action's range (phase, 3, 2) [m],
        # float32 as the network's footholds.
        self.swing = self.geometry.swing.numpy()
        self._nominal, self._scale = self.geometry.nominal.numpy(), self.geometry.scale.numpy()
        self.reach_lo, self.reach_hi = self._nominal - self._scale, self._nominal + self._scale
        self.in_range = (np.abs(points - nominal[:, :, None]) <= scale + 1e-6).all(-1)  # (phase, 3, K)
        landing = np.clip(points, nominal[:, :, None] - scale, nominal[:, :, None] + scale)
        near = cells_round(points[:, :, None], landing)  # (phase, 3, K: landing, K: cell)
        k = points.shape[2]
        own = np.broadcast_to(np.arange(k), near.shape[:3])[..., None]  # (phase, 3, K, 1)
        order = np.argsort(~near, -1, kind="stable")[..., :4]  # the cells round it first
        around = np.where(np.take_along_axis(near, order, -1), order, own)  # (phase, 3, K, 4)
        self._round = (around + k * np.arange(3)[:, None, None]).reshape(2, -1)
        p = np.arange(-2, 3)  # each candidate's 5 x 5 patch of cells, for the networks' local score
        patch = (ii[..., None] + np.repeat(p, 5)) * self.size + (jj[..., None] + np.tile(p, 5))
        self.patches = torch.as_tensor(patch, dtype=torch.long)  # (phase, 3, K, 25)
        self.neighbours = self._neighbours(2 * reach + 1)
        self.neighbours_np = self.neighbours.numpy()
        # Where each padded cell's height comes from: its fine cell, or past the fine map the coarse
        # cell under its centre (the coarse grid, 4.8 m, covers the padded one, 2.6 m).
        centre = first + FINE_RES * np.arange(self.size)
        fine_ij = np.arange(self.size) - CELL_PAD
        coarse_ij = np.floor((centre + COARSE_CELLS * COARSE_RES / 2) / COARSE_RES).astype(int)
        inside = (fine_ij >= 0) & (fine_ij < FINE_CELLS)
        fi, fj = np.meshgrid(fine_ij, fine_ij, indexing="ij")
        ci, cj = np.meshgrid(coarse_ij, coarse_ij, indexing="ij")
        source = np.where(np.outer(inside, inside), fi * FINE_CELLS + fj, FINE_SIZE + ci * COARSE_CELLS + cj)
        self.source = source.ravel()  # (52 * 52,) into the observation
        hips = robot.hips[self.geometry.swing.numpy(), :2][:, :, None, :]  # (phase, 3, 1, 2)
        along = hips[..., None, :] + LEG_SAMPLES[:, None] * (points - hips)[..., None, :]  # (p, 3, K, S, 2)
        cell = np.clip(np.rint((along - first) / FINE_RES).astype(int), 0, self.size - 1)
        self.leg_line = (cell[..., 0] * self.size + cell[..., 1]).reshape(2, -1)  # (phase, 3K S)
        # The candidates' coordinates apart (phase, x y, 3K), for the numpy computations: a
        # candidate's distance then takes two operations over all of them. For the mask
        # (:meth:`feasible`): the candidates' cells in both maps of :meth:`_near` (phase, 2 3K) and the
        # legs that stand (phase, 3).
        self.points_xy = np.ascontiguousarray(
            points.astype(np.float32).transpose(0, 3, 1, 2).reshape(2, 2, -1)
        )
        index = (ii * self.size + jj).reshape(2, -1)
        self._near_index = np.concatenate([index, index + self.size**2], -1)
        self._stance = self.geometry.stance.numpy()
        k = np.abs(np.subtract.outer(np.arange(self.size), np.arange(self.size)))
        # The band matrices of :meth:`_near` for the two maps (2, S, S) and for the leg lines.
        self._bands = (k <= np.array([margin_cells, tall_cells])[:, None, None]).astype(np.float32)
        self._band_leg = (k <= 1).astype(np.float32)
        self._above = np.array([0.0, LOW_KNEE], dtype=np.float32)[:, None, None]  # what each map marks

    @staticmethod
    def _neighbours(shape: np.ndarray) -> torch.Tensor:
        """``(K, 9)`` long: each candidate's 3 x 3 neighbourhood in its block (itself where the
        block ends)."""
        nx, ny = (int(v) for v in shape)
        i, j = np.divmod(np.arange(nx * ny), ny)
        out = []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                ok = (a >= 0) & (a < nx) & (b >= 0) & (b < ny)
                out.append(np.where(ok, a * ny + b, i * ny + j))
        return torch.as_tensor(np.stack(out, -1), dtype=torch.long)

    def padded(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, 52 * 52)``: the fine height maps of ``obs`` with a bare border of :data:`CELL_PAD`
        cells each side, flattened: what the networks read (``CellActor``)."""
        fine = obs[:, :FINE_SIZE].reshape(-1, FINE_CELLS, FINE_CELLS)
        return torch.nn.functional.pad(fine, (CELL_PAD,) * 4).reshape(len(obs), -1)

    def guarded(self, obs: np.ndarray) -> np.ndarray:
        """``(B, 52 * 52)``: the fine height maps of observations ``obs (B, 1759)`` with a border
        from the coarse map, flattened: what the mask reads. A border cell holds the coarse cell
        under its centre (the tallest obstacle anywhere in that 0.4 m square), so that what lies
        past the fine map's edge, where the middle legs reach, is never taken for bare ground."""
        return obs[:, self.source]

    @staticmethod
    def _near(marked: np.ndarray, band: np.ndarray) -> np.ndarray:
        """``(..., S, S)`` float32: how many of the marked cells of padded maps ``marked (..., S, S)``
        (1: marked, 0: not) lie in the square block of ``r`` cells each way round each cell, cut at
        the map's edges (as a max-pool dilation's), given the band matrices ``band (..., S, S)``,
        ``band[i, k] = 1 if |i - k| <= r else 0``: ``band marked band``, exact in float32 (whole
        numbers far below 2^24)."""
        return band @ marked @ band

    def feasible(self, obs: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, 3, K)`` bool: the candidates each swing leg may land on. A leg with none left keeps
        those off every obstacle's own cells that the tall obstacles allow, then those the tall
        obstacles allow, and with none of those, all of them."""
        return self.mask(obs, phase)[0]

    def mask(self, obs: torch.Tensor, phase: torch.Tensor | None = None) -> tuple[torch.Tensor, np.ndarray]:
        """:meth:`feasible`'s ``(B, 3, K)`` candidates, and ``(B, 3)`` bool whether each leg has one
        among them clear of every obstacle by the margins (False: they are the fallback's)."""
        phase = self.geometry.phase(obs) if phase is None else phase
        ok, clear = self.mask_numpy(obs.detach().numpy(), phase.numpy())
        return torch.from_numpy(ok), clear

    def mask_numpy(self, o: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mask` on numpy arrays: observations ``o (B, 1759)`` float32 and their phases
        ``(B,)``; both results numpy bool."""
        b = len(o)
        # The guarded maps' cells holding any obstacle (0) and a tall one (1), (B, 2, S, S).
        hm = self.guarded(o).reshape(b, 1, self.size, self.size)
        marked = (hm > self._above).astype(np.float32)
        # Within margin_cells of any obstacle (0), within tall_cells of a tall one (1).
        near = self._near(marked, self._bands)
        rows = np.arange(b)[:, None]
        hit = (near.reshape(b, -1)[rows, self._near_index[phase]] > 0.0).reshape(b, 2, 3, -1)
        if self.leg_check:
            tall = self._near(marked[:, 1], self._band_leg).reshape(b, -1)  # tall cells and neighbours
            crossed = tall[rows, self.leg_line[phase]].reshape(b, 3, -1, len(LEG_SAMPLES)) > 0.0
            hit[:, 1] |= crossed.any(-1)
        # Each candidate's distance to the nearest standing foot (squared), from (B, x y, stance, 3K).
        stance = o[:, OBS_SLICES["feet"]].reshape(b, 6, 2)[rows, self._stance[phase]]  # (B, 3, 2)
        d = np.square(self.points_xy[phase][:, :, None] - stance.transpose(0, 2, 1)[..., None])
        crowded = (d.sum(1).min(1) < np.float32(self.spacing**2)).reshape(b, 3, -1)
        tall_ok = ~(hit[:, 1] | crowded)
        clear_ok = tall_ok & ~hit[:, 0]
        # (a cell past the action's range with the cells round where the foot lands, see _round)
        ok = clear_ok.reshape(b, -1)[rows, self._round[phase]].reshape(*clear_ok.shape, 4).all(-1)
        if ok.any(-1).all():  # every leg has a candidate clear of the obstacles: no fallback
            return ok, np.ones((b, 3), dtype=bool)
        # A leg with none left: first the clear candidates whatever lies round their landing spots,
        # then those off every obstacle's own cells (a foothold on one, low or tall, ends the
        # episode), then those the tall obstacles allow, then all.
        k = hit.shape[-1]
        on = (marked.reshape(b, -1)[rows, self._near_index[phase][:, : 3 * k]] > 0.0).reshape(b, 3, k)
        off = tall_ok & ~on
        for fallback in (clear_ok, off, tall_ok):
            ok = np.where(ok.any(-1, keepdims=True), ok, fallback)
        ok |= ~ok.any(-1, keepdims=True)
        return ok, (ok & ~(hit[:, 0] | hit[:, 1])).any(-1)

    def to_action_numpy(self, footholds: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """:meth:`FootholdGeometry.to_action` on numpy arrays: actions ``(B, 6)`` of swing footholds
        ``(B, 3, 2)`` float32 [m] (clipped to the action range) and their observations' phases
        ``(B,)``."""
        return ((footholds - self._nominal[phase]) / self._scale).clip(-1.0, 1.0).reshape(-1, 6)


# --- the stance after a step --------------------------------------------------------------------

STABILITY_MARGIN = 0.05  # [m] the body target's least depth in a support triangle: the world's 0.04 + 1 cm
MIN_FOOT_DISTANCE = 0.17  # [m] the world's 0.15 m and 2 cm to spare
BODY_CLEARANCE = 0.95  # [m] from the body target to the nearest tall obstacle's cell, where it can be
CLEARANCE_WEIGHT = 1e3  # score per metre that the body target lies closer than BODY_CLEARANCE
# Closer than HARD_CLEARANCE to a tall cell a body target pays HARD_CLEARANCE_WEIGHT per metre: more
# than the approach's, less than a contact, so that near the target the robot walks round a tree
# instead of straight at the target past it. Without it, the approach (APPROACH_WEIGHT, which
# outweighs CLEARANCE_WEIGHT) walked the robot in beside a tree until every step on touched it and
# only stepping in place was clear; it then stepped in place for the rest of the episode, or until
# the learned LLC's drift of a few millimetres per step made that touch too (traced on fresh forest
# maps: forest-30012, 0.9 m from the target with a tree 0.7 m beside the body, 43 steps in place,
# then a clash; forest-30052, 121 steps in place). Every family map has a way to its targets at
# least 1 m from the tall obstacles (``hexsandbox.core.families.PASSAGE_HALF_WIDTH``), which a body
# target 0.8 m from the cells' centres leaves room for. Chosen on fresh forest maps and the 432
# validation maps, against 0.7 (README).
HARD_CLEARANCE = 0.8  # [m]
HARD_CLEARANCE_WEIGHT = 1e9  # score per metre that the body target lies closer than HARD_CLEARANCE
# [m] the depth in both support triangles preferred where a stance can have it: in physics
# (``hexsandbox.physics``) the stance legs' servos push against each other as the swing tripod lifts
# off, which moves the centre of pressure by some centimetres and unloads a foot of a stance only
# 5 cm deep (traced; README, physics check). Chosen on validation maps in both worlds (0.10 raised
# the kinematic clashes).
DEEP_MARGIN = 0.08
DEPTH_WEIGHT = 1e3  # score per metre that the body target lies shallower than DEEP_MARGIN
APPROACH = 1.2  # [m] within this of the target the stance nearest to it comes first
APPROACH_WEIGHT = 1e6  # score per metre from it there: more than any candidate's, less than a contact
# Within APPROACH a stance shallower than NEAR_DEEP_MARGIN in either triangle pays NEAR_DEPTH_WEIGHT
# per metre: more than the approach (a centimetre of depth outweighs a metre nearer the target), less
# than HARD_CLEARANCE's and a contact. The approach outweighs DEPTH_WEIGHT a thousand times, and near
# the target the robot took the stance nearest it however shallow: in physics every fall on 108
# validation maps (60 steps; forest-5024, wall_gaps-5032, open-5033) came in a stance placed near
# the target 5.1-5.4 cm deep (traced). With the floor at DEEP_MARGIN the robot froze 1.05 m from a
# target on a fresh forest map, each step 1-3 mm (forest-35046). Chosen on validation maps in both
# worlds and fresh maps (README).
NEAR_DEEP_MARGIN = 0.065  # [m]
NEAR_DEPTH_WEIGHT = 1e8
# Farther from the target the stance nearer to it gains PULL_WEIGHT per metre within PULL_RADIUS,
# FAR_PULL_WEIGHT beyond, where the straight line to it crosses no tall cell of the coarse map: the
# network's own steps circle a target beside it at 1.5-2.5 m, striding on with turns that alternate
# between the tripods (traced on validation maps), and the teacher labels those states no better.
# Below a stance's clearance and depth terms (1e3 per metre), above the scores' differences between
# a leg's best candidates (about 1). Chosen on the 432 validation maps (README).
PULL_RADIUS = 2.0  # [m]
PULL_WEIGHT = 300.0  # score per metre of the body target's distance to the target, within PULL_RADIUS
FAR_PULL_WEIGHT = 10.0  # the same beyond it
SIGHT_SPARE = 0.4  # [m] the line is looked at up to this short of the target (which may stand by a wall)
_SIGHT_STEPS = np.arange(0.0, COARSE_CELLS * COARSE_RES / 2 - 0.05, COARSE_RES / 4)  # along the line [m]
# [m] how far to either side of the straight line to the target the robot's way must be clear
# (``way_clear``) for a step of the greedy rule to be offered beyond PULL_RADIUS
# (``CellActor.stable_footholds``): the feet's half-width. The line alone grazes a wall's end
# beside a dead end, where that step leads the robot back in (traced on fresh maps: 5 of 16
# dead ends without a target, none with the band).
SIGHT_WIDTH = 0.8
# The coarse map's cell centres (cells, 2) [m] (BCS; row-major as in the observation), and the same
# turned a quarter back: ``d @ _COARSE_NORMALS.T`` is each centre's offset across a direction ``d``.
_COARSE_CENTRES = np.stack(np.meshgrid(*(np.arange(COARSE_CELLS),) * 2, indexing="ij"), -1).reshape(-1, 2)
_COARSE_CENTRES = (_COARSE_CENTRES + 0.5) * COARSE_RES - COARSE_CELLS * COARSE_RES / 2
_COARSE_NORMALS = np.stack([_COARSE_CENTRES[:, 1], -_COARSE_CENTRES[:, 0]], -1)


def target_pull(obs: np.ndarray) -> np.ndarray:
    """``(B,)``: per metre of the body target's distance to the target, what a stance pays in
    :func:`stance_choice` (besides :data:`APPROACH`'s rule): :data:`PULL_WEIGHT` within
    :data:`PULL_RADIUS`, :data:`FAR_PULL_WEIGHT` beyond, and nothing where the straight line to
    the target crosses a tall cell of the coarse map (a wall or tree between: walking straight at
    it would hold the robot there, as in a dead end). ``obs (B, 1759)``."""
    goal = obs[:, OBS_SLICES["goal"]].astype(np.float64)
    dist = np.sqrt(np.einsum("bi,bi->b", goal, goal))
    # The line's points (B, S, 2), all inside the coarse map (S ends short of its half-width).
    xy = goal[:, None, :] * (_SIGHT_STEPS / np.maximum(dist, 1e-9)[:, None])[..., None]
    ij = ((xy + COARSE_CELLS * COARSE_RES / 2) * (1.0 / COARSE_RES)).astype(np.intp)
    cell = FINE_SIZE + ij[..., 0] * COARSE_CELLS + ij[..., 1]  # (B, S) into the observation
    tall = obs[np.arange(len(obs))[:, None], cell] > LOW_KNEE
    blocked = (tall & (_SIGHT_STEPS <= (dist - SIGHT_SPARE)[:, None])).any(-1)
    pull = np.where(dist <= PULL_RADIUS, PULL_WEIGHT, FAR_PULL_WEIGHT)
    return np.where(blocked, 0.0, pull)


def way_clear(obs: np.ndarray) -> np.ndarray:
    """``(B,)`` bool: whether no tall cell of the coarse map lies on the robot's way to the
    target: with its centre ahead, no farther than :data:`SIGHT_SPARE` short of the target, and
    within :data:`SIGHT_WIDTH` and half a cell of the straight line there (``obs (B, 1759)``)."""
    goal = obs[:, OBS_SLICES["goal"]].astype(np.float64)
    dist = np.sqrt(np.einsum("bi,bi->b", goal, goal))
    ahead = goal / np.maximum(dist, 1e-9)[:, None]  # (B, 2)
    along, across = ahead @ _COARSE_CENTRES.T, ahead @ _COARSE_NORMALS.T  # (B, cells) [m]
    on_way = (along >= 0.0) & (along <= (dist - SIGHT_SPARE)[:, None])
    on_way &= np.abs(across) < SIGHT_WIDTH + COARSE_RES / 2
    return ~(on_way & (obs[:, FINE_SIZE : FINE_SIZE + COARSE_CELLS**2] > LOW_KNEE)).any(-1)


def stance_choice(
    feet: np.ndarray, swing: np.ndarray, candidates: np.ndarray, scores: np.ndarray, tall: np.ndarray,
    robot: Robot, tall_height: np.ndarray | None = None, world: WorldConfig | None = None,
    goal: np.ndarray | None = None, pull: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The three swing legs' footholds chosen together so that the robot stands, by the world's own rules
    (``hexsandbox.world.gait``, ``hexsandbox.world.step``) with some room to spare.

    ``feet (B, 6, 2)``: the feet now (BCS); ``swing (B, 3)``: the swing legs; ``candidates (B, 3, P,
    2)``: each swing leg's candidate footholds, ``scores (B, 3, P)`` their scores (``-inf``:
    refused); ``tall (B, 40, 40)`` bool: the fine map's tall cells. Of the ``P ** 3`` combinations,
    those pass whose body target (the centroid of the six feet after the step, where the gait's 2-D
    fit of the nominal stance puts the body) lies at least :data:`STABILITY_MARGIN` inside both
    support triangles (the feet standing during the step, and the new footholds, which stand during
    the next), whose feet keep :data:`MIN_FOOT_DISTANCE` apart and whose neighbouring legs'
    hip-to-foot lines do not cross in the end pose. The one taken has the highest total score less
    :data:`CLEARANCE_WEIGHT` per metre its body target comes closer than :data:`BODY_CLEARANCE` to a
    tall cell (:data:`HARD_CLEARANCE_WEIGHT` per metre closer than :data:`HARD_CLEARANCE`) and
    :data:`DEPTH_WEIGHT` per metre it lies shallower than :data:`DEEP_MARGIN` in either triangle.
    With ``tall_height`` (``(B, S, S)``, as for :func:`robot_contacts`), the best that pass go
    through the robot check (the robot's parts against the tall obstacles, the actuators' lower
    ends against the low ones, and the legs' workspace, in ``world``'s geometry:
    :func:`_check_robot`), and the best of those with the fewest contacts is taken.
    With ``goal (B, 2)`` (the target, BCS) within :data:`APPROACH`, the stance whose body target
    comes nearest to it comes first (after the contacts) among those at least
    :data:`NEAR_DEEP_MARGIN` deep in both triangles: near the target the robot walks onto it
    instead of circling it, on stances deep enough to stand in physics. Farther from it, ``pull
    (B,)`` (:func:`target_pull`) is what a stance pays per metre of its body target's distance to
    the target.
    Returns the footholds ``(B, 3, 2)`` and whether any combination passed ``(B,)`` (where none did,
    the footholds are the combination of each leg's first candidate)."""
    world = world or WorldConfig()
    b, _, p, _ = candidates.shape
    rows = np.arange(b)
    combo = _combinations(p)  # (C, 3)
    c = len(combo)
    legs = np.arange(3)
    new = candidates[:, legs, combo]  # (B, C, 3, 2)
    total = scores[:, legs, combo].sum(-1)  # (B, C)
    standing = np.ones((b, 6), dtype=bool)
    standing[rows[:, None], swing] = False
    stance = feet[standing].reshape(b, 3, 2)
    centre = (stance.sum(1)[:, None] + new.sum(2)) / 6.0  # (B, C, 2)
    # The cheap tests on every combination of offered candidates (the support triangles' margin,
    # -inf for the others), the others on those that pass them (flat indices w, k).
    fw, fk = np.nonzero(np.isfinite(total))
    margin = np.full((b, c), -np.inf)
    margin[fw, fk] = stability_margin(centre[fw, fk], np.stack([stance[fw], new[fw, fk]])).min(0)
    w, k = np.nonzero(margin >= STABILITY_MARGIN)
    moved = new[w, k]  # (P, 3, 2)
    pairs = np.concatenate([
        (moved[:, :, None] - stance[w][:, None]).reshape(-1, 9, 2),  # a new foothold and a standing foot
        moved[:, [0, 0, 1]] - moved[:, [1, 2, 2]],  # two new footholds
    ], 1)  # fmt: skip
    ok = np.einsum("pqi,pqi->pq", pairs, pairs).min(-1) >= MIN_FOOT_DISTANCE**2
    after = feet[w].copy()  # (P, 6, 2)
    after[np.arange(len(w))[:, None], swing[w]] = moved
    t1, yaw1 = fit_planar(robot.reference_feet[:, :2], after)
    ok &= ~legs_cross(robot, after, t1, yaw1)
    w, k = w[ok], k[ok]
    fits = np.zeros((b, c, 2)), np.zeros((b, c))  # the body's end pose of each that passed
    fits[0][w, k], fits[1][w, k] = t1[ok], yaw1[ok]
    passed = np.full((b, c), -np.inf)
    clearance = _tall_distance(tall, w, centre[w, k])
    passed[w, k] = (total[w, k] - CLEARANCE_WEIGHT * np.maximum(BODY_CLEARANCE - clearance, 0.0)
                    - HARD_CLEARANCE_WEIGHT * np.maximum(HARD_CLEARANCE - clearance, 0.0)
                    - DEPTH_WEIGHT * np.maximum(DEEP_MARGIN - margin[w, k], 0.0))  # fmt: skip
    if goal is not None:  # near the target, the step that comes nearest to it (before the robot check)
        near = (_norm(goal) <= APPROACH)[w]
        if near.any():
            wn, kn = w[near], k[near]
            shallow = np.maximum(NEAR_DEEP_MARGIN - margin[wn, kn], 0.0)
            passed[wn, kn] -= APPROACH_WEIGHT * _norm(centre[wn, kn] - goal[wn]) + NEAR_DEPTH_WEIGHT * shallow
        if pull is not None:
            far = ~near & (pull[w] > 0)
            wf, kf = w[far], k[far]
            passed[wf, kf] -= pull[wf] * _norm(centre[wf, kf] - goal[wf])
    if tall_height is not None:
        _check_robot(passed, combo, p, feet, swing, new, tall_height, robot, world, fits)
    best = passed.argmax(-1)
    return new[rows, best], np.isfinite(passed).any(-1)


def _norm(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` of real ``v (..., 2)``, its own arithmetic without its wrapper."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


@functools.cache
def _combinations(p: int) -> np.ndarray:
    """``(p ** 3, 3)``: every choice of one of ``p`` candidates for each of three legs (the first
    leg's slowest)."""
    out = np.stack(np.meshgrid(*(np.arange(p),) * 3, indexing="ij"), -1).reshape(-1, 3)
    out.flags.writeable = False
    return out


def _check_robot(
    passed: np.ndarray, combo: np.ndarray, p: int, feet: np.ndarray, swing: np.ndarray, new: np.ndarray,
    tall_height: np.ndarray, robot: Robot, world: WorldConfig,
    fits: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:  # fmt: skip
    """The robot check of :func:`stance_choice`, in place on ``passed (B, C)`` (the combinations'
    totals, ``-inf`` for those that failed): the :data:`CLEAR_COMBINATIONS` best (the best first,
    the others only where it touches, since a clear best is taken anyway); where all of them touch,
    also the best one's variants with some of its legs stepping in place (candidate ``p - 1``).
    Where any was checked, only the checked ones stay, each less :data:`CONTACT_WEIGHT` per contact
    (:func:`robot_contacts`): the fewest contacts first, then the score. ``fits``: the body's end
    pose of each combination (``(B, C, 2)`` and ``(B, C)``), if at hand."""
    b, c = passed.shape
    rows = np.arange(b)
    order = np.argsort(-passed, -1)[:, :CLEAR_COMBINATIONS]  # (B, R)
    count = np.full((b, c), -1)  # contacts of the checked combinations, -1: not checked
    # Once per observation for all stages (and only where some obstacle is tall).
    dilated = _dilated(tall_height) if tall_height.any() else tall_height
    for stage in range(3):
        todo = np.isfinite(passed[rows, order[:, 0]]) & ~(count == 0).any(-1)
        if not todo.any():
            break
        if stage == 0:  # the best
            w, k = rows[todo], order[todo, 0]
        elif stage == 1:  # the next best
            w, k = np.repeat(rows[todo], order.shape[1] - 1), order[todo, 1:].ravel()
        else:
            top = combo[order[todo, 0]]  # (b', 3) the best one's candidates
            variant = np.where(_combinations(2) == 0, top[:, None], p - 1)  # (b', 8, 3): 1 steps in place
            w = np.repeat(rows[todo], len(variant[0]))
            k = np.ravel_multi_index(tuple(np.moveaxis(variant, -1, 0)), (p, p, p)).ravel()  # as combo
        keep = np.isfinite(passed[w, k]) & (count[w, k] < 0)
        w, k = w[keep], k[keep]
        if len(w):
            fit = None if fits is None else (fits[0][w, k], fits[1][w, k])
            count[w, k] = robot_contacts(feet[w], swing[w], new[w, k], tall_height[w], robot, world,
                                         dilated[w], fit)  # fmt: skip
    checked = count >= 0
    passed[:] = np.where(checked.any(-1, keepdims=True),
                         np.where(checked, passed - CONTACT_WEIGHT * count, -np.inf), passed)  # fmt: skip


def _dilated(height: np.ndarray) -> np.ndarray:
    """``(B, S, S)``: the largest of each cell's and its eight neighbours' ``height (B, S, S)`` (a 3 x 3
    maximum filter, cut at the map's edges), a pass along each axis of slices (cheaper at this size
    than ``scipy.ndimage.maximum_filter``, with the same result)."""
    rows = height.copy()
    np.maximum(rows[:, 1:], height[:, :-1], out=rows[:, 1:])  # the cell above
    np.maximum(rows[:, :-1], height[:, 1:], out=rows[:, :-1])  # the cell below
    out = rows.copy()
    np.maximum(out[:, :, 1:], rows[:, :, :-1], out=out[:, :, 1:])  # left
    np.maximum(out[:, :, :-1], rows[:, :, 1:], out=out[:, :, :-1])  # right
    return out


def _tall_distance(tall: np.ndarray, row: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(P,)`` [m]: from each point ``(P, 2)`` (BCS) of observation ``row (P,)`` to the nearest tall
    cell's centre of its fine map (``tall (B, 40, 40)``), read off a Euclidean distance transform at
    the point's cell (``inf`` without tall cells)."""
    half = FINE_CELLS * FINE_RES / 2
    out = np.full(len(points), np.inf)
    for v in np.flatnonzero(tall.any((1, 2))):  # the observations with tall cells
        at = row == v
        if at.any():
            ij = np.clip(np.floor((points[at] + half) / FINE_RES).astype(int), 0, FINE_CELLS - 1)
            out[at] = (distance_transform_edt(~tall[v]) * FINE_RES)[ij[:, 0], ij[:, 1]]
    return out


CLEAR_SAMPLES = 10  # points along each of a leg's four capsules where the robot check looks
RIM_POINTS = 48  # points round the body's rim where it looks: 0.07 m apart, less than the thinnest tree
CLEAR_COMBINATIONS = 4  # the best-scoring stances the robot check looks at first
CONTACT_WEIGHT = 1e12  # score per contact point: far more than any score (lexicographic)
_SAMPLE_FRACTIONS = np.linspace(0.0, 1.0, CLEAR_SAMPLES)[:, None]  # along a capsule, (CLEAR_SAMPLES, 1)
# The robot check keeps every actuator this far inside its stroke [m] and every joint inside its limit
# [rad]: the world's legs stand where the learned LLC put them and its body tilts by a milliradian,
# the check's stand where the observation says, upright (traced on validation maps: open-5050, step
# 30, a joint the check put 0.3 mrad inside its limit was past it in the world).
WORKSPACE_MARGIN = 0.005
# The actuators' lower ends among the robot check's points (the knee, the end of actuator 1, and the
# ends of actuators 2 and 3 on the shank: the last point of the capsules KNEE_CAPSULES of each leg).
# They stand 0.145-0.17 m above the foot, so that with the actuators' 0.04 m radius a stance leg
# that leans as the body moves on lowers them onto a low obstacle of nearly LOW_KNEE beside its foot
# (traced on fresh maps: forest-30026, forest-31004, open-31016, open-31020, open-31003,
# forest-30093, each "actuator 1" or "actuator 3 touched" an obstacle 0.098-0.1 m tall, 4-10 cm
# from the foot). The low obstacles count against these points alone (``_KNEES``): over their own
# cells, and beside them where a point comes nearer than KNEE_NEAR to such a cell's centre (the
# actuators' radius, a cell's half-diagonal and 1 cm). With NEAR_DISTANCE, as for the tall cells,
# the knees of legs standing among the stones of the stepping family counted in nearly every step
# and the robot stepped in place (traced on validation maps, stepping-5050: 117 steps); with 0.075
# a knee 4.1 cm from a cylinder's edge went unseen (forest-31004).
KNEE_CAPSULES = (0, 2, 3)
_KNEES = (np.arange(6)[:, None] * 4 + np.array(KNEE_CAPSULES)).ravel() * CLEAR_SAMPLES + CLEAR_SAMPLES - 1
KNEE_NEAR = 0.085  # [m]
# Low obstacles at least this tall go into the robot check (CellActor.stable_footholds): a knee's
# lowest reach lies above 0.09 m unless its leg leans far (its foot 0.3 m behind the nominal
# stance lowers it by 9 mm).
KNEE_OBSTACLE = 0.085  # [m]
# LOW_KNEE as the (float32) height map holds it, where the robot check floors the other points'
# reach, which it works out in float64: with LOW_KNEE itself, a low obstacle exactly LOW_KNEE tall
# (0.1 m, 0.1000000015 in float32) stood above the floor, and every point within reach of it
# counted (traced on fresh maps, stepping-35035: the lower ends of a swing leg's shank over
# 0.1 m stones, 0.14 m up, counted in every step on; the robot stepped in place for 170 steps).
_LOW_KNEE_MAP = float(np.float32(LOW_KNEE))


@functools.cache
def _body_fractions(kw: int) -> np.ndarray:
    """``(kw + 2, 1)``: how far along its path the body is at each pose of :func:`robot_contacts`
    (now, the step's ``kw`` waypoints, the next step's lift-off)."""
    out = np.minimum(np.arange(kw + 2) / kw, 1.0)[:, None]
    out.flags.writeable = False
    return out


@functools.cache
def _rim(radius: float, below_hips: float) -> np.ndarray:
    """``(RIM_POINTS, 3)``: the points round the body's rim (BCS) where the robot check looks."""
    angle = np.linspace(0.0, 2 * np.pi, RIM_POINTS, endpoint=False)
    out = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.full(RIM_POINTS, -below_hips)], -1)
    out.flags.writeable = False
    return out


def robot_contacts(
    feet: np.ndarray, swing: np.ndarray, new: np.ndarray, tall_height: np.ndarray, robot: Robot,
    cfg: WorldConfig, dilated: np.ndarray | None = None, fit: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:  # fmt: skip
    """``(P,)`` int: how far a step is from keeping the robot clear of the tall obstacles and every
    leg within its workspace at each of its waypoints, as far as the height map shows them: the
    number of the robot's sample points that touch an obstacle, and :data:`CLEAR_SAMPLES` for each
    leg out of its workspace (0: clear).

    ``feet (P, 6, 2)``: the feet now (BCS of the step's start); ``swing (P, 3)``: the swing legs;
    ``new (P, 3, 2)``: their footholds; ``tall_height (P, S, S)``: the tall obstacles' heights of the
    padded fine map (0 elsewhere), and those of the low ones a knee can touch (from
    :data:`KNEE_OBSTACLE`), which count only against the actuators' lower ends. The body follows the
    gait's plan (uniformly to the 2-D fit of the nominal stance, at the hips' height), the stance
    feet stay, the swing feet follow the gait's rectangles; a last pose is the next step's lift-off,
    as far as this step decides it: the body at its end pose, the legs standing now lifting their
    feet straight up (a stance from which the next step cannot lift a foot leaves no step clear:
    traced on validation and fresh maps, forest-5036, open-31003, forest-30053, each "outside the
    workspace (waypoint 0)" with every stance offered touching). At each pose the legs' IK gives the
    four capsules of each leg (``leg_points``), sampled at :data:`CLEAR_SAMPLES` points, and the
    body's rim (:data:`RIM_POINTS`); a leg counts as out of its workspace within
    :data:`WORKSPACE_MARGIN` of its limits. A point less than the actuators' radius (and
    :data:`TOP_SLACK`) above the obstacle height of its own cell touches it; so does one within
    :data:`NEAR_DISTANCE` of the centre of a cell round it whose obstacle stands that tall, where it
    comes nearer to such a cell (by :data:`NEARER`) than in the robot's pose now, which the world
    found clear: the grid is too coarse to tell, beside the robot's parts, a near miss from a touch,
    so what counts there is coming nearer. ``dilated``: ``tall_height`` dilated by a cell (a 3 x 3
    maximum), if at hand; ``fit``: the body's end pose (``fit_planar`` of the nominal stance to the
    feet after the step, ``(P, 2)`` and ``(P,)``), if at hand. The low obstacles count only against
    the actuators' lower ends (``_KNEES``), beside a cell within :data:`KNEE_NEAR`."""
    p = len(feet)
    rows = np.arange(p)[:, None]
    if fit is None:
        after = feet.copy()
        after[rows, swing] = new
        fit = fit_planar(robot.reference_feet[:, :2], after)
    t1, yaw1 = fit
    gait = cfg.gait
    hip = gait.hip_height
    # The pose now, the step's waypoints (the world's: ``gait.swing_path`` and the body's uniform
    # path) and the next step's lift-off, at once, P rows each: the feet in the world (the start's
    # BCS) and the body.
    kw = gait.waypoints
    m = kw + 2
    ground = np.zeros((m, p, 6, 3))
    ground[..., :2] = feet
    end = np.concatenate([new, np.zeros((p, 3, 1))], -1)
    ground[1 : kw + 1, rows, swing] = swing_path(ground[0, rows, swing], end, gait).swapaxes(0, 1)
    # The next step's first waypoint, as far as this one decides it: from the end pose, the legs
    # standing now lift their feet straight up (``gait.swing_path``) as the other tripod lands.
    ground[kw + 1, rows, swing] = end
    lifting = np.ones((p, 6), dtype=bool)
    lifting[rows, swing] = False
    ground[kw + 1, lifting, 2] = gait.swing_lift
    ground = ground.reshape(m * p, 6, 3)
    s = _body_fractions(kw)  # (m, 1) how far along its path the body is
    centre = np.full((m, p, 3), hip)
    centre[..., :2] = s[..., None] * t1
    centre = centre.reshape(m * p, 3)
    yaw = (s * yaw1).ravel()
    rel = ground - centre[:, None]
    feet_body = np.concatenate([rotate2(rel[..., :2], -yaw[:, None]), rel[..., 2:]], -1)
    sol = ik_leg(robot, body_to_leg(robot, feet_body))
    out = (~feasible_leg(robot, sol, -WORKSPACE_MARGIN)[p:]).sum(-1) * CLEAR_SAMPLES  # ((m - 1) P,)
    if not tall_height.any():  # nothing the parts could touch
        return out.reshape(m - 1, p).sum(0)
    pts = leg_points(robot, feet_body, sol)
    a = np.stack([pts[k] for k in ("u1", "knee", "u2", "u3")], 2)  # (mP, 6, 4, 3)
    b = np.stack([pts[k] for k in ("knee", "foot", "s2", "s3")], 2)
    along = a[..., None, :] + _SAMPLE_FRACTIONS * (b - a)[..., None, :]
    rim = _rim(cfg.body_radius, cfg.body_below_hips)
    body = np.concatenate([along.reshape(m * p, -1, 3), rim[None].repeat(m * p, 0)], 1)
    xy = rotate2(body[..., :2], yaw[:, None]) + centre[:, None, :2]
    size = tall_height.shape[-1]
    first = -(size / 2 - 0.5) * FINE_RES  # centre of cell 0 [m]
    ij = np.rint((xy - first) / FINE_RES).astype(int)
    i, j = ij[..., 0], ij[..., 1]
    on_map = (i >= 0) & (i < size) & (j >= 0) & (j < size)
    ij = np.clip(ij, 0, size - 1)
    low = body[..., 2] + hip - cfg.actuator_radius - TOP_SLACK  # (mP, points) the parts' lowest reach
    # The low obstacles in ``tall_height`` count only against the actuators' lower ends (``_KNEES``,
    # without TOP_SLACK: each is its capsule's lowest point); the other parts see the tall ones.
    np.maximum(low, _LOW_KNEE_MAP, out=low)
    low[:, _KNEES] = body[:, _KNEES, 2] + hip - cfg.actuator_radius
    row = (np.arange(m * p) % p)[:, None]  # each pose's step
    h = tall_height[row, ij[..., 0], ij[..., 1]]
    own = (on_map & (h > 0.0) & (low < h)).reshape(m, p, -1)
    # How near each point comes to the centre of a cell round it (its own and the 8 others) whose
    # obstacle stands taller than the point's lowest reach, worked out where there is one.
    if dilated is None:
        dilated = _dilated(tall_height)
    pose, k = np.nonzero(on_map & (low < dilated[row, ij[..., 0], ij[..., 1]]))
    cells = np.clip(ij[pose, k][:, None] + _OFFSETS, 0, size - 1)  # (points beside one, 9, 2)
    hn = tall_height[(pose % p)[:, None], cells[..., 0], cells[..., 1]]
    gap = np.sqrt(np.square(xy[pose, k][:, None] - (first + FINE_RES * cells)).sum(-1))
    reach = (hn > 0.0) & (low[pose, k][:, None] < hn)
    tall_cell = hn > LOW_KNEE
    # Nearest tall cell within reach, and nearest low one (only the actuators' lower ends reach a
    # low cell: the other points' reach is floored at LOW_KNEE above).
    d, d_low = np.full(low.shape, np.inf), np.full(low.shape, np.inf)
    d[pose, k] = np.where(tall_cell & reach, gap, np.inf).min(-1)
    d_low[pose, k] = np.where(~tall_cell & reach, gap, np.inf).min(-1)
    d, d_low = d.reshape(m, p, -1), d_low.reshape(m, p, -1)
    near = (d[1:] < NEAR_DISTANCE) & (d[1:] < d[0] - NEARER)
    near_low = (d_low[1:] < KNEE_NEAR) & (d_low[1:] < d_low[0] - NEARER)
    out = out + (own[1:] | near).sum(-1).ravel() + near_low.sum(-1).ravel()
    return out.reshape(m - 1, p).sum(0)


# A point this near an obstacle cell's centre [m] may touch it: the actuators' 0.04 m radius, the
# 0.035 m from a cell's centre to its corner (the obstacle may fill any part of a cell it marks) and
# 0.015 m for the body's pose, which the learned LLC reaches to about that (chosen on validation
# maps, against 0.075 and 0.11).
NEAR_DISTANCE = 0.09
# Coming nearer counts from this much on [m]: stepping in place, the body still moves by the
# fraction of a millimetre between its pose now and the fit of the stance, and a leg standing
# 0.075 m from a tree then counted in every stance, which left nothing to choose (traced on
# validation maps: open-5036, step 47; the robot walked its leg into the tree).
NEARER = 0.001
# A point counts as low enough to touch an obstacle up to this much above its top [m]: the world
# counts a capsule that reaches the top edge, and along the steep actuators the check's points lie
# 0.1 m apart in height, so one just above the top and the next well below it missed the touch
# between them (traced on validation maps: open-5041, step 98, actuator 2 over a wall's end, 0.3 mm
# into it; chosen on validation maps against 0.1, which gave the same clashes and one target fewer).
TOP_SLACK = 0.05
_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(9, 2)
