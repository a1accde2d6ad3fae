"""A study's sessions give up on a server that makes them wait: ``lock_timeout`` and ``statement_timeout``.

A PostgreSQL server of this file's own (127.0.0.216; tests/postgres_server.py), each test a new
database; without the server's binaries or psycopg the tests skip naming what is missing, and fail
instead where CI is set. Every session :func:`~optimizer.stores.postgres_connection.connect` opens carries both
timeouts; a store call held up by another session's lock, or by a statement that does not end (a
trigger the test installs that sleeps, so the store's own transaction is what waits), ends with a
one-line StudyConnectionError naming the timeout and its length, as a lost server does (the cell
parks and retries), with its transaction rolled back: the study holds what it held before, and the
store goes on after ``reconnect()``. The tests shorten the timeouts to a fraction of a second; they
assert on what happened, never on how long it took (loaded machines).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from optimizer.stores.postgres import PostgresTrialStore
from optimizer.stores.postgres_connection import StudyConnectionError, StudyTimeouts, connect, study_name
from optimizer.stores.postgres_schema import SCHEMA_LOCK
from tests.postgres_server import Server, admin, server_fixtures

HOST = "127.0.0.216"  # this file's own loopback address
SHORT_MS = 300  # the timeout a test waits out
SLEEP_S = 15  # how long the test's trigger sleeps: far past any timeout here


server, study = server_fixtures(HOST)


def dbname(study: str) -> str:
    return study.rsplit("/", 1)[1]


def show(db: Any, setting: str) -> str:
    return db.execute(f"SHOW {setting}").fetchone()[0]


def session_state(server: Server, store: PostgresTrialStore) -> str:
    """What the server says the store's session is doing (``idle``: no transaction left open)."""
    with admin(server) as db:
        return db.execute(
            "SELECT state FROM pg_stat_activity WHERE pid = %s", (store._db.info.backend_pid,)
        ).fetchone()[0]


def started_trial(store: PostgresTrialStore) -> int:
    trial = store.propose({"a": 1.0})
    store.begin_attempt(trial)
    return trial


def snapshot(store: PostgresTrialStore, trial: int) -> tuple[Any, ...]:
    record = store.get(trial)
    events = [e["state"] for e in store.events()]
    return record.state, record.reward, record.measurement, record.attempts, events


def goes_on(store: PostgresTrialStore, trial: int) -> None:
    """The reconnected store finishes the trial (nothing of the cancelled change is left locked)."""
    store.mark_measured(trial, 2.0, {"x_m": 2.0})
    store.complete(trial)
    assert store.get(trial).state == "completed" and store.get(trial).reward == 2.0


# -- every session carries both --------------------------------------------------------------------


def test_a_session_that_connect_opens_has_a_lock_timeout_and_a_statement_timeout(study):
    db = connect(study, study_name(study), "paperbot timeouts test")
    try:
        assert (show(db, "lock_timeout"), show(db, "statement_timeout")) == ("10s", "20s")
        assert db.info.get_parameters()["tcp_user_timeout"] == "30000"  # the client's socket (libpq), kept
    finally:
        db.close()
    # the study's own options are kept; the timeouts in force are the caller's, which the messages name
    own = f"{study}?options=-c%20work_mem%3D8MB%20-c%20lock_timeout%3D1h"
    db = connect(
        own, study_name(study), "paperbot timeouts test", StudyTimeouts(lock_ms=300, statement_ms=700)
    )
    try:
        assert (show(db, "work_mem"), show(db, "lock_timeout"), show(db, "statement_timeout")) == (
            "8MB",
            "300ms",
            "700ms",
        )
    finally:
        db.close()


def test_a_stores_sessions_keep_the_timeouts_it_was_given_across_a_reconnect(study):
    store = PostgresTrialStore(study, cell="a", timeouts=StudyTimeouts(lock_ms=SHORT_MS, statement_ms=4000))
    try:
        for _ in range(2):
            assert (show(store._db, "lock_timeout"), show(store._db, "statement_timeout")) == ("300ms", "4s")
            assert show(store._db, "idle_in_transaction_session_timeout") == "1min"
            store.reconnect()
    finally:
        store.close()


@pytest.mark.parametrize("bad", [{"lock_ms": 0}, {"statement_ms": -1}, {"lock_ms": 1.5}, {"lock_ms": True}])
def test_a_timeout_that_is_not_a_positive_number_of_milliseconds_is_refused(bad):
    with pytest.raises(ValueError, match="must be a positive number of milliseconds"):
        StudyTimeouts(**bad)


# -- a lock held elsewhere: lock_timeout -----------------------------------------------------------


@pytest.fixture
def locking_store(study: str) -> Iterator[PostgresTrialStore]:
    store = PostgresTrialStore(study, cell="a", timeouts=StudyTimeouts(lock_ms=SHORT_MS))
    yield store
    store.close()


