"""A run directory nothing can corrupt: one process per run, no silent loss, the tree the run started with."""

from __future__ import annotations

import json
import shutil
import signal
import sqlite3
import subprocess
from pathlib import Path

import pytest

from cell.runtime.rundir import RunDirectory, RunDirError
from cell.runtime.session import execute, plan_run
from cell.runtime.status import run_status
from optimizer.stores.sqlite import TrialStore
from tests.helpers import CLI, wait_until
from trees.registry import TASK_TREES

pytestmark = pytest.mark.slow(seconds=80)


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=300, cwd=cwd)


def one_line_error(result: subprocess.CompletedProcess, exit_code: int = 2) -> str:
    assert result.returncode == exit_code, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paperbot: "), result.stderr
    return lines[0]


def completed_run(tmp_path: Path, trials: int = 2) -> RunDirectory:
    run = plan_run("airplane", trials=trials, seed=4, optimizer="random", run_dir=tmp_path / "run")
    assert execute(run).state == "completed"
    return run


def completed_count(run_dir: Path) -> int:
    if not (run_dir / "trials.sqlite").exists():
        return 0
    store = TrialStore(run_dir / "trials.sqlite", readonly=True)
    try:
        return store.counts()["completed"]
    finally:
        store.close()


def test_a_second_controller_is_refused_naming_the_process_that_holds_the_run(tmp_path):
    run_dir = tmp_path / "run"
    args = [
        "run",
        "airplane",
        "--trials",
        "30",
        "--optimizer",
        "random",
        "--sim-speed",
        "200",
        "--run-dir",
        str(run_dir),
        "--quiet",
    ]
    first = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: completed_count(run_dir) >= 1)
        second = cli("resume", str(run_dir))
        line = one_line_error(second)
        assert f"in use by process {first.pid} (run, since " in line
        # status, log and report only read: they work beside the running process and change nothing
        before = (run_dir / "trials.sqlite").stat().st_mtime_ns
        status = cli("status", str(run_dir), "--json")
        assert status.returncode == 0 and json.loads(status.stdout)["state"] == "running"
        assert json.loads(status.stdout)["stale"] is False
        assert cli("report", str(run_dir)).returncode == 0
        assert (run_dir / "trials.sqlite").stat().st_mtime_ns >= before
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
        # the OS released the lock with the process: status sees it at once, resume goes on
        assert json.loads(cli("status", str(run_dir), "--json").stdout)["stale"] is True
        resumed = subprocess.run(
            CLI + ["resume", str(run_dir), "--quiet"], capture_output=True, text=True, timeout=300
        )
        assert resumed.returncode == 0, resumed.stderr
        assert completed_count(run_dir) == 30
    finally:
        if first.poll() is None:
            first.kill()


def test_a_missing_store_is_refused_and_never_restarted(tmp_path):
    run = completed_run(tmp_path)
    (run.path / "trials.sqlite").unlink()
    for command in (("resume", str(run.path)), ("status", str(run.path))):
        line = one_line_error(cli(*command))
        assert "trials.sqlite: missing, though 1 session(s) ran" in line
    assert not (run.path / "trials.sqlite").exists()  # nothing was created in its place


def test_a_damaged_or_empty_store_is_refused_with_one_line(tmp_path):
    run = completed_run(tmp_path)
    store_file = run.path / "trials.sqlite"
    store_file.write_bytes(b"this is not a database, just garbage " * 200)
    line = one_line_error(cli("resume", str(run.path)))
    assert "trials.sqlite: damaged" in line and "restore it from a backup" in line
    store_file.write_bytes(b"")
    assert "trials.sqlite: empty (0 bytes)" in one_line_error(cli("status", str(run.path)))
    assert store_file.stat().st_size == 0  # left as it was for the operator to look at


