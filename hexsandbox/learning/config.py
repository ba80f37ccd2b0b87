"""Learner configurations for the high-level controller (HLC).

One code path serves DDPG and TD3 (as in Stable-Baselines3): DDPG is TD3 with one critic
(``twin_critics=False``), the actor updated after every critic update (``policy_delay=1``) and no
target policy smoothing (``target_noise=0``).

The paper's numbers (§VI: batch 128, replay 10k, Adam 1e-4 / 1e-3 with betas (0.9, 0.999),
gamma 0.99, OU noise mu 0 / theta 0.15 / sigma 0.2, Gaussian noise sd 0.01 on the network's input
and output, 4-layer FC networks) live in ``PAPER`` below and nowhere else. The paper is silent on
the soft target update rate, the hidden widths and the warm-up; the choices are tau 0.005 (the
usual DDPG/TD3 value), three hidden layers of 256 (4 linear layers) and 1000 transitions before
the first update.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from hexsandbox.controllers.planner import PLANNERS as TEACHERS


@dataclass(frozen=True)
class LearnerConfig:
    """Everything the HLC learner and its training loop need, besides the env's own options."""

    name: str
    """preset name, stored in checkpoints and metrics"""
    num_envs: int = 1
    """worlds stepping in parallel (one vector env); each vector step gives num_envs transitions"""
    buffer_size: int = 10_000
    """replay memory D: the most recent transitions kept [transitions]"""
    batch_size: int = 128
    """transitions per gradient update"""
    gamma: float = 0.99
    """discount factor per HLC step (one tripod step)"""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor"""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic(s)"""
    adam_betas: tuple[float, float] = (0.9, 0.999)
    """Adam momentum factors beta1, beta2 (actor and critics)"""
    tau: float = 0.005
    """soft target update rate: target <- tau * online + (1 - tau) * target"""
    hidden: tuple[int, ...] = (256, 256, 256)
    """hidden layer widths of actor and critic; len(hidden) + 1 linear layers"""
    ou_mu: float = 0.0
    """Ornstein-Uhlenbeck exploration noise: mean (action units, [-1, 1] scale)"""
    ou_theta: float = 0.15
    """Ornstein-Uhlenbeck exploration noise: pull towards the mean per HLC step"""
    ou_sigma: float = 0.2
    """Ornstein-Uhlenbeck exploration noise: sd of the per-step increment"""
    input_noise: float = 0.01
    """sd of Gaussian noise on the actor's input (raw observation units, m) while training"""
    output_noise: float = 0.01
    """sd of Gaussian noise on the actor's output (action units) while training"""
    twin_critics: bool = False
    """TD3: two critics, the target is the smaller of their target values"""
    policy_delay: int = 1
    """critic updates per actor (and target network) update; TD3 uses 2"""
    target_noise: float = 0.0
    """TD3 target policy smoothing: sd of the noise on the target action (0 = off)"""
    target_noise_clip: float = 0.5
    """TD3 target policy smoothing: the noise is clipped to +-this"""
    updates_per_transition: float = 1.0
    """gradient (critic) updates per collected transition; the paper does one per env step"""
    demo_transitions: int = 0
    """transitions of the planner baseline collected before training into a permanent demonstration
    memory (DDPGfD, Vecerik et al. 2017); 0: none, as in the paper"""
    demo_noise: float = 0.1
    """sd of the Gaussian noise on the planner's actions while collecting demonstrations, so that
    they cover more than one path (action units)"""
    demo_fraction: float = 0.25
    """share of every batch drawn from the demonstration memory"""
    teacher: str = "planner"
    """the baseline that makes the demonstrations and labels: ``planner`` (round every obstacle),
    ``planner-step`` (steps over the low ones), or either with ``-local`` (sees only what the height
    map shows); see ``hexsandbox.controllers.policies``"""
    label_every: int = 0
    """every this many vector steps the teacher is asked what it would do in the states the learner
    is in, and the answers are stored with the transitions as behaviour-cloning targets (DAgger,
    Ross et al. 2011); 0: never"""
    bc_weight: float = 0.0
    """weight of the behaviour-cloning term (squared action error on demonstration samples) in the
    actor loss; with it the Q term is divided by the batch's mean |Q| (TD3+BC, Fujimoto & Gu 2021)
    so that the weight does not depend on the reward scale; 0: the plain DDPG/TD3 actor loss"""
    pretrain_updates: int = 0
    """gradient updates on the demonstrations alone before the first env step"""
    learning_starts: int = 1000
    """transitions in the replay memory before the first update (the actor explores meanwhile)"""
    checkpoint_every_s: float = 120.0
    """wall-clock seconds between checkpoint.pt writes"""
    log_every_s: float = 10.0
    """wall-clock seconds between 'train' lines (losses, steps/s) in metrics.jsonl"""
    best_window: int = 50
    """best.pt is the policy with the highest mean training return over this many last episodes
    (unless ``eval_every_s`` is set)"""
    low_gain: float = 0.0
    """the networks see each height-map cell ``h`` as ``h + low_gain * min(h, 0.1 m)`` (before the fixed
    scaling; ``hexsandbox.learning.ddpg.scaled``): with the plain scaling a low obstacle (0.04-0.10 m) is a
    tenth of a tall one's input, and the policies put their feet on them; 0: off"""
    foothold_weight: float = 0.0
    """weight of the foothold term in the actor loss: for each swing foothold of the actor's action,
    how far it lies inside ``foothold_margin`` of an obstacle of the observation's fine height map
    (a signed distance, [m]; ``hexsandbox.learning.ddpg.FootholdTerm``), summed over the three legs, and how
    far inside ``foothold_spacing`` of another foot. Footholds on an obstacle or too close are clashes
    that the world knows before the step starts, and this term gives the actor their exact gradient
    instead of leaving them to the critic; 0: off"""
    foothold_margin: float = 0.08
    """clearance [m] from the nearest obstacle cell's centre below which the foothold term is paid: the
    foot's radius (0.03 m), half a cell (0.025 m) and 0.025 m to spare"""
    foothold_spacing: float = 0.18
    """distance [m] below which the foothold term is paid for a swing foothold and another foot: the
    world's minimum of 0.15 m and 0.03 m to spare"""
    foothold_probes: bool = False
    """with ``foothold_weight``: the term is paid on probe states too, the batch's observations with a
    random block painted under one of the actor's own footholds (``FootholdTerm.probes``); a foot
    on an obstacle is rare in the replay memory, so the actor seldom learns there to move it"""
    foothold_correction: float = 0.0
    """> 0: the actor ends in a foothold correction (``hexsandbox.learning.ddpg.FootholdCorrection``): each
    swing foothold within this clearance [m] of an obstacle cell of the observation's fine height
    map, within ``foothold_correction_tall`` of a tall one (> 0.1 m), or within ``foothold_spacing``
    of another foot, moves to the nearest point the action can ask for that is clear and keeps the
    body's target inside both support triangles; the policy file carries it. The critic sees the
    corrected actions, the cloning and foothold terms the network's own. 0.12 = 0.08 m from the
    obstacle's edge (as the stepping planner keeps) and a cell's half-diagonal; 0: off"""
    foothold_correction_tall: float = 0.25
    """the foothold correction's clearance [m] from a tall obstacle's cells (> 0.1 m): the legs slope
    up toward the body and touch a tall obstacle long before the foot does (at most 0.3 m, the reach
    of ``FootholdTerm.clearance``)"""
    mirror: bool = False
    """replace each sample of every batch, with probability 1/2, by its left-right mirror image
    (``hexsandbox.core.obs.mirror_layout``): the robot is symmetric, so this doubles the data for free"""
    eval_every_s: float = 0.0
    """wall-clock seconds between validations of the noise-free actor on ``eval_episodes`` held-out
    maps (``hexsandbox.evaluation.suite.validation_maps``); with it best.pt is the policy of the best
    validation (success rate minus clash rate). 0: no validation"""
    eval_episodes: int = 32
    """episodes of each validation"""

    def __post_init__(self) -> None:
        positive = ("num_envs", "buffer_size", "batch_size", "policy_delay", "best_window", "eval_episodes")
        if not 0.0 <= self.demo_fraction <= 1.0:
            raise ValueError(f"LearnerConfig.demo_fraction must be in [0, 1], got {self.demo_fraction}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"LearnerConfig.teacher must be one of {TEACHERS}, got {self.teacher!r}")
        for field in ("demo_transitions", "pretrain_updates", "label_every"):
            if getattr(self, field) < 0:
                raise ValueError(f"LearnerConfig.{field} must be >= 0, got {getattr(self, field)}")
        for field in positive:
            if getattr(self, field) < 1:
                raise ValueError(f"LearnerConfig.{field} must be >= 1, got {getattr(self, field)}")
        if self.learning_starts > self.buffer_size:
            raise ValueError(
                f"LearnerConfig.learning_starts {self.learning_starts} > buffer_size {self.buffer_size}"
            )
        if self.batch_size > self.buffer_size:
            raise ValueError(f"LearnerConfig.batch_size {self.batch_size} > buffer_size {self.buffer_size}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"LearnerConfig.gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"LearnerConfig.tau must be in (0, 1], got {self.tau}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"LearnerConfig.hidden must be non-empty positive widths, got {self.hidden}")
        if self.updates_per_transition <= 0.0:
            raise ValueError(
                f"LearnerConfig.updates_per_transition must be > 0, got {self.updates_per_transition}"
            )
        noises = ("ou_sigma", "input_noise", "output_noise", "target_noise", "target_noise_clip")
        noises += ("demo_noise", "bc_weight", "eval_every_s", "foothold_weight", "foothold_margin")
        noises += ("foothold_spacing", "low_gain", "foothold_correction")
        for field in noises:
            if getattr(self, field) < 0.0:
                raise ValueError(f"LearnerConfig.{field} must be >= 0, got {getattr(self, field)}")
        if not 0.0 < self.foothold_correction_tall <= 0.3 or self.foothold_correction > 0.3:
            raise ValueError(
                "LearnerConfig: foothold_correction and foothold_correction_tall must be at most 0.3 m "
                f"(the reach of the clearance), and the tall one > 0; got {self.foothold_correction}, "
                f"{self.foothold_correction_tall}"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LearnerConfig:
        """Inverse of ``to_dict``; unknown keys are refused by name."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"LearnerConfig: unknown field(s) {unknown}")
        values = dict(data)
        for key in ("adam_betas", "hidden"):
            if key in values:
                values[key] = tuple(values[key])
        return cls(**values)


PAPER = LearnerConfig(
    name="paper",
    num_envs=1,
    buffer_size=10_000,
    batch_size=128,
    gamma=0.99,
    actor_lr=1e-4,
    critic_lr=1e-3,
    adam_betas=(0.9, 0.999),
    ou_mu=0.0,
    ou_theta=0.15,
    ou_sigma=0.2,
    input_noise=0.01,
    output_noise=0.01,
    twin_critics=False,
    policy_delay=1,
    target_noise=0.0,
    updates_per_transition=1.0,
)
"""DDPG exactly as the paper (§VI), one world, one update per env step."""

FAST = dataclasses.replace(
    PAPER,
    name="fast",
    num_envs=16,
    buffer_size=100_000,
    twin_critics=True,
    policy_delay=2,
    target_noise=0.2,
    target_noise_clip=0.5,
    ou_sigma=0.1,
    updates_per_transition=0.25,
    learning_starts=5000,
)
"""TD3 for a small CPU machine: 16 worlds in parallel, a replay of 100k (about 1.4 GB of float32
observations), one critic update per 4 transitions (an update of batch 128 takes ~25 ms on one
busy core, the 16 worlds ~3 ms per transition), 5000 transitions before the first update. OU sigma
is halved: with the paper's 0.2 (stationary sd 0.38 of the action range) random footholds made
the robot unsafe (footholds too close) within ~30 steps even on empty maps; with 0.1, none of 16
worlds clashed in 150 steps. Learning rates, batch and networks are the paper's."""

DEMO = dataclasses.replace(
    FAST,
    name="demo",
    demo_transitions=30_000,
    demo_fraction=0.25,
    bc_weight=2.5,
    pretrain_updates=5000,
    learning_starts=2000,
)
"""``fast`` started from demonstrations: 30k transitions of the planner baseline (with action noise)
kept for good in a demonstration memory, a quarter of every batch drawn from it, a behaviour-cloning
term in the actor loss (TD3+BC's weight 2.5) and 5000 updates on the demonstrations before the
first env step. The policy then learns by TD3 what the planner cannot teach it: the planner walks
round every obstacle, stepping over the low ones earns more eq.-1 reward."""

DAGGER = dataclasses.replace(
    DEMO,
    name="dagger",
    teacher="planner",
    label_every=2,
    demo_noise=0.05,
    bc_weight=5.0,
    updates_per_transition=0.5,
    eval_every_s=240.0,
    eval_episodes=48,
)
"""``demo`` with the teacher asked, every second vector step, what it would do in the states the
learner is in (DAgger): the actor's
behaviour-cloning term then covers the states its own mistakes lead to, not only the teacher's
path, while the critic still learns eq. 1 or eq. 2 from everything the learner does. Cloning
weighs twice as much as in ``demo`` and there are twice the updates per transition (the labels
make every update worth more than a noisy TD target). A quarter of every batch still comes from
the demonstrations, with half ``demo``'s action noise. Every 4 minutes the noise-free actor is
validated on 48 held-out maps (5-8 s each in a 60-minute run on this machine), and best.pt is
the best validation: the training return, earned with exploration noise, picked policies that
clashed more without it (in two runs without validation best.pt clashed in 0.32 and 0.30 of the
suite, final.pt in 0.20).

The teacher is the ``planner``, which walks round every obstacle with the body at least 0.95 m from
it, so that the learner's imprecision (its footholds are a few cm off the teacher's) rarely puts a
foot on one. ``--teacher planner-step`` (which steps over the low obstacles) makes a better
teacher on paper (suite success 0.99 against 0.96) but a fragile one: with noise of sd 0.1 on its
actions its clash rate went from 0.05 to 0.69 (the planner's from 0.00 to 0.09; 32 suite episodes,
exact IK), and a learner
taught by it put its front feet on the obstacles it was crossing (0.66 clash after 15 min)."""

CONFIGS: dict[str, LearnerConfig] = {c.name: c for c in (PAPER, FAST, DEMO, DAGGER)}


def get_config(name: str) -> LearnerConfig:
    """The preset called ``name``; an unknown name is refused with the list of presets."""
    if name not in CONFIGS:
        raise ValueError(f"unknown learner config {name!r}; choose one of {sorted(CONFIGS)}")
    return CONFIGS[name]