def test_a_change_and_a_read_held_up_by_a_lock_end_at_lock_timeout_and_apply_nothing(
    study, server, locking_store
):
    store = locking_store
    trial = started_trial(store)
    before = snapshot(store, trial)
    locker = admin(server, dbname(study))  # another session that takes the table and keeps it
    locker.execute("BEGIN")
    locker.execute("LOCK TABLE trials IN ACCESS EXCLUSIVE MODE")
    try:
        with pytest.raises(StudyConnectionError) as changing:
            store.mark_measured(trial, 9.0, {"x_m": 9.0})
        with pytest.raises(StudyConnectionError) as reading:
            store.get(trial)
        assert session_state(server, store) == "idle"  # the cancelled transaction was rolled back
    finally:
        locker.execute("ROLLBACK")
        locker.close()
    within = f"study {study_name(study)}: a lock was not granted within lock_timeout (300 ms)"
    assert str(changing.value) == f"{within}: trial {trial} becoming measured was not applied"
    assert str(reading.value) == f"{within}: nothing was read"
    assert changing.value.__suppress_context__  # no psycopg traceback chained to it
    store.reconnect()  # what the parked cell does
    assert snapshot(store, trial) == before
    goes_on(store, trial)


def test_opening_a_study_waits_for_the_schema_lock_until_lock_timeout_and_then_says_so(study, server):
    PostgresTrialStore(study).close()  # the tables are made
    with admin(server, dbname(study)) as holder:  # a cell stuck while making or upgrading the tables
        holder.execute("SELECT pg_advisory_lock(%s)", (SCHEMA_LOCK,))
        with pytest.raises(StudyConnectionError) as caught:
            PostgresTrialStore(study, cell="a", timeouts=StudyTimeouts(lock_ms=SHORT_MS))
        holder.execute("SELECT pg_advisory_unlock(%s)", (SCHEMA_LOCK,))
    assert str(caught.value) == (
        f"study {study_name(study)}: a lock was not granted within lock_timeout (300 ms):"
        " making the study's tables was not applied"
    )
    store = PostgresTrialStore(study, cell="a", timeouts=StudyTimeouts(lock_ms=SHORT_MS))
    assert store.propose({"a": 1.0}) == 1
    store.close()


# -- a statement that does not end: statement_timeout -----------------------------------------------


def test_a_change_that_runs_past_statement_timeout_ends_and_applies_nothing(study, server):
    store = PostgresTrialStore(study, cell="a", timeouts=StudyTimeouts(statement_ms=1000))
    try:
        trial = started_trial(store)
        before = snapshot(store, trial)
        with admin(
            server, dbname(study)
        ) as db:  # the trial's row update sleeps, inside the store's transaction
            db.execute(
                "CREATE FUNCTION slow() RETURNS trigger LANGUAGE plpgsql"
                f" AS $$ BEGIN PERFORM pg_sleep({SLEEP_S}); RETURN NEW; END $$"
            )
            db.execute("CREATE TRIGGER slow BEFORE UPDATE ON trials FOR EACH ROW EXECUTE FUNCTION slow()")
        with pytest.raises(StudyConnectionError) as caught:
            store.mark_measured(trial, 9.0, {"x_m": 9.0})
        assert session_state(server, store) == "idle"  # the cancelled transaction was rolled back
        with admin(server, dbname(study)) as db:
            db.execute("DROP TRIGGER slow ON trials")
        assert str(caught.value) == (
            f"study {study_name(study)}: the statement ran past statement_timeout (1 s):"
            f" trial {trial} becoming measured was not applied"
        )
        store.reconnect()
        assert snapshot(store, trial) == before
        goes_on(store, trial)
    finally:
        store.close()


def test_libpqs_own_connect_timeout_variable_wins_over_the_default_and_the_url_over_both(monkeypatch):
    psycopg = pytest.importorskip("psycopg", reason="the study extra: pip install -e '.[study]'")
    used: dict[str, Any] = {}

    def recording_connect(**params: Any) -> object:  # psycopg's connect, recording its libpq keywords
        used.clear()
        used.update(params)
        return object()

    monkeypatch.setattr(psycopg, "connect", recording_connect)
    url = f"postgresql://paperbot@{HOST}:5432/db"
    monkeypatch.delenv("PGCONNECT_TIMEOUT", raising=False)
    connect(url, "db", "test")
    assert used["connect_timeout"] == "10"
    monkeypatch.setenv("PGCONNECT_TIMEOUT", "120")  # libpq reads it when the keyword is not given
    connect(url, "db", "test")
    assert "connect_timeout" not in used
    connect(url + "?connect_timeout=3", "db", "test")
    assert used["connect_timeout"] == "3"