def test_a_run_killed_while_its_store_was_being_made_is_resumed_from_nothing(tmp_path):
    """kill -9 between run.json and the store's tables leaves a 0-byte or half-made store and no
    session: status reads it as not started, and resume makes the store and runs the run."""
    run = plan_run("airplane", trials=2, seed=4, optimizer="random", run_dir=tmp_path / "run")
    for remains in (b"", None):
        if remains is None:  # the file with only some of its tables
            run.store_file.unlink()
            db = sqlite3.connect(run.store_file)
            db.execute("CREATE TABLE trials (trial INTEGER PRIMARY KEY)")
            db.commit()
            db.close()
        else:
            run.store_file.write_bytes(remains)
        status = json.loads(cli("status", str(run.path), "--json").stdout)
        assert (status["reason"], status["trials_completed"]) == ("not started", 0)
        assert run.store_file.exists(), "status is read-only: it leaves the file as it found it"
    resumed = cli("resume", str(run.path), "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    assert completed_count(run.path) == 2


def test_the_remains_of_a_run_without_run_json_are_not_adopted(tmp_path):
    run = completed_run(tmp_path)
    (run.path / "run.json").unlink()
    before = (run.path / "trials.sqlite").read_bytes()
    line = one_line_error(cli("run", "airplane", "--run-dir", str(run.path), "--trials", "3"))
    assert "holds trials.sqlite and ticks.jsonl but no run.json" in line
    assert not (run.path / "run.json").exists() and (run.path / "trials.sqlite").read_bytes() == before
    assert "not a run directory" in one_line_error(cli("resume", str(run.path)))


def test_a_run_from_a_newer_schema_is_refused_with_the_reason(tmp_path):
    run = completed_run(tmp_path)
    data = json.loads(run.run_file.read_text())
    data.update(schema_version=99, paperbot_version="9.0.0")
    run.run_file.write_text(json.dumps(data))
    line = one_line_error(cli("resume", str(run.path)))
    assert "written by paperbot 9.0.0 with run schema 99" in line and "upgrade paperbot" in line


def test_a_resume_runs_the_tree_the_run_started_with(tmp_path):
    tree = tmp_path / "my_airplane.xml"
    shutil.copyfile(TASK_TREES["airplane"], tree)
    run = plan_run(str(tree), trials=2, seed=4, optimizer="random", run_dir=tmp_path / "run")
    tree.write_text("<root>edited after the run started</root>")  # the source may change or vanish
    assert execute(run).state == "completed"
    tree.unlink()
    status = run_status(run)
    assert status["trials_completed"] == 2
    data = run.read()
    data["trials_planned"] = 3
    run.run_file.write_text(json.dumps(data))
    assert execute(run).state == "completed"  # resumed with its own copy, the source being gone
    data = run.read()
    data["trials_planned"] = 4
    run.run_file.write_text(json.dumps(data))
    (run.path / "tree.xml").write_text(
        (run.path / "tree.xml").read_text().replace('num_attempts="3"', 'num_attempts="9"')
    )
    with pytest.raises(RunDirError, match=r"tree.xml: changed since the run started"):
        execute(run)
    assert completed_count(run.path) == 3


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--seed", "-1"], "--seed must be 0 or more, got -1"),
        (["--max-failures", "0"], "--max-failures must be at least 1, got 0"),
        (["--max-failures", "-1"], "--max-failures must be at least 1, got -1"),
        (["--sim-speed", "nan"], "--sim-speed must be a positive number, got nan"),
        (["--faults", "2.0"], "--faults: rate 2.0 for every fault must be in [0, 1]"),
        (["--faults", ""], "--faults: empty"),
        (["--faults", "misfeed=nan"], "--faults: rate nan for misfeed must be in [0, 1]"),
    ],
)
def test_bad_run_options_give_one_line_and_create_nothing(tmp_path, options, message):
    run_dir = tmp_path / "run"
    line = one_line_error(cli("run", "airplane", "--trials", "1", "--run-dir", str(run_dir), *options))
    assert message in line
    assert not run_dir.exists()


