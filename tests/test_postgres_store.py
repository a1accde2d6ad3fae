"""What only the PostgreSQL trial store of a study does, against a real PostgreSQL server that this file starts.

The contract that the SQLite store shares (states, refused transitions, the event history, run
states, what a kill leaves, create, read-only, reconnect) is tests/test_store_contract.py's, which
runs it against both stores. Here: what several cells on one study need (counts and run states per
cell, distinct trial numbers from concurrent processes, a trial in progress per cell), a lost
connection that fails cleanly and applies nothing by halves, the schema (refused databases, the
schema 1 upgrade, cells joining), and the product without psycopg.

One server for the file (a module fixture), listening on this file's own loopback address,
127.0.0.210, on a free port, with its unix socket and data directory in a temporary directory;
each test has its own database in it. PostgreSQL refuses to run as root, so as root the server runs
as the ``postgres`` system user. Without the PostgreSQL binaries, the ``postgres`` user (as root) or
psycopg, the server's tests skip naming what is missing; with the environment variable CI set they
fail instead.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator

import pytest

from optimizer.stores.postgres import PostgresTrialStore
from optimizer.stores.postgres_connection import INSTALL_HINT, StudyConnectionError, study_name
from optimizer.stores.sqlite import StoreError
from tests.helpers import free_port
from tests.postgres_server import admin, server_fixtures
from tests.test_store_contract import finish

pytestmark = pytest.mark.slow(seconds=12)

HOST = "127.0.0.210"  # this file's own loopback address (tests/benchmarks/store_transactions.py has .211)


server, study = server_fixtures(HOST)


@pytest.fixture
def store(study: str) -> Iterator[PostgresTrialStore]:
    s = PostgresTrialStore(study, cell="a")
    yield s
    s.close()


def test_counts_and_best_are_the_studys_and_consecutive_failures_the_cells(study):
    a, b = PostgresTrialStore(study, cell="a"), PostgresTrialStore(study, cell="b")
    for reward in (1.0, 4.0, 2.0):
        finish(a, reward)
    for _ in range(2):
        a.fail(a.propose({"a": 0.0}), "misfeed")
    b.fail(b.propose({"a": 0.0}), "misfeed")
    finish(b, 5.0)  # b's success after a's failures does not end a's run of them
    assert (
        a.counts() == b.counts() == {"proposed": 0, "building": 0, "measured": 0, "completed": 4, "failed": 3}
    )
    assert a.best().trial == b.best().trial == 7 and a.best().cell == "b"
    assert (a.consecutive_failures(), b.consecutive_failures()) == (2, 0)
    assert (a.last_finished().trial, b.last_finished().trial) == (5, 7)
    a.close()
    b.close()


def test_run_states_are_appended_per_cell(study, server):
    a, b = PostgresTrialStore(study, cell="a"), PostgresTrialStore(study, cell="b")
    assert a.run_state() is None
    a.set_run_state("running")
    b.set_run_state("running")
    a.set_run_state("paused", "operator")
    assert (a.run_state(), b.run_state()) == (("paused", "operator"), ("running", None))
    with pytest.raises(StoreError, match="unknown run state"):
        a.set_run_state("asleep")
    with admin(server, study.rsplit("/", 1)[1]) as db:
        history = db.execute("SELECT cell, state, reason FROM run_states ORDER BY id").fetchall()
    assert history == [("a", "running", None), ("b", "running", None), ("a", "paused", "operator")]
    a.close()
    b.close()


# -- several cells on one study ------------------------------------------------------------------

CELL_PROPOSING = r"""
import json, sys
from optimizer.stores.postgres import PostgresTrialStore

store = PostgresTrialStore(sys.argv[1], cell=sys.argv[2])
print("ready", flush=True)
sys.stdin.readline()
numbers = []
for i in range(int(sys.argv[3])):
    trial = store.propose({"i": float(i)})
    store.begin_attempt(trial)
    store.mark_measured(trial, float(i), {})
    store.complete(trial)
    numbers.append(trial)
