"""The typed training configuration: overrides parsed by each field's type, the sections, old flat
configs, and the one list of presets."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from hexsandbox import cli
from hexsandbox.app.runs import CONFIGS as APP_CONFIGS
from hexsandbox.learning.config import (
    CONFIGS,
    FIELD_DOCS,
    FIELDS,
    SECTIONS,
    TrainConfig,
    differences,
    override,
)

DAGGER = CONFIGS["dagger"]


@pytest.mark.parametrize(
    ("item", "section", "field", "value"),
    [
        ("foothold_probes=False", "shaping", "foothold_probes", False),  # "False" is not truthy here
        ("foothold_probes=false", "shaping", "foothold_probes", False),
        ("foothold_probes=true", "shaping", "foothold_probes", True),
        ("shaping.foothold_probes=1", "shaping", "foothold_probes", True),
        ("mirror=no", "algo", "mirror", False),
        ("policy_delay=2", "algo", "policy_delay", 2),
        ("buffer_size=100_000", "algo", "buffer_size", 100_000),
        ("label_every=3.0", "teacher", "label_every", 3),  # a whole number written as a float
        ("actor_lr=1e-3", "algo", "actor_lr", 1e-3),
        ("gamma=0.95", "algo", "gamma", 0.95),
        ("low_gain=5", "policy", "low_gain", 5.0),
        ("hidden=256", "policy", "hidden", (256,)),
        ("hidden=512,512,512", "policy", "hidden", (512, 512, 512)),
        ("hidden=[64, 64]", "policy", "hidden", (64, 64)),
        ("hidden=(32,32)", "policy", "hidden", (32, 32)),
        ("adam_betas=0.8,0.99", "algo", "adam_betas", (0.8, 0.99)),
        ("teacher=planner-step-local", "teacher", "name", "planner-step-local"),
        ("teacher.name=planner-local", "teacher", "name", "planner-local"),
    ],
)
def test_an_override_is_parsed_by_its_fields_type(item: str, section: str, field: str, value: object) -> None:
    got = getattr(getattr(override(DAGGER, [item]), section), field)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("foothold_probes=maybe", "foothold_probes must be true or false"),
        ("policy_delay=2.5", "policy_delay must be an integer"),
        ("policy_delay=true", "policy_delay must be a number"),
        ("actor_lr=fast", "actor_lr must be a number"),
        ("actor_lr=NaN", "actor_lr must be a finite number"),
        ("gamma=1.5", "gamma must be in"),
        ("hidden=wide", "hidden must be a number"),
        ("hidden=[64,", "hidden must be a list"),
        ("hidden=0,64", "hidden must be non-empty positive"),
        ("adam_betas=0.9", "adam_betas must have 2 values"),
        ("teacher=oracle", "TeacherConfig.name must be one of"),
        ("num_env=3", "no field 'num_env'"),
        ("algo.num_envs=3", "no field 'algo.num_envs'"),
        ("name=mine", "cannot rename"),
        ("actor_lr", "FIELD=VALUE"),
        ("foothold_correction=0.5", "foothold_correction must be at most"),
    ],
)
def test_a_bad_override_is_refused_naming_the_field(item: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        override(DAGGER, [item])


def test_a_field_set_twice_is_refused_whichever_way() -> None:
    with pytest.raises(ValueError, match="set twice"):
        override(DAGGER, ["num_envs=2", "runner.num_envs=4"])
    assert cli.main(["train", "--config", "dagger", "--teacher", "planner", "--set", "teacher=planner-step",
                     "--episodes", "1"]) == 2  # fmt: skip


def test_every_bare_name_is_unique_and_documented() -> None:
    names = [f for section in SECTIONS.values() for f in section.__dataclass_fields__]
    assert len(set(names)) == len(names)  # so a bare name says which section
    assert len(FIELDS) == len(names) - 1  # teacher.name is set as "teacher"
    fields = [(s, f) for s, kind in SECTIONS.items() for f in kind.__dataclass_fields__]
    assert all(FIELD_DOCS.get(where) for where in fields)


def test_configs_round_trip_through_json_and_old_flat_ones_still_load() -> None:
    for config in CONFIGS.values():
        assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    flat = {"name": "dagger", "num_envs": 16, "hidden": [256, 256, 256], "teacher": "planner-local",
            "foothold_correction": 0.12, "foothold_probes": True, "eval_every_s": 240.0}  # fmt: skip
    old = TrainConfig.from_dict(flat)
    assert (old.teacher.name, old.policy.hidden) == ("planner-local", (256,) * 3)
    assert old.shaping.foothold_probes is True
    assert old.policy.correction is not None and old.policy.correction.margin == 0.12
    with pytest.raises(ValueError, match="foothold_probes must be true or false"):
        TrainConfig.from_dict({"name": "x", "shaping": {"foothold_probes": "False"}})
    with pytest.raises(ValueError, match="policy_delay must be an integer"):
        TrainConfig.from_dict({"name": "x", "policy_delay": 2.5})


def test_the_shipped_recipe_is_a_preset_that_every_front_end_offers() -> None:
    hlc_json = Path(__file__).resolve().parents[1] / "policies" / "hlc.json"
    shipped = json.loads(hlc_json.read_text())["training"]["command"].split()
    sets = [shipped[i + 1] for i, a in enumerate(shipped) if a == "--set"]
    if "--teacher" in shipped:
        sets.append(f"teacher={shipped[shipped.index('--teacher') + 1]}")
    recipe = override(CONFIGS[shipped[shipped.index("--config") + 1]], sets)
    presets = [dataclasses.replace(c, name=recipe.name) for c in CONFIGS.values()]
    assert recipe in presets  # the shipped command is one preset, as the page and the API offer it
    assert tuple(APP_CONFIGS) == tuple(CONFIGS)


def test_differences_are_the_set_items_that_make_one_preset_into_another() -> None:
    """``differences(a, b)`` as ``--set`` items on ``a`` give every field of ``b``, for every pair of
    presets (a fine-tune re-applies what a run set on its preset)."""
    for a in CONFIGS.values():
        for b in CONFIGS.values():
            items = differences(a, b)
            assert override(a, items).to_dict() == {**b.to_dict(), "name": a.name}
    assert differences(CONFIGS["stance-clone"], CONFIGS["stance-distill"]) == [
        "algo.stance_lr=0.003", "teacher.name=cells"
    ]  # fmt: skip
    assert differences(CONFIGS["paper"], CONFIGS["paper"]) == []
