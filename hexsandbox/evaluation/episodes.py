"""The episodes of an evaluation, run in batches over the one batched task core
(``hexsandbox.env.NavCore``): what one episode's numbers are (:class:`EpisodeSummary`), and
:class:`EpisodeBatch`, which runs them a batch of worlds at a time. Each world is reset by hand to
the next pending episode when its episode ends, so every episode is counted exactly once and
episode ``k`` always runs on map ``k`` with its own seeded random targets, whatever the batch size.

``hexsandbox.evaluation.evaluate`` runs a batch to the end and sums the episodes up.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hexsandbox.controllers.base import Policy
from hexsandbox.core.maps import LOW_HEIGHTS, Map
from hexsandbox.core.robot import swing_legs
from hexsandbox.env import NavCore
from hexsandbox.evaluation.physics_metrics import EpisodeMeasures
from hexsandbox.evaluation.topview import EpisodeRecord
from hexsandbox.world import geometry
from hexsandbox.world.obstacles import Obstacles

# An episode whose body stayed SHUFFLE_STEPS HLC steps or more within SHUFFLE_RADIUS of where they
# began, pursuing one target, shuffled in place, wherever that was (``longest_stay``). A half turn
# in place takes the planners about 20 steps (0.15 rad a step at most); walking, the body moves
# 0.1-0.25 m a step.
SHUFFLE_STEPS = 30
SHUFFLE_RADIUS = 0.3  # [m]


@dataclass(frozen=True)
class EpisodeSummary:
    """The numbers of one evaluated episode."""

    map_name: str
    steps: int  # HLC steps taken
    targets: int  # targets reached
    event: str | None  # the clash that ended it ("collision", "fall", "unsafe"), None if truncated
    reward_paper: float  # return under eq. 1
    reward_deeploco: float  # return under eq. 2-3
    llc_error: float  # mean LLC error over its steps [m]
    detail: str = ""  # the world's sentence saying what clashed ("" if truncated)
    cause: str = ""  # the clash's kind, :func:`clash_cause` ("" if truncated)
    distance: float = float("nan")  # from the body to the target it was pursuing, at the end [m]
    crossed: int = 0  # low obstacles the body passed over (stepped over, not walked round)
    measures: EpisodeMeasures | None = None  # what the physics world measured (``world="physics"``)
    stay: int = 0  # its longest stretch of shuffling in place [HLC steps] (``longest_stay``)


def clash_cause(part: str, obstacle_height: float | None) -> str:
    """The kind of a clash, from what clashed (``StepInfo.part``) and the height of the obstacle it
    touched (if any): "foothold on a low obstacle", "leg touched a tall obstacle", "footholds too
    close", ..."""
    kind = "low" if obstacle_height is not None and obstacle_height <= LOW_HEIGHTS[1] else "tall"
    touching = {"foothold": "foothold on", "swing foot": "swing foot touched", "body": "body touched",
                "leg": "leg touched"}  # fmt: skip
    if part in touching:
        return f"{touching[part]} a {kind} obstacle"
    return {"workspace": "out of the workspace"}.get(part, part or "clash")


def longest_stay(xy: np.ndarray, target: np.ndarray, radius: float = SHUFFLE_RADIUS) -> int:
    """The most HLC steps in a row in which the body stayed within ``radius`` [m] of where they
    began, pursuing one target: ``xy (n + 1, 2)``, the body's positions at the start and after each
    of ``n`` steps; ``target (n + 1,)``, the number of targets reached by then. Stepping in place or
    shuffling to and fro counts; walking away and back does not (the stretch ends where the body
    first leaves the disc round its start)."""
    n, best = len(xy), 0
    for i0 in range(0, n - 1, 256):  # 256 starts at a time: (256, n) at most, for long episodes too
        i = np.arange(i0, min(i0 + 256, n))[:, None]
        away = np.linalg.norm(xy[None] - xy[i], axis=-1) > radius  # (starts, n): j left i's disc
        away |= target[None] != target[i]
        away &= np.arange(n) > i  # only the positions after the stretch's start
        ends = np.where(away.any(1), away.argmax(1), n)  # the first position out of i's disc, or the end
        best = max(best, int((ends - 1 - i[:, 0]).max()))
    return best


