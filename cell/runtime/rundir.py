"""The run directory: everything one run leaves behind, enough to resume it and to debug it.

::

    RUN_DIR/
      run.json        configuration: task, tree file and its sha256, cell, optimizer, seed,
                      trials planned, package version; one entry per session (run, resumes)
      trials.sqlite   the trial store (source of truth, see optimizer.stores.sqlite)
      ticks.jsonl     the tick log: one JSON line per behaviour status change
      tree.xml        the tree the run started with (a resume runs this copy)
      lock            the session lock: which process holds the run (see RunLock)
      starting        only while ``paperbot run`` checks its inputs, before run.json exists:
                      which process is creating the run (see mark_starting)

run.json is written atomically (temporary file, fsync, rename), so a crash never leaves it torn.
It records the package version and :data:`RUN_SCHEMA_VERSION`; a run directory written by a
newer schema is refused. One process at a time drives a run: ``run`` and ``resume`` hold an
exclusive OS lock on ``lock`` for the whole session (:class:`RunLock`), which the OS releases
when the process dies, so ``kill -9`` never leaves a run stuck; read-only commands (``status``,
``log``, ``report``) never take it.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import socket
import sqlite3
import tempfile
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from optimizer.stores.sqlite import connect_readonly

RUN_FILE = "run.json"
STORE_FILE = "trials.sqlite"
TICK_LOG_FILE = "ticks.jsonl"
TREE_FILE = "tree.xml"
LOCK_FILE = "lock"
STARTING_FILE = "starting"
RUN_SCHEMA_VERSION = 1
"""The layout of run.json this version writes and reads; a newer one is refused."""


_RUN_FIELDS: dict[str, type] = {
    "task": str,
    "optimizer": str,
    "seed": int,
    "space": str,
    "trials_planned": int,
    "tree_file": str,
    "cell": dict,
    "sessions": list,
}
"""The run.json fields every command reads, and their JSON types."""
_KIND_NAMES = {str: "a string", int: "an integer", dict: "an object", list: "a list"}


class RunDirError(ValueError):
    """A run directory that cannot be created or resumed; the message says why."""


class RunLockedError(RunDirError):
    """The run is held by another process; the message names it."""


class RunStartingError(RunDirError):
    """A directory that ``paperbot run`` is creating: it has checked nothing yet, so no run.json.

    ``alive`` is whether the creating process still runs (None: cannot tell, another host);
    ``holder`` is what it wrote of itself (pid, host, command, since). ``status`` and ``log``
    answer "starting" for it while the process lives, and say that it ended otherwise.
    """

    def __init__(self, path: Path, holder: dict[str, Any], alive: bool | None) -> None:
        """The directory, its marker's contents and whether the creating process lives."""
        self.path, self.holder, self.alive = path, holder, alive
        since = time.strftime("%H:%M:%S", time.localtime(float(holder.get("since", 0))))
        who = f"process {holder.get('pid', '?')} (since {since})"
        if alive is False:
            text = (
                f"{path}: {who} was creating a run here and ended before it was created "
                "(its output says why); start it again"
            )
        else:
            text = (
                f"{path}: starting: {who} is checking the tree, the cell and the optimizer; "
                "the run begins in a few seconds"
            )
        super().__init__(text)


def mark_starting(path: str | Path, command: str) -> Path | None:
    """Say at once, before the slow checks, that ``path`` is becoming a run: the ``starting`` marker.

    Made only where no run is yet (no run.json); returns the marker's path (None if none was
    made). :meth:`RunDirectory.create` removes it once run.json is written; the caller removes it
    (:func:`clear_starting`) when the run could not be created.
    """
    directory = Path(path)
    if directory.exists() and (not directory.is_dir() or (directory / RUN_FILE).exists()):
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
        marker = directory / STARTING_FILE
        holder = {"pid": os.getpid(), "host": socket.gethostname(), "command": command, "since": time.time()}
        write_json_atomic(marker, holder)
    except OSError:
        return None  # the run's own checks will say what is wrong with the directory
    return marker


def clear_starting(marker: Path, made: Path | None) -> None:
    """Remove a ``starting`` marker, and the folders it was made in from its own up to ``made``, as far as they are empty.

    ``made`` is the outermost folder that did not exist before the marker (None: none was made,
    or the run was created and keeps them).
    """
    marker.unlink(missing_ok=True)
    if made is None:
        return
    folder = marker.parent
    while True:
        try:
            folder.rmdir()  # only if empty
        except OSError:
            return
        if folder == made or folder.parent == folder:
            return
        folder = folder.parent


