"""The trial store: SQLite, one committed transaction per state change; the run's source of truth.

A trial moves through ``proposed -> building -> measured -> completed``, or ends ``failed`` with a
reason. Each change is its own transaction (``BEGIN IMMEDIATE ... COMMIT`` with
``synchronous=FULL``), and is also appended to the ``events`` table, so the history survives a
``kill -9`` at any instant and can be replayed. The run's own states (running, paused,
completed, aborted, failed) are appended to ``run_states`` the same way.

``paperbot resume`` rebuilds everything else from here: completed trials are told to a fresh
optimizer in order, and a trial found ``proposed``, ``building`` or ``measured`` is re-run with the
design recorded for it.
"""

from __future__ import annotations

import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from optimizer.stores.rules import (
    COLUMNS,
    IN_PROGRESS,
    RUN_STATES,
    TRIAL_STATES,
    NearCheck,
    StoreError,
    TrialRecord,
    TrialStoreBase,
    all_started,
    busy,
    check_run_state,
    check_transition,
    encode,
    encode_detail,
    event_from_row,
    next_attempt,
    proposed_detail,
    record_from_row,
)

# the states, the rules and the record are optimizer.stores.rules's, shared with the PostgreSQL store
__all__ = [
    "IN_PROGRESS",
    "RUN_STATES",
    "TRIAL_STATES",
    "StoreError",
    "TrialRecord",
    "TrialStore",
    "connect_readonly",
]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS trials (
    trial INTEGER PRIMARY KEY,
    state TEXT NOT NULL CHECK (state IN ('proposed', 'building', 'measured', 'completed', 'failed')),
    design TEXT NOT NULL,
    proposal TEXT NOT NULL DEFAULT '{}',
    reward REAL,
    measurement TEXT,
    reason TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    created_wall REAL NOT NULL,
    updated_wall REAL NOT NULL,
    sim_time REAL
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    trial INTEGER,
    state TEXT NOT NULL,
    wall REAL NOT NULL,
    sim_time REAL,
    detail TEXT
);
CREATE TABLE IF NOT EXISTS run_states (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    state TEXT NOT NULL CHECK (state IN ('running', 'paused', 'completed', 'aborted', 'failed')),
    reason TEXT,
    wall REAL NOT NULL
);
"""


def connect_readonly(path: Path) -> sqlite3.Connection:
    """Open an existing store without writing to it (no schema, no journal change, no lock taken for long).

    A WAL database needs its shared-memory file; on a read-only file system that file cannot be
    made, and nobody can be writing the store either, so it is then opened as immutable.
    """
    options = {"isolation_level": None, "check_same_thread": False, "uri": True}
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", **options)  # type: ignore[arg-type]
        db.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
        return db
    except sqlite3.OperationalError as exc:
        if "unable to open" not in str(exc) or os.access(path.parent, os.W_OK):
            raise
    return sqlite3.connect(f"file:{path}?mode=ro&immutable=1", **options)  # type: ignore[arg-type]


class TrialStore(TrialStoreBase):
    """The SQLite trial store of one run directory."""

    def __init__(self, path: str | Path, readonly: bool = False) -> None:
        """Open (creating if needed) the store at ``path``; ``readonly`` opens an existing one without writing."""
        self.path = Path(path)
        self.readonly = readonly
        if readonly:
            self._db = connect_readonly(self.path)
            return
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)

    @classmethod
    def create(cls, path: str | Path) -> None:
        """Make a new, empty store at ``path`` all at once.

        Its tables are made in a file beside it, which is then renamed into place, so a reader
        (or a kill) never meets a half-made store.

        Raises:
            FileExistsError: ``path`` exists already.
        """
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path}: a trial store is there already")
        partial = path.with_name(path.name + ".new")
        partial.unlink(missing_ok=True)
        store = cls(partial)
        store._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        store._db.execute("PRAGMA journal_mode=DELETE")  # one self-contained file to rename
        store.close()
        with open(partial, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(partial, path)

    def close(self) -> None:
        """Close the database."""
        self._db.close()

    def reconnect(self) -> None:
        """Open the file again (a store that was closed; a local file never loses its connection)."""
        self._db.close()
        self.__init__(self.path, readonly=self.readonly)  # type: ignore[misc]

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def _event(
        self, db: sqlite3.Connection, trial: int | None, state: str, sim_time: float | None, detail: Any
    ) -> None:
        db.execute(
            "INSERT INTO events (trial, state, wall, sim_time, detail) VALUES (?, ?, ?, ?, ?)",
            (trial, state, time.time(), sim_time, encode_detail(detail)),
        )

    # -- trial state changes --------------------------------------------------------------------

    def propose(
        self,
        design: dict[str, float],
        proposal: dict[str, Any] | None = None,
        sim_time: float | None = None,
        trial_limit: int | None = None,
        refuse_near: NearCheck | None = None,
    ) -> int:
        """Record a new trial with its design before anything is built; returns its number (1-based).

        ``trial_limit``: refuse (AllTrialsStartedError) once that many trials are completed.
        ``refuse_near`` is accepted for the common interface: a store of one cell has no other
        cell whose design a proposal could repeat.
        """
        now = time.time()
        with self._transaction() as db:
            busy_row = db.execute(
                "SELECT trial FROM trials WHERE state IN ('proposed', 'building', 'measured')"
            ).fetchone()
            if busy_row is not None:
                raise busy(busy_row[0])
            if trial_limit is not None:
                (completed,) = db.execute("SELECT COUNT(*) FROM trials WHERE state = 'completed'").fetchone()
                if completed >= trial_limit:
                    raise all_started(trial_limit, int(completed), 0)
            (last,) = db.execute("SELECT COALESCE(MAX(trial), 0) FROM trials").fetchone()
            trial = int(last) + 1
            db.execute(
                "INSERT INTO trials (trial, state, design, proposal, created_wall, updated_wall, sim_time)"
                " VALUES (?, 'proposed', ?, ?, ?, ?, ?)",
                (trial, encode(design), encode(proposal or {}), now, now, sim_time),
            )
            self._event(db, trial, "proposed", sim_time, proposed_detail(design, proposal))
        return trial

    def _transition(
        self,
        trial: int,
        new_state: str,
        sim_time: float | None,
        detail: Any = None,
        **columns: Any,
    ) -> None:
        with self._transaction() as db:
            row = db.execute("SELECT state FROM trials WHERE trial = ?", (trial,)).fetchone()
            check_transition(trial, row[0] if row is not None else None, new_state)
            sets = ", ".join(f"{name} = ?" for name in columns)
            sql = f"UPDATE trials SET state = ?, updated_wall = ?, sim_time = ?{', ' + sets if sets else ''} WHERE trial = ?"
            db.execute(sql, (new_state, time.time(), sim_time, *columns.values(), trial))
            self._event(db, trial, new_state, sim_time, detail)

    def begin_attempt(self, trial: int, sim_time: float | None = None, redo: bool = False) -> int:
        """A build attempt starts: the trial is ``building`` and its attempt count goes up; returns it.

        ``redo``: the attempt a stop interrupted starts over under its own number (the count
        stays), so an interrupted and resumed trial counts its attempts as a run that never stopped.
        """
        attempts, detail = next_attempt(self.get(trial).attempts, redo)
        self._transition(trial, "building", sim_time, detail, attempts=attempts)
        return attempts

    def note(self, trial: int | None, what: str, detail: Any = None, sim_time: float | None = None) -> None:
        """Append an event that is not a state change (a fault, a recovery) for the record."""
        with self._transaction() as db:
            self._event(db, trial, what, sim_time, detail)

    # -- run state ------------------------------------------------------------------------------

    def set_run_state(self, state: str, reason: str | None = None) -> None:
        """Append the run's new state."""
        check_run_state(state)
        with self._transaction() as db:
            db.execute(
                "INSERT INTO run_states (state, reason, wall) VALUES (?, ?, ?)", (state, reason, time.time())
            )

    def run_state(self) -> tuple[str, str | None] | None:
        """The run's latest state and its reason, or None before the run started."""
        row = self._db.execute("SELECT state, reason FROM run_states ORDER BY id DESC LIMIT 1").fetchone()
        return (row[0], row[1]) if row else None

    # -- reading --------------------------------------------------------------------------------

    @staticmethod
    def _record(row: tuple) -> TrialRecord:
        return record_from_row(row)

    _COLUMNS = COLUMNS

    def get(self, trial: int) -> TrialRecord:
        """One trial; raises StoreError if it does not exist."""
        row = self._db.execute(f"SELECT {self._COLUMNS} FROM trials WHERE trial = ?", (trial,)).fetchone()
        if row is None:
            raise StoreError(f"trial {trial} does not exist")
        return self._record(row)

    def trials(self, state: str | None = None) -> list[TrialRecord]:
        """All trials in order, or those in ``state``."""
        if state is None:
            rows = self._db.execute(f"SELECT {self._COLUMNS} FROM trials ORDER BY trial").fetchall()
        else:
            rows = self._db.execute(
                f"SELECT {self._COLUMNS} FROM trials WHERE state = ? ORDER BY trial", (state,)
            ).fetchall()
        return [self._record(r) for r in rows]

    def completed_numbers(self) -> set[int]:
        """The numbers of the completed trials."""
        return {n for (n,) in self._db.execute("SELECT trial FROM trials WHERE state = 'completed'")}

    def in_progress(self) -> TrialRecord | None:
        """The trial that is proposed, building or measured, if any (there is at most one)."""
        row = self._db.execute(
            f"SELECT {self._COLUMNS} FROM trials WHERE state IN ('proposed', 'building', 'measured')"
            " ORDER BY trial DESC LIMIT 1"
        ).fetchone()
        return self._record(row) if row else None

    def last_finished(self) -> TrialRecord | None:
        """The latest trial that ended, completed or failed."""
        row = self._db.execute(
            f"SELECT {self._COLUMNS} FROM trials WHERE state IN ('completed', 'failed') ORDER BY trial DESC LIMIT 1"
        ).fetchone()
        return self._record(row) if row else None

    def counts(self) -> dict[str, int]:
        """Number of trials in each state."""
        counts = dict.fromkeys(TRIAL_STATES, 0)
        for state, n in self._db.execute("SELECT state, COUNT(*) FROM trials GROUP BY state"):
            counts[state] = n
        return counts

    def event_span(self) -> tuple[float, float] | None:
        """The wall times of the first and the latest event, None before any."""
        first, last = self._db.execute("SELECT MIN(wall), MAX(wall) FROM events").fetchone()
        return (float(first), float(last)) if first is not None else None

    def best(self) -> TrialRecord | None:
        """The completed trial with the highest reward (the earliest on ties)."""
        row = self._db.execute(
            f"SELECT {self._COLUMNS} FROM trials WHERE state = 'completed' ORDER BY reward DESC, trial ASC LIMIT 1"
        ).fetchone()
        return self._record(row) if row else None

    def consecutive_failures(self) -> int:
        """How many of the latest finished trials failed in a row."""
        n = 0
        for (state,) in self._db.execute(
            "SELECT state FROM trials WHERE state IN ('completed', 'failed') ORDER BY trial DESC"
        ):
            if state != "failed":
                break
            n += 1
        return n

    def events(self, trial: int | None = None) -> list[dict[str, Any]]:
        """The event history (all, or of one trial)."""
        sql = "SELECT id, trial, state, wall, sim_time, detail FROM events"
        rows = self._db.execute(
            sql + (" WHERE trial = ?" if trial is not None else "") + " ORDER BY id",
            (trial,) if trial is not None else (),
        ).fetchall()
        return [event_from_row(r) for r in rows]
