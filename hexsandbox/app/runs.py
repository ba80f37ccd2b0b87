"""Training runs started from the page: one ``hexsandbox train`` subprocess at a time.

A run is a child process (its own session, so the terminal's Ctrl-C reaches only the server, which
then stops the run itself) that never outlives the server: it is started through a few lines of
Python (:data:`ORPHAN_GUARD`) that ask Linux for ``SIGKILL`` when the server dies
(``prctl(PR_SET_PDEATHSIG)``; Linux sends it when the *thread* that forked exits, so every run is
forked by one long-lived spawner thread) and then ``exec`` the trainer. Its pid and start time are
kept in ``run.json``, so a server that was killed anyway (or on a system without prctl) finds a
leftover at its next start, kills it and waits until it has gone before it reports the run
``stopped``. A run reads ``running`` or ``stopping`` exactly while its process lives. It writes into
``DATA_DIR/runs/NAME/``: the trainer's ``metrics.jsonl`` and checkpoints, plus ``stdout.log`` and
``stderr.log`` (copied from its pipes, each cut to its tail past :data:`LOG_CAP`) and ``run.json``
(request and outcome, kept so that a restarted server still lists finished runs and their
policies). A watcher thread per run waits for the exit, records the outcome (``finished``,
``stopped`` or ``failed`` with the stderr tail) and tells the server, which adds the run's policy to
the menu; the disk work is done off the lock that the page's status and the API take. Stopping
sends SIGINT (the trainer saves ``final.pt`` and exits) and kills the process if it has not gone
after a grace time. The world loop never waits on any of this.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from hexsandbox.app.store import DataStore, StoreError, check_name
from hexsandbox.core.files import write_atomic
from hexsandbox.learning import command as train_cli
from hexsandbox.learning.config import CONFIGS as PRESETS
from hexsandbox.learning.config import CONTINUING
from hexsandbox.world.rewards import REWARDS

CONFIGS = tuple(PRESETS)  # the training presets, the same list as hexsandbox train --config
MAX_MINUTES = 30.0  # budget cap of a run started from the page [min]
MAX_DENSITY = 0.5  # densest random maps a run from the page may ask for [obstacles per m^2]
STOP_GRACE_S = 15.0  # time between SIGINT and SIGKILL when a run is stopped [s]
STDERR_TAIL = 2000  # characters of stderr kept in the report of a failed run
REAP_WAIT_S = 5.0  # how long a restart waits for a leftover trainer to die after SIGKILL [s]
LOG_CAP = 16 * 2**20  # largest stdout.log / stderr.log of a run; past it the log keeps its tail [bytes]
DEADLINE_GRACE_S = 300.0  # time a run may take past its minutes (start-up, a last validation, saves) [s]
LOG_DRAIN_S = 5.0  # how long a run's end waits for the rest of its output [s]

logger = logging.getLogger(__name__)

# Run before the trainer, in the child: SIGKILL when the parent (the spawner thread) dies, out at once if
# it died already, then exec the trainer (argv[2:]) in this same process. Plain python -c: no imports
# beyond ctypes and os. Without prctl (not Linux) the restart's reaper is the only guard.
ORPHAN_GUARD = (
    "import ctypes, os, sys\n"
    "try:\n"
    "    ctypes.CDLL(None, use_errno=True).prctl(1, 9, 0, 0, 0)  # PR_SET_PDEATHSIG, SIGKILL\n"
    "except (OSError, AttributeError):\n"
    "    pass\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    os._exit(70)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)

RunStatus = Literal["running", "stopping", "finished", "stopped", "failed"]


class RunError(ValueError):
    """A run request the manager refuses; the message names the field."""


class RunConflict(RunError):
    """A run is going already, or the name is taken."""


@dataclass(frozen=True)
class RunRequest:
    """What the page asks for. A fine-tune names a policy file to start from and a map to train on
    (``hexsandbox train --init-from``, ``--maps``; see ``hexsandbox.learning.finetune``)."""

    config: str = "paper"  # trainer configuration, one of CONFIGS
    reward: str = "paper"  # reward, one of REWARDS (eq. 1 or eq. 2-3)
    minutes: float = 5.0  # wall-clock budget, (0, MAX_MINUTES] [min]
    init_from: str | None = None  # policy file the actor starts from; None: from scratch
    train_map: dict[str, Any] | None = None  # a map (hexsandbox.map/1) to train and validate on
    map_fraction: float = 1.0  # share of the episodes on train_map, the rest on random maps
    overrides: tuple[str, ...] = ()  # FIELD=VALUE settings of the config (hexsandbox train --set)
    density: float | None = None  # obstacles per m^2 of the random maps (0: open ground); None: the env's

    def check(self) -> None:
        if self.config not in CONFIGS:
            raise RunError(f"config must be one of {CONFIGS}, got {self.config!r}")
        if self.reward not in REWARDS:
            raise RunError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        if not 0.0 < self.minutes <= MAX_MINUTES:
            raise RunError(f"minutes must be in (0, {MAX_MINUTES:g}], got {self.minutes!r}")
        if not 0.0 < self.map_fraction <= 1.0:
            raise RunError(f"map_fraction must be in (0, 1], got {self.map_fraction!r}")
        if self.density is not None and not 0.0 <= self.density <= MAX_DENSITY:
            raise RunError(f"density must be in [0, {MAX_DENSITY:g}] obstacles per m^2, got {self.density!r}")
        if self.config in CONTINUING and self.init_from is None:
            raise RunError(f"config {self.config!r} continues a trained policy: fine-tune one instead")
        if self.init_from is not None and not Path(self.init_from).is_file():
            raise RunError(f"init_from: no policy file {self.init_from!r}")


@dataclass
class RunInfo:
    """A run's record, as ``run.json`` and ``GET /api/runs/{name}`` show it."""

    name: str
    request: RunRequest
    status: RunStatus = "running"
    started: float = field(default_factory=time.time)  # unix time [s]
    ended: float | None = None  # unix time [s]
    returncode: int | None = None
    error: str | None = None  # stderr tail of a failed run
    policy: str | None = None  # checkpoint path once the run has produced one
    pid: int | None = None  # the trainer's process id while it may be alive
    pid_start: int | None = None  # its start time in clock ticks since boot (/proc/PID/stat), to tell a
    # reused pid from our trainer

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunInfo:
        request = dict(d["request"])
        request["overrides"] = tuple(request.get("overrides", ()))
        return cls(**{**d, "request": RunRequest(**request)})


