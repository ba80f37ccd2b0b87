"""The one typed configuration of HLC training, its presets, and the strict parsing of overrides.

``TrainConfig`` has six sections: ``algo`` (DDPG / TD3 and cloning), ``runner`` (worlds, logging,
checkpoints), ``teacher`` (demonstrations and DAgger labels), ``shaping`` (the foothold term of the
actor's loss), ``validation`` (held-out maps, best.pt) and ``policy`` (what the policy file carries:
the network's widths, its input gain, its safety layer). One code path serves DDPG and TD3 (as in
Stable-Baselines3): DDPG is TD3 with one critic (``twin_critics=False``), the actor updated after
every critic update (``policy_delay=1``) and no target policy smoothing (``target_noise=0``).

The paper's numbers (§VI: batch 128, replay 10k, Adam 1e-4 / 1e-3 with betas (0.9, 0.999),
gamma 0.99, OU noise mu 0 / theta 0.15 / sigma 0.2, Gaussian noise sd 0.01 on the network's input
and output, 4-layer FC networks) live in ``PAPER`` below and nowhere else. The paper is silent on
the soft target update rate, the hidden widths and the warm-up; the choices are tau 0.005 (the
usual DDPG/TD3 value), three hidden layers of 256 (4 linear layers) and 1000 transitions before
the first update.

Overrides (``hexsandbox train --set FIELD=VALUE``, the API, the page) name a field as
``section.field`` or by its bare name (every bare name is unique), and VALUE is parsed by the
field's type: a bool is ``true``/``false`` (also ``1``/``0``, ``yes``/``no``), an int refuses
``2.5``, a tuple is ``256,256`` or ``[256, 256]``; anything else is refused naming the field.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import json
import math
import typing
from dataclasses import dataclass, field
from typing import Any

from hexsandbox.controllers.footholds import CELL_PAD
from hexsandbox.controllers.planner import PLANNERS as TEACHERS
from hexsandbox.controllers.policies import SHIPPED
from hexsandbox.controllers.safety import MAX_MARGIN, FootholdCorrectionConfig
from hexsandbox.world.perception import PERCEPTIONS

METHODS = ("ddpg", "clone", "ppo")  # algo.method
ARCHS = ("mlp", "cells", "stance")  # policy.arch
ARCHS_OF = {"ddpg": ("mlp",), "clone": ("cells", "stance"), "ppo": ("stance",)}  # what each method trains
TRAIN_MAPS = ("random", "families")  # runner.maps


def _at_least(section: object, low: float, *names: str) -> None:
    for name in names:
        value = getattr(section, name)
        if value < low:
            raise ValueError(f"{type(section).__name__}.{name} must be >= {low:g}, got {value}")


@dataclass(frozen=True)
class AlgoConfig:
    """The learning algorithm: DDPG or TD3, with an optional behaviour-cloning term; or cloning alone."""

    method: str = "ddpg"
    """``ddpg``: DDPG / TD3 (``hexsandbox.learning.ddpg``), the paper's; ``clone``: DAgger with a
    cross-entropy loss over candidate footholds (``hexsandbox.learning.clone``), for
    ``policy.arch = cells``; ``ppo``: PPO on the stance network's masked categorical
    (``hexsandbox.learning.ppo``, section ``ppo``), for ``policy.arch = stance``"""
    clone_sigma: float = 0.03
    """``clone``: sd [m] of the Gaussian target round the teacher's foothold over the candidates"""
    turn_weight: float = 0.0
    """``clone``: how much more a sample counts the farther its target lies off the heading: weight
    ``1 + turn_weight |bearing| / pi`` (the target straight behind counts ``1 + turn_weight`` times one
    straight ahead); 0: all alike"""

    buffer_size: int = 10_000
    """replay memory D: the most recent transitions kept [transitions]"""
    batch_size: int = 128
    """transitions per gradient update"""
    gamma: float = 0.99
    """discount factor per HLC step (one tripod step)"""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor"""
    actor_lr_final: float = -1.0
    """``clone``: where the actor's learning rate ends, reached along a half cosine over the run's
    budget (``--minutes`` and/or ``--episodes``: the share used so far, the larger of the two);
    negative: constant ``actor_lr``"""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic(s)"""
    stance_lr: float = 3e-4
    """``policy.arch = stance``: Adam learning rate of the stance score and of stepping in place's
    (the per-leg scores learn at ``actor_lr``)"""
    shield_weight: float = 0.0
    """``clone``, ``policy.arch = stance``: weight of the shield's refusals taught, minus the log of
    the probability the network's scores give, over its whole choice set, to the stances the
    shield's stance rules pass (as ``ppo.shield_coef``): so that its own choice, without the
    shield, is one the shield would pass; 0: only the cloning loss's own push"""
    shield_robot: bool = False
    """``clone``, ``policy.arch = stance``: the refusals taught (and the cloning target) also leave
    out the stances the shield's robot check refuses (a leg or the body against a tall obstacle, a
    leg out of its workspace) among those ranked above the best one it passes, the ones acting would
    have taken without it; False: the stance rules' refusals only"""
    unshielded: float = 0.0
    """``clone``, ``policy.arch = stance``: the share of the worlds, drawn afresh every step, in which
    the learner acts as ``--no-shield`` does (its own best stance among those its foothold mask
    allows, without the stance and robot checks), so that DAgger's data holds the states the
    network walks into on its own, the shield's refusals taught in them; 0: always with the shield"""
    adam_betas: tuple[float, float] = (0.9, 0.999)
    """Adam momentum factors beta1, beta2 (actor and critics)"""
    tau: float = 0.005
    """soft target update rate: target <- tau * online + (1 - tau) * target"""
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
    """gradient (critic) updates per collected transition; the paper does one per env step; 0 for
    ``ppo``, which learns on its own rollouts"""
    learning_starts: int = 1000
    """transitions in the replay memory before the first update (the actor explores meanwhile)"""
    bc_weight: float = 0.0
    """weight of the behaviour-cloning term (squared action error on samples with a teacher's action)
    in the actor loss; with it the Q term is divided by the batch's mean |Q| (TD3+BC, Fujimoto & Gu
    2021) so that the weight does not depend on the reward scale; 0: the plain DDPG/TD3 actor loss"""
    mirror: bool = False
    """replace each sample of every batch, with probability 1/2, by its left-right mirror image
    (``hexsandbox.core.obs.mirror_layout``): the robot is symmetric, so this doubles the data"""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"AlgoConfig.method must be one of {METHODS}, got {self.method!r}")
        if self.clone_sigma <= 0.0:
            raise ValueError(f"AlgoConfig.clone_sigma must be > 0, got {self.clone_sigma}")
        if self.turn_weight < 0.0:
            raise ValueError(f"AlgoConfig.turn_weight must be >= 0, got {self.turn_weight}")
        _at_least(self, 1, "buffer_size", "batch_size", "policy_delay")
        _at_least(self, 0, "learning_starts", "ou_sigma", "input_noise", "output_noise", "target_noise",
                  "target_noise_clip", "bc_weight", "actor_lr", "critic_lr", "stance_lr",
                  "shield_weight")  # fmt: skip
        if not 0.0 <= self.unshielded <= 1.0:
            raise ValueError(f"AlgoConfig.unshielded must be in [0, 1], got {self.unshielded}")
        if self.actor_lr_final > self.actor_lr:
            raise ValueError(
                f"AlgoConfig.actor_lr_final {self.actor_lr_final} > actor_lr {self.actor_lr}: "
                "the rate only decays"
            )
        if self.actor_lr_final >= 0.0 and self.method != "clone":
            raise ValueError("AlgoConfig.actor_lr_final (a decaying rate) is for method clone only")
        if self.learning_starts > self.buffer_size:
            raise ValueError(
                f"AlgoConfig.learning_starts {self.learning_starts} > buffer_size {self.buffer_size}"
            )
        if self.batch_size > self.buffer_size:
            raise ValueError(f"AlgoConfig.batch_size {self.batch_size} > buffer_size {self.buffer_size}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"AlgoConfig.gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"AlgoConfig.tau must be in (0, 1], got {self.tau}")
        if not all(0.0 <= b < 1.0 for b in self.adam_betas):
            raise ValueError(f"AlgoConfig.adam_betas must be in [0, 1), got {self.adam_betas}")
        if (self.updates_per_transition <= 0.0) != (self.method == "ppo"):
            raise ValueError(
                f"AlgoConfig.updates_per_transition must be > 0 (0 for method ppo), got "
                f"{self.updates_per_transition} with method {self.method!r}"
            )


