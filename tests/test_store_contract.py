"""The trial store's contract, written once and run against both stores: SQLite and PostgreSQL.

Every test taking ``store_factory`` (or ``store``) runs twice, ``[sqlite]`` with
:class:`~optimizer.stores.sqlite.TrialStore` on a new file of the test's own and ``[postgres]`` with
:class:`~optimizer.stores.postgres.PostgresTrialStore` (cell ``a``) on a new database of the test's
own: a trial's states and their events, the refused transitions, counts, best and consecutive
failures, run states, what a kill leaves, two stores proposing at once, create, read-only, reconnect
and the trial limit. ``test_both_stores_record_and_refuse_exactly_the_same`` makes the same calls
on one of each and compares everything their read APIs say. Where the two stores differ (the
cell they record, the error a second create or a read-only store's change raises),
:class:`StoreFactory` says how, in one place, with the reason.

What only one store has is tested in that store's file: tests/test_postgres_store.py (several
cells on one study, a lost connection, the schema, joining cells). The SQLite store has nothing of
its own beyond this contract (what its write-ahead log holds after a kill is checked here, by
:meth:`SQLiteStores.check_killed_writer_left`).

The PostgreSQL server is one for the file (a module fixture, started by the first ``[postgres]``
test), on this file's own loopback address, 127.0.0.215, as the ``postgres`` system user when root
(tests/postgres_server.py). Without the PostgreSQL binaries, the ``postgres`` user (as root) or
psycopg, the ``[postgres]`` tests skip naming what is missing; with the environment variable CI set
they fail instead. The ``[sqlite]`` tests never need the server.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import sqlite3
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path
from typing import Any

import pytest

from optimizer.stores.postgres import PostgresTrialStore
from optimizer.stores.postgres_connection import StudyExistsError
from optimizer.stores.rules import AllTrialsStartedError, TrialStoreBase
from optimizer.stores.sqlite import StoreError, TrialStore
from tests.postgres_server import Server, admin, new_database, running_server

pytestmark = pytest.mark.slow(seconds=10)

HOST = "127.0.0.215"  # this file's own loopback address (tests/test_postgres_store.py has .210)


# -- the two stores --------------------------------------------------------------------------------


class StoreFactory:
    """Opens stores of one kind on one new, empty store of the test's own (``address``)."""

    #: The cell the stores record on their trials and events (None: the SQLite store names none).
    cell: str | None
    #: Python lines that bind ``store`` to a store at ``sys.argv[1]`` (the killed writer's).
    opening_lines: str
    #: What a second ``create`` at one address raises, and its message (both are FileExistsErrors).
    exists_refusal: tuple[type[Exception], str]
    #: What a read-only store raises for a change, and its message.
    readonly_refusal: tuple[type[Exception], str]

    def __init__(self, address: Any) -> None:
        self.address = address

    def __call__(self, address: Any = None, readonly: bool = False) -> TrialStoreBase:
        """A new store on ``address`` (the test's own store when None)."""
        raise NotImplementedError

    def create(self, address: Any) -> None:
        raise NotImplementedError

    def unused_address(self) -> Any:
        """An address where no store is yet."""
        raise NotImplementedError

    def query(self, sql: str) -> list[tuple[Any, ...]]:
        """The rows of ``sql`` read from the test's own store, past the store's API."""
        raise NotImplementedError

    def check_killed_writer_left(self) -> None:
        """What a writer killed without closing its store must have left behind (before it is reopened)."""


class SQLiteStores(StoreFactory):
    cell = None
    opening_lines = "from optimizer.stores.sqlite import TrialStore\n\nstore = TrialStore(sys.argv[1])"
    exists_refusal = (FileExistsError, "a trial store is there already")
    # The SQLite store does not check ``readonly`` itself: the read-only connection refuses the
    # change, so what the caller gets is sqlite3's error, not a StoreError (PostgreSQL's is one).
    readonly_refusal = (sqlite3.OperationalError, "attempt to write a readonly database")

    def __call__(self, address: Any = None, readonly: bool = False) -> TrialStore:
        return TrialStore(self.address if address is None else address, readonly=readonly)

    def create(self, address: Any) -> None:
        TrialStore.create(address)

    def unused_address(self) -> Path:
        return self.address.with_name("made_by_create.sqlite")

    def query(self, sql: str) -> list[tuple[Any, ...]]:
        with closing(sqlite3.connect(self.address)) as db:
            return db.execute(sql).fetchall()

    def check_killed_writer_left(self) -> None:
        wal = self.address.with_name(self.address.name + "-wal")
        assert wal.stat().st_size > 0  # no orderly close: the commits are still in the write-ahead log only


