"""``hexsandbox eval``: score a policy on maps, print a table or JSON, draw top views.

An episode starts at its map's start pose and pursues the map's targets (random ones after them, or
from the start if it has none) until a clash ends it or the step limit truncates it. Episodes run
in batches over the one batched task core (``hexsandbox.evaluation.episodes.EpisodeBatch``), so
that episode ``k`` always runs on map ``k`` with its own seeded random targets, whatever the batch
size; this module sums them up (:class:`EvalResult`) and is the command.

Metrics (:meth:`EvalResult.metrics`, the ``--json`` keys):

- ``episodes``: episodes run.
- ``success_rate``: share of episodes that reached their first target (a clash ends an episode, so
  a target reached is a target reached without a clash).
- ``targets_per_episode``: mean targets reached per episode.
- ``clash_rate`` / ``fall_rate``: share of episodes ended by any clash (collision, fall, unsafe) /
  by a fall.
- ``mean_steps``: mean episode length in HLC steps.
- ``reward_paper`` / ``reward_deeploco``: mean episode return under eq. 1 / eq. 2-3.
- ``llc_error_mean``: mean LLC error over every step of every episode [m].
- ``families`` (only with ``metrics(by_family=True)``, and in ``hexsandbox eval``'s JSON): per map
  family (``hexsandbox.core.families.family_of``: the family maps' families, "handmade", "random",
  "other"), the keys of :data:`FAMILY_KEYS`: episodes, success, targets per episode, clash and
  fall rates, ``stall_rate``, the share of episodes out of steps within 1.5 m of their first
  target (circling it), and ``shuffle_rate``, the share of episodes that shuffled in place
  (``episodes.longest_stay``: :data:`SHUFFLE_STEPS` steps or more with the body within
  :data:`SHUFFLE_RADIUS` of where they began, pursuing one target), wherever it was.

With ``world="physics"`` (``--world physics``: MuJoCo, ``hexsandbox.physics``) the same episodes
run in the physics world, and the metrics add what only it measures
(``hexsandbox.evaluation.physics_metrics.PHYSICS_KEYS``: slip, pose errors, tracking, forces, cost).
With ``randomize`` too (``--randomize``), each episode's physics is drawn from its seed
(``hexsandbox.physics.randomize``: episode ``k``'s draw is ``draw_physics((seed, k))``); the JSON
then lists every episode's draw under ``physics_draws``.

Besides, :meth:`EvalResult.outcomes` counts how the episodes went: the first target reached, or
each kind of clash before it (a foothold on a low or a tall obstacle, a part of the robot touching
one, footholds too close, ...: ``episodes.clash_cause``), or the step limit reached first; and
``EpisodeSummary.crossed`` counts the low obstacles each episode's body passed over (stepped over,
not walked round), and ``EpisodeSummary.stay`` is its longest stretch of shuffling in place. The text
reports print them; the JSON keeps to the keys above.

Code (the web app, the README tables) calls :func:`evaluate`; the CLI calls :func:`run`.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexsandbox.controllers.ablation import ABLATIONS, AblatedPolicy, ablatable
from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.leg import LEG_CONTROLLERS, make_leg_controller
from hexsandbox.controllers.policies import load_policy
from hexsandbox.controllers.safety import FootholdCorrection, SafePolicy
from hexsandbox.core.families import NAMED_FAMILIES, family_map, family_of, named_map
from hexsandbox.core.maps import Map, load_map, random_map
from hexsandbox.core.robot import load_robot
from hexsandbox.env import EnvConfig, NavCore
from hexsandbox.evaluation.episodes import SHUFFLE_RADIUS, SHUFFLE_STEPS, EpisodeBatch, EpisodeSummary
from hexsandbox.evaluation.physics_metrics import PHYSICS_KEYS, physics_metrics
from hexsandbox.evaluation.suite import held_out_maps, suite_maps
from hexsandbox.evaluation.topview import EpisodeRecord, plot_topview
from hexsandbox.physics.randomize import PhysicsRandomization, episode_draws
from hexsandbox.world.perception import PERCEPTIONS, PerceptionConfig
from hexsandbox.world.step import CLASH_EVENTS
from hexsandbox.world.track import LegController

METRIC_KEYS = (
    "episodes",
    "success_rate",
    "targets_per_episode",
    "clash_rate",
    "fall_rate",
    "mean_steps",
    "reward_paper",
    "reward_deeploco",
    "llc_error_mean",
)
FAMILY_KEYS = (
    "episodes", "success_rate", "targets_per_episode", "clash_rate", "fall_rate", "stall_rate",
    "shuffle_rate",
)  # fmt: skip
FAMILY_ORDER = ("handmade", *NAMED_FAMILIES, "random", "other")  # the order of the per-family rows
DEFAULT_RANDOM_EPISODES = 20  # ``--maps random`` without ``--episodes``
NEAR_TARGET = 1.5  # [m] an episode out of steps this close to its first target was circling it


def _stalled(e: EpisodeSummary) -> bool:
    """Out of steps before the first target, within :data:`NEAR_TARGET` of it (circling it)."""
    return e.targets == 0 and not e.event and e.distance <= NEAR_TARGET


def _shuffled(e: EpisodeSummary) -> bool:
    """It shuffled in place somewhere: :data:`SHUFFLE_STEPS` steps or more (``episodes.longest_stay``)."""
    return e.stay >= SHUFFLE_STEPS


@dataclass(frozen=True)
class EvalResult:
    """Every episode of one evaluation, in episode order; ``records`` with ``record=True``."""

    policy: str
    episodes: list[EpisodeSummary]
    records: list[EpisodeRecord] | None = None

    def outcomes(self) -> Counter[str]:
        """How the episodes went, counted: "first target reached" (with "  then a clash: <cause>" for
        those a clash ended later), "clash before the first target: <cause>", and "step limit before
        the first target, within|farther than 1.5 m of it" (within: it was circling the target)."""
        out: Counter[str] = Counter()
        for e in self.episodes:
            if e.targets > 0:
                out["first target reached"] += 1
                if e.event:
                    out[f"  then a clash: {e.cause}"] += 1
            elif e.event:
                out[f"clash before the first target: {e.cause}"] += 1
            else:
                near = "within" if e.distance <= NEAR_TARGET else "farther than"
                out[f"step limit before the first target, {near} {NEAR_TARGET:g} m of it"] += 1
        return out

    def family_metrics(self) -> dict[str, dict[str, float | int]]:
        """Per map family (:func:`hexsandbox.core.families.family_of`, in :data:`FAMILY_ORDER`), the
        figures of :data:`FAMILY_KEYS` over that family's episodes."""
        groups: dict[str, list[EpisodeSummary]] = {}
        for e in self.episodes:
            groups.setdefault(family_of(e.map_name), []).append(e)
        out = {}
        for family in sorted(groups, key=FAMILY_ORDER.index):
            eps = groups[family]
            events = [e.event for e in eps]
            out[family] = {
                "episodes": len(eps),
                "success_rate": float(np.mean([e.targets >= 1 for e in eps])),
                "targets_per_episode": float(np.mean([e.targets for e in eps])),
                "clash_rate": float(np.mean([ev in CLASH_EVENTS for ev in events])),
                "fall_rate": float(np.mean([ev == "fall" for ev in events])),
                "stall_rate": float(np.mean([_stalled(e) for e in eps])),
                "shuffle_rate": float(np.mean([_shuffled(e) for e in eps])),
            }
        return out

    def metrics(self, by_family: bool = False) -> dict:
        """The summary, keyed by :data:`METRIC_KEYS` (see the module docstring); with ``by_family``
        also ``"families"``: :meth:`family_metrics`."""
        eps = self.episodes
        steps = np.array([e.steps for e in eps], dtype=np.float64)
        events = [e.event for e in eps]
        families = {"families": self.family_metrics()} if by_family else {}
        return {
            "episodes": len(eps),
            "success_rate": float(np.mean([e.targets >= 1 for e in eps])),
            "targets_per_episode": float(np.mean([e.targets for e in eps])),
            "clash_rate": float(np.mean([ev in CLASH_EVENTS for ev in events])),
            "fall_rate": float(np.mean([ev == "fall" for ev in events])),
            "mean_steps": float(steps.mean()),
            "reward_paper": float(np.mean([e.reward_paper for e in eps])),
            "reward_deeploco": float(np.mean([e.reward_deeploco for e in eps])),
            # Weighted by steps: the mean over every step taken, as the paper's figure.
            "llc_error_mean": float(np.sum([e.llc_error * e.steps for e in eps]) / max(steps.sum(), 1.0)),
            # In the physics world, also what only it measures (hexsandbox.evaluation.physics_metrics).
            **(physics_metrics([e.measures for e in eps if e.measures]) if eps[0].measures else {}),
            **families,
        }