def test_faults_on_a_cell_with_real_devices_are_refused_naming_them_and_the_emulators(tmp_path):
    run_dir = tmp_path / "run"
    cell_file = Path(__file__).resolve().parents[1] / "cell" / "examples" / "two-xarms.yaml"
    line = one_line_error(
        cli(
            "run",
            "airplane",
            "--trials",
            "1",
            "--cell",
            str(cell_file),
            "--faults",
            "0.1",
            "--run-dir",
            str(run_dir),
        )
    )
    assert "--faults injects faults into simulated devices" in line
    assert (
        "folder (xarm), presser (xarm)" in line and "feeder" not in line
    )  # the example's feeder is simulated
    assert "paperbot emulate xarm|grbl|hx711 --faults" in line
    assert not run_dir.exists()


def test_a_run_dir_that_is_a_file_is_refused_and_left_alone(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("my notes")
    line = one_line_error(cli("run", "airplane", "--trials", "1", "--run-dir", str(target)))
    assert "exists and is not a directory" in line and target.read_text() == "my notes"


def test_the_tick_log_starts_a_fresh_line_after_a_torn_one(tmp_path):
    run = completed_run(tmp_path, trials=1)
    with run.tick_log_file.open("a") as f:
        f.write('{"event": "status", "tick": 99')  # a kill -9 mid-line
    data = run.read()
    data["trials_planned"] = 2
    run.run_file.write_text(json.dumps(data))
    assert execute(run).state == "completed"
    lines = run.tick_log_file.read_text().splitlines()
    torn = [line for line in lines if line.startswith('{"event": "status", "tick": 99')]
    assert torn == ['{"event": "status", "tick": 99']  # left as it was, alone on its line
    parsed = [json.loads(line) for line in lines if line != torn[0]]
    assert any(line["event"] == "run_started" and line["kind"] == "resume" for line in parsed)


def test_a_rebuilt_optimizer_asks_what_the_uninterrupted_one_would_after_failed_trials(tmp_path):
    from cell.runtime.optimizer_catch_up import rebuild_optimizer
    from optimizer import make_optimizer
    from optimizer.spaces import get_space

    space = get_space("airplane5")
    live = make_optimizer("random", space, seed=3)
    store = TrialStore(tmp_path / "trials.sqlite")
    outcomes = ["completed", "failed", "completed", "failed", "failed"]
    for outcome in outcomes:
        design = live.ask()
        trial = store.propose(space.as_dict(design))
        store.begin_attempt(trial)
        if outcome == "completed":
            store.mark_measured(trial, 1.0 + trial, {})
            store.complete(trial)
            live.tell(design, 1.0 + trial)
        else:
            store.fail(trial, "retries exhausted")
        # after every trial a rebuilt optimizer asks exactly what the live one asks next
        rebuilt = rebuild_optimizer("random", space, 3, store)
        expected = make_optimizer("random", space, seed=3)
        expected.__dict__.update(
            {k: (v.copy() if isinstance(v, list) else v) for k, v in live.__dict__.items()}
        )
        assert list(rebuilt.ask()) == list(expected.ask())
    store.close()


def test_a_rebuilt_optimizer_skips_the_re_asks_of_proposals_that_repeated_another_cells_design(tmp_path):
    from cell.runtime.optimizer_catch_up import rebuild_optimizer
    from optimizer import make_optimizer
    from optimizer.spaces import get_space

    space = get_space("airplane5")
    live = make_optimizer("random", space, seed=3)
    store = TrialStore(tmp_path / "trials.sqlite")
    live.tell(live.ask(), 1.0)
    first = store.propose(space.as_dict(live.designs[0]))
    store.begin_attempt(first)
    store.mark_measured(first, 1.0, {})
    store.complete(first)
    # the next proposal took three asks: two tries repeated designs other cells were building
    tries = [live.ask(), live.ask()]
    design = live.ask()
    proposal = {
        "proposal_tries": [{"design": space.as_dict(t), "repeats_trial": 9, "distance": 0.0} for t in tries]
    }
    caught = store.propose(space.as_dict(design), proposal)
    store.begin_attempt(caught)  # a stop catches it in progress: it re-runs its recorded design
    rebuilt = rebuild_optimizer("random", space, 3, store)
    assert rebuilt.asks_since_tell == live.asks_since_tell == 3
    assert list(rebuilt.ask()) == list(live.ask())  # the next ask, as the uninterrupted run's
    store.close()


def test_a_trial_caught_measured_keeps_its_measurement_on_resume(tmp_path):
    run = completed_run(tmp_path, trials=1)
    store = TrialStore(run.store_file)
    design = store.trials("completed")[0].design
    trial = store.propose(design)
    store.begin_attempt(trial)
    store.mark_measured(trial, 4.25, {"distance_m": 4.25})  # then the process died
    store.close()
    data = run.read()
    data["trials_planned"] = 2
    run.run_file.write_text(json.dumps(data))
    assert execute(run).state == "completed"
    store = TrialStore(run.store_file, readonly=True)
    record = store.get(trial)
    assert record.state == "completed" and record.reward == 4.25 and record.attempts == 1
    assert [e["state"] for e in store.events(trial)] == ["proposed", "building", "measured", "completed"]
    assert store.counts()["completed"] == 2
    store.close()


def test_a_full_disk_fails_the_run_cleanly_and_resume_completes_once_space_is_freed(small_disk):
    run = plan_run("airplane", trials=5, seed=2, optimizer="random", run_dir=small_disk / "run")
    filler = small_disk / "filler"
    filler.write_bytes(b"\0" * (shutil.disk_usage(small_disk).free - 60_000))
    result = cli("resume", str(run.path), "--quiet")
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    reason = result.stderr.strip().splitlines()[-1]
    assert reason.startswith("failed: ") and ("No space left on device" in reason or "disk is full" in reason)
    assert "arms parked" in reason
    filler.unlink()  # space is freed: the run goes on from its store
    resumed = cli("resume", str(run.path), "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    store = TrialStore(run.store_file, readonly=True)
    completed = store.trials("completed")
    assert [t.trial for t in completed] == [1, 2, 3, 4, 5]
    for trial in completed:
        assert [e["state"] for e in store.events(trial.trial)].count("proposed") == 1
    store.close()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("space"), "field 'space' is missing"),
        (lambda d: d.update(seed="seven"), "field 'seed' must be an integer, got 'seven'"),
        (lambda d: d.update(trials_planned=True), "field 'trials_planned' must be an integer, got True"),
        (lambda d: d.update(cell=[]), "field 'cell' must be an object, got []"),
    ],
)
def test_a_run_json_missing_a_field_or_of_the_wrong_type_names_the_field(tmp_path, change, message):
    run = completed_run(tmp_path, trials=1)
    data = json.loads(run.run_file.read_text())
    change(data)
    run.run_file.write_text(json.dumps(data))
    for command in ("resume", "status", "report"):
        line = one_line_error(cli(command, str(run.path)))
        assert f"run.json: {message}" in line


def test_a_read_only_run_directory_is_refused_by_resume_and_still_read_by_status(small_disk):
    run = plan_run("airplane", trials=2, seed=4, optimizer="random", run_dir=small_disk / "run")
    remounted = subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], capture_output=True, text=True)
    assert remounted.returncode == 0, remounted.stderr
    line = one_line_error(cli("resume", str(run.path)))
    assert "cannot take the run's lock (Read-only file system)" in line
    status = cli("status", str(run.path), "--json")
    assert status.returncode == 0 and json.loads(status.stdout)["reason"] == "not started"
    assert cli("report", str(run.path)).returncode == 0