class PostgresStores(StoreFactory):
    cell = "a"
    opening_lines = (
        "from optimizer.stores.postgres import PostgresTrialStore\n\n"
        'store = PostgresTrialStore(sys.argv[1], cell="a")'
    )
    exists_refusal = (StudyExistsError, "a study is there already")
    readonly_refusal = (StoreError, "opened read-only")

    def __init__(self, server: Server, address: str) -> None:
        super().__init__(address)
        self.server = server
        self.dbname = address.rsplit("/", 1)[1]

    def __call__(self, address: Any = None, readonly: bool = False) -> PostgresTrialStore:
        return PostgresTrialStore(self.address if address is None else address, cell="a", readonly=readonly)

    def create(self, address: Any) -> None:
        PostgresTrialStore.create(address)

    def unused_address(self) -> str:
        return self.server.url(f"{self.dbname}_made_by_create")  # no such database yet: create makes it

    def query(self, sql: str) -> list[tuple[Any, ...]]:
        with admin(self.server, self.dbname) as db:
            return db.execute(sql).fetchall()


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    """The file's one PostgreSQL server (skips, or fails where CI is set, when it cannot be started)."""
    yield from running_server(HOST)


# the [postgres] tests reach the server through this fixture, not by naming it: they carry the
# postgres marker themselves (tests/conftest.py marks the tests that name ``server`` or ``study``)
@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store_factory(request: pytest.FixtureRequest, tmp_path: Path) -> StoreFactory:
    """Stores of each kind on a new, empty store of the test's own: a file, or a database of the file's server."""
    if request.param == "sqlite":
        return SQLiteStores(tmp_path / "trials.sqlite")
    server = request.getfixturevalue("server")  # only the [postgres] tests start (or skip for) the server
    return PostgresStores(server, new_database(server))


@pytest.fixture
def store(store_factory: StoreFactory) -> Iterator[TrialStoreBase]:
    s = store_factory()
    yield s
    s.close()


def finish(store, reward: float) -> int:
    trial = store.propose({"a": reward})
    store.begin_attempt(trial)
    store.mark_measured(trial, reward, {})
    store.complete(trial)
    return trial


# -- states, transitions, reads --------------------------------------------------------------------


def test_a_trial_goes_through_its_states_and_each_is_an_event(store, store_factory):
    trial = store.propose({"a": 1.0}, {"branch": "random"}, sim_time=1.0)
    assert trial == 1
    assert store.begin_attempt(trial) == 1
    store.mark_measured(trial, 3.5, {"x_m": 3.5})
    store.complete(trial)
    record = store.get(trial)
    cell = store_factory.cell
    assert (record.state, record.reward, record.attempts, record.cell) == ("completed", 3.5, 1, cell)
    assert [e["state"] for e in store.events(trial)] == ["proposed", "building", "measured", "completed"]
    assert {e.get("cell") for e in store.events(trial)} == {cell}  # SQLite's events name none (None)


def test_only_one_trial_in_progress_and_illegal_transitions_are_refused(store):
    t = store.propose({"a": 1.0})
    with pytest.raises(StoreError, match="still in progress"):
        store.propose({"a": 2.0})
    with pytest.raises(StoreError, match="cannot become completed"):
        store.complete(t)  # not measured yet
    store.fail(t, "arm error")
    with pytest.raises(StoreError):
        store.begin_attempt(t)
    with pytest.raises(StoreError, match="does not exist"):
        store.mark_measured(99, 1.0, {})
    assert store.get(t).reason == "arm error"
    assert store.propose({"a": 2.0}) == 2  # the refused proposal used no number
    assert [e["state"] for e in store.events(t)] == ["proposed", "failed"]  # the refusals left no event


def test_counts_best_and_consecutive_failures(store):
    for reward in (1.0, 4.0, 2.0):
        finish(store, reward)
    for _ in range(2):
        store.fail(store.propose({"a": 0.0}), "misfeed")
    assert store.counts() == {"proposed": 0, "building": 0, "measured": 0, "completed": 3, "failed": 2}
    assert store.best().trial == 2
    assert store.consecutive_failures() == 2
    assert store.last_finished().trial == 5


def test_the_completed_trials_not_yet_known_are_read_alone_in_trial_order(store):
    for reward in (1.0, 4.0, 2.0):
        finish(store, reward)
    store.fail(store.propose({"a": 0.0}), "misfeed")
    in_progress = store.propose({"a": 5.0})
    assert store.completed_numbers() == {1, 2, 3}  # not the failed trial, not the one in progress
    assert [r.trial for r in store.completed_not_in({2})] == [1, 3]
    assert [r.reward for r in store.completed_not_in(set())] == [1.0, 4.0, 2.0]
    assert store.completed_not_in({1, 2, 3}) == []
    store.begin_attempt(in_progress)
    store.mark_measured(in_progress, 6.0, {})
    store.complete(in_progress)
    assert [(r.trial, r.reward) for r in store.completed_not_in({1, 2, 3})] == [(5, 6.0)]