def evaluate(
    policy: Policy,
    maps: Sequence[Map],
    episodes: int | None = None,
    *,
    seed: int = 0,
    leg_controller: str | LegController = "learned",
    max_steps: int | None = None,
    num_envs: int = 16,
    record: bool = False,
    config: EnvConfig | None = None,
    world: str = "kinematic",
    part: tuple[int, int] | None = None,
    randomize: bool | PhysicsRandomization = False,
    perception: str | PerceptionConfig = "exact",
) -> EvalResult:
    """Run ``episodes`` episodes (default ``len(maps)``; episode ``k`` on ``maps[k % len(maps)]``)
    of ``policy``, ``num_envs`` at a time. ``seed`` seeds the random targets (episode ``k`` draws
    from ``default_rng([seed, k])``). ``record=True`` keeps each episode's trajectory in
    ``EvalResult.records`` (for :func:`hexsandbox.evaluation.topview.plot_topview`). ``world``:
    ``"kinematic"`` (the toy world) or ``"physics"`` (MuJoCo, ``hexsandbox.physics``; each episode
    then carries its ``measures``); ``randomize`` (physics only): each episode's physics drawn from
    its seed (True: the default ranges, or a ``PhysicsRandomization``); ``perception``: ``"exact"`` or
    ``"noisy"`` or a ``PerceptionConfig`` (``hexsandbox.world.perception``, from each episode's seed).
    ``part=(a, b)`` runs only episodes ``a .. b-1`` of the evaluation, still ``min(num_envs, episodes)``
    worlds at a time (the surplus idle): torch's float32 matmul rounds differently for other batch
    sizes, so only the same batch size gives each episode bit for bit the numbers of the whole run
    (``hexsandbox.evaluation.parallel`` merges the parts)."""
    maps = list(maps)
    if not maps:
        raise ValueError("evaluate: no maps given")
    episodes = len(maps) if episodes is None else episodes
    if episodes < 1 or num_envs < 1:
        raise ValueError(f"evaluate: episodes and num_envs must be >= 1, got {episodes}, {num_envs}")
    cfg = config or EnvConfig()
    if max_steps is not None:
        if max_steps < 1:
            raise ValueError(f"evaluate: max_steps must be >= 1, got {max_steps}")
        cfg = EnvConfig(**{**cfg.__dict__, "max_steps": max_steps})
    lo, hi = (0, episodes) if part is None else part
    if not 0 <= lo < hi <= episodes:
        raise ValueError(f"evaluate: part must be (a, b) with 0 <= a < b <= {episodes}, got {part}")
    core = NavCore(
        min(num_envs, episodes),
        leg_controller,
        "paper",
        cfg,
        world_kind=world,
        randomize=randomize,
        perception=perception,
    )
    batch = EpisodeBatch(core, maps, range(lo, hi), seed, record)
    batch.run(policy)
    return EvalResult(policy.name, list(batch.summaries), list(batch.records) if record else None)


