"""``paperbot stop``'s two halves without a running process: the runner's watcher of the request file, and the refusals.

The stops themselves, on running processes, are in tests/test_web_dashboard.py.
"""

from __future__ import annotations

import json
import shutil

import pytest

from cell.runtime.rundir import RunDirError
from cell.runtime.stop_request import STOP_REQUEST_FILE, StopRequestWatcher, request_stop
from optimizer.stores.sqlite import TrialStore
from tests.helpers import Gate, finished_run, wait_until


def test_the_watcher_sees_a_request_made_during_the_session_and_clears_it_at_both_ends(tmp_path):
    request = tmp_path / STOP_REQUEST_FILE
    request.write_text("{}")  # left by a session that ended before acting on it
    watcher = StopRequestWatcher(request, poll_s=0.01)
    watcher.start()
    assert not request.exists() and not watcher.requested
    request.write_text("{}")
    wait_until(lambda: watcher.requested, "the watcher seeing the request")
    watcher.close()
    assert not request.exists()


def test_no_file_no_watcher():
    watcher = StopRequestWatcher(None)
    watcher.start()
    watcher.close()
    assert not watcher.requested


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    run, _outcome = finished_run(tmp_path_factory.mktemp("stop") / "run", "airplane", 1)
    return run.path


def test_a_run_that_is_not_running_is_not_stopped(finished):
    for after_trial in (False, True):
        with pytest.raises(RunDirError, match="not running"):
            request_stop(finished, after_trial=after_trial)
    assert not (finished / STOP_REQUEST_FILE).exists()


def test_a_run_held_on_another_host_is_stopped_there(finished, tmp_path):
    run_dir = tmp_path / "elsewhere"
    shutil.copytree(finished, run_dir)
    store = TrialStore(run_dir / "trials.sqlite")
    store.set_run_state("running")
    store.close()
    (run_dir / "lock").write_text(json.dumps({"pid": 4242, "host": "cell-2", "command": "run", "since": 0}))
    (run_dir / "ticks.jsonl").touch()  # it ticked just now
    with pytest.raises(RunDirError, match="runs on cell-2 \\(process 4242\\): run 'paperbot stop' there"):
        request_stop(run_dir, after_trial=True)
    assert not (run_dir / STOP_REQUEST_FILE).exists()


def test_a_request_between_trials_waits_for_the_trial_the_running_skill_begins(tmp_path, monkeypatch):
    """The request comes while the next trial's proposal is in flight: the run pauses after that trial, not inside it.

    The second proposal's commit is held on a gate (the store's worker thread) while the request
    file is written and seen; the gate opens on the next tick. The skill then finishing is the
    proposal, which begins trial 2: pausing once it ends would leave trial 2 in progress.
    """
    from cell.runtime.session import execute, plan_run

    gate = Gate()
    original = TrialStore.propose
    proposals = []

    def propose(self, *args, **kwargs):
        proposals.append(1)
        if len(proposals) == 2:
            gate.hold()
        return original(self, *args, **kwargs)

    monkeypatch.setattr(TrialStore, "propose", propose)
    watchers: list[StopRequestWatcher] = []
    start = StopRequestWatcher.start
    monkeypatch.setattr(StopRequestWatcher, "start", lambda self: (watchers.append(self), start(self))[1])
    run = plan_run("airplane", trials=3, optimizer="random", seed=3, run_dir=tmp_path / "run")
    seen_at: list[int] = []

    def on_tick(_ctx, tick: int) -> None:
        if gate.entered.is_set() and not seen_at:
            (run.path / STOP_REQUEST_FILE).write_text("{}")
            wait_until(lambda: watchers[0].requested, "the runner's watcher to see the request")
            seen_at.append(tick)
        elif seen_at and not gate.opened.is_set():
            gate.opened.set()  # the runner took the request at the tick it was seen

    outcome = execute(run, on_tick=on_tick)
    assert outcome.state == "paused" and "after the trial" in outcome.reason, outcome
    store = TrialStore(run.store_file)
    try:
        assert [(r.trial, r.state) for r in store.trials()] == [(1, "completed"), (2, "completed")]
        assert store.in_progress() is None
    finally:
        store.close()