def test_the_event_span_runs_from_the_first_event_to_the_latest(store):
    assert store.event_span() is None  # nothing recorded yet
    first = finish(store, 1.0)
    second = finish(store, 2.0)
    walls = [e["wall"] for e in store.events()]
    assert store.event_span() == (min(walls), max(walls))
    assert store.events(first)[0]["wall"] == min(walls) and store.events(second)[-1]["wall"] == max(walls)


def test_run_states_are_appended_and_the_latest_is_the_runs(store, store_factory):
    assert store.run_state() is None
    store.set_run_state("running")
    store.set_run_state("paused", "operator")
    assert store.run_state() == ("paused", "operator")
    with pytest.raises(StoreError, match="unknown run state"):
        store.set_run_state("asleep")
    history = store_factory.query("SELECT state, reason FROM run_states ORDER BY id")
    assert history == [("running", None), ("paused", "operator")]


def test_a_proposal_past_the_trial_limit_is_refused_and_uses_no_number(store):
    finish(store, 1.0)
    finish(store, 2.0)
    with pytest.raises(
        AllTrialsStartedError, match=r"all 2 planned trials are completed \(2\) or in progress \(0\)"
    ):
        store.propose({"a": 3.0}, trial_limit=2)
    assert store.propose({"a": 3.0}, trial_limit=3) == 3


def _scenario(store) -> dict:
    """The same calls on either store; returns everything its read API says afterwards."""
    t1 = store.propose({"b": 2.0, "a": 1.0}, {"branch": "random"}, sim_time=1.0)
    store.begin_attempt(t1, sim_time=2.0)
    store.note(t1, "fault", {"kind": "misfeed"})
    store.begin_attempt(t1, redo=True)
    store.begin_attempt(t1)
    store.mark_measured(t1, 2.5, {"x_m": 2.5, "odd": math.inf})
    store.mark_measured(t1, 3.0, {"x_m": 3.0})
    store.complete(t1, sim_time=9.0)
    store.fail(store.propose({"a": 0.0}), "arm error")
    t3 = store.propose({"a": 5.0})
    store.begin_attempt(t3)
    store.mark_measured(t3, math.nan, {"x_m": None})  # NaN is stored as NULL in both
    store.complete(t3)
    t4 = store.propose({"a": 4.0})
    store.note(None, "paused by operator")
    refused = []
    for call in (
        lambda: store.complete(t4),
        lambda: store.propose({"a": 6.0}),
        lambda: store.begin_attempt(2),
        lambda: store.get(99),
        lambda: store.fail(99, "x"),
        lambda: store.set_run_state("bogus"),
    ):
        with pytest.raises(StoreError) as caught:
            call()
        refused.append(str(caught.value))
    store.set_run_state("running")
    store.set_run_state("paused", "operator")
    times = {"created_wall": 0.0, "updated_wall": 0.0, "cell": None}
    return {
        "trials": [dataclasses.replace(r, **times) for r in store.trials()],
        "completed": [r.trial for r in store.trials("completed")],
        "events": [{k: v for k, v in e.items() if k not in ("id", "wall", "cell")} for e in store.events()],
        "events_of_1": [e["state"] for e in store.events(1)],
        "refused": refused,
        "counts": store.counts(),
        "best": store.best().trial,
        "failures": store.consecutive_failures(),
        "in_progress": store.in_progress().trial,
        "last_finished": store.last_finished().trial,
        "run_state": store.run_state(),
    }


def test_both_stores_record_and_refuse_exactly_the_same(server, tmp_path):
    """One of each store, the same calls: everything their read APIs say is equal (the cell aside)."""
    postgres = PostgresStores(server, new_database(server))()
    sqlite = SQLiteStores(tmp_path / "trials.sqlite")()
    try:
        assert _scenario(postgres) == _scenario(sqlite)
        for store in (postgres, sqlite):  # the design's key order is kept (TEXT, not jsonb, in PostgreSQL)
            assert list(store.get(1).design) == ["b", "a"]
    finally:
        sqlite.close()
        postgres.close()


# -- what a kill leaves ----------------------------------------------------------------------------

# A child process writes through the store and is killed (SIGKILL: no close, no atexit, no rollback sent, no
# checkpoint) either right after a commit or in the middle of a transaction (mark_measured has updated the
# trial's row and is about to append its event when the kill comes): none of that transaction is there after.


