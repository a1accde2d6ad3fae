"""The trial store of a study in PostgreSQL: several cells, one database, one committed transaction per change.

The same trials, events and run states as the SQLite store of a run directory
(:mod:`optimizer.stores.sqlite`), with the same transitions and reads (:mod:`optimizer.stores.rules` is the
one definition of both), made ready for several cells sharing one study:

- every trial, event and run state records the ``cell`` whose store wrote it (a name given at open);
- trial numbers are the study's, allocated by the database from a counter row that each proposal
  increments inside its own transaction: gap-free and in commit order (trial N is the study's Nth
  proposal), and no two cells ever get the same number;
- each cell has at most one trial in progress (a partial unique index says so in the schema), and
  ``in_progress()``, ``last_finished()``, ``consecutive_failures()`` and ``run_state()`` are the
  cell's own, so a cell never re-runs, reports or counts another cell's trial; a cell may not change
  another cell's trial either. ``get``, ``trials``, ``counts``, ``best`` and ``events`` are the study's.

Isolation: READ COMMITTED with row locks, not SERIALIZABLE. Each state change locks what it changes
(``SELECT ... FOR UPDATE`` on the trial's row; a proposal updates the study's counter row, which
serializes proposals) before it reads the state it checks, so two connections never make conflicting
changes: the second waits for the first to commit and then checks against what it committed. No
transaction can fail for a serialization conflict, so none needs to be retried (a retry loop would
blur "applied or not" for the caller), and the invariants are also the schema's (CHECK constraints, the
one-in-progress-per-cell index). Every commit is durable (``synchronous_commit=on`` for the session).

A study is named by a URL, ``postgresql://user@127.0.0.1:5432/study``, or a libpq conninfo. Opening
one makes its tables in an empty database, and refuses, with one line, a database that holds other
tables or a study of a newer schema. A lost connection raises :class:`StudyConnectionError` naming
the study and saying whether the change was applied: a transaction is either committed or not,
and only a connection lost during the COMMIT itself leaves the caller unsure which. :meth:`~PostgresTrialStore.reconnect`
opens a new connection and replays nothing: the caller reads the study to learn whether the change
was applied (the session resumes from the study). A statement that the server gave up on, past the session's
``lock_timeout`` or ``statement_timeout`` (:class:`~optimizer.stores.postgres_connection.StudyTimeouts`), raises it
too, naming the timeout and its length: its transaction is rolled back whole, and the cell parks and retries as
it does for a lost server instead of waiting on it.

psycopg 3 is imported only when a study is opened: ``pip install 'paperbot[study]'``. The tables'
SQL is :mod:`optimizer.stores.postgres_schema`; reaching the server (the connection's settings, making the
database) is :mod:`optimizer.stores.postgres_connection`.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from optimizer.stores.postgres_connection import (
    DEFAULT_TIMEOUTS,
    StudyConnectionError,
    StudyExistsError,
    StudyTimeouts,
    connect,
    create_database,
    first_line,
    import_psycopg,
    study_name,
)
from optimizer.stores.postgres_schema import (
    FINISHED_SQL,
    IN_PROGRESS_SQL,
    SCHEMA_LOCK,
    SCHEMA_SQL,
    SCHEMA_VERSION,
    SESSION_SETTINGS,
    STUDY_SETTINGS,
    TABLES,
    TABLES_V1,
    UPGRADE_FROM_V1_SQL,
)
from optimizer.stores.rules import (
    COLUMNS,
    TRIAL_STATES,
    DesignTakenError,
    NearCheck,
    StoreError,
    TrialRecord,
    TrialStoreBase,
    all_started,
    busy,
    check_run_state,
    check_transition,
    decode,
    encode,
    encode_detail,
    event_from_row,
    missing_trial,
    next_attempt,
    proposed_detail,
    record_from_row,
)

DEFAULT_CELL = "cell"


@dataclass
class _Change:
    """One transaction in progress: its cursor, and what it changes (for the message if it is lost)."""

    cursor: Any
    what: str


class PostgresTrialStore(TrialStoreBase):
    """The trial store of one cell in a study kept in PostgreSQL (the same API as :class:`~optimizer.stores.sqlite.TrialStore`)."""

    def __init__(
        self,
        study: str,
        cell: str = DEFAULT_CELL,
        readonly: bool = False,
        timeouts: StudyTimeouts = DEFAULT_TIMEOUTS,
    ) -> None:
        """Open the study ``study`` (a URL or conninfo) for ``cell``, making its tables in an empty database.

        ``readonly`` opens an existing study without writing to it. ``timeouts``: how long one
        statement of the store's sessions may wait on the server (this one's and every reconnect's).
        Raises StoreError (one line) for a database that is not a paperbot study, or a study of a
        newer schema, and StudyConnectionError when the database cannot be reached.
        """
        self._open(study, cell, readonly, must_be_new=False, timeouts=timeouts)

    @classmethod
    def create(cls, study: str) -> None:
        """Make a new, empty study: the database if it is missing, then its tables, all at once.

        The tables are made in one transaction, so a reader (or a kill) never meets a half-made study.

        Raises:
            StudyExistsError: the database holds a study already.
            StoreError: the database holds tables that are not a study's.
        """
        store = cls.__new__(cls)
        try:
            store._open(study, DEFAULT_CELL, readonly=False, must_be_new=True)
        except StudyConnectionError:
            if not create_database(study, study_name(study)):
                raise
            store._open(study, DEFAULT_CELL, readonly=False, must_be_new=True)
        store.close()

    def _open(
        self,
        study: str,
        cell: str,
        readonly: bool,
        must_be_new: bool,
        timeouts: StudyTimeouts = DEFAULT_TIMEOUTS,
    ) -> None:
        if not isinstance(cell, str) or not cell.strip():
            raise StoreError(f"a cell needs a name, got {cell!r}")
        self.study = study_name(study)
        self._url = study  # kept for reconnect(); never shown (it may hold a password)
        self.cell = cell
        self.readonly = readonly
        self._timeouts = timeouts
        self._lock = threading.RLock()  # one transaction or read at a time on the connection
        self._connect(create=not readonly, must_be_new=must_be_new)

    def _connect(self, create: bool, must_be_new: bool = False) -> None:
        """Open the store's connection and prepare its session (closed again if that fails)."""
        self._db = connect(self._url, self.study, f"paperbot {self.cell}", self._timeouts)
        try:
            self._prepare(create=create, must_be_new=must_be_new)
        except BaseException:
            self._db.close()
            raise

    def close(self) -> None:
        """Close the connection to the study."""
        self._db.close()

    # -- the connection and its transactions ----------------------------------------------------

    def _prepare(self, create: bool, must_be_new: bool = False) -> None:
        """Set the session up, then check (or make) the study's tables under the schema lock."""
        try:
            for setting in SESSION_SETTINGS + (
                ("SET default_transaction_read_only = on",) if self.readonly else ()
            ):
                self._db.execute(setting)
        except import_psycopg().Error as exc:
            raise self._failure(exc, "opening the study", committing=False) from None
        with self._transaction("making the study's tables", writing=False) as change:
            cur = change.cursor
            if not self.readonly:
                cur.execute("SELECT pg_advisory_xact_lock(%s)", (SCHEMA_LOCK,))
            found = {
                row[0]
                for row in cur.execute(
                    "SELECT n.nspname || '.' || c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace"
                    " WHERE c.relkind IN ('r', 'p', 'v', 'm', 'f')"
                    " AND n.nspname NOT IN ('pg_catalog', 'information_schema') AND n.nspname NOT LIKE 'pg\\_%'"
                )
            }
            if not found:
                if not create:
                    raise StoreError(f"study {self.study}: the database holds no paperbot study")
                cur.execute(SCHEMA_SQL)
                self._schema = SCHEMA_VERSION
                cur.execute(
                    "INSERT INTO paperbot_study (schema_version, created_wall) VALUES (%s, %s)",
                    (SCHEMA_VERSION, time.time()),
                )
                return
            ours = {f"public.{table}" for table in TABLES}
            if "public.paperbot_study" not in found:
                raise StoreError(
                    f"study {self.study}: the database holds tables that are not a paperbot study"
                    f" ({', '.join(sorted(found)[:5])}{', ...' if len(found) > 5 else ''}): name an empty database"
                )
            row = cur.execute("SELECT schema_version FROM paperbot_study").fetchone()
            version = row[0] if row else None
            if version is None:
                raise StoreError(
                    f"study {self.study}: a damaged paperbot study (its paperbot_study row is gone)"
                )
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"study {self.study}: its schema version {version} is newer than this paperbot's"
                    f" ({SCHEMA_VERSION}): use a newer paperbot"
                )
            self._schema = version
            if version == 1 and found == {f"public.{table}" for table in TABLES_V1}:
                if self.readonly:
                    return  # read as it is: no cells table, no settings
                cur.execute(UPGRADE_FROM_V1_SQL)
                found, self._schema = ours, SCHEMA_VERSION
            if found != ours:
                extra, missing = sorted(found - ours), sorted(ours - found)
                raise StoreError(
                    f"study {self.study}: not a paperbot study as this paperbot knows it"
                    + (f"; tables that are not its: {', '.join(extra)}" if extra else "")
                    + (f"; tables missing: {', '.join(missing)}" if missing else "")
                )
            if must_be_new:
                raise StudyExistsError(f"study {self.study}: a study is there already")

    def _usable(self) -> None:
        if self._db.broken:
            raise StudyConnectionError(
                f"study {self.study}: the connection was lost earlier: open the study again"
            )
        if self._db.closed:
            raise StoreError(f"study {self.study}: the store is closed")

    def _failure(self, exc: BaseException, what: str | None, committing: bool) -> StoreError:
        """The one-line StoreError for a database error met while ``what`` (None: a read) was under way.

        A lost connection, and a statement the server gave up on (past ``lock_timeout`` or
        ``statement_timeout``, or cancelled), are StudyConnectionError: the cell parks and retries.
        """
        psycopg = import_psycopg()
        sqlstate = getattr(exc, "sqlstate", None) or ""
        lost = self._db.broken or self._db.closed or sqlstate.startswith(("08", "57P"))
        if lost and committing:
            return StudyConnectionError(
                f"study {self.study}: the connection was lost while committing {what}: it may or may not"
                f" have been applied; open the study again and look ({first_line(exc)})"
            )
        outcome = f"{what} was not applied" if what else "nothing was read"
        # an error the server answers (a COMMIT's too) leaves its transaction rolled back: not applied
        fired = None if lost else self._timeouts.fired(exc)
        if fired:
            return StudyConnectionError(f"study {self.study}: {fired}: {outcome}")
        if lost or (isinstance(exc, psycopg.OperationalError) and not sqlstate):
            return StudyConnectionError(
                f"study {self.study}: the connection was lost ({first_line(exc)}): {outcome}"
            )
        return StoreError(f"study {self.study}: the database refused {what or 'a read'}: {first_line(exc)}")

    @contextmanager
    def _transaction(self, what: str, writing: bool = True) -> Iterator[_Change]:
        """One committed transaction; rolled back whole if anything in it raises."""
        if writing and self.readonly:
            raise StoreError(f"study {self.study}: opened read-only, cannot record {what}")
        psycopg = import_psycopg()
        with self._lock:
            self._usable()
            change = _Change(self._db.cursor(), what)
            try:
                change.cursor.execute("BEGIN ISOLATION LEVEL READ COMMITTED")
                try:
                    yield change
                except BaseException:
                    if not self._db.broken:
                        self._db.execute("ROLLBACK")
                    raise
            except psycopg.Error as exc:
                if isinstance(exc, psycopg.errors.UniqueViolation) and "one_in_progress" in str(exc):
                    in_progress = self.in_progress()
                    raise busy(in_progress.trial if in_progress else 0) from None
                raise self._failure(exc, change.what, committing=False) from None
            try:
                change.cursor.execute("COMMIT")
            except psycopg.Error as exc:
                raise self._failure(exc, change.what, committing=True) from None

    def _rows(self, sql: str, params: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        """The rows of one read (its own snapshot: the connection commits each statement)."""
        with self._lock:
            self._usable()
            try:
                return self._db.execute(sql, params).fetchall()
            except import_psycopg().Error as exc:
                raise self._failure(exc, None, committing=False) from None

    def _event(self, cur: Any, trial: int | None, state: str, sim_time: float | None, detail: Any) -> None:
        cur.execute(
            "INSERT INTO events (trial, cell, state, wall, sim_time, detail) VALUES (%s, %s, %s, %s, %s, %s)",
            (trial, self.cell, state, time.time(), sim_time, encode_detail(detail)),
        )

    def reconnect(self) -> None:
        """Open a new connection to the study after the old one was lost (StudyConnectionError if it still cannot).

        Nothing is replayed: a change whose connection was lost was either committed or not, and
        the caller reads the study to learn which (the session does so by resuming from it).
        """
        with self._lock:
            with contextlib.suppress(Exception):
                self._db.close()
            self._connect(create=False)

    # -- the cells of the study -----------------------------------------------------------------

    def join(self, settings: dict[str, Any], run_dir: str, host: str, dry_run: bool = False) -> int:
        """Claim this store's cell name for the run in ``run_dir`` on ``host``; returns the cell's number.

        The first cell to join sets the study's :data:`STUDY_SETTINGS` (task, design space, trials
        planned in all); every later cell must bring the same, or it is refused naming the field.
        A name is one run directory's: a second run directory claiming it is refused (two runs
        under one name would share a trial in progress), the same run directory joining again is
        not. Cells are numbered 0, 1, 2... in the order they joined. ``dry_run`` checks all of it
        and records nothing (the number is then the one the cell would get).
        """
        wanted = {key: settings[key] for key in STUDY_SETTINGS}
        with self._transaction(f"cell {self.cell} joining the study") as change:
            cur = change.cursor
            (stored,) = cur.execute("SELECT settings FROM paperbot_study FOR UPDATE").fetchone()
            if stored is None:
                if not dry_run:
                    cur.execute("UPDATE paperbot_study SET settings = %s", (encode(wanted),))
            else:
                study_settings = decode(stored)
                for key in STUDY_SETTINGS:
                    if study_settings.get(key) != wanted[key]:
                        raise StoreError(
                            f"study {self.study}: its {key} is {study_settings.get(key)!r}, this run's"
                            f" {wanted[key]!r}: every cell of a study runs the same search"
                        )
            row = cur.execute(
                "SELECT number, run_dir, host FROM cells WHERE cell = %s", (self.cell,)
            ).fetchone()
            if row is not None:
                if (row[1], row[2]) != (run_dir, host):
                    raise StoreError(
                        f"study {self.study}: cell {self.cell!r} is the run in {row[1]} on {row[2]}:"
                        " give this run another --cell-name (or resume that one)"
                    )
                return int(row[0])
            (number,) = cur.execute("SELECT COUNT(*) FROM cells").fetchone()
            if dry_run:
                return int(number)
            cur.execute(
                "INSERT INTO cells (cell, number, run_dir, host, joined_wall) VALUES (%s, %s, %s, %s, %s)",
                (self.cell, number, run_dir, host, time.time()),
            )
            self._event(cur, None, "cell_joined", None, {"cell": self.cell, "run_dir": run_dir, "host": host})
        return int(number)

    def settings(self) -> dict[str, Any] | None:
        """The study's shared settings (None before a cell joined)."""
        if self._schema < 2:
            return None
        rows = self._rows("SELECT settings FROM paperbot_study")
        return decode(rows[0][0]) if rows and rows[0][0] is not None else None

    def cells(self) -> list[dict[str, Any]]:
        """The study's cells in the order they joined: name, number, run directory, host, and their counts."""
        if self._schema < 2:
            return []
        rows = self._rows(
            "SELECT c.cell, c.number, c.run_dir, c.host, c.joined_wall,"
            " COUNT(t.trial) FILTER (WHERE t.state = 'completed'),"
            " COUNT(t.trial) FILTER (WHERE t.state = 'failed'),"
            f" MIN(t.trial) FILTER (WHERE t.state IN ({IN_PROGRESS_SQL}))"
            " FROM cells c LEFT JOIN trials t ON t.cell = c.cell GROUP BY c.cell ORDER BY c.number"
        )
        return [
            {
                "cell": r[0],
                "number": int(r[1]),
                "run_dir": r[2],
                "host": r[3],
                "joined_wall": float(r[4]),
                "completed": int(r[5]),
                "failed": int(r[6]),
                "trial_in_progress": int(r[7]) if r[7] is not None else None,
            }
            for r in rows
        ]

    def others_in_progress(self) -> list[TrialRecord]:
        """The trials the study's other cells are building (proposed, building, measured), in order."""
        return [self._record(r) for r in self._rows(self._OTHERS_IN_PROGRESS, (self.cell,))]

    # -- trial state changes --------------------------------------------------------------------

    def propose(
        self,
        design: dict[str, float],
        proposal: dict[str, Any] | None = None,
        sim_time: float | None = None,
        trial_limit: int | None = None,
        refuse_near: NearCheck | None = None,
    ) -> int:
        """Record a new trial of this cell with its design before anything is built; returns its study-wide number.

        ``trial_limit``: refuse (AllTrialsStartedError) when that many of the study's trials are
        completed or in progress, counted under the counter row's lock, so cells proposing at once
        never start more than the limit between them. ``refuse_near``: checked under the same lock
        against the trials the other cells are building, so of two cells proposing the same design
        at once the second sees the first's and is refused (:class:`DesignTakenError`).
        """
        now = time.time()
        with self._transaction(f"cell {self.cell}'s proposal") as change:
            cur = change.cursor
            # the counter row's lock serializes proposals: the busy check below sees every earlier one
            (trial,) = cur.execute(
                "UPDATE paperbot_study SET last_trial = last_trial + 1 RETURNING last_trial"
            ).fetchone()
            change.what = f"cell {self.cell}'s proposal of trial {trial}"
            row = cur.execute(
                f"SELECT trial FROM trials WHERE cell = %s AND state IN ({IN_PROGRESS_SQL}) LIMIT 1",
                (self.cell,),
            ).fetchone()
            if row is not None:
                raise busy(row[0])
            if trial_limit is not None:
                completed, running = cur.execute(
                    "SELECT COUNT(*) FILTER (WHERE state = 'completed'),"
                    f" COUNT(*) FILTER (WHERE state IN ({IN_PROGRESS_SQL})) FROM trials"
                ).fetchone()
                if completed + running >= trial_limit:
                    raise all_started(trial_limit, int(completed), int(running))
            if refuse_near is not None:
                others = [
                    self._record(r) for r in cur.execute(self._OTHERS_IN_PROGRESS, (self.cell,)).fetchall()
                ]
                taken = refuse_near(others) if others else None
                if taken is not None:
                    raise DesignTakenError(taken[0], taken[1], others)
            cur.execute(
                "INSERT INTO trials (trial, cell, state, design, proposal, created_wall, updated_wall, sim_time)"
                " VALUES (%s, %s, 'proposed', %s, %s, %s, %s, %s)",
                (trial, self.cell, encode(design), encode(proposal or {}), now, now, sim_time),
            )
            self._event(cur, trial, "proposed", sim_time, proposed_detail(design, proposal))
        return int(trial)

    def _lock_trial(self, cur: Any, trial: int, new_state: str) -> int:
        """Lock the trial's row and check that this cell may make it ``new_state``; returns its attempts."""
        row = cur.execute(
            "SELECT state, cell, attempts FROM trials WHERE trial = %s FOR UPDATE", (trial,)
        ).fetchone()
        if row is not None and row[1] != self.cell:
            raise StoreError(f"trial {trial} is cell {row[1]}'s: cell {self.cell} cannot make it {new_state}")
        check_transition(trial, row[0] if row is not None else None, new_state)
        return int(row[2])

    def _change(
        self, cur: Any, trial: int, new_state: str, sim_time: float | None, detail: Any, **columns: Any
    ) -> None:
        sets = "".join(f", {name} = %s" for name in columns)
        cur.execute(
            f"UPDATE trials SET state = %s, updated_wall = %s, sim_time = %s{sets} WHERE trial = %s",
            (new_state, time.time(), sim_time, *columns.values(), trial),
        )
        self._event(cur, trial, new_state, sim_time, detail)

    def _transition(
        self, trial: int, new_state: str, sim_time: float | None, detail: Any = None, **columns: Any
    ) -> None:
        with self._transaction(f"trial {trial} becoming {new_state}") as change:
            self._lock_trial(change.cursor, trial, new_state)
            self._change(change.cursor, trial, new_state, sim_time, detail, **columns)

    def begin_attempt(self, trial: int, sim_time: float | None = None, redo: bool = False) -> int:
        """A build attempt starts: the trial is ``building`` and its attempt count goes up; returns it.

        ``redo``: the attempt a stop interrupted starts over under its own number (the count
        stays). The count is read under the row's lock, in the same transaction that raises it.
        """
        with self._transaction(f"trial {trial} becoming building") as change:
            attempts, detail = next_attempt(self._lock_trial(change.cursor, trial, "building"), redo)
            self._change(change.cursor, trial, "building", sim_time, detail, attempts=attempts)
        return attempts

    def note(self, trial: int | None, what: str, detail: Any = None, sim_time: float | None = None) -> None:
        """Append an event that is not a state change (a fault, a recovery) for the record."""
        with self._transaction(f"the note {what!r}") as change:
            self._event(change.cursor, trial, what, sim_time, detail)

    # -- run state ------------------------------------------------------------------------------

    def set_run_state(self, state: str, reason: str | None = None) -> None:
        """Append this cell's run's new state."""
        check_run_state(state)
        with self._transaction(f"cell {self.cell}'s run state {state}") as change:
            change.cursor.execute(
                "INSERT INTO run_states (cell, state, reason, wall) VALUES (%s, %s, %s, %s)",
                (self.cell, state, reason, time.time()),
            )

    def run_state(self) -> tuple[str, str | None] | None:
        """The latest state of this cell's run and its reason, or None before its run started."""
        rows = self._rows(
            "SELECT state, reason FROM run_states WHERE cell = %s ORDER BY id DESC LIMIT 1", (self.cell,)
        )
        return (rows[0][0], rows[0][1]) if rows else None

    # -- reading --------------------------------------------------------------------------------

    _SELECT = f"SELECT {COLUMNS}, cell FROM trials"
    _OTHERS_IN_PROGRESS = f"{_SELECT} WHERE cell <> %s AND state IN ({IN_PROGRESS_SQL}) ORDER BY trial"
    """The trials the other cells are building (the parameter: this store's cell), in order."""

    @staticmethod
    def _record(row: tuple[Any, ...]) -> TrialRecord:
        return record_from_row(row, cell=row[11])

    def get(self, trial: int) -> TrialRecord:
        """One trial of the study (any cell's); raises StoreError if it does not exist."""
        rows = self._rows(f"{self._SELECT} WHERE trial = %s", (trial,))
        if not rows:
            raise missing_trial(trial)
        return self._record(rows[0])

    def trials(self, state: str | None = None) -> list[TrialRecord]:
        """All the study's trials in order, or those in ``state``."""
        if state is None:
            rows = self._rows(f"{self._SELECT} ORDER BY trial")
        else:
            rows = self._rows(f"{self._SELECT} WHERE state = %s ORDER BY trial", (state,))
        return [self._record(r) for r in rows]

    def completed_numbers(self) -> set[int]:
        """The numbers of the study's completed trials (every cell's)."""
        return {int(n) for (n,) in self._rows("SELECT trial FROM trials WHERE state = 'completed'")}

    def in_progress(self) -> TrialRecord | None:
        """The trial of this cell that is proposed, building or measured, if any (there is at most one)."""
        rows = self._rows(
            f"{self._SELECT} WHERE cell = %s AND state IN ({IN_PROGRESS_SQL}) ORDER BY trial DESC LIMIT 1",
            (self.cell,),
        )
        return self._record(rows[0]) if rows else None

    def last_finished(self) -> TrialRecord | None:
        """The latest trial of this cell that ended, completed or failed (the one its progress line reports)."""
        rows = self._rows(
            f"{self._SELECT} WHERE cell = %s AND state IN ({FINISHED_SQL}) ORDER BY trial DESC LIMIT 1",
            (self.cell,),
        )
        return self._record(rows[0]) if rows else None

    def counts(self) -> dict[str, int]:
        """Number of the study's trials in each state."""
        counts = dict.fromkeys(TRIAL_STATES, 0)
        for state, n in self._rows("SELECT state, COUNT(*) FROM trials GROUP BY state"):
            counts[state] = int(n)
        return counts

    def event_span(self) -> tuple[float, float] | None:
        """The wall times of the study's first and latest event (any cell's), None before any."""
        ((first, last),) = self._rows("SELECT MIN(wall), MAX(wall) FROM events")
        return (float(first), float(last)) if first is not None else None

    def best(self) -> TrialRecord | None:
        """The study's completed trial with the highest reward (the earliest on ties)."""
        rows = self._rows(
            f"{self._SELECT} WHERE state = 'completed' ORDER BY reward DESC NULLS LAST, trial ASC LIMIT 1"
        )
        return self._record(rows[0]) if rows else None

    def consecutive_failures(self) -> int:
        """How many of this cell's latest finished trials failed in a row (its failures since its last success)."""
        ((n,),) = self._rows(
            "SELECT COUNT(*) FROM trials WHERE cell = %s AND state = 'failed' AND trial >"
            " COALESCE((SELECT MAX(trial) FROM trials WHERE cell = %s AND state = 'completed'), 0)",
            (self.cell, self.cell),
        )
        return int(n)

    def events(self, trial: int | None = None) -> list[dict[str, Any]]:
        """The study's event history (all, or of one trial); each event also names its ``cell``."""
        sql = "SELECT id, trial, state, wall, sim_time, detail, cell FROM events"
        if trial is None:
            rows = self._rows(sql + " ORDER BY id")
        else:
            rows = self._rows(sql + " WHERE trial = %s ORDER BY id", (trial,))
        return [{**event_from_row(r), "cell": r[6]} for r in rows]
