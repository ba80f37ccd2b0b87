"""A plain install works anywhere: the wheel built from a clean clone of the committed HEAD, installed
non-editable in a fresh venv, serves the page and plays the shipped policy, and evaluates it, from a
directory that is not the repository.

The fresh venv gets its dependencies (torch, viser, ...) from this venv's site-packages through a
``.pth`` line, added only after the wheel is installed (so pip never sees this venv's editable
hexsandbox); a ``.pth`` line only appends a folder to ``sys.path``, so this venv's editable finder
(its own ``.pth`` hook) is not run there, which the test checks. Uncommitted changes are not tested:
the clone takes HEAD.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import time
import tomllib
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_in_the_wheel_list() -> None:
    """pyproject.toml lists the packages (static/ and policies/ are mapped in by name): a new folder
    of hexsandbox/ must be listed there too, or the wheel would go without it."""
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {
        ".".join(Path(root).relative_to(REPO).parts)
        for root, dirs, files in os.walk(REPO / "hexsandbox")
        if "__pycache__" not in Path(root).parts and any(not f.endswith(".pyc") for f in files)
    }
    missing = sorted(folders - listed)
    assert not missing, f"add {missing} to [tool.setuptools] packages in pyproject.toml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, timeout: float = 10.0) -> tuple[int, str]:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.status, r.read().decode()


@dataclass
class Installed:
    venv: Path
    site: Path  # the fresh venv's site-packages
    elsewhere: Path  # a working directory outside the repository
    env: dict[str, str]

    def bin(self, name: str) -> str:
        return str(self.venv / "bin" / name)

    def run(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        return subprocess.run(args, cwd=self.elsewhere, env=self.env, capture_output=True, text=True,
                              timeout=timeout)  # fmt: skip


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    tmp = tmp_path_factory.mktemp("packaging")
    src, wheels, venv = tmp / "src", tmp / "wheels", tmp / "venv"
    subprocess.run(["git", "clone", "--quiet", str(REPO), str(src)], check=True, timeout=120)
    # This venv's setuptools builds it (no isolated build env: no index needed, seconds faster).
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(wheels), str(src)], check=True, timeout=300)  # fmt: skip
    (wheel,) = wheels.glob("hexsandbox-*.whl")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    "--no-index", str(wheel)], check=True, timeout=300)  # fmt: skip
    where = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    out = subprocess.run([python, "-c", where], check=True, capture_output=True, text=True)
    site = Path(out.stdout.strip())
    dev = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "_hexsandbox_test_deps.pth").write_text("".join(f"{d}\n" for d in sorted(dev)))
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    drop = ("PYTHONPATH", "HEXSANDBOX_POLICIES", "VIRTUAL_ENV")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env |= {"HOME": str(tmp / "home"), "PATH": f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"}
    return Installed(venv, site.resolve(), elsewhere, env)


def test_the_installed_package_is_the_wheel_not_the_checkout(installed: Installed) -> None:
    probe = (
        "import json, sys, hexsandbox, hexsandbox.core.paths as p, hexsandbox.core.provenance as v; "
        "print(json.dumps({'file': hexsandbox.__file__, 'static': str(p.STATIC_DIR), "
        "'policies': str(p.POLICY_DIR), 'repo': p.REPO_ROOT and str(p.REPO_ROOT), "
        "'ship': p.SHIP_DIR and str(p.SHIP_DIR), "
        "'commit': v.git_commit(), 'finders': [repr(f) for f in sys.meta_path]}))"
    )
    # Run inside some other git checkout: the installed package must not take its commit.
    other = installed.elsewhere / "other-repo"
    other.mkdir()
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@example.org"]
    subprocess.run([*git, "init", "-q"], cwd=other, check=True, timeout=60)
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "x"], cwd=other, check=True, timeout=60)
    out = subprocess.run([installed.bin("python"), "-c", probe], cwd=other, env=installed.env,
                         capture_output=True, text=True, check=True, timeout=120)  # fmt: skip
    info = json.loads(out.stdout)
    assert Path(info["file"]).resolve().is_relative_to(installed.site), info["file"]
    assert not any("editable" in f.lower() for f in info["finders"]), info["finders"]
    assert Path(info["static"]).is_relative_to(installed.site)
    assert (Path(info["static"]) / "index.html").is_file()
    assert Path(info["policies"]).is_relative_to(installed.site)
    for name in ("hlc.pt", "hlc.json", "hlc-cells.pt", "hlc-cells.json", "hlc-paper.pt", "hlc-paper.json",
                 "llc.pt", "llc.json"):
        assert (Path(info["policies"]) / name).is_file(), name
    assert info["repo"] is None and info["ship"] is None and info["commit"] == "unknown"


def test_serve_gives_the_page_and_plays_the_shipped_policy(installed: Installed) -> None:
    port = _free_port()
    data = installed.elsewhere / "data"
    log_out, log_err = installed.elsewhere / "serve.out", installed.elsewhere / "serve.err"
    with open(log_out, "w") as out, open(log_err, "w") as err:
        proc = subprocess.Popen([installed.bin("hexsandbox"), "serve", "--port", str(port), "--data-dir",
                                 str(data)], cwd=installed.elsewhere, env=installed.env, stdout=out,
                                stderr=err)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, f"serve exited: {log_err.read_text()}"
            try:
                status, page = _get(f"http://127.0.0.1:{port}/")
                break
            except OSError:
                assert time.monotonic() < deadline, f"serve did not answer: {log_err.read_text()}"
                time.sleep(0.5)
        assert status == 200 and "<title>hexsandbox</title>" in page and "{{VISER_PORT}}" not in page
        viser_port = re.search(r'hostname \+ ":(\d+)/"', page)
        assert viser_port, page
        assert _get(f"http://127.0.0.1:{viser_port[1]}/")[0] == 200  # the scene the page frames
        state = json.loads(_get(f"http://127.0.0.1:{port}/api/state")[1])
        assert state["policy"] == "shipped", (state["policy"], log_err.read_text())
        step0, deadline = state["step"], time.monotonic() + 60
        while json.loads(_get(f"http://127.0.0.1:{port}/api/state")[1])["step"] < step0 + 2:
            assert time.monotonic() < deadline, "the world does not step"
            time.sleep(0.5)
        assert "shipped" in json.loads(_get(f"http://127.0.0.1:{port}/api/policies")[1])["available"]
        assert "does not exist" not in log_err.read_text()  # the shipped LLC too, not the IK fallback
        edit = urllib.request.Request(f"http://127.0.0.1:{port}/api/objects", method="POST",
                                      data=json.dumps({"kind": "cylinder", "x": 6.0, "y": 6.0}).encode(),
                                      headers={"Content-Type": "application/json"})  # fmt: skip
        with urllib.request.urlopen(edit, timeout=10) as r:
            assert r.status in (200, 201)
        assert (data / "map.json").is_file()  # users' files go to the data dir
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, log_err.read_text()


def test_eval_of_the_shipped_policy(installed: Installed) -> None:
    r = installed.run(installed.bin("hexsandbox"), "eval", "--policy", "shipped", "--maps", "demo",
                      "--episodes", "1", "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    assert metrics["episodes"] == 1, metrics


def test_ship_refuses_to_write_into_the_installed_package(installed: Installed) -> None:
    r = installed.run(installed.bin("hexsandbox"), "ship", str(installed.elsewhere / "some-run"))
    assert r.returncode == 2 and "not run from a source checkout" in r.stderr, r.stderr
    assert "--out" in r.stderr