@dataclass
class _Running:
    """One episode in progress in one world of the batch."""

    index: int  # episode number
    map: Map
    steps: int = 0
    targets: int = 0
    reward_paper: float = 0.0
    reward_deeploco: float = 0.0
    llc_error_sum: float = 0.0  # [m]
    body: list[np.ndarray] = field(default_factory=list)  # (3,) x, y, yaw per step
    contact_leg: list[int] = field(default_factory=list)
    contact_xy: list[np.ndarray] = field(default_factory=list)  # (2,) each
    targets_xy: list[np.ndarray] = field(default_factory=list)  # (2,) each
    crossed: set[int] = field(default_factory=set)  # the low obstacles the body passed over
    measures: EpisodeMeasures | None = None  # the physics world's, step by step
    xy: list[np.ndarray] = field(default_factory=list)  # (2,) the body at the start and after each step
    reached: list[int] = field(default_factory=list)  # the targets reached by then, for each of xy


def _pose3(pose6: np.ndarray) -> np.ndarray:
    return np.array([pose6[0], pose6[1], pose6[5]])


class EpisodeBatch:
    """The episodes ``episodes`` of an evaluation in progress, run ``core.n`` at a time: each world
    is reset by hand to the next pending episode when its episode ends, and every step's numbers
    go to the episode running in that world. ``summaries`` and ``records`` (with ``record``) are
    filled in episode order as the episodes end."""

    def __init__(self, core: NavCore, maps: list[Map], episodes: range, seed: int, record: bool) -> None:
        self.core, self.maps, self.seed, self.record = core, maps, seed, record
        self.first = episodes.start
        self.pending = iter(episodes)
        self.running: list[_Running | None] = [None] * core.n
        self.summaries: list[EpisodeSummary | None] = [None] * len(episodes)
        self.records: list[EpisodeRecord | None] = [None] * len(episodes)

    def run(self, policy: Policy) -> None:
        """Run every episode to its end, ``policy`` acting in all worlds at once."""
        self.start(range(self.core.n))
        while any(r is not None for r in self.running):
            self.start(self.step(policy))

    def start(self, worlds: Sequence[int]) -> None:
        """Begin the next pending episodes in ``worlds``; worlds left over go idle (reset to their
        last map so that they step from a sound state, their steps ignored)."""
        core, running = self.core, self.running
        fresh, idle = [], []
        for w in worlds:
            k = next(self.pending, None)
            if k is None:
                idle.append(w)
                continue
            measures = EpisodeMeasures() if core.world_kind == "physics" else None
            running[w] = _Running(k, self.maps[k % len(self.maps)], measures=measures)
            fresh.append(w)
        core.reset_worlds(
            fresh,
            [running[w].map for w in fresh],
            [np.random.default_rng([self.seed, running[w].index]) for w in fresh],
        )
        core.reset_worlds(idle, [core.maps[w] for w in idle], [np.random.default_rng(0) for _ in idle])
        for w in fresh:
            running[w].xy.append(core.state.position[w, :2].copy())
            running[w].reached.append(0)
        for w in fresh if self.record else ():
            ep = running[w]
            ep.body.append(_pose3(core.state.body_pose[w]))
            ep.targets_xy.append(core.target[w].copy())
            ep.contact_leg.extend(range(6))
            ep.contact_xy.extend(core.state.feet_world[w, :, :2].copy())

    def step(self, policy: Policy) -> list[int]:
        """One HLC step of every world; returns the worlds whose episodes ended in it."""
        core = self.core
        active = np.array([r is not None for r in self.running])
        phase = core.state.phase.copy()
        before = core.state.position.copy()
        actions = np.asarray(policy.act(core.observe(), core.state), dtype=np.float64)
        # Idle worlds (no episode left) take the rest pose's action; their steps are ignored.
        actions[~active] = 0.0
        cpu = time.process_time()
        _, _, terminated, truncated, info = core.step(actions)
        cpu = (time.process_time() - cpu) / max(int(active.sum()), 1)  # the step's CPU per episode [s]
        over = _crossed(core.state.obstacles, before, info["body_pose"][:, :3])
        ended = []
        for w in np.flatnonzero(active):
            ep = self.running[w]
            self._account(ep, w, info, cpu, int(over[w]), bool(terminated[w]), phase[w])
            if terminated[w] or truncated[w]:
                summary = _summary(ep, core, w, info, bool(terminated[w]))
                self.summaries[ep.index - self.first] = summary
                if self.record:
                    self.records[ep.index - self.first] = _record(ep, core, w, summary.event)
                self.running[w] = None
                ended.append(int(w))
        return ended

    def _account(
        self, ep: _Running, w: int, info: dict, cpu: float, over: int, terminated: bool, phase: int
    ) -> None:
        """Add world ``w``'s step to its episode ``ep``: rewards, LLC error, targets, the body's path
        (``over``: the low obstacle it passed over, or -1) and, with ``record``, its trajectory."""
        ep.steps += 1
        ep.reward_paper += float(info["reward_terms"]["paper"][w])
        ep.reward_deeploco += float(info["reward_terms"]["deeploco"][w])
        ep.llc_error_sum += float(info["llc_error"][w])
        if ep.measures is not None:
            ep.measures.add(info["physics"], w, cpu)
        ep.targets = int(info["targets_reached"][w])
        ep.xy.append(self.core.state.position[w, :2].copy())
        ep.reached.append(ep.targets)
        if over >= 0:
            ep.crossed.add(over)
        if self.record:
            ep.body.append(_pose3(info["body_pose"][w]))
            if not terminated:
                for leg in swing_legs(phase):
                    ep.contact_leg.append(int(leg))
                    ep.contact_xy.append(self.core.state.feet_world[w, leg, :2].copy())
            if info["event"][w] == "target":
                ep.targets_xy.append(info["target"][w].copy())