def first_missing(path: Path) -> Path | None:
    """The outermost folder of ``path`` (itself included) that does not exist yet; None if ``path`` exists."""
    missing = None
    for folder in (path, *path.parents):
        if folder.exists():
            break
        missing = folder
    return missing


def _process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs: it exists and, where /proc tells, is not a zombie (ended, not yet reaped)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, someone else's
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc (not Linux): existing is all we can tell
    return stat.rsplit(")", 1)[-1].split()[:1] != ["Z"]


class RunLock:
    """The exclusive lock one process holds on a run directory for a whole session.

    ``flock`` on ``RUN_DIR/lock``: the OS releases it when the process exits or dies, so a killed
    run never stays locked. The holder writes who it is (pid, host, command, since) into the file
    so that a second ``run`` or ``resume`` can say which process holds the run.
    """

    def __init__(self, run_dir: Path) -> None:
        """A lock on ``run_dir`` (not taken yet)."""
        self.path = run_dir / LOCK_FILE
        self._fd: int | None = None

    def acquire(self, command: str) -> None:
        """Take the lock now or raise :class:`RunLockedError` naming the holder; never waits."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise RunDirError(
                f"{self.path.parent}: cannot take the run's lock ({exc.strerror}): a run directory that "
                "cannot be written cannot be run or resumed (status, log and report only read it)"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = read_lock_holder(self.path.parent)
            who = (
                f"process {holder['pid']} ({holder.get('command', '?')}, since "
                f"{time.strftime('%H:%M:%S', time.localtime(holder.get('since', 0)))} on {holder.get('host', '?')})"
                if holder
                else "another process"
            )
            raise RunLockedError(
                f"{self.path.parent}: in use by {who}; wait for it to end or stop it first"
            ) from None
        holder = {"pid": os.getpid(), "host": socket.gethostname(), "command": command, "since": time.time()}
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(holder) + "\n").encode())
        os.fsync(fd)
        self._fd = fd

    def release(self) -> None:
        """Let go of the lock (the file stays: deleting it would race with the next holder)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        """Nothing: take the lock with :meth:`acquire` first."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Release on the way out."""
        self.release()


def read_lock_holder(run_dir: Path) -> dict[str, Any] | None:
    """Who last held the run's lock (pid, host, command, since), read without taking it; None if nobody did."""
    return _read_holder(run_dir / LOCK_FILE)


def _read_holder(path: Path) -> dict[str, Any] | None:
    """A process's own record (pid, host, command, since) in ``path``; None if there is none."""
    try:
        data = json.loads(path.read_text() or "null")
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None


def lock_holder_alive(run_dir: Path) -> bool | None:
    """Whether the last holder of the lock is a live process on this host (None: cannot tell)."""
    return _holder_alive(read_lock_holder(run_dir))


def lock_held(run_dir: Path) -> bool | None:
    """Whether a process of this host holds the run's lock now, read from ``/proc/locks`` without taking it.

    None where that cannot be told (no ``/proc/locks``). A lock file that is not there is held by
    nobody. The lock is matched by the file's inode number alone (device numbers are written
    differently by some file systems): a stranger's lock on another file system's same inode can
    only make a dead run look alive, never the other way round.
    """
    try:
        inode = str((run_dir / LOCK_FILE).stat().st_ino)
    except FileNotFoundError:
        return False
    except OSError:
        return None
    try:
        table = Path("/proc/locks").read_text()
    except OSError:
        return None
    for line in table.splitlines():
        fields = line.split()  # "1: FLOCK ADVISORY WRITE pid maj:min:inode start end" ("->" for a waiter)
        if len(fields) >= 6 and fields[1] == "FLOCK" and fields[5].rsplit(":", 1)[-1] == inode:
            return True
    return False


def _holder_alive(holder: dict[str, Any] | None) -> bool | None:
    """Whether ``holder`` (pid, host) is a live process on this host (None: cannot tell)."""
    if holder is None:
        return None
    if holder.get("host") != socket.gethostname():
        return None
    return _process_alive(int(holder["pid"]))


def package_version() -> str:
    """The installed paperbot version (or "unknown" when run from a source tree)."""
    try:
        return metadata.version("paperbot")
    except metadata.PackageNotFoundError:
        return "unknown"


LOW_SPACE_BYTES = 1 << 20
"""Below this much free space a store that cannot be opened is blamed on the full disk, not on damage."""


