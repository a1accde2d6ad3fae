"""The trial store: state changes, their order, and what survives a reopen."""

import signal
import subprocess
import sys

import pytest

from optimizer.store import StoreError, TrialStore


@pytest.fixture
def store(tmp_path):
    s = TrialStore(tmp_path / "trials.sqlite")
    yield s
    s.close()


def test_a_trial_goes_through_its_states_and_each_is_an_event(store):
    trial = store.propose({"a": 1.0}, {"branch": "random"}, sim_time=1.0)
    assert trial == 1
    assert store.begin_attempt(trial) == 1
    store.mark_measured(trial, 3.5, {"x_m": 3.5})
    store.complete(trial)
    record = store.get(trial)
    assert (record.state, record.reward, record.attempts) == ("completed", 3.5, 1)
    assert [e["state"] for e in store.events(trial)] == ["proposed", "building", "measured", "completed"]


def test_only_one_trial_in_progress_and_illegal_transitions_are_refused(store):
    t = store.propose({"a": 1.0})
    with pytest.raises(StoreError, match="still in progress"):
        store.propose({"a": 2.0})
    with pytest.raises(StoreError, match="cannot become completed"):
        store.complete(t)  # not measured yet
    store.fail(t, "arm error")
    with pytest.raises(StoreError):
        store.begin_attempt(t)
    assert store.get(t).reason == "arm error"
    assert store.propose({"a": 2.0}) == 2


def test_counts_best_and_consecutive_failures(store):
    for reward in (1.0, 4.0, 2.0):
        t = store.propose({"a": reward})
        store.begin_attempt(t)
        store.mark_measured(t, reward, {})
        store.complete(t)
    for _ in range(2):
        store.fail(store.propose({"a": 0.0}), "misfeed")
    assert store.counts() == {"proposed": 0, "building": 0, "measured": 0, "completed": 3, "failed": 2}
    assert store.best().trial == 2
    assert store.consecutive_failures() == 2


# A child process writes through TrialStore and is killed (SIGKILL: no close, no atexit, no checkpoint) either
# right after a commit or in the middle of a transaction (mark_measured has updated the trial's row and
# is about to append its event when the kill comes).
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
CRASHING_WRITER = crashing_writer("from optimizer.store import TrialStore\n\nstore = TrialStore(sys.argv[1])")


def crash_a_writer(path, when: str) -> None:
    child = subprocess.run(
        [sys.executable, "-c", CRASHING_WRITER, str(path), when], capture_output=True, text=True, timeout=60
    )
    assert child.returncode == -signal.SIGKILL, child.stderr  # it died where it was meant to, not of an error
    wal = path.with_name(path.name + "-wal")
    assert wal.stat().st_size > 0  # no orderly close: the commits are still in the write-ahead log only


def check_what_the_crash_left(path) -> TrialStore:
    """The committed state changes of the killed writer, all of them; returns the reopened store."""
    store = TrialStore(path)
    first = store.get(1)
    assert (first.state, first.reward, first.attempts) == ("completed", 3.5, 1)
    assert first.measurement == {"x_m": 3.5} and first.proposal == {"branch": "random"}
    assert [e["state"] for e in store.events(1)] == ["proposed", "building", "measured", "completed"]
    second = store.in_progress()
    assert (second.trial, second.state, second.design, second.attempts) == (2, "building", {"a": 2.0}, 1)
    assert second.reward is None and second.measurement is None
    assert [e["state"] for e in store.events(2)] == ["proposed", "building"]
    assert store.counts() == {"proposed": 0, "building": 1, "measured": 0, "completed": 1, "failed": 0}
    assert store.run_state() == ("running", None)
    return store


def check_the_store_goes_on(store: TrialStore) -> None:
    """The dead writer's lock is gone: the next session finishes the trial it left."""
    store.mark_measured(2, 4.0, {"x_m": 4.0})
    store.complete(2)
    assert store.propose({"a": 3.0}) == 3
    assert [e["state"] for e in store.events(2)] == ["proposed", "building", "measured", "completed"]
    store.close()


def test_everything_committed_survives_a_kill_right_after_a_commit(tmp_path):
    path = tmp_path / "trials.sqlite"
    crash_a_writer(path, "after-commit")
    check_the_store_goes_on(check_what_the_crash_left(path))


def test_a_kill_mid_transaction_leaves_none_of_it(tmp_path):
    path = tmp_path / "trials.sqlite"
    crash_a_writer(path, "mid-transaction")
    # the trial's row was updated to measured inside the transaction: neither that nor its event is there
    check_the_store_goes_on(check_what_the_crash_left(path))