# --- the command ------------------------------------------------------------------------------


# A family map's name (``forest-30012``) or a range of them (``forest-30000..30095``) on the command line.
_FAMILY_SPEC = re.compile(r"(?P<family>[a-z_]+)-(?P<first>\d+)(?:\.\.(?P<last>\d+))?")
MAX_FAMILY_MAPS = 10_000  # maps in one range of seeds


def resolve_maps(specs: Sequence[str], episodes: int | None, seed: int, density: float) -> list[Map]:
    """The maps named on the command line: ``["random"]`` (``episodes`` fresh random maps drawn
    from ``seed``), ``["suite"]`` (the standard suite), ``["held-out"]`` (the held-out family maps,
    ``hexsandbox.evaluation.suite.held_out_maps``), or built-in map names, family maps by name
    (``forest-30012``: ``family_map("forest", 30012)``) or by a range of seeds (``forest-30000..30095``:
    96 maps, both ends included) and map files."""
    specs = list(specs)
    if specs == ["random"]:
        n = episodes or DEFAULT_RANDOM_EPISODES
        seeds = np.random.default_rng(seed).integers(2**31, size=n)
        return [random_map(int(s), density=density) for s in seeds]
    if specs == ["suite"]:
        return suite_maps(episodes)
    if specs == ["held-out"]:
        return held_out_maps()
    if {"random", "suite", "held-out"} & set(specs):
        raise ValueError(f"--maps: 'random', 'suite' and 'held-out' stand alone, not among others: {specs}")
    maps: list[Map] = []
    for s in specs:
        named = named_map(s)  # a built-in map or one family map, as the env's map option reads names
        family = _FAMILY_SPEC.fullmatch(s)
        if named is not None:
            maps.append(named)
        elif family and family["family"] in NAMED_FAMILIES:  # a range of seeds
            first, last = int(family["first"]), int(family["last"] or family["first"])
            if last < first:
                raise ValueError(f"--maps {s}: the last seed {last} comes before the first {first}")
            if last - first >= MAX_FAMILY_MAPS:
                raise ValueError(f"--maps {s}: {last - first + 1} maps, at most {MAX_FAMILY_MAPS} a range")
            maps += [family_map(family["family"], k) for k in range(first, last + 1)]
        else:
            maps.append(load_map(s))
    return maps