@dataclass(frozen=True)
class RunnerConfig:
    """How the run collects experience and records itself."""

    num_envs: int = 1
    """worlds stepping in parallel (one vector env); each vector step gives num_envs transitions"""
    checkpoint_every_s: float = 120.0
    """wall-clock seconds between checkpoint.pt writes"""
    log_every_s: float = 10.0
    """wall-clock seconds between 'train' lines (losses, steps/s) in metrics.jsonl"""
    best_window: int = 50
    """best.pt is the policy with the highest mean training return over this many last episodes
    (unless ``validation.eval_every_s`` is set)"""
    maps: str = "random"
    """the training maps (unless ``--maps`` gives files): ``random`` (``hexsandbox.core.maps.random_map``,
    the paper's kind) or ``families`` (``hexsandbox.core.families``: corridors, dead ends, low
    fields, wall gaps, forests, ... drawn in turn)"""
    perception: str = "exact"
    """what the policy sees, in training and in validation: ``exact`` (the true height map) or
    ``noisy`` (``hexsandbox.world.perception``: a body camera placed by a drifting pose estimate, its
    memory of the places seen), to train for the sim-to-real gap"""

    def __post_init__(self) -> None:
        if self.maps not in TRAIN_MAPS:
            raise ValueError(f"RunnerConfig.maps must be one of {TRAIN_MAPS}, got {self.maps!r}")
        if self.perception not in PERCEPTIONS:
            raise ValueError(f"RunnerConfig.perception must be one of {PERCEPTIONS}, got {self.perception!r}")
        _at_least(self, 1, "num_envs", "best_window")
        _at_least(self, 0, "checkpoint_every_s", "log_every_s")


