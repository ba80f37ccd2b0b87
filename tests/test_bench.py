"""The bench commands run from code as from the shell (their options are parsed by the target's
own parser, not read from sys.argv)."""

from __future__ import annotations

import json
import sys

import pytest

from hexsandbox import cli


def test_bench_runs_from_code_with_its_own_options(capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    monkeypatch.setattr(sys, "argv", ["pytest", "unrelated", "--words"])  # must not be read
    assert cli.main(["bench", "env", "--json", "--sizes", "1", "--seconds", "0.2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sizes"]["1"]["steps"] > 0
    assert cli.main(["bench", "geometry", "--json", "--sizes", "1", "--steps", "1", "--seconds", "0.1"]) == 0
    assert json.loads(capsys.readouterr().out)


def test_bench_refuses_a_bad_target_or_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["bench", "nope"])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["bench", "env", "--no-such-option"])
    assert "hexsandbox bench env" in capsys.readouterr().err


def test_bench_hlc_times_every_controller(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["bench", "hlc", "--json", "--batch", "1,2", "--repeats", "1", "--steps", "2", "--robots", "2"]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    from hexsandbox.controllers.learned import LearnedPolicy
    from hexsandbox.core.paths import POLICY_DIR

    # whether the shipped policy names a safety layer (the candidate-cell policy does not)
    assert out["safety_layer"] is (LearnedPolicy.load(POLICY_DIR / "hlc.pt").correction is not None)
    names = {"learned+safety", "learned", "planner-step-local", "planner", "greedy"}
    for n in ("1", "2"):
        rows = out["batches"][n]
        assert set(rows) == names
        for r in rows.values():
            assert r["calls"] == 2 * 2 // int(n) and r["median_ms"] > 0 and r["p90_ms"] >= r["median_ms"]
            assert r["median_ms_per_robot"] == pytest.approx(r["median_ms"] / int(n))
            assert r["ratio"] > 0
        assert rows["planner-step-local"]["ratio"] == 1.0
    assert out["bar"]["ratio"] == out["batches"]["1"]["learned+safety"]["ratio"]
    with pytest.raises(SystemExit):
        cli.main(["bench", "hlc", "--help"])
    assert "per-step compute" in capsys.readouterr().out.lower()


def test_the_top_level_help_names_every_benchmark_and_learner() -> None:
    """Issue 34: ``bench``'s line named 3 of its 6 benchmarks, ``train``'s only DDPG / TD3."""
    from hexsandbox.bench import TARGETS
    from hexsandbox.cli import COMMANDS

    assert all(name in COMMANDS["bench"][1] for name in TARGETS)
    assert all(word in COMMANDS["train"][1] for word in ("DDPG", "DAgger", "PPO", "stance"))


def test_bench_geometry_help_works_without_pymunk() -> None:
    """pymunk is in the test extra only: --help answers without it, a run says what is missing."""
    import subprocess

    code = ("import sys; sys.modules['pymunk'] = None\n"
            "from hexsandbox import cli\n"
            "sys.exit(cli.main(sys.argv[1:]))")  # fmt: skip
    shown = subprocess.run([sys.executable, "-c", code, "bench", "geometry", "--help"],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert shown.returncode == 0, shown.stderr
    assert "--sizes" in shown.stdout
    refused = subprocess.run([sys.executable, "-c", code, "bench", "geometry", "--steps", "1"],
                             capture_output=True, text=True, timeout=120)  # fmt: skip
    assert refused.returncode == 1
    assert "needs pymunk" in refused.stderr
