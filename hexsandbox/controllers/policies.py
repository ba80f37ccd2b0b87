"""High-level policies: what picks the footholds each step.

A policy maps observations ``(N, 1759)`` (and, for baselines that plan on the map, the world state)
to actions ``(N, 6)``. Learned policies ignore the state.

- :class:`Greedy` — the floor every learned policy must beat: it steps straight toward the target
  with nominal footholds and ignores obstacles.
- ``planner`` — a grid path search round every obstacle, followed with the greedy stepping rule
  (``hexsandbox.controllers.planner``).
- ``planner-step`` — the same, but it steps over the low obstacles (at most
  ``hexsandbox.core.maps.LOW_HEIGHTS[1]`` tall) instead of walking round them; a learner's teacher with
  ``hexsandbox train --teacher planner-step``.
- ``planner-local``, ``planner-step-local`` — the same two, seeing only the obstacles within the
  height map's 4.8 m square: what a policy that reads the height map alone can know; teachers whose
  choices a learner can copy.
- ``rules`` — the shipped cell policy's mask and joint reading with every score 0: hand-written
  rules choose every foothold (``hexsandbox.controllers.ablation.Rules``), the baseline that shows
  what the network adds.
- ``shipped`` — the trained HLC in ``policies/hlc.pt`` (``hexsandbox.controllers.learned``); ``start``
  its cloned start (``policies/hlc-start.pt``), ``paper`` the paper's DDPG (``policies/hlc-paper.pt``).

A learned policy trained with the foothold correction comes back wrapped in it
(``hexsandbox.controllers.safety.SafePolicy``); ``correction=False`` gives the network alone.
"""

from __future__ import annotations

from pathlib import Path

from hexsandbox.controllers.ablation import Rules
from hexsandbox.controllers.base import Policy
from hexsandbox.controllers.greedy import Greedy
from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.controllers.planner import Planner, named_config
from hexsandbox.controllers.safety import FootholdCorrection, SafePolicy
from hexsandbox.core.paths import POLICY_DIR

BASELINES = ("greedy", "planner", "planner-step", "planner-local", "planner-step-local", "rules")
# The shipped learned policies by name, the files of policies/ (those present are offered)
SHIPPED = {"shipped": "hlc.pt", "start": "hlc-start.pt", "cells": "hlc-cells.pt", "paper": "hlc-paper.pt"}


def load_policy(name: str | Path, correction: bool = True) -> Policy:
    """``"greedy"``, ``"rules"``, a planner (``hexsandbox.controllers.planner.PLANNERS``), a shipped
    policy by name (:data:`SHIPPED`: ``"shipped"`` is ``policies/hlc.pt``) or a path to an HLC
    checkpoint. A learned policy comes with the safety layer its file names, unless ``correction``
    is False."""
    if name == "greedy":
        return Greedy()
    if name == "rules":
        return Rules()
    if name in BASELINES:
        return Planner(named_config(name), name=name)
    path = POLICY_DIR / SHIPPED[name] if name in SHIPPED else Path(name)
    policy = LearnedPolicy.load(path)
    if correction and policy.correction is not None:
        return SafePolicy(policy, FootholdCorrection(policy.correction))
    return policy