LOOKAHEAD = "lookahead"  # the teacher that is the learner's own network looked ahead in the world


@dataclass(frozen=True)
class TeacherConfig:
    """The baseline that teaches: demonstrations before training, labels during it."""

    name: str = "planner"
    """``planner`` (round every obstacle), ``planner-step`` (steps over the low ones), or either with
    ``-local`` (sees only what the height map shows); see ``hexsandbox.controllers.planner``; a
    learned policy (a shipped name or a ``.pt`` file: distillation); or ``lookahead``, the learner's
    own stance network looked ahead in the world (``hexsandbox.learning.lookahead``: policy
    improvement on eq. 1)"""
    demo_transitions: int = 0
    """transitions of the teacher collected before training into a permanent demonstration memory
    (DDPGfD, Vecerik et al. 2017); 0: none, as in the paper"""
    demo_noise: float = 0.1
    """sd of the Gaussian noise on the teacher's actions while collecting demonstrations, so that
    they cover more than one path (action units)"""
    demo_fraction: float = 0.25
    """share of every batch drawn from the demonstration memory"""
    label_every: int = 0
    """every this many vector steps the teacher is asked what it would do in the states the learner
    is in, and the answers are stored with the transitions as behaviour-cloning targets (DAgger,
    Ross et al. 2011); 0: never"""
    pretrain_updates: int = 0
    """gradient updates on the demonstrations alone before the first env step"""
    mix: float = 0.0
    """share of the steps (each world, each step) in which the world gets the teacher's label instead
    of the learner's action (DAgger's beta): the memory then holds the teacher's own paths beside the
    learner's mistakes; needs ``label_every = 1``; 0: the learner always acts"""

    lookahead_candidates: int = 4
    """teacher ``lookahead``: the stances tried in each state, the network's best-scoring ones that
    the shield allows (``hexsandbox.learning.lookahead``)"""
    lookahead_horizon: int = 12
    """teacher ``lookahead``: steps of each branch (the tried stance, then the network's own)"""
    lookahead_margin: float = 0.05
    """teacher ``lookahead``: how much more of eq. 1 another stance's branch must earn than the
    network's own choice's to be the label"""
    lookahead_anchor: str = ""
    """teacher ``lookahead``: a policy (as ``--policy``: ``cells``, a planner, a file) whose answer is
    the label where no stance beat the network's own; "": the network's own choice"""

    def __post_init__(self) -> None:
        if not 0.0 <= self.mix <= 1.0:
            raise ValueError(f"TeacherConfig.mix must be in [0, 1], got {self.mix}")
        if self.mix > 0.0 and self.label_every != 1:
            raise ValueError("TeacherConfig.mix needs label_every = 1 (a label at every step)")
        known = self.name in TEACHERS or self.name in SHIPPED or self.name == LOOKAHEAD
        if not known and not self.name.endswith(".pt"):
            raise ValueError(
                f"TeacherConfig.name must be one of {TEACHERS}, a shipped policy ({', '.join(SHIPPED)}), "
                f"{LOOKAHEAD!r} or a policy file (.pt), got {self.name!r}"
            )
        _at_least(self, 1, "lookahead_candidates", "lookahead_horizon")
        _at_least(self, 0, "demo_transitions", "demo_noise", "label_every", "pretrain_updates")
        if not 0.0 <= self.demo_fraction <= 1.0:
            raise ValueError(f"TeacherConfig.demo_fraction must be in [0, 1], got {self.demo_fraction}")


@dataclass(frozen=True)
class ShapingConfig:
    """The foothold term of the actor's loss (``hexsandbox.learning.ddpg.FootholdTerm``)."""

    foothold_weight: float = 0.0
    """weight of the foothold term: for each swing foothold of the actor's action, how far it lies
    inside ``foothold_margin`` of an obstacle of the observation's fine height map (a signed
    distance, [m]), summed over the three legs, and how far inside ``foothold_spacing`` of another
    foot. Footholds on an obstacle or too close are clashes that the world knows before the step
    starts, and this term gives the actor their exact gradient; 0: off"""
    foothold_margin: float = 0.08
    """clearance [m] from the nearest obstacle cell's centre below which the term is paid: the
    foot's radius (0.03 m), half a cell (0.025 m) and 0.025 m to spare"""
    foothold_spacing: float = 0.18
    """distance [m] below which the term is paid for a swing foothold and another foot: the world's
    minimum of 0.15 m and 0.03 m to spare"""
    foothold_probes: bool = False
    """with ``foothold_weight``: the term is paid on probe states too, the batch's observations with a
    random block painted under one of the actor's own footholds (``FootholdTerm.probes``)"""

    def __post_init__(self) -> None:
        _at_least(self, 0, "foothold_weight", "foothold_margin", "foothold_spacing")