def not_started(path: Path, what: str, exc: Exception) -> RunDirError:
    """The one line refusing a session whose ``path`` could not be written before anything started.

    A disk with under :data:`LOW_SPACE_BYTES` free is named as full, with its free bytes.
    """
    free = shutil.disk_usage(path.parent).free
    why = f"no space left on device ({free} bytes free)" if free < LOW_SPACE_BYTES else str(exc)
    return RunDirError(
        f"{path}: {what}: {why}; free space or fix the disk, then resume (nothing was started)"
    )


def store_problem(path: Path) -> str | None:
    """What is wrong with a trial store file, read-only (None when it is a store this version reads)."""
    if path.stat().st_size == 0:
        return "empty (0 bytes)"
    try:
        db = connect_readonly(path)
        try:
            tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            check = db.execute("PRAGMA quick_check").fetchone()[0]
        finally:
            db.close()
    except sqlite3.OperationalError as exc:  # could not be read, which is not damage
        free = shutil.disk_usage(path.parent).free
        if free < LOW_SPACE_BYTES:
            return (
                f"cannot be read: no space left on device ({free} bytes free; SQLite needs room to open it)"
            )
        return f"cannot be read ({exc})"
    except sqlite3.DatabaseError as exc:
        return f"damaged ({exc})"
    missing = {"trials", "events", "run_states"} - tables
    if missing:
        return f"not a trial store (no {', '.join(sorted(missing))} table)"
    if check != "ok":
        return f"damaged (integrity check: {check})"
    return None


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` to ``path`` so that readers see the old or the new file, never half of one."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass
class RunDirectory:
    """Paths and the run.json of one run."""

    path: Path

    @property
    def run_file(self) -> Path:
        """run.json."""
        return self.path / RUN_FILE

    @property
    def store_file(self) -> Path:
        """trials.sqlite."""
        return self.path / STORE_FILE

    @property
    def tick_log_file(self) -> Path:
        """ticks.jsonl."""
        return self.path / TICK_LOG_FILE

    @property
    def tree_copy(self) -> Path:
        """tree.xml: the tree the run started with."""
        return self.path / TREE_FILE

    def lock(self, command: str) -> RunLock:
        """Take the run's session lock (RunLockedError, naming the holder, if another process has it)."""
        lock = RunLock(self.path)
        lock.acquire(command)
        return lock

    @classmethod
    def create(cls, path: str | Path, config: dict[str, Any], tree: Path | None = None) -> RunDirectory:
        """Make a new run directory holding ``config`` (and a copy of ``tree``); refuses one that holds a run or its remains.

        With ``tree``, the file is copied to ``tree.xml`` before run.json is written, and run.json
        names the copy (``tree_file``, relative to the run directory) and the original
        (``tree_source``), so a resume runs the tree the run started with.
        """
        run_dir = cls(Path(path))
        if run_dir.path.exists() and not run_dir.path.is_dir():
            raise RunDirError(f"{run_dir.path}: exists and is not a directory")
        if run_dir.run_file.exists():
            raise RunDirError(f"{run_dir.path}: already holds a run; use 'paperbot resume {run_dir.path}'")
        remains = [name for name in (STORE_FILE, TICK_LOG_FILE) if (run_dir.path / name).exists()]
        if remains:
            raise RunDirError(
                f"{run_dir.path}: holds {' and '.join(remains)} but no {RUN_FILE}: the remains of a run; "
                "choose another --run-dir (nothing was changed)"
            )
        run_dir.path.mkdir(parents=True, exist_ok=True)
        with run_dir.lock("create"):
            if run_dir.run_file.exists():  # created by a process that got here first
                raise RunDirError(
                    f"{run_dir.path}: already holds a run; use 'paperbot resume {run_dir.path}'"
                )
            if tree is not None:
                shutil.copyfile(tree, run_dir.tree_copy)
                config = {**config, "tree_file": TREE_FILE, "tree_source": str(tree)}
            record = {
                **config,
                "created": time.time(),
                "paperbot_version": package_version(),
                "schema_version": RUN_SCHEMA_VERSION,
                "sessions": [],
            }
            write_json_atomic(run_dir.run_file, record)
        (run_dir.path / STARTING_FILE).unlink(missing_ok=True)
        return run_dir

    @classmethod
    def open(cls, path: str | Path) -> RunDirectory:
        """An existing run directory; raises RunDirError (one line) if it holds no usable run."""
        run_dir = cls(Path(path))
        if not run_dir.run_file.is_file():
            starting = _read_holder(run_dir.path / STARTING_FILE)
            if starting is not None:
                raise RunStartingError(run_dir.path, starting, _holder_alive(starting))
            raise RunDirError(f"{run_dir.path}: not a run directory (no {RUN_FILE})")
        try:
            data = run_dir.read()
        except json.JSONDecodeError as exc:
            raise RunDirError(f"{run_dir.run_file}:{exc.lineno}: unreadable: {exc.msg}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise RunDirError(f"{run_dir.run_file}: unreadable: {exc}") from None
        if not isinstance(data, dict):
            raise RunDirError(f"{run_dir.run_file}: not a run record (a JSON object)")
        for field, kind in _RUN_FIELDS.items():
            if field not in data:
                raise RunDirError(f"{run_dir.run_file}: field '{field}' is missing")
            if not isinstance(data[field], kind) or (kind is int and isinstance(data[field], bool)):
                raise RunDirError(
                    f"{run_dir.run_file}: field '{field}' must be {_KIND_NAMES[kind]}, got {data[field]!r}"
                )
        schema = data.get("schema_version", 1)
        if not isinstance(schema, int) or schema > RUN_SCHEMA_VERSION:
            raise RunDirError(
                f"{run_dir.run_file}: written by paperbot {data.get('paperbot_version', '?')} with run schema "
                f"{schema}; this paperbot ({package_version()}) reads schema {RUN_SCHEMA_VERSION} and older: "
                "upgrade paperbot to resume it"
            )
        return run_dir

    def _store_state(self) -> tuple[bool, int, str | None]:
        """(unborn, sessions that ran, the store's problem): the store is read and checked once.

        Unborn: no session ran, and the store is missing, empty or half made, which is what a kill
        while ``run`` was creating the directory leaves; the first session makes the store
        afresh. Once a session has run, the store is the run's record.
        """
        sessions = len(self.read().get("sessions", []))
        if not self.store_file.exists():
            return sessions == 0, sessions, None
        problem = store_problem(self.store_file)
        unborn = sessions == 0 and problem is not None and problem.startswith(("empty", "not a trial store"))
        return unborn, sessions, problem

    def check_store(self, clear_unborn: bool = False) -> bool:
        """Refuse (RunDirError, one line) a run whose trial store is missing, empty or damaged.

        A run that keeps its trials in a shared study has no store file; the study is checked
        when it is opened.

        A store that is not yet born (see :meth:`_store_state`) is accepted, and True is returned for
        it; with ``clear_unborn`` (a session about to start, under the run's lock) its half-made
        file is removed so that the session creates it. Read-only callers (``status``) leave it as
        it is.
        """
        if isinstance(self.read().get("study"), dict):
            return False  # a study on PostgreSQL (cell.runtime.run_store): opening it checks it
        unborn, sessions, problem = self._store_state()
        if unborn:
            if clear_unborn:
                for suffix in ("", "-journal", "-wal"):
                    (self.path / (STORE_FILE + suffix)).unlink(missing_ok=True)
            return True
        if not self.store_file.exists():
            raise RunDirError(
                f"{self.store_file}: missing, though {sessions} session(s) ran: the run's record "
                "is gone; restore it from a backup (nothing was started)"
            )
        if problem and problem.startswith("cannot be read"):
            raise RunDirError(f"{self.store_file}: {problem}; free space or fix the disk, then try again")
        if problem:
            raise RunDirError(f"{self.store_file}: {problem}; restore it from a backup (nothing was started)")
        return False

    def read(self) -> dict[str, Any]:
        """The run.json contents."""
        return json.loads(self.run_file.read_text())

    def update(self, **changes: Any) -> dict[str, Any]:
        """Merge ``changes`` into run.json atomically; returns the new contents."""
        data = self.read()
        data.update(changes)
        write_json_atomic(self.run_file, data)
        return data

    def start_session(self, kind: str, tree_file: str, tree_sha256: str) -> int:
        """Append a session (``run`` or ``resume``) to run.json; returns its number (0-based)."""
        data = self.read()
        sessions = data.setdefault("sessions", [])
        sessions.append(
            {"kind": kind, "started": time.time(), "tree_file": tree_file, "tree_sha256": tree_sha256}
        )
        try:
            write_json_atomic(self.run_file, data)
        except OSError as exc:  # a full disk before anything moved: one line, run.json as it was
            raise not_started(self.run_file, "the session cannot be recorded", exc) from None
        return len(sessions) - 1

    def end_session(self, number: int, **summary: Any) -> None:
        """Record how session ``number`` ended."""
        data = self.read()
        data["sessions"][number].update(ended=time.time(), **summary)
        write_json_atomic(self.run_file, data)
