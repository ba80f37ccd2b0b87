"""What an observation says about swing footholds: where an action puts them, which feet stand
during the step, how far each foothold is from the obstacles its fine height map shows
(:class:`FootholdGeometry`), and the candidate footholds with the mask of those it allows
(:class:`FootholdCells`).

Shared by the foothold correction (``hexsandbox.controllers.safety``), the learner's foothold term
(``hexsandbox.learning.ddpg.FootholdTerm``) and the candidate-cell actor
(``hexsandbox.controllers.networks.CellActor``), whose stance after a step is chosen in
``hexsandbox.controllers.stance``. Torch tensors batched over observations ``(B, 1759)``, and numpy
for acting.
"""

from __future__ import annotations

import numpy as np
import torch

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
from hexsandbox.core.robot import Robot, load_robot, swing_legs
from hexsandbox.world.heightmap import cell_centers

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

    @staticmethod
    def padded(obs: torch.Tensor) -> torch.Tensor:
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

    def in_place(
        self, standing: np.ndarray, phase: np.ndarray, allowed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each swing leg's step in place ``(B, 3, 2)`` [m], for the swing feet ``standing (B, 3,
        2)`` now: where the foot stands, or where the action's range ends nearest to it where it
        stands past that range (the clipped action puts it there); and whether ``allowed (B, 3, K)``
        allows it ``(B, 3)``: always where the foot stays, and where it moves only with every
        candidate round the spot allowed (:func:`cells_round`), whose margins together keep it as
        far from the obstacles as a candidate's centre."""
        spot = np.clip(standing, self.reach_lo[phase], self.reach_hi[phase])
        ok = np.ones(spot.shape[:2], dtype=bool)
        moved = np.nonzero((spot != standing).any(-1))
        if len(moved[0]):
            near = cells_round(self.points_np[phase[moved[0]], moved[1]], spot[moved])  # (n, K)
            ok[moved] = (allowed[moved] | ~near).all(-1)
        return spot, ok

    def to_action_numpy(self, footholds: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """:meth:`FootholdGeometry.to_action` on numpy arrays: actions ``(B, 6)`` of swing footholds
        ``(B, 3, 2)`` float32 [m] (clipped to the action range) and their observations' phases
        ``(B,)``."""
        return ((footholds - self._nominal[phase]) / self._scale).clip(-1.0, 1.0).reshape(-1, 6)