def metrics_table(rows: dict[str, dict[str, float | int]]) -> str:
    """A markdown table of the metrics of several policies (name -> :meth:`EvalResult.metrics`)."""
    head = (
        "policy",
        "episodes",
        "success",
        "targets/ep",
        "clash",
        "fall",
        "steps",
        "return eq.1",
        "return eq.2",
        "LLC error [m]",
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in rows.items():
        cells = [
            name,
            f"{m['episodes']}",
            f"{m['success_rate']:.0%}",
            f"{m['targets_per_episode']:.2f}",
            f"{m['clash_rate']:.0%}",
            f"{m['fall_rate']:.0%}",
            f"{m['mean_steps']:.1f}",
            f"{m['reward_paper']:.2f}",
            f"{m['reward_deeploco']:.2f}",
            f"{m['llc_error_mean']:.4f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


SHUFFLE_NOTE = f"{SHUFFLE_STEPS} steps or more within {SHUFFLE_RADIUS:g} m, pursuing one target"
FAMILY_NOTE = f"(stalls: out of steps within {NEAR_TARGET:g} m of the first target; shuffles: {SHUFFLE_NOTE})"


def family_table(rows: dict[str, EvalResult]) -> str:
    """A markdown table of every policy's figures per map family (:meth:`EvalResult.family_metrics`),
    a family's policies on consecutive rows."""
    head = ("family", "policy", "episodes", "success", "targets/ep", "clash", "fall", "stalls", "shuffles")
    per = {name: r.family_metrics() for name, r in rows.items()}
    families = sorted({f for fm in per.values() for f in fm}, key=FAMILY_ORDER.index)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for family in families:
        for name, fm in per.items():
            if family not in fm:
                continue
            m = fm[family]
            cells = [family, name, f"{m['episodes']}", f"{m['success_rate']:.0%}",
                     f"{m['targets_per_episode']:.2f}", f"{m['clash_rate']:.0%}", f"{m['fall_rate']:.0%}",
                     f"{m['stall_rate']:.0%}", f"{m['shuffle_rate']:.0%}"]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policy",
        default="shipped",
        help="'shipped' (policies/hlc.pt), 'start' (its start, policies/hlc-start.pt, where one is "
        "shipped), 'cells' (the cell network with its hand-written joint reading, policies/hlc-cells.pt: "
        "the stance network's teacher), 'paper' (the paper's DDPG, policies/hlc-paper.pt), 'greedy', "
        "'planner', 'planner-step', "
        "'planner-local', "
        "'planner-step-local' (the planners seeing only the height map's square), 'rules' (the cell "
        "network's mask and joint reading with every score 0: no network) or a checkpoint path",
    )
    parser.add_argument(
        "--compare",
        metavar="A,B,...",
        help="evaluate several policies (comma-separated, as --policy) and print a markdown table",
    )
    parser.add_argument(
        "--maps",
        nargs="+",
        default=["suite"],
        metavar="MAP",
        help="'random', 'suite' (the standard suite, default), 'held-out' (54 family maps no training "
        "run validates on, where runs are compared), or built-in names, family maps by name "
        "('forest-30012') or seed range ('forest-30000..30095': 96 fresh forest maps), map files",
    )
    parser.add_argument("--episodes", type=int, help="episodes to run (default: one per map; 20 for random)")
    parser.add_argument("--seed", type=int, default=0, help="seeds random maps and random targets")
    parser.add_argument(
        "--leg-controller",
        default="learned",
        choices=LEG_CONTROLLERS,
        help="leg controller: the learned LLC (default) or exact IK (faster)",
    )
    parser.add_argument("--max-steps", type=int, default=EnvConfig().max_steps, help="HLC steps per episode")
    parser.add_argument(
        "--world",
        default="kinematic",
        choices=("kinematic", "physics"),
        help="the toy world (default) or MuJoCo (pip install 'hexsandbox[physics]'; about 25x slower)",
    )
    parser.add_argument(
        "--randomize",
        action="store_true",
        help="with --world physics: each episode's masses, friction, servo gains, force limit, latency "
        "and contact softness drawn from its seed (hexsandbox.physics.randomize)",
    )
    parser.add_argument(
        "--perception",
        default="exact",
        choices=PERCEPTIONS,
        help="the observation: the true height map (exact, default) or as a robot's body camera and drifting "
        "pose estimate give it (noisy: hexsandbox.world.perception, drawn from each episode's seed)",
    )
    parser.add_argument("--num-envs", type=int, default=16, help="worlds stepped together")
    parser.add_argument(
        "--workers",
        type=int,
        default=0,
        metavar="N",
        help="spread the episodes over N Ray workers (pip install 'hexsandbox[sweep]'), with the same "
        "results as in one process (with the learned LLC only to float32 rounding: "
        "hexsandbox.evaluation.parallel)",
    )
    parser.add_argument(
        "--address", help="the Ray cluster of --workers (default: RAY_ADDRESS, else a local Ray)"
    )
    parser.add_argument(
        "--no-correction",
        action="store_true",
        help="run learned policies without their foothold correction (the network's own footholds; "
        "policies trained with --set foothold_correction=...)",
    )
    parser.add_argument(
        "--correction",
        action="store_true",
        help="put every policy that has none (greedy, the planners, a network alone) inside the foothold "
        "correction, with its default margins (hexsandbox.controllers.safety)",
    )
    parser.add_argument(
        "--ablate",
        choices=ABLATIONS,
        help="replace the learned policies' scores, everything else unchanged: 'zero' (every score 0: "
        "a stance policy's shield alone; a cell policy's mask and joint reading, as --policy rules) or "
        "'random' (hexsandbox.controllers.ablation)",
    )
    parser.add_argument(
        "--no-shield",
        action="store_true",
        help="act with the learned policies' own choice among the candidates their per-foothold mask "
        "allows (feet off obstacles and apart), without the stance, leg and body checks: a stance "
        "policy's best-scoring stance, refused ones included; a cell policy's best candidate per leg, "
        "without its joint reading",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    parser.add_argument("--plot", metavar="FILE.png", help="draw top views of the first six episodes")


def _report(result: EvalResult, maps_label: str, args: argparse.Namespace) -> str:
    m = result.metrics()
    lines = [
        f"policy {result.policy} on {maps_label}: {m['episodes']} episodes, "
        f"leg controller {args.leg_controller}, up to {args.max_steps} steps, {args.world} world"
        + (", randomized" if args.randomize else "")
        + (f", {args.perception} perception" if args.perception != "exact" else "")
    ]
    labels = {
        "success_rate": "success rate",
        "targets_per_episode": "targets per episode",
        "clash_rate": "clash rate",
        "fall_rate": "fall rate",
        "mean_steps": "mean steps",
        "reward_paper": "return, eq. 1",
        "reward_deeploco": "return, eq. 2-3",
        "llc_error_mean": "LLC error [m]",
    }
    lines += [f"  {label:<22}{m[key]:.4g}" for key, label in labels.items()]
    lines += [f"  {key:<22}{m[key]:.4g}" for key in PHYSICS_KEYS if key in m]
    if len(result.family_metrics()) > 1:
        lines += ["", f"by map family {FAMILY_NOTE}:",
                  family_table({result.policy: result})]  # fmt: skip
    return "\n".join([*lines, "", outcomes_text(result)])


def outcomes_text(result: EvalResult) -> str:
    """:meth:`EvalResult.outcomes` as lines of text, the commonest first."""
    counts = result.outcomes()
    n = len(result.episodes)
    order = sorted(counts, key=lambda k: (k.startswith("  "), -counts[k]))
    reached = [k for k in order if k.startswith("  ")]
    rest = [k for k in order if not k.startswith("  ")]
    lines = [f"how the {n} episodes of {result.policy} went:"]
    for key in rest:
        lines.append(f"  {counts[key]:>4}  {key}")
        if key == "first target reached":
            lines += [f"  {counts[k]:>4}  {k}" for k in reached]
    crossed = [e.crossed for e in result.episodes]
    lines.append(f"it stepped over {sum(crossed)} low obstacles (the body passed above them), in "
                 f"{sum(c > 0 for c in crossed)} of the {n} episodes")  # fmt: skip
    shuffled = sum(_shuffled(e) for e in result.episodes)
    lines.append(f"it shuffled in place ({SHUFFLE_NOTE}) in {shuffled} of the {n} episodes; "
                 f"its longest stay: {max(e.stay for e in result.episodes)} steps")  # fmt: skip
    return "\n".join(lines)


def _ablated(
    names: list[str], policies: list[Policy], ablate: str | None, joint: bool, seed: int
) -> tuple[list[str], list[Policy]]:
    """The learned cell policies among ``policies`` ablated (``AblatedPolicy``), named for it; the
    others as they are. ValueError if none is a learned cell policy."""
    flags = " ".join(([f"--ablate {ablate}"] if ablate else []) + ([] if joint else ["--no-shield"]))
    out_names, out = [], []
    for name, policy in zip(names, policies, strict=True):
        if ablatable(policy):
            out_names.append(f"{name} {flags}")
            out.append(AblatedPolicy(policy, ablate, joint, seed))
        else:
            out_names.append(name)
            out.append(policy)
    if out_names == names:
        raise ValueError(f"{flags} needs a learned cell or stance policy (policy.arch = cells or stance), "
                         "such as 'shipped'")
    return out_names, out


def run(args: argparse.Namespace) -> int:
    names = [n.strip() for n in (args.compare.split(",") if args.compare else [args.policy])]
    if args.correction and args.no_correction:
        print("hexsandbox eval: --correction and --no-correction exclude each other", file=sys.stderr)
        return 2
    if args.compare and args.plot:
        print("hexsandbox eval: --plot draws one policy's episodes; use it with --policy", file=sys.stderr)
        return 2
    if args.randomize and args.world != "physics":
        print("hexsandbox eval: --randomize draws the physics world's parameters; add --world physics",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        maps = resolve_maps(args.maps, args.episodes, args.seed, EnvConfig().density)
        policies = [load_policy(name, correction=not args.no_correction) for name in names]
        if args.correction:
            correction = FootholdCorrection()
            policies = [p if isinstance(p, SafePolicy) else SafePolicy(p, correction) for p in policies]
        if args.ablate or args.no_shield:
            names, policies = _ablated(names, policies, args.ablate, not args.no_shield, args.seed)
        controller = make_leg_controller(args.leg_controller, load_robot())
    except (ValueError, OSError) as err:  # MapError and CheckpointError are ValueErrors
        print(f"hexsandbox eval: {err}", file=sys.stderr)
        return 2
    label = " ".join(args.maps)
    results = {}
    pool = None
    if args.workers or args.address:
        from hexsandbox.evaluation.parallel import EvalPool, RayMissingError

        try:
            pool = EvalPool(args.workers, args.address)
        except (RayMissingError, ValueError) as err:
            print(f"hexsandbox eval: {err}", file=sys.stderr)
            return 2
    for name, policy in zip(names, policies, strict=True):
        result = (evaluate if pool is None else functools.partial(pool.evaluate, evaluate))(
            policy,
            maps,
            args.episodes,
            seed=args.seed,
            leg_controller=controller,
            max_steps=args.max_steps,
            num_envs=args.num_envs,
            world=args.world,
            record=bool(args.plot),
            randomize=args.randomize,
            perception=args.perception,
        )
        results[name] = result
    if pool is not None:
        pool.close()
    if args.plot:
        path = plot_topview(results[names[0]].records, Path(args.plot))
        print(f"top view written to {path}", file=sys.stderr)
    if args.json:
        # Each episode's drawn physics: the draw is a function of the episode's seed alone.
        n = len(results[names[0]].episodes) if args.randomize else 0
        draws = {"physics_draws": episode_draws(args.seed, n)} if n else {}
        if args.compare:
            print(json.dumps({k: {**r.metrics(by_family=True), **draws} for k, r in results.items()}))
        else:
            print(json.dumps({**results[names[0]].metrics(by_family=True), **draws}))
    elif args.compare:
        print(metrics_table({k: r.metrics() for k, r in results.items()}))
        if len(next(iter(results.values())).family_metrics()) > 1:
            print(f"\nby map family {FAMILY_NOTE}:")
            print(family_table(results))
        for r in results.values():
            print("\n" + outcomes_text(r))
    else:
        print(_report(results[names[0]], label, args))
    return 0