@dataclass(frozen=True)
class ValidationConfig:
    """Validation of the noise-free policy on held-out maps (``hexsandbox.evaluation.suite``)."""

    eval_every_s: float = 0.0
    """wall-clock seconds between validations on ``eval_episodes`` held-out maps; with it best.pt is
    the policy of the best validation (success rate minus clash rate). 0: no validation"""
    eval_every_steps: int = 0
    """env steps between validations; above 0 it replaces ``eval_every_s`` (and validates even where
    that is 0), so that a run picks the same best.pt on any machine. 0: validate by ``eval_every_s``"""
    eval_episodes: int = 32
    """episodes of each validation"""

    def __post_init__(self) -> None:
        _at_least(self, 0, "eval_every_s")
        _at_least(self, 0, "eval_every_steps")
        _at_least(self, 1, "eval_episodes")


@dataclass(frozen=True)
class PPOConfig:
    """PPO's settings (``algo.method = ppo``, ``hexsandbox.learning.ppo``); ``algo`` gives gamma,
    the learning rates (actor, critic) and Adam's betas."""

    rollout: int = 64
    """vector steps of every world between updates (a rollout: ``rollout * num_envs`` env steps)"""
    epochs: int = 4
    """passes over each rollout"""
    minibatch: int = 256
    """samples per gradient step"""
    clip_range: float = 0.2
    """the surrogate's clip of the probability ratio, 1 +- this"""
    gae_lambda: float = 0.95
    """GAE's lambda"""
    entropy_coef: float = 0.003
    """weight of the entropy bonus"""
    value_coef: float = 0.5
    """weight of the value loss"""
    max_grad_norm: float = 0.5
    """gradients are clipped to this norm"""
    target_kl: float = 0.02
    """a rollout's epochs stop once the approximate KL passes 1.5 times this"""
    value_warmup: int = 2
    """rollouts that train the critic alone first"""
    shield_coef: float = 0.1
    """weight of the loss that teaches the network the shield's refusals (``hexsandbox.learning.ppo``)"""

    def __post_init__(self) -> None:
        _at_least(self, 1, "rollout", "epochs", "minibatch")
        _at_least(self, 0, "clip_range", "entropy_coef", "value_coef", "max_grad_norm", "target_kl",
                  "value_warmup", "shield_coef")  # fmt: skip
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"PPOConfig.gae_lambda must be in [0, 1], got {self.gae_lambda}")


@dataclass(frozen=True)
class PolicyConfig:
    """What the policy file carries besides the weights: the architecture and the safety layer."""

    arch: str = "mlp"
    """``mlp``: the paper's fully connected actor (``hexsandbox.controllers.networks.Actor``);
    ``cells``: a convolutional actor that scores each swing leg's candidate footholds and takes the
    best one its observation allows (``CellActor``; trained by ``algo.method = clone``);
    ``stance``: the same per-leg scores and a learned score over whole stances, inside the shield
    (``hexsandbox.controllers.stance_net``; trained by ``algo.method = ppo``; ``cell_margin``,
    ``cell_margin_tall`` and ``cell_spacing`` are its shield's foothold margins)"""
    action_range: float = 0.0
    """``mlp``: the largest foothold offset [m] from the nominal stance the actor outputs along each
    axis, its tanh scaled to it (``hexsandbox.controllers.networks.action_gain``; exploration noise is
    in its units). The paper (§VI): "The value of output actions of the network are in range of
    [-0.1, 0.1]". 0: the env's whole range (``ACTION_SCALE``: 0.40 m along the body, 0.25 m across)"""
    hidden: tuple[int, ...] = (256, 256, 256)
    """hidden layer widths of actor and critic (``cells``: of the actor's fully connected head);
    len(hidden) + 1 linear layers"""
    cell_margin: int = 1
    """``cells``: a candidate is refused when a cell holding an obstacle lies within this many cells
    (0.05 m each, a square block) of its own"""
    cell_margin_tall: int = 3
    """``cells``: the same for the cells of tall obstacles (> 0.1 m)"""
    cell_spacing: float = 0.18
    """``cells``: a candidate is refused closer than this [m] to a standing foot"""
    cell_leg_check: bool = False
    """``cells``: a candidate is also refused when the leg's line from its hip to it passes over a
    tall obstacle (``FootholdCells``)"""
    low_gain: float = 0.0
    """the networks see each height-map cell ``h`` as ``h + low_gain * min(h, 0.1 m)`` (before the fixed
    scaling; ``hexsandbox.controllers.networks.scaled``): with the plain scaling a low obstacle
    (0.04-0.10 m) is a tenth of a tall one's input; 0: off"""
    foothold_correction: float = 0.0
    """> 0: the actor is trained, and runs, inside the foothold correction
    (``hexsandbox.controllers.safety``) with this clearance [m] from any obstacle cell; the critic
    sees the corrected actions, the cloning and foothold terms the network's own; 0: off"""
    foothold_correction_tall: float = 0.25
    """the correction's clearance [m] from a tall obstacle's cells (> 0.1 m)"""
    foothold_correction_spacing: float = 0.18
    """the correction's distance [m] between a swing foothold and every other foot"""

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"PolicyConfig.arch must be one of {ARCHS}, got {self.arch!r}")
        if not 0 <= self.cell_margin <= self.cell_margin_tall <= CELL_PAD:
            raise ValueError(
                f"PolicyConfig: need 0 <= cell_margin <= cell_margin_tall <= {CELL_PAD}, got "
                f"{self.cell_margin}, {self.cell_margin_tall}"
            )
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"PolicyConfig.hidden must be non-empty positive widths, got {self.hidden}")
        _at_least(self, 0, "low_gain", "foothold_correction", "action_range")
        if self.action_range > 0.0 and self.arch != "mlp":
            raise ValueError(f"PolicyConfig.action_range is for arch 'mlp', not {self.arch!r}")
        if self.foothold_correction > MAX_MARGIN:
            raise ValueError(
                f"PolicyConfig.foothold_correction must be at most {MAX_MARGIN:g} m (the reach of the "
                f"clearance), got {self.foothold_correction}"
            )
        # The safety layer checks its own margins, whether it is on or not (off: with its default margin).
        FootholdCorrectionConfig(margin=self.foothold_correction or FootholdCorrectionConfig().margin,
                                 tall_margin=self.foothold_correction_tall,
                                 spacing=self.foothold_correction_spacing)  # fmt: skip

    @property
    def correction(self) -> FootholdCorrectionConfig | None:
        """The safety layer's settings, or None when ``foothold_correction`` is 0."""
        if self.foothold_correction <= 0.0:
            return None
        return FootholdCorrectionConfig(margin=self.foothold_correction,
                                        tall_margin=self.foothold_correction_tall,
                                        spacing=self.foothold_correction_spacing)  # fmt: skip