def train_command(request: RunRequest, out: Path) -> list[str]:
    """The trainer's command line for one run, run by this interpreter (a fine-tune's map is
    ``out/map.json``)."""
    return train_cli.train_command(
        out,
        config=request.config,
        reward=request.reward,
        density=request.density,
        init_from=request.init_from,
        maps=() if request.train_map is None else (out / "map.json",),
        map_fraction=None if request.train_map is None else request.map_fraction,
        overrides=request.overrides,
        minutes=request.minutes,
        program=train_cli.THIS_PYTHON,
    )


def run_policy(run_dir: Path) -> Path | None:
    """The checkpoint a run offers to the policy menu: ``best.pt``, else ``final.pt``."""
    for name in ("best.pt", "final.pt"):
        if (run_dir / name).exists():
            return run_dir / name
    return None


class CappedLog:
    """One output stream of a trainer, copied from its pipe into ``path`` by a thread of its own.

    A file that passes ``cap`` bytes is cut to its last half (from a line start, after a line saying
    so), so a chatty trainer cannot fill the disk; the last :data:`STDERR_TAIL` bytes stay in memory
    for a failed run's report. A file that cannot be written (a full disk) is given up, but the pipe
    is drained to its end all the same: the trainer never blocks on its output.
    """

    def __init__(self, pipe: IO[bytes], path: Path, cap: int = LOG_CAP) -> None:
        self.pipe, self.path, self.cap = pipe, path, cap
        self._tail = b""
        self._thread = threading.Thread(target=self._pump, name=f"log-{path.parent.name}-{path.stem}",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def tail(self) -> str:
        """The last :data:`STDERR_TAIL` bytes read so far, decoded."""
        return self._tail.decode("utf-8", "replace")

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)

    def _pump(self) -> None:
        try:
            out: IO[bytes] | None = self.path.open("w+b")
        except OSError as e:
            out = None
            logger.warning("%s: cannot be written (%s); the output is dropped", self.path, e)
        with self.pipe:
            for chunk in iter(lambda: os.read(self.pipe.fileno(), 1 << 16), b""):
                self._tail = (self._tail + chunk)[-STDERR_TAIL:]
                if out is None:
                    continue
                try:
                    out.write(chunk)
                    if out.tell() > self.cap:
                        self._cut(out)
                    out.flush()
                except OSError as e:
                    out.close()
                    out = None
                    logger.warning(
                        "%s: cannot be written (%s); the rest of the output is dropped", self.path, e
                    )
        if out is not None:
            out.close()

    def _cut(self, out: IO[bytes]) -> None:
        """Keep the file's last ``cap / 2`` bytes, from the first line start among them."""
        out.flush()
        size = out.tell()
        out.seek(size - self.cap // 2)
        kept = out.read()
        kept = kept[kept.find(b"\n") + 1 :]
        out.seek(0)
        out.write(f"[hexsandbox: earlier output cut, this log keeps its last {len(kept)} bytes]\n".encode())
        out.write(kept)
        out.truncate()


class RunManager:
    """Starts, watches, stops and lists runs; thread-safe.

    ``command`` builds the child's argv from the request and the run dir (tests inject a fake
    trainer); ``on_end(info)`` is called from the watcher thread when a run has ended.
    """

    def __init__(
        self,
        store: DataStore,
        command: Callable[[RunRequest, Path], list[str]] = train_command,
        on_end: Callable[[RunInfo], None] | None = None,
        stop_grace_s: float = STOP_GRACE_S,
        log_cap: int = LOG_CAP,
        deadline_grace_s: float = DEADLINE_GRACE_S,
    ) -> None:
        self.store = store
        self.command = command
        self.on_end = on_end
        self.stop_grace_s = stop_grace_s
        self.log_cap = log_cap
        self.deadline_grace_s = deadline_grace_s
        self._lock = threading.Lock()  # the records and the processes; no disk work under it
        self._save_lock = threading.Lock()  # one run.json write at a time
        self._runs: dict[str, RunInfo] = {}
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._watchers: list[threading.Thread] = []
        self._spawns: queue.Queue[tuple[Callable[[], subprocess.Popen[bytes]], Future[Any]]] = queue.Queue()
        self._spawner: threading.Thread | None = None
        self._load_finished()

    # --- queries ------------------------------------------------------------------------

    def runs(self) -> list[RunInfo]:
        with self._lock:
            return sorted(self._runs.values(), key=lambda r: r.started)

    def get(self, name: str) -> RunInfo:
        check_name(name, "run name")
        with self._lock:
            if name not in self._runs:
                raise KeyError(f"no run named {name!r}")
            return self._runs[name]

    def active(self) -> RunInfo | None:
        with self._lock:
            return next((r for r in self._runs.values() if r.status in ("running", "stopping")), None)

    def metrics_path(self, name: str) -> Path:
        return self.store.run_dir(self.get(name).name) / "metrics.jsonl"

    def read_metrics(self, name: str, offset: int = 0) -> tuple[list[dict[str, Any]], int]:
        """Complete ``metrics.jsonl`` lines after byte ``offset``, and the offset to read on from.
        A line the trainer is still writing (no newline yet) waits for the next call."""
        path = self.metrics_path(name)
        if not path.exists():
            return [], offset
        with path.open("rb") as f:
            f.seek(offset)
            chunk = f.read()
        end = chunk.rfind(b"\n") + 1
        lines = []
        for raw in chunk[:end].splitlines():
            try:
                lines.append(json.loads(raw))
            except json.JSONDecodeError:
                continue  # a trainer may print a stray non-JSON line; the curves skip it
        return lines, offset + end

    # --- control ------------------------------------------------------------------------

    def start(self, request: RunRequest, name: str | None = None) -> RunInfo:
        request.check()
        name = check_name(name, "run name") if name else self._fresh_name(request)
        run_dir = self.store.run_dir(name)
        with self._lock:
            busy = next((r for r in self._runs.values() if r.status in ("running", "stopping")), None)
            if busy is not None:
                raise RunConflict(f"run {busy.name!r} is still going; stop it first (one run at a time)")
            if name in self._runs or run_dir.exists():
                raise RunConflict(f"name: a run named {name!r} exists already")
            info = RunInfo(name=name, request=request)
            self._runs[name] = info  # the one run going from here on; the disk work is done off the lock
        proc: subprocess.Popen[bytes] | None = None
        try:
            run_dir.mkdir(parents=True)
            if request.train_map is not None:
                write_atomic(run_dir / "map.json", json.dumps(request.train_map, indent=1).encode())
            proc = self._spawn(self.command(request, run_dir))
            info.pid, info.pid_start = proc.pid, _start_time(proc.pid)
            self._save(info)  # with the pid: a server killed from now on is followed by one that reaps it
        except BaseException:
            _abandon(proc, run_dir)  # nothing left active or on disk: the next start may go
            with self._lock:
                del self._runs[name]
            raise
        assert proc.stdout is not None and proc.stderr is not None
        logs = (CappedLog(proc.stdout, run_dir / "stdout.log", self.log_cap),
                CappedLog(proc.stderr, run_dir / "stderr.log", self.log_cap))  # fmt: skip
        with self._lock:
            self._procs[name] = proc
            stopped_meanwhile = info.status == "stopping"
        if stopped_meanwhile:
            self._interrupt(proc)
        watcher = threading.Thread(
            target=self._watch, args=(name, proc, logs), name=f"run-{name}", daemon=True
        )
        watcher.start()
        self._watchers.append(watcher)
        return info

    def stop(self, name: str) -> RunInfo:
        """SIGINT now, SIGKILL after the grace time; returns at once (the watcher records the end)."""
        info = self.get(name)
        with self._lock:
            if info.status != "running":
                return info
            info.status = "stopping"
            proc = self._procs.get(name)
        if proc is None:
            return info  # start() is still spawning it, and interrupts it once it has
        self._interrupt(proc)  # first: a record that cannot be saved (507) does not keep it going
        self._save(info)
        return info

    def shutdown(self, timeout: float = 20.0) -> None:
        """Stop any active run and wait for the watchers (server exit)."""
        active = self.active()
        if active is not None:
            self.stop(active.name)
        deadline = time.monotonic() + timeout
        for w in self._watchers:
            w.join(max(0.0, deadline - time.monotonic()))

    def wait(self, name: str, timeout: float) -> RunInfo:
        """Block until the run has ended (tests, ``bench serve``); returns its record."""
        deadline = time.monotonic() + timeout
        while self.get(name).status in ("running", "stopping"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"run {name!r} still going after {timeout} s")
            time.sleep(0.05)
        return self.get(name)

    # --- internals ----------------------------------------------------------------------

    def _interrupt(self, proc: subprocess.Popen[bytes]) -> None:
        _signal(proc, signal.SIGINT)
        killer = threading.Timer(self.stop_grace_s, _signal, args=(proc, signal.SIGKILL))
        killer.daemon = True
        killer.start()

    def _spawn(self, argv: list[str]) -> subprocess.Popen[bytes]:
        """Start ``argv`` under :data:`ORPHAN_GUARD`, forked by the spawner thread (see the module doc);
        its stdout and stderr are pipes, for :class:`CappedLog`."""
        argv = [sys.executable, "-c", ORPHAN_GUARD, str(os.getpid()), _which(argv[0]), *argv[1:]]

        def popen() -> subprocess.Popen[bytes]:
            pipe = subprocess.PIPE
            return subprocess.Popen(argv, stdout=pipe, stderr=pipe, stdin=subprocess.DEVNULL,
                                    start_new_session=True)  # fmt: skip

        if self._spawner is None or not self._spawner.is_alive():
            self._spawner = threading.Thread(target=self._spawn_loop, name="run-spawner", daemon=True)
            self._spawner.start()
        fut: Future[subprocess.Popen[bytes]] = Future()
        self._spawns.put((popen, fut))
        return fut.result()

    def _spawn_loop(self) -> None:
        while True:  # never returns: its exit would send the trainers their SIGKILL
            fn, fut = self._spawns.get()
            try:
                fut.set_result(fn())
            except BaseException as e:  # the caller re-raises it
                fut.set_exception(e)

    def _fresh_name(self, request: RunRequest) -> str:
        base = f"{request.config}-{request.reward}-{time.strftime('%Y%m%d-%H%M%S')}"
        name, k = base, 1
        while name in self._runs or self.store.run_dir(name).exists():
            k += 1
            name = f"{base}-{k}"
        return name

    def _watch(self, name: str, proc: subprocess.Popen[bytes], logs: tuple[CappedLog, CappedLog]) -> None:
        """Wait for the trainer's exit and record it. The files are read off the lock (the page's
        status and the API take it); only the record's fields change under it. A trainer still going
        at its deadline (its minutes plus :data:`DEADLINE_GRACE_S`: hung, or deaf to its budget) is
        stopped as by :meth:`stop`, the reason in the record."""
        deadline_s = self.get(name).request.minutes * 60.0 + self.deadline_grace_s
        try:
            rc = proc.wait(deadline_s)
        except subprocess.TimeoutExpired:
            self._overdue(name, proc, deadline_s)
            rc = proc.wait()
        for log in logs:
            log.join(LOG_DRAIN_S)  # its last words; a grandchild that holds the pipe is not waited for
        policy = run_policy(self.store.run_dir(name))
        with self._lock:
            info = self._runs[name]
            info.returncode = rc
            info.ended = time.time()
            info.policy = str(policy) if policy else None
            if info.status == "stopping":
                info.status = "stopped"
            elif rc == 0:
                info.status = "finished"
            else:
                info.status = "failed"
                info.error = f"exit code {rc}: {logs[1].tail().strip() or '(no stderr)'}"
            self._procs.pop(name, None)
            info.pid = info.pid_start = None
        self._save_or_warn(info)  # the run has ended all the same: the menu and the page hear of it
        if self.on_end is not None:
            self.on_end(info)

    def _overdue(self, name: str, proc: subprocess.Popen[bytes], deadline_s: float) -> None:
        with self._lock:
            info = self._runs[name]
            if info.status != "running":
                return  # stopped already: its SIGKILL is on the way
            info.status = "stopping"
            info.error = (
                f"still going {deadline_s:.0f} s after its start ({info.request.minutes:g} min budget + "
                f"{self.deadline_grace_s:g} s grace): stopped by the server"
            )
        self._interrupt(proc)
        self._save_or_warn(info)

    def _save_or_warn(self, info: RunInfo) -> None:
        """:meth:`_save` from a watcher thread, which has no one to raise to."""
        try:
            self._save(info)
        except OSError as e:
            logger.warning("run %s: its record could not be saved: %s", info.name, e)

    def _save(self, info: RunInfo) -> None:
        """Write ``run.json``: the record as it is now, taken under the lock, written off it. Saves go
        one at a time, so the last one written has the latest state."""
        with self._save_lock:
            with self._lock:
                data = json.dumps(info.to_dict(), indent=1).encode()
            write_atomic(self.store.run_dir(info.name) / "run.json", data)

    def _load_finished(self) -> None:
        """Runs of earlier sessions. One that was going when its server died: its trainer, if it is still
        alive (same pid and start time), is killed and waited for; then it counts as stopped. A folder
        whose ``run.json`` is missing or unreadable is listed as failed with the reason, its files
        untouched (its checkpoints stay in the menu)."""
        for run_dir in sorted(p for p in self.store.runs_dir.iterdir() if p.is_dir()):
            try:
                check_name(run_dir.name, "run name")
            except StoreError:
                continue  # not a name this server gives (a hand-made folder): no run of ours
            path = run_dir / "run.json"
            try:
                info = RunInfo.from_dict(json.loads(path.read_text()))
                check_name(info.name, "run name")
                if info.name != run_dir.name:
                    raise ValueError(f"it names the run {info.name!r}")
            except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
                info = _unreadable(path, e)
            if info.status in ("running", "stopping"):
                if info.pid is not None and not _reap(info.pid, info.pid_start):
                    # It will not die (yet): it stays "stopping", and counts as the one run going.
                    info.status = "stopping"
                    self._runs[info.name] = info
                    watcher = threading.Thread(target=self._watch_leftover, args=(info,), daemon=True)
                    watcher.start()
                    self._watchers.append(watcher)
                    continue
                info.status = "stopped"
                info.ended = info.ended or time.time()
                info.error = "the server stopped while this run was going; its trainer was ended"
                info.pid = info.pid_start = None
                self._save(info)
            policy = run_policy(path.parent)
            info.policy = str(policy) if policy else None
            self._runs[info.name] = info

    def _watch_leftover(self, info: RunInfo) -> None:
        assert info.pid is not None
        while _alive(info.pid, info.pid_start):
            _kill_group(info.pid, signal.SIGKILL)
            time.sleep(0.5)
        policy = run_policy(self.store.run_dir(info.name))
        with self._lock:
            info.status, info.ended = "stopped", time.time()
            info.pid = info.pid_start = None
            info.policy = str(policy) if policy else None
        self._save_or_warn(info)


def _unreadable(path: Path, e: Exception) -> RunInfo:
    """The record of a run folder whose ``run.json`` cannot be read: failed, saying why (not saved, so
    whatever is left of the file stays for a human to look at)."""
    why = "is missing" if isinstance(e, FileNotFoundError) else f"cannot be read ({type(e).__name__}: {e})"
    try:
        started = path.parent.stat().st_mtime
    except OSError:
        started = time.time()
    error = f"run.json {why}; the run's files are kept in {path.parent}"
    return RunInfo(path.parent.name, RunRequest(), "failed", started=started, ended=started, error=error)


def _abandon(proc: subprocess.Popen[bytes] | None, run_dir: Path) -> None:
    """Undo a start that failed half-way (a full disk, a trainer that cannot be found): kill the
    trainer if it was spawned and remove the run's new folder."""
    if proc is not None:
        _signal(proc, signal.SIGKILL)
        proc.wait()
        for pipe in (proc.stdout, proc.stderr):
            if pipe is not None:
                pipe.close()
    shutil.rmtree(run_dir, ignore_errors=True)


def _which(program: str) -> str:
    """``execv`` needs a path: a bare program name is looked up on PATH as Popen would."""
    if os.sep in program:
        return program
    found = shutil.which(program)
    if found is None:
        raise RunError(f"command: {program!r} is not on PATH")
    return found


def _start_time(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks since boot, None if unknown (no /proc, or gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2 :].split()  # after "pid (comm) ": state is field 3
    return int(fields[19]) if fields[0] != "Z" else None  # field 22: starttime


def _alive(pid: int, start: int | None) -> bool:
    """Whether the process that was started as ``pid`` at ``start`` still runs (a zombie does not)."""
    now = _start_time(pid)
    if now is not None:
        return start is None or now == start
    if Path("/proc").is_dir():
        return False
    try:  # no /proc: only the pid can be checked
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill_group(pid: int, sig: int) -> None:
    for kill in (os.killpg, os.kill):  # the trainer leads its own session; else the process alone
        try:
            kill(pid, sig)
            return
        except ProcessLookupError:
            continue
        except PermissionError:
            return


def _reap(pid: int, start: int | None, wait_s: float = REAP_WAIT_S) -> bool:
    """Kill a leftover trainer and wait for it to go; True once it is gone (or was never there). Without
    its start time (no /proc) the pid may belong to another process by now: it is left alone."""
    if start is None or not _alive(pid, start):
        return True
    _kill_group(pid, signal.SIGKILL)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if not _alive(pid, start):
            return True
        time.sleep(0.05)
    return False


def _signal(proc: subprocess.Popen[bytes], sig: int) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)  # the whole session: the trainer may have its own workers
        except ProcessLookupError:
            pass