print(json.dumps(numbers), flush=True)
"""


def test_two_cells_proposing_at_once_from_two_processes_get_distinct_numbers_and_lose_none(study):
    n = 50
    cells = {
        cell: subprocess.Popen(
            [sys.executable, "-c", CELL_PROPOSING, study, cell, str(n)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for cell in ("a", "b")
    }
    for proc in cells.values():
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    for proc in cells.values():  # both start together
        proc.stdin.write("go\n")
        proc.stdin.flush()
    numbers = {}
    for cell, proc in cells.items():
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        numbers[cell] = json.loads(out)
    a, b = numbers["a"], numbers["b"]
    assert sorted(a + b) == list(range(1, 2 * n + 1))  # distinct, gap-free, none lost
    assert a == sorted(a) and b == sorted(b)
    assert min(a) < max(b) and min(b) < max(a)  # they did interleave
    store = PostgresTrialStore(study, cell="a", readonly=True)
    assert store.counts()["completed"] == 2 * n
    assert [r.trial for r in store.trials() if r.cell == "a"] == a
    assert {e["cell"] for e in store.events(b[0])} == {"b"}
    store.close()


def test_each_cell_has_its_own_trial_in_progress_and_cannot_change_anothers(study):
    a, b = PostgresTrialStore(study, cell="a"), PostgresTrialStore(study, cell="b")
    ta = a.propose({"a": 1.0})
    tb = b.propose({"a": 2.0})  # a's trial in progress does not hold b back
    a.begin_attempt(ta)
    assert (a.in_progress().trial, a.in_progress().cell) == (ta, "a")
    assert (b.in_progress().trial, b.in_progress().state) == (tb, "proposed")
    with pytest.raises(StoreError, match="is cell a's: cell b cannot make it failed"):
        b.fail(ta, "not mine")
    with pytest.raises(StoreError, match="still in progress"):
        b.propose({"a": 3.0})
    a.fail(ta, "misfeed")
    assert a.in_progress() is None and b.in_progress().trial == tb
    assert a.get(tb).cell == "b"  # reading is the study's
    a.close()
    b.close()


# -- a lost connection -----------------------------------------------------------------------------


def test_a_connection_terminated_mid_transaction_fails_cleanly_and_applies_nothing(study, server, store):
    trial = store.propose({"a": 1.0})
    store.begin_attempt(trial)
    killer = admin(server)
    backend = store._db.info.backend_pid
    write_event = store._event

    def terminated_before_the_event(cur, *args):
        # the trial's row is updated, inside the transaction: then the server ends the session
        assert killer.execute("SELECT pg_terminate_backend(%s, 5000)", (backend,)).fetchone()[0]
        write_event(cur, *args)

    store._event = terminated_before_the_event
    with pytest.raises(StudyConnectionError) as caught:
        store.mark_measured(trial, 9.0, {"x_m": 9.0})
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"study {study_name(study)}: the connection was lost")
    assert message.endswith(f"trial {trial} becoming measured was not applied")
    assert caught.value.__suppress_context__  # no psycopg traceback chained to it
    with pytest.raises(StudyConnectionError, match="lost earlier: open the study again"):
        store.get(trial)
    killer.close()
    reopened = PostgresTrialStore(study, cell="a")
    record = reopened.get(trial)
    assert (record.state, record.reward, record.measurement) == ("building", None, None)
    assert [e["state"] for e in reopened.events(trial)] == ["proposed", "building"]
    reopened.mark_measured(trial, 9.0, {"x_m": 9.0})  # and nothing is left locked
    reopened.close()


def test_a_connection_terminated_while_idle_fails_cleanly_at_the_next_change(study, server, store):
    trial = store.propose({"a": 1.0})
    with admin(server) as killer:
        killer.execute("SELECT pg_terminate_backend(%s, 5000)", (store._db.info.backend_pid,))
    with pytest.raises(StudyConnectionError, match=f"trial {trial} becoming building was not applied"):
        store.begin_attempt(trial)
    reopened = PostgresTrialStore(study, cell="a")
    assert reopened.get(trial).state == "proposed" and reopened.get(trial).attempts == 0
    reopened.close()


def test_a_connection_lost_during_the_commit_says_it_may_have_been_applied(study, server, store):
    trial = store.propose({"a": 1.0})
    killer = admin(server)
    backend = store._db.info.backend_pid
    cursor = store._db.cursor

    class CutOffAtCommit:
        """A cursor whose COMMIT the server never answers: the session is ended just before it."""

        def __init__(self):
            self.real = cursor()

        def execute(self, query, *args, **kwargs):
            if query == "COMMIT":
                killer.execute("SELECT pg_terminate_backend(%s, 5000)", (backend,))
            return self.real.execute(query, *args, **kwargs)

    store._db.cursor = CutOffAtCommit
    with pytest.raises(
        StudyConnectionError, match="lost while committing trial 1 becoming failed: it may or may not"
    ):
        store.fail(trial, "misfeed")
    killer.close()


def test_an_unreachable_study_is_one_clean_line(server):
    closed = free_port(HOST)
    with pytest.raises(StudyConnectionError) as caught:
        PostgresTrialStore(f"postgresql://paperbot@{HOST}:{closed}/nowhere")
    assert str(caught.value).startswith(
        f"study postgresql://paperbot@{HOST}:{closed}/nowhere: cannot connect"
    )
    assert "\n" not in str(caught.value)
    with pytest.raises(StudyConnectionError, match='database "missing" does not exist'):
        PostgresTrialStore(server.url("missing"))


# -- the schema --------------------------------------------------------------------------------------


def test_a_database_that_is_not_a_study_or_a_newer_one_is_refused_in_one_line(server, study):
    dbname = study.rsplit("/", 1)[1]
    with pytest.raises(StoreError, match="holds no paperbot study"):
        PostgresTrialStore(study, readonly=True)  # read-only makes nothing
    with admin(server, dbname) as db:
        db.execute("CREATE TABLE inventory (id integer)")
    with pytest.raises(StoreError) as caught:
        PostgresTrialStore(study)
    assert "tables that are not a paperbot study (public.inventory)" in str(caught.value)
    assert "\n" not in str(caught.value)

    newer = server.url(f"{dbname}_newer")
    PostgresTrialStore.create(newer)
    with admin(server, f"{dbname}_newer") as db:
        db.execute("UPDATE paperbot_study SET schema_version = schema_version + 1")
    with pytest.raises(StoreError, match=r"its schema version 3 is newer than this paperbot's \(2\)"):
        PostgresTrialStore(newer)


SETTINGS = {"task": "airplane", "space": "airplane5", "trials_planned": 100}


def test_a_schema_1_study_is_read_as_it_is_and_upgraded_when_opened_for_writing(server, study):
    with PostgresTrialStore(study) as made:  # schema 2, taken back to schema 1's tables below
        trial = finish(made, 1.5)
    dbname = study.rsplit("/", 1)[1]
    with admin(server, dbname) as db:
        db.execute("DROP TABLE cells")
        db.execute("ALTER TABLE paperbot_study DROP COLUMN settings")
        db.execute("UPDATE paperbot_study SET schema_version = 1")
    reader = PostgresTrialStore(study, readonly=True)
    assert reader.get(trial).reward == 1.5 and reader.cells() == [] and reader.settings() is None
    reader.close()
    with PostgresTrialStore(study, cell="a") as writer:
        assert writer.join(SETTINGS, "/runs/a", "host1") == 0
        assert writer.get(trial).reward == 1.5
    with admin(server, dbname) as db:
        assert db.execute("SELECT schema_version FROM paperbot_study").fetchone()[0] == 2


def test_cells_join_by_name_with_the_studys_settings_and_one_run_directory_each(study):
    a, b = PostgresTrialStore(study, cell="a"), PostgresTrialStore(study, cell="b")
    assert a.settings() is None
    assert a.join(SETTINGS, "/runs/a", "host1") == 0
    assert b.join(SETTINGS, "/runs/b", "host2") == 1
    assert a.join(SETTINGS, "/runs/a", "host1") == 0  # the same run again (a resume)
    assert a.settings() == SETTINGS
    with pytest.raises(StoreError, match="its space is 'airplane5', this run's 'airplane3'"):
        PostgresTrialStore(study, cell="c").join({**SETTINGS, "space": "airplane3"}, "/runs/c", "h")
    impostor = PostgresTrialStore(study, cell="a")
    with pytest.raises(StoreError, match=r"cell 'a' is the run in /runs/a on host1: give this run another"):
        impostor.join(SETTINGS, "/elsewhere", "host3")
    trial = a.propose({"x": 1.0})
    assert [r.trial for r in b.others_in_progress()] == [trial] and a.others_in_progress() == []
    finish(b, 2.0)
    cells = {c["cell"]: c for c in a.cells()}
    assert cells["a"]["trial_in_progress"] == trial and cells["a"]["completed"] == 0
    assert cells["b"]["completed"] == 1 and cells["b"]["run_dir"] == "/runs/b" and "c" not in cells
    assert [e["state"] for e in a.events() if e["trial"] is None].count("cell_joined") == 2
    for store in (a, b, impostor):
        store.close()


def test_a_store_whose_connection_was_lost_reconnects_and_goes_on(study, server, store):
    trial = store.propose({"x": 1.0})
    with admin(server) as killer:
        killer.execute("SELECT pg_terminate_backend(%s, 5000)", (store._db.info.backend_pid,))
    with pytest.raises(StudyConnectionError):
        store.begin_attempt(trial)
    store.reconnect()
    assert store.begin_attempt(trial) == 1 and store.in_progress().state == "building"


def test_a_cell_needs_a_name(study):
    # what a read-only store reads and refuses is the contract's (tests/test_store_contract.py)
    with pytest.raises(StoreError, match="a cell needs a name"):
        PostgresTrialStore(study, cell=" ")


def test_without_psycopg_the_product_runs_and_opening_a_study_says_what_to_install():
    script = (
        "import sys; sys.modules['psycopg'] = None\n"
        "import optimizer.stores.postgres as s\n"
        "try:\n"
        "    s.PostgresTrialStore('postgresql://paperbot@127.0.0.210:1/none')\n"
        "except s.StoreError as exc:\n"
        "    print(exc)\n"
    )
    child = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert child.returncode == 0, child.stderr
    assert child.stdout.strip() == INSTALL_HINT
