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
from tests.helpers import finished_run, wait_until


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
