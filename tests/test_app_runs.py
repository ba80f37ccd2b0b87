"""The run manager and the data dir under stress: a second server, torn records, a full disk, chatty and
hung trainers. Stand-in trainers only (a few lines of Python), so every test takes seconds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import hexsandbox.app.runs as runs_module
from hexsandbox.app.runs import RunManager, RunRequest, _alive
from hexsandbox.app.store import DataDirBusy, DataStore
from hexsandbox.core.files import write_atomic
from hexsandbox.core.maps import builtin_map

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


# --- records written atomically -------------------------------------------------------------------


def test_a_record_is_fsynced_file_and_folder_and_a_failed_write_keeps_the_old_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[int] = []  # inodes fsynced
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.fstat(fd).st_ino), real_fsync(fd))[1])
    path = tmp_path / "run.json"
    write_atomic(path, b'{"a": 1}')
    assert path.read_bytes() == b'{"a": 1}'
    assert synced == [path.stat().st_ino, tmp_path.stat().st_ino]  # the data, then the rename

    def full(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError, match="No space"):
        write_atomic(path, b'{"a": 2}')
    assert path.read_bytes() == b'{"a": 1}' and sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]


def test_a_run_record_goes_through_write_atomic(manager: RunManager, monkeypatch: pytest.MonkeyPatch) -> None:
    written: list[Path] = []
    real = runs_module.write_atomic
    monkeypatch.setattr(
        runs_module, "write_atomic", lambda path, data: (written.append(path), real(path, data))
    )
    manager.start(RunRequest(minutes=1.0, train_map=builtin_map("demo").to_dict()), "atomic")
    run_dir = manager.store.run_dir("atomic")
    assert written == [run_dir / "map.json", run_dir / "run.json"]


@pytest.mark.parametrize("content", [None, "", '{"name": "torn", "requ', "[1, 2]", '{"name": "other"}'])
def test_a_run_with_a_missing_or_torn_record_is_listed_as_failed(tmp_path: Path, content: str | None) -> None:
    """Nothing vanishes: the run is listed, failed, saying why; its checkpoint stays in the menu and
    what is left of its record is not overwritten."""
    store = DataStore(tmp_path)
    run_dir = store.run_dir("torn")
    run_dir.mkdir()
    (run_dir / "best.pt").write_bytes(b"weights")
    if content is not None:
        (run_dir / "run.json").write_text(content)
    (store.runs_dir / ".hidden").mkdir()  # not a run name: not ours, not listed
    info = RunManager(store).get("torn")
    assert info.status == "failed" and info.policy == str(run_dir / "best.pt")
    assert info.error is not None and info.error.startswith("run.json ") and str(run_dir) in info.error
    assert info.error.startswith("run.json is missing") == (content is None)
    assert [r.name for r in RunManager(store).runs()] == ["torn"]
    if content is not None:
        assert (run_dir / "run.json").read_text() == content
    store.close()


# --- a start that cannot save ----------------------------------------------------------------------


def _full_disk(*args: object) -> None:
    raise OSError(28, "No space left on device")


def test_a_start_that_cannot_save_leaves_nothing_going(
    manager: RunManager, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The start raises, its trainer is gone, its folder too, and the next start (same name) works."""
    spawned: list[subprocess.Popen[bytes]] = []
    real_spawn = manager._spawn
    monkeypatch.setattr(manager, "_spawn", lambda argv: spawned.append(real_spawn(argv)) or spawned[-1])
    monkeypatch.setattr(manager, "_save", _full_disk)
    with pytest.raises(OSError, match="No space"):
        manager.start(RunRequest(minutes=1.0), "full")
    assert len(spawned) == 1 and spawned[0].poll() is not None  # killed and waited for
    assert manager.active() is None and manager.runs() == [] and not manager.store.run_dir("full").exists()
    monkeypatch.undo()
    assert manager.start(RunRequest(minutes=1.0), "full").status == "running"