@dataclass(frozen=True)
class TrainConfig:
    """Everything the HLC learner and its training loop need, besides the env's own options."""

    name: str
    """preset name, stored in checkpoints and metrics"""
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        if self.policy.arch not in ARCHS_OF[self.algo.method]:
            raise ValueError(
                f"algo.method {self.algo.method!r} with policy.arch {self.policy.arch!r}: the methods train "
                + "; ".join(f"{m}: {' or '.join(a)}" for m, a in ARCHS_OF.items())
            )
        taught = self.teacher.label_every > 0 or self.teacher.demo_transitions > 0
        if self.algo.method == "clone" and not taught:
            raise ValueError(
                "algo.method clone needs a teacher: teacher.label_every or teacher.demo_transitions"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dict (tuples become lists)."""
        return dataclasses.asdict(self)

    def with_fields(self, **values: Any) -> TrainConfig:
        """This config with fields changed by bare name (``teacher`` for ``teacher.name``), each
        value checked against its field's type, e.g. ``PAPER.with_fields(num_envs=4, hidden=(64,))``."""
        changes: dict[str, dict[str, Any]] = {}
        for key, value in values.items():
            section, name = field_of(key)
            kind = typing.get_type_hints(SECTIONS[section])[name]
            changes.setdefault(section, {})[name] = _from_json(value, kind, f"{section}.{name}")
        return _replace(self, changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of ``to_dict``, every value checked against its field's type. Also reads the flat
        dicts of runs made before the sections (``{"name": ..., "batch_size": ..., ...}``). Unknown
        keys are refused by name."""
        if not isinstance(data, dict) or not isinstance(data.get("name"), str):
            raise ValueError(f"TrainConfig: a dict with a string 'name' expected, got {data!r}")
        nested: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        for key, value in data.items():
            if key == "name":
                continue
            if key in SECTIONS and isinstance(value, dict):
                for sub, v in value.items():
                    nested[key][field_of(f"{key}.{sub}")[1]] = v
            else:  # a flat (pre-section) key
                section, name = field_of(key)
                nested[section][name] = value
        sections = {}
        for section, values in nested.items():
            kind = SECTIONS[section]
            hints = typing.get_type_hints(kind)
            typed = {k: _from_json(v, hints[k], f"{section}.{k}") for k, v in values.items()}
            sections[section] = kind(**typed)
        return cls(name=data["name"], **sections)


SECTIONS: dict[str, type] = {f.name: f.default_factory for f in dataclasses.fields(TrainConfig)
                             if f.name != "name"}  # fmt: skip
FIELDS: dict[str, tuple[str, str]] = {
    f.name: (section, f.name)
    for section, kind in SECTIONS.items()
    for f in dataclasses.fields(kind)
    if (section, f.name) != ("teacher", "name")
}
"""bare field name -> (section, field): every bare name is unique"""
ALIASES = {"teacher": ("teacher", "name")}  # flat names of runs made before the sections


def field_of(key: str) -> tuple[str, str]:
    """``(section, field)`` of ``section.field`` or a bare field name; unknown names are refused."""
    section, dot, name = key.rpartition(".")
    if dot:
        kind = SECTIONS.get(section)
        if kind is None or name not in {f.name for f in dataclasses.fields(kind)}:
            raise ValueError(f"TrainConfig has no field {key!r}")
        return section, name
    if key in ALIASES:
        return ALIASES[key]
    if key not in FIELDS:
        raise ValueError(f"TrainConfig has no field {key!r}; fields: {', '.join(sorted(FIELDS))}")
    return FIELDS[key]


def _from_json(value: Any, kind: Any, where: str) -> Any:
    """``value`` (as JSON gives it) as type ``kind``: bools are bools, ints are ints (a float with a
    fraction is refused), floats are finite, tuples have their length and element type."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            raise ValueError(f"{where} must have {len(args)} values, got {value!r}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_from_json(v, a, f"{where}[{i}]") for i, (v, a) in pairs)
    raise TypeError(f"{where}: no parser for type {kind!r}")  # a new field type: add it here


_BOOLS = {"true": True, "1": True, "yes": True, "on": True,
          "false": False, "0": False, "no": False, "off": False}  # fmt: skip


def _from_text(text: str, kind: Any, where: str) -> Any:
    """A command-line VALUE as type ``kind`` (see the module docstring)."""
    if kind is bool:
        if text.strip().lower() not in _BOOLS:
            raise ValueError(f"{where} must be true or false, got {text!r}")
        return _BOOLS[text.strip().lower()]
    if kind is str:
        return text
    if typing.get_origin(kind) is tuple:
        body = text.strip()
        if body.startswith("["):
            try:
                items = json.loads(body)
            except json.JSONDecodeError:
                raise ValueError(f"{where} must be a list like [256, 256], got {text!r}") from None
        else:
            items = [t for t in body.strip("()").split(",") if t.strip()]
        if not isinstance(items, list):
            raise ValueError(f"{where} must be a list like 256,256, got {text!r}")
        return _from_json([_number(str(t), where) for t in items], kind, where)
    return _from_json(_number(text, where), kind, where)


def _number(text: str, where: str) -> int | float:
    try:
        value = json.loads(text.strip().replace("_", ""))
    except json.JSONDecodeError:
        raise ValueError(f"{where} must be a number, got {text!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where} must be a number, got {text!r}")
    return value


def override(config: TrainConfig, items: list[str]) -> TrainConfig:
    """``config`` with ``FIELD=VALUE`` items applied, each VALUE parsed by its field's type. An
    unknown field, a value of the wrong type, a field set twice or a value the config refuses is a
    ``ValueError`` naming the field."""
    changes: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        if key == "name":
            raise ValueError("--set cannot rename the preset")
        section, name = field_of(key)
        if name in changes.get(section, {}):
            raise ValueError(f"{section}.{name} is set twice")
        kind = typing.get_type_hints(SECTIONS[section])[name]
        changes.setdefault(section, {})[name] = _from_text(text, kind, f"{section}.{name}")
    return _replace(config, changes)


def differences(base: TrainConfig, config: TrainConfig) -> list[str]:
    """The ``section.field=VALUE`` items that make ``base`` into ``config`` (its name aside), in
    field order: ``override(base, differences(base, config))`` has ``config``'s every field. A
    policy's recipe as ``--set`` items on its preset (a fine-tune of a run that set some)."""
    items = []
    for section in SECTIONS:
        mine, theirs = getattr(base, section), getattr(config, section)
        for f in dataclasses.fields(mine):
            value = getattr(theirs, f.name)
            if value != getattr(mine, f.name):
                items.append(f"{section}.{f.name}={_as_text(value)}")
    return items


def _as_text(value: Any) -> str:
    """A field's value as ``--set`` reads it back (:func:`_from_text`)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(_as_text(v) for v in value)
    return value if isinstance(value, str) else repr(value)


def _replace(config: TrainConfig, changes: dict[str, dict[str, Any]]) -> TrainConfig:
    sections = {s: dataclasses.replace(getattr(config, s), **values) for s, values in changes.items()}
    return dataclasses.replace(config, **sections)


PAPER = override(TrainConfig(name="paper"), ["action_range=0.1"])
"""DDPG exactly as the paper (§VI), one world, one update per env step: the sections' defaults are
the paper's numbers, and so is the actor's output range, footholds within ±0.1 m of the nominal
stance ("The value of output actions of the network are in range of [-0.1, 0.1]"; the env's own
range is 0.40 m along the body and 0.25 m across, and under the paper's OU noise in that range
every episode ended refused within ~30 steps: issue 33)."""

FAST = override(TrainConfig(name="fast"), [
    "num_envs=16", "buffer_size=100000", "twin_critics=true", "policy_delay=2", "target_noise=0.2",
    "target_noise_clip=0.5", "ou_sigma=0.1", "updates_per_transition=0.25", "learning_starts=5000",
])  # fmt: skip
"""TD3 for a small CPU machine: 16 worlds in parallel, a replay of 100k (about 1.4 GB of float32
observations), one critic update per 4 transitions (an update of batch 128 takes ~25 ms on one
busy core, the 16 worlds ~3 ms per transition), 5000 transitions before the first update. OU sigma
is halved: with the paper's 0.2 (stationary sd 0.38 of the action range) random footholds made
the robot unsafe (footholds too close) within ~30 steps even on empty maps; with 0.1, none of 16
worlds clashed in 150 steps. Learning rates, batch and networks are the paper's."""

DEMO = override(dataclasses.replace(FAST, name="demo"), [
    "demo_transitions=30000", "demo_fraction=0.25", "bc_weight=2.5", "pretrain_updates=5000",
    "learning_starts=2000",
])  # fmt: skip
"""``fast`` started from demonstrations: 30k transitions of the planner baseline (with action noise)
kept for good in a demonstration memory, a quarter of every batch drawn from it, a behaviour-cloning
term in the actor loss (TD3+BC's weight 2.5) and 5000 updates on the demonstrations before the
first env step. The policy then learns by TD3 what the planner cannot teach it."""

DAGGER = override(dataclasses.replace(DEMO, name="dagger"), [
    "teacher=planner", "label_every=2", "demo_noise=0.05", "bc_weight=5.0",
    "updates_per_transition=0.5", "eval_every_s=240", "eval_episodes=48",
])  # fmt: skip
"""``demo`` with the teacher asked, every second vector step, what it would do in the states the
learner is in (DAgger): the actor's behaviour-cloning term then covers the states its own mistakes
lead to, not only the teacher's path, while the critic still learns eq. 1 or eq. 2 from everything
the learner does. Cloning weighs twice as much as in ``demo`` and there are twice the updates per
transition. A quarter of every batch still comes from the demonstrations, with half ``demo``'s
action noise. Every 4 minutes the noise-free actor is validated on 48 held-out maps, and best.pt is
the best validation: the training return, earned with exploration noise, picked policies that
clashed more without it.

The teacher is the ``planner``, which walks round every obstacle with the body at least 0.95 m from
it, so that the learner's imprecision rarely puts a foot on one. ``--teacher planner-step-local``
with the foothold correction (``policy.foothold_correction``) is the recipe of the shipped policy
(README)."""

DAGGER_STEP = override(dataclasses.replace(DAGGER, name="dagger-step"), [
    "teacher=planner-step-local", "label_every=1", "foothold_weight=10", "foothold_probes=true", "low_gain=5",
    "foothold_correction=0.12",
])  # fmt: skip
"""The recipe of the shipped policy (README): ``dagger`` taught by ``planner-step-local`` (which steps
over the low obstacles and sees only the height map's square), labelling every step, with the
foothold term and its probes, the low obstacles lifted in what the networks see, and the foothold
correction as the actor's safety layer. ``--config dagger-step`` is the same as the shipped command's
``--config dagger --teacher planner-step-local --set ...``."""

CELLS = override(TrainConfig(name="cells"), [
    "method=clone", "arch=cells", "hidden=256,256", "actor_lr=3e-3", "batch_size=128", "buffer_size=200000",
    "updates_per_transition=0.15", "learning_starts=0", "num_envs=16", "maps=families",
    "teacher=planner-step-local", "demo_transitions=4000", "demo_noise=0.05", "demo_fraction=0.2",
    "pretrain_updates=300", "label_every=1", "mix=0.5", "low_gain=5",
    "eval_every_s=360", "eval_episodes=27",
])  # fmt: skip
"""A network that places the feet itself (``hexsandbox.controllers.networks.CellActor``: a
convolutional encoder of the height map scoring each swing leg's 187 candidate footholds, the ones
the observation refuses masked out), trained by DAgger with a cross-entropy loss on the teacher's
footholds (``hexsandbox.learning.clone``), on the map families. The teacher is
``planner-step-local`` (sees only the height map's square, steps over the low obstacles). 4000
demonstrations and 300 updates on them first; then the teacher labels every step the learner takes,
and acts in half of them (DAgger's beta). One update of 128 per 6-7 transitions (on one busy core an
update costs about as much as four world steps with the teacher's labels). Validation every 6
minutes on 27 held-out family maps (3 of each family)."""

CELLS_ONPOLICY = override(dataclasses.replace(CELLS, name="cells-onpolicy"), [
    "mix=0", "pretrain_updates=0", "actor_lr=3e-4", "demo_fraction=0.5",
])  # fmt: skip
"""DAgger's second stage for a ``cells`` policy (``--init-from``, which it needs): the learner
always acts (beta 0), so every state it stores is one the policy itself walks into -- the dead
ends it wanders in, the gaps it hesitates before -- with the teacher's foothold there as the label.
Half of every batch comes from the teacher's own demonstrations, whose full strides keep the
learner from taking up the short ones the teacher takes in the learner's untidier stances; a tenth
of ``cells``' learning rate, so that the policy moves from where it stands. No updates on the
demonstrations alone first: the policy has learned from them already."""

STANCE_CLONE = override(dataclasses.replace(CELLS_ONPOLICY, name="stance-clone"), [
    "arch=stance", "stance_lr=1e-3", "mix=0.25", "eval_every_s=0", "eval_every_steps=8192",
])  # fmt: skip
"""DAgger for the stance network (``--init-from``, which it needs: a ``cells`` policy, whose network
becomes its per-leg scores, or a ``stance`` one): ``cells-onpolicy``'s recipe, with the stance
score cloned too -- the cross-entropy of the network's scores over its choice set against the
teacher's stance (``hexsandbox.learning.clone``) -- the teacher acting in a quarter of the steps,
and validation every 8,192 env steps."""

STANCE_DISTILL = override(dataclasses.replace(STANCE_CLONE, name="stance-distill"), [
    "teacher=cells", "stance_lr=3e-3",
])  # fmt: skip
"""The shipped stance network's recipe (``--init-from policies/hlc-cells.pt``): ``stance-clone``
with the cell policy and its joint reading as the teacher (``policies/hlc-cells.pt``, whose stances
are made of the same candidate cells as the network's proposals, so the choice set holds them) and
the stance score learning at 3e-3."""

STANCE_IMPROVE = override(dataclasses.replace(STANCE_CLONE, name="stance-improve"), [
    "teacher=lookahead", "mix=0", "demo_transitions=0", "demo_fraction=0", "label_every=1",
    "lookahead_horizon=8", "lookahead_margin=0.1",
])  # fmt: skip
"""Reinforcement learning past the teacher by policy iteration (``--init-from``, which it needs: a
``stance`` policy, e.g. one ``stance-clone`` made): in every state the network walks into, its
best stances are tried in copies of the world and the one whose branch earns most of eq. 1 is the
label (teacher ``lookahead``, ``hexsandbox.learning.lookahead``: 4 stances, branches of 8 steps, a
stance replaces the network's own where its branch earns 0.1 more, 5 cm of progress);
``stance-clone``'s update fits the network to it. No demonstrations: there is no teacher besides
the reward."""

STANCE_PPO = override(TrainConfig(name="stance-ppo"), [
    "method=ppo", "arch=stance", "hidden=256,256", "low_gain=5", "actor_lr=3e-5", "critic_lr=3e-4",
    "updates_per_transition=0", "learning_starts=0", "buffer_size=1000", "batch_size=256", "num_envs=16",
    "maps=families", "eval_every_steps=16384", "eval_episodes=27",
])  # fmt: skip
"""Reinforcement learning past the teacher (``--init-from``, which it needs: a ``cells`` policy,
cloned from the teacher, whose network becomes the stance network's per-leg scores, the stance
score starting at 0; or a ``stance`` policy): PPO on eq. 1 (``hexsandbox.learning.ppo``) in the
shield's masked choice set, 16 worlds of the map families, rollouts of 64 steps each, a small
actor learning rate so that the policy moves from where it stands. Validation every 16,384 env
steps on 27 held-out family maps (the ``cells`` preset's), so a seed and a step budget give the
same best.pt on any machine."""

CONTINUING = frozenset({CELLS_ONPOLICY.name, STANCE_CLONE.name, STANCE_DISTILL.name, STANCE_IMPROVE.name,
                        STANCE_PPO.name})
"""Presets that continue a trained policy: they need ``--init-from`` (or ``--resume``)."""

CONFIGS: dict[str, TrainConfig] = {
    c.name: c for c in (PAPER, FAST, DEMO, DAGGER, DAGGER_STEP, CELLS, CELLS_ONPOLICY,
                        STANCE_CLONE, STANCE_DISTILL, STANCE_IMPROVE, STANCE_PPO)
}
"""The presets, by name: the one list the CLI, the API and the page offer."""


def get_config(name: str) -> TrainConfig:
    """The preset called ``name``; an unknown name is refused with the list of presets."""
    if name not in CONFIGS:
        raise ValueError(f"unknown training config {name!r}; choose one of {sorted(CONFIGS)}")
    return CONFIGS[name]


def _field_docs() -> dict[tuple[str, str], str]:
    """Each field's attribute docstring, read from this module's source (dataclasses keep none)."""
    docs = {}
    for section, kind in SECTIONS.items():
        body = ast.parse(inspect.getsource(kind)).body[0].body
        for node, after in itertools.pairwise(body):
            if isinstance(node, ast.AnnAssign) and isinstance(after, ast.Expr):
                docs[(section, node.target.id)] = " ".join(str(after.value.value).split())
    return docs


FIELD_DOCS = _field_docs()
