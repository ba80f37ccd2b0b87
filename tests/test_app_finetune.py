"""Train on this map through ``POST /api/runs``: a run that starts from a policy of the menu and
trains on the map being played (the trainer stands in: it records the command line it was given)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from hexsandbox.app.api import create_app
from hexsandbox.app.runs import RunRequest, train_command
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.tuning import fine_tune_request
from hexsandbox.controllers.learned import LearnedPolicy
from hexsandbox.core.paths import POLICY_DIR
from hexsandbox.learning.config import TrainConfig, get_config, override

RECORD = ("import json, pathlib, sys; "
          "pathlib.Path(sys.argv[1], 'argv.json').write_text(json.dumps(sys.argv[2:]))")


def recording_command(request: RunRequest, out: Path) -> list[str]:
    return [sys.executable, "-c", RECORD, str(out), *train_command(request, out)[3:]]


@pytest.fixture
def app(tmp_path: Path):
    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact", train_command=recording_command)
    sb.start()
    with TestClient(create_app(sb)) as client:
        yield sb, client
    sb.stop()


@pytest.mark.skipif(not (POLICY_DIR / "hlc.pt").exists(), reason="no shipped policy in this checkout")
def test_a_run_can_start_from_a_policy_on_this_map(app) -> None:
    sb, client = app
    client.post("/api/objects", json={"kind": "cylinder", "x": 4.0, "y": 4.0, "radius": 0.3, "height": 0.9})
    body = {"init_from": "shipped", "minutes": 2, "map_fraction": 0.5, "name": "ft1"}
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    info = sb.runs.wait("ft1", timeout=20)
    shipped_config = LearnedPolicy.load(POLICY_DIR / "hlc.pt").config  # the recipe that made it
    assert info.status == "finished" and info.request.config == shipped_config
    run_dir = sb.store.run_dir("ft1")
    assert json.loads((run_dir / "map.json").read_text()) == client.get("/api/map").json()  # this map
    argv = json.loads((run_dir / "argv.json").read_text())
    assert argv[argv.index("--init-from") + 1] == str(POLICY_DIR / "hlc.pt")
    assert argv[argv.index("--maps") + 1] == str(run_dir / "map.json")
    assert argv[argv.index("--map-fraction") + 1] == "0.5"
    assert argv[argv.index("--config") + 1] == shipped_config
    assert "eval_every_steps=1024" in argv and "eval_every_s=0" in argv  # on the map, by env steps
    # The recipe as its run set it on the preset, from the shipped file's metadata (hlc.json):
    recorded = TrainConfig.from_dict(json.loads((POLICY_DIR / "hlc.json").read_text())["training"]["config"])
    sets = [argv[k + 1] for k, a in enumerate(argv) if a == "--set"]
    tuned = override(get_config(shipped_config), sets)
    assert (tuned.teacher.name, tuned.algo) == (recorded.teacher.name, recorded.algo)  # teacher, rates
    again = RunRequest(**{**json.loads((run_dir / "run.json").read_text())["request"]})
    assert again.train_map == info.request.train_map  # run.json keeps the request (a restart lists it)


def test_a_fine_tune_from_something_else_is_refused(app) -> None:
    _, client = app
    for bad in ("greedy", "planner"):  # not a policy that can be fine-tuned: the request's form
        r = client.post("/api/runs", json={"init_from": bad, "minutes": 1})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "init_from", r.text
    r = client.post("/api/runs", json={"init_from": "run:nothere", "minutes": 1})  # no such run now
    assert r.status_code == 409 and r.json()["detail"].startswith("init_from"), r.text
    r = client.post("/api/runs", json={"init_from": "shipped", "minutes": 1, "map_fraction": 0})
    assert r.status_code == 422


def test_a_policy_of_another_make_is_refused_before_the_run_starts(tmp_path: Path) -> None:
    """A run's policy from the ``fast`` preset with other layer widths: its fine-tune takes the
    settings its run recorded (``config.json``); without that record the recipe its file names
    (``fast``) cannot fine-tune it, and the page says so at once instead of a failed run later."""
    from hexsandbox.learning.config import CONFIGS
    from hexsandbox.learning.train import train

    small = CONFIGS["fast"].with_fields(num_envs=2, buffer_size=256, batch_size=16, learning_starts=16,
                                        hidden=(16, 16))  # fmt: skip
    run_dir = tmp_path / "data" / "runs" / "small"
    train(small, "paper", seed=1, out=run_dir, episodes=1, leg_controller="exact", max_steps=4,
          progress=False)  # fmt: skip
    (run_dir / "run.json").write_text(json.dumps({"name": "small", "request": {"config": "fast"},
                                                  "status": "finished"}))  # fmt: skip
    sb = Sandbox(tmp_path / "data", policy="greedy", leg_controller="exact", train_command=recording_command)
    sb.start()
    try:
        with TestClient(create_app(sb)) as client:
            assert "run:small" in client.get("/api/policies").json()["available"]
            assert "policy.hidden=16,16" in fine_tune_request(sb, "run:small", 1.0).overrides  # as recorded
            (run_dir / "config.json").unlink()
            r = client.post("/api/runs", json={"init_from": "run:small", "minutes": 1})
            assert r.status_code == 409 and "policy.hidden" in r.json()["detail"], r.text  # the file's make
            assert sb.runs.active() is None  # nothing was started
    finally:
        sb.stop()
