"""The run manager and the data dir under stress: a second server, torn records, a full disk, chatty and
hung trainers. Stand-in trainers only (a few lines of Python), so every test takes seconds."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hexsandbox.app.runs import RunManager, RunRequest, _alive
from hexsandbox.app.store import DataDirBusy, DataStore

# Runs until SIGINT, then exits 0 as the real trainer does after saving final.pt.
UNTIL_SIGINT = (
    "import signal, sys, time\n"
    "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
    "while True: time.sleep(0.1)\n"
)


def command_of(code: str):
    return lambda request, out: [sys.executable, "-c", code]


@pytest.fixture
def manager(tmp_path: Path):
    store = DataStore(tmp_path)
    runs = RunManager(store, command=command_of(UNTIL_SIGINT), stop_grace_s=10.0)
    yield runs
    runs.shutdown()
    store.close()


# --- one server per data dir ---------------------------------------------------------------------


def test_a_second_server_on_the_data_dir_refuses_and_leaves_the_run_alone(manager: RunManager) -> None:
    """``hexsandbox serve`` on a dir whose server trains exits 2 naming the holder; the run goes on, its
    record untouched, and ends as the first server decides."""
    info = manager.start(RunRequest(minutes=1.0), "first")
    record = (manager.store.run_dir("first") / "run.json").read_bytes()
    serve = [
        str(Path(sys.executable).with_name("hexsandbox")),
        "serve",
        "--data-dir",
        str(manager.store.root),
    ]
    out = subprocess.run([*serve, "--port", "0"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "is in use by another hexsandbox serve" in out.stderr and "--data-dir" in out.stderr, out.stderr
    with pytest.raises(DataDirBusy, match="in use"):  # the same in this process: a second store
        DataStore(manager.store.root)
    assert info.pid is not None and _alive(info.pid, info.pid_start)
    assert manager.get("first").status == "running"
    assert (manager.store.run_dir("first") / "run.json").read_bytes() == record
    manager.stop("first")
    ended = manager.wait("first", 60.0)
    assert (ended.status, ended.returncode, ended.error) == ("stopped", 0, None)


def test_the_lock_goes_with_close(tmp_path: Path) -> None:
    DataStore(tmp_path).close()
    store = DataStore(tmp_path)  # free again
    store.close()
    store.close()  # twice is harmless