def crashing_writer(open_store: str) -> str:
    """The child's script: ``open_store`` (Python lines binding ``store``), then the writes and the kill."""
    return _WRITER_IMPORTS + open_store + "\n" + _WRITES_THEN_KILL


_WRITER_IMPORTS = r"""
import os, signal, sys
"""
_WRITES_THEN_KILL = r"""first = store.propose({"a": 1.0}, {"branch": "random"})
store.begin_attempt(first)
store.mark_measured(first, 3.5, {"x_m": 3.5})
store.complete(first)
second = store.propose({"a": 2.0})
store.begin_attempt(second)
store.set_run_state("running")
if sys.argv[2] == "mid-transaction":
    def killed_while_writing_the_event(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGKILL)

    store._event = killed_while_writing_the_event
    store.mark_measured(second, 9.0, {"x_m": 9.0})
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.parametrize("when", ["after-commit", "mid-transaction"])
def test_a_kill_loses_nothing_committed_and_leaves_nothing_uncommitted(store_factory, when):
    script, address = crashing_writer(store_factory.opening_lines), str(store_factory.address)
    child = subprocess.run(
        [sys.executable, "-c", script, address, when], capture_output=True, text=True, timeout=60
    )
    assert child.returncode == -signal.SIGKILL, child.stderr  # it died where it was meant to, not of an error
    store_factory.check_killed_writer_left()
    store = store_factory()
    first = store.get(1)
    assert (first.state, first.reward, first.attempts) == ("completed", 3.5, 1)
    assert first.measurement == {"x_m": 3.5} and first.proposal == {"branch": "random"}
    assert [e["state"] for e in store.events(1)] == ["proposed", "building", "measured", "completed"]
    second = store.in_progress()
    assert (second.trial, second.state, second.design, second.attempts) == (2, "building", {"a": 2.0}, 1)
    assert second.reward is None and second.measurement is None  # the killed transaction's update is gone
    assert [e["state"] for e in store.events(2)] == ["proposed", "building"]
    assert store.counts() == {"proposed": 0, "building": 1, "measured": 0, "completed": 1, "failed": 0}
    assert store.run_state() == ("running", None)
    # the dead writer's lock is gone: the next session finishes the trial it left
    store.mark_measured(2, 4.0, {"x_m": 4.0})
    store.complete(2)
    assert store.propose({"a": 3.0}) == 3
    assert [e["state"] for e in store.events(2)] == ["proposed", "building", "measured", "completed"]
    store.close()


# -- several stores, opening and reopening ---------------------------------------------------------


def test_two_stores_of_one_cell_proposing_at_once_get_one_trial(store_factory):
    stores = [store_factory() for _ in range(2)]
    start = threading.Barrier(2)
    outcomes: list[object] = []

    def propose(store):
        start.wait()
        try:
            outcomes.append(store.propose({"a": 1.0}))
        except StoreError as exc:
            outcomes.append(str(exc))

    threads = [threading.Thread(target=propose, args=(s,)) for s in stores]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(outcomes, key=str) == [
        1,
        "trial 1 is still in progress: finish or fail it before proposing another",
    ]
    assert stores[0].counts()["proposed"] == 1
    for s in stores:
        s.close()


def test_create_makes_a_new_store_and_refuses_to_make_it_twice(store_factory):
    address = store_factory.unused_address()  # PostgreSQL: a database that is not there yet
    store_factory.create(address)
    store = store_factory(address)
    assert store.propose({"a": 1.0}) == 1
    store.close()
    refused, message = store_factory.exists_refusal
    with pytest.raises(refused, match=message):
        store_factory.create(address)
    with pytest.raises(FileExistsError):  # what both stores' create raise for a store that is there
        store_factory.create(address)


def test_a_readonly_store_reads_and_refuses_to_write(store_factory):
    writer = store_factory()
    finish(writer, 2.0)
    reader = store_factory(readonly=True)
    assert reader.best().trial == 1 and reader.counts()["completed"] == 1
    refused, message = store_factory.readonly_refusal
    with pytest.raises(refused, match=message):
        reader.propose({"a": 1.0})
    assert writer.counts()["proposed"] == 0 and writer.propose({"a": 1.0}) == 2  # the refusal wrote nothing
    reader.close()
    writer.close()


def test_a_store_reconnected_after_a_close_goes_on_where_it_was(store):
    trial = store.propose({"x": 1.0})
    store.close()
    store.reconnect()
    assert store.begin_attempt(trial) == 1 and store.in_progress().state == "building"