def test_the_api_answers_a_start_that_cannot_save_with_507(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fastapi.testclient import TestClient

    from hexsandbox.app.api import create_app
    from hexsandbox.app.sandbox import Sandbox

    sb = Sandbox(tmp_path, policy="greedy", leg_controller="exact", train_command=command_of(UNTIL_SIGINT))
    try:
        with TestClient(create_app(sb)) as client:
            monkeypatch.setattr(sb.runs, "_save", _full_disk)
            r = client.post("/api/runs", json={"minutes": 1, "name": "full"})
            assert r.status_code == 507 and r.json()["detail"].startswith("data dir:"), r.text
            monkeypatch.undo()
            r = client.post("/api/runs", json={"minutes": 1, "name": "full"})
            assert r.status_code == 201, r.text
    finally:
        sb.stop()


# --- trainer logs, and disk work off the lock -----------------------------------------------------

CHATTY = (
    "import sys\n"
    "for i in range(40_000): print(f'episode {i:05d} ' + 'x' * 60)\n"  # 2.8 MB
    "for i in range(5_000): print(f'warning {i:04d} ' + 'y' * 60, file=sys.stderr)\n"
    "sys.stderr.write('Traceback: the last words\\n'); sys.exit(3)\n"
)


def test_a_chatty_trainer_s_logs_are_capped_and_keep_their_tail(tmp_path: Path) -> None:
    store = DataStore(tmp_path)
    cap = 64 * 1024
    runs = RunManager(store, command=command_of(CHATTY), log_cap=cap)
    try:
        runs.start(RunRequest(minutes=1.0), "chatty")
        info = runs.wait("chatty", 60.0)
    finally:
        runs.shutdown()
        store.close()
    assert info.status == "failed" and info.error is not None
    assert info.error.startswith("exit code 3: ") and info.error.endswith("Traceback: the last words")
    for name, last in (("stdout.log", "episode 39999 "), ("stderr.log", "Traceback: the last words")):
        text = (store.run_dir("chatty") / name).read_text()
        assert cap // 2 <= len(text) <= cap + 100, (name, len(text))
        first, *lines = text.splitlines()
        assert first.startswith("[hexsandbox: earlier output cut, this log keeps its last ")
        assert lines[-1].startswith(last) and all(len(line) > 60 for line in lines[:-1])  # whole lines


class OwnedLock:
    """A lock that knows which thread holds it (``threading.Lock`` only knows that one does)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.owner: int | None = None

    def __enter__(self) -> OwnedLock:
        self._lock.acquire()
        self.owner = threading.get_ident()
        return self

    def __exit__(self, *exc: object) -> None:
        self.owner = None
        self._lock.release()

    def held_here(self) -> bool:
        return self.owner == threading.get_ident()


def test_the_run_manager_does_no_disk_work_under_its_lock(
    manager: RunManager, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The page's status and the API take the manager's lock: records are written and checkpoints
    looked for off it, when a run starts, is stopped and ends."""
    lock = OwnedLock()
    monkeypatch.setattr(manager, "_lock", lock)
    under_lock: list[str] = []
    real_write, real_policy = runs_module.write_atomic, runs_module.run_policy

    def write(path: Path, data: bytes) -> None:
        if lock.held_here():
            under_lock.append(f"write {path.name}")
        real_write(path, data)

    def policy(run_dir: Path) -> Path | None:
        if lock.held_here():
            under_lock.append("run_policy")
        return real_policy(run_dir)

    monkeypatch.setattr(runs_module, "write_atomic", write)
    monkeypatch.setattr(runs_module, "run_policy", policy)
    manager.start(RunRequest(minutes=1.0, train_map=builtin_map("demo").to_dict()), "offlock")
    manager.stop("offlock")
    manager.shutdown()  # joins the watcher: its last save is done
    assert manager.get("offlock").status == "stopped"
    assert under_lock == []


# --- a deadline on the server's side --------------------------------------------------------------

# Hung: notes a SIGINT in its folder and goes on; only SIGKILL ends it.
DEAF = (
    "import pathlib, signal, sys, time\n"
    "signal.signal(signal.SIGINT, lambda *a: pathlib.Path(sys.argv[1], 'sigint').touch())\n"
    "while True: time.sleep(0.1)\n"
)


def test_a_hung_trainer_is_stopped_at_its_deadline(tmp_path: Path) -> None:
    """Past its minutes plus the grace, the trainer gets SIGINT, then SIGKILL; the run reads stopped,
    saying why, on the page and on disk."""
    store = DataStore(tmp_path)
    runs = RunManager(store, command=lambda request, out: [sys.executable, "-c", DEAF, str(out)],
                      stop_grace_s=0.5, deadline_grace_s=0.5)  # fmt: skip
    try:
        runs.start(RunRequest(minutes=0.001), "hung")
        info = runs.wait("hung", 60.0)
        runs.shutdown()  # the watcher's last save is done
    finally:
        store.close()
    assert (info.status, info.returncode) == ("stopped", -9)
    assert (store.run_dir("hung") / "sigint").exists()  # asked first
    assert (
        info.error is not None and "stopped by the server" in info.error and "0.001 min budget" in info.error
    )
    saved = json.loads((store.run_dir("hung") / "run.json").read_text())
    assert (saved["status"], saved["error"]) == ("stopped", info.error)


def test_a_stop_while_the_run_is_starting_is_honoured(
    manager: RunManager, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The trainer is spawned off the lock: a stop that comes in meanwhile (here: just before the
    spawn) stops it once it is there."""
    real_spawn = manager._spawn

    def spawn(argv: list[str]) -> subprocess.Popen[bytes]:
        assert manager.stop("early").status == "stopping"
        return real_spawn(argv)

    monkeypatch.setattr(manager, "_spawn", spawn)
    manager.start(RunRequest(minutes=1.0), "early")
    info = manager.wait("early", 60.0)
    # Ended by the SIGINT (which may come before the trainer's handler: then Python's own exit), not by
    # the SIGKILL 10 s later.
    assert info.status == "stopped" and info.returncode != -signal.SIGKILL


def test_a_stop_that_cannot_save_still_stops(manager: RunManager, monkeypatch: pytest.MonkeyPatch) -> None:
    """A full disk at the stop: the caller hears of it (507 from the API), the trainer is stopped all
    the same and its end is recorded in memory (the watcher only warns that it could not save)."""
    manager.start(RunRequest(minutes=1.0), "full-stop")
    monkeypatch.setattr(manager, "_save", _full_disk)
    with pytest.raises(OSError, match="No space"):
        manager.stop("full-stop")
    info = manager.wait("full-stop", 60.0)
    assert info.status == "stopped" and info.returncode != -signal.SIGKILL  # by SIGINT