def _summary(ep: _Running, core: NavCore, w: int, info: dict, terminated: bool) -> EpisodeSummary:
    """The numbers of episode ``ep``, which ended in world ``w`` in the step of ``info`` (by a clash
    where ``terminated``, else out of steps)."""
    clash = info["event"][w] if terminated else None
    detail = str(info["detail"][w]) if terminated else ""
    hit = int(info["obstacle"][w])
    height = float(core.state.obstacles.height[w, hit]) if hit >= 0 else None
    return EpisodeSummary(
        ep.map.name,
        ep.steps,
        ep.targets,
        clash,
        ep.reward_paper,
        ep.reward_deeploco,
        ep.llc_error_sum / ep.steps,
        detail,
        clash_cause(str(info["part"][w]), height) if clash else "",
        float(np.linalg.norm(core.target[w] - core.state.position[w, :2])),
        len(ep.crossed),
        ep.measures,
        longest_stay(np.array(ep.xy), np.array(ep.reached)),
    )


def _crossed(obstacles: Obstacles, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """``(N,)``: the low obstacle whose footprint the body centre's path from ``before`` to
    ``after`` ``(N, 3)`` passed over in this step, or -1."""
    a, b = before.copy(), after.copy()
    a[:, 2] = b[:, 2] = 0.005  # the path's shadow on the ground
    hit = geometry.segment_hits(obstacles, a[:, None], b[:, None], 0.0)[:, 0]
    height = np.take_along_axis(obstacles.height, np.maximum(hit, 0)[:, None], 1)[:, 0]
    return np.where((hit >= 0) & (height <= LOW_HEIGHTS[1]), hit, -1)


def _record(ep: _Running, core: NavCore, w: int, clash: str | None) -> EpisodeRecord:
    ob = core.state.obstacles
    keep = ob.kind[w] >= 0
    body = np.array(ep.body)
    reached = np.arange(len(ep.targets_xy)) < ep.targets
    return EpisodeRecord(
        name=ep.map.name,
        obstacle_kind=ob.kind[w][keep].copy(),
        obstacle_center=ob.center[w][keep].copy(),
        obstacle_yaw=ob.yaw[w][keep].copy(),
        obstacle_half=ob.half[w][keep].copy(),
        obstacle_height=ob.height[w][keep].copy(),
        body_path=body,
        contact_leg=np.array(ep.contact_leg, dtype=int),
        contact_xy=np.array(ep.contact_xy).reshape(-1, 2),
        targets=np.array(ep.targets_xy).reshape(-1, 2),
        reached=reached,
        event=clash,
        clash_xy=body[-1, :2].copy() if clash else None,
        steps=ep.steps,
        reward_paper=ep.reward_paper,
        reward_deeploco=ep.reward_deeploco,
    )
