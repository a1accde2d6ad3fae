"""Several simulated cells on one study in PostgreSQL: ``paperbot run --study``, as separate processes.

A PostgreSQL server of this file's own (127.0.0.212; tests/postgres_server.py), each test a new
database. The cells are ``paperbot`` processes, each with its own run directory, on one study:
together they complete the study's planned trials, no more; a cell killed with SIGKILL leaves its
trial to its own resume; a dropped link to the server parks a cell until the server answers again;
and the study reads back through ``status``, ``report`` and ``log`` like a run's own store.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from cell.runtime.rundir import RunDirectory
from cell.runtime.session import PlanError, plan_run
from cell.runtime.status import run_status
from optimizer.stores.postgres import PostgresTrialStore
from optimizer.stores.rules import StoreError
from tests.helpers import CLI, WAIT_S, T, free_port, wait_until
from tests.link_proxy import LinkProxy
from tests.postgres_server import admin, server_fixtures

pytestmark = [pytest.mark.slow(seconds=110), pytest.mark.postgres]

#: The ceiling on a wait for cell processes to get somewhere (start, import torch, run trials): only a
#: guard against a hang, long because a loaded machine runs several such processes at once (three
#: cells importing torch beside three CPU burners and a Ray bench took over 300 s).
PROCESSES_S = 900.0
#: How often a wait on the cells looks again: each look may open a connection to the study's server.
STUDY_POLL_S = 0.2
HOST = "127.0.0.212"  # this file's own loopback address


server, study = server_fixtures(HOST)


_cells_started: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _no_cell_outlives_its_test():
    """Kill the cells a test started and left running (it failed before waiting for them).

    A cell whose study went away retries for ever, by design; left behind, it would outlive the
    test run.
    """
    yield
    while _cells_started:
        proc = _cells_started.pop()
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def start_cell(
    study: str, name: str, tmp_path: Path, trials: int, *extra: str, optimizer: str = "random"
) -> subprocess.Popen:
    """A cell's ``paperbot run`` on the study (its run directory tmp_path/NAME), in the background.

    Its stderr goes to the file tmp_path/NAME.stderr, not a pipe: a pipe nobody reads while the
    test waits on something else would stop the cell once it filled.
    """
    args = ["run", "airplane", "--study", study, "--cell-name", name, "--trials", str(trials)]
    args += ["--optimizer", optimizer, "--run-dir", str(tmp_path / name), "--quiet", *extra]
    with (tmp_path / f"{name}.stderr").open("w") as stderr:
        proc = subprocess.Popen(CLI + args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=stderr, text=True)
    _cells_started.append(proc)
    return proc


def _stderr(proc: subprocess.Popen) -> str:
    run_dir = Path(proc.args[proc.args.index("--run-dir") + 1])
    return run_dir.with_name(run_dir.name + ".stderr").read_text()


def _last_ticks(proc: subprocess.Popen) -> str:
    ticks = Path(proc.args[proc.args.index("--run-dir") + 1]) / "ticks.jsonl"
    return "\n".join(ticks.read_text().splitlines()[-6:] if ticks.exists() else ["(no ticks.jsonl)"])


def none_ended(procs: list[subprocess.Popen]) -> None:
    """Fail at once, with its stderr, if a cell's process has ended while the test waits for it to get on."""
    for proc in procs:
        if proc.poll() is not None:
            pytest.fail(
                f"a cell ended (exit code {proc.returncode}) while the test waited on it; its last tick "
                f"events:\n{_last_ticks(proc)}\nits stderr:\n{_stderr(proc)}",
                pytrace=False,
            )


def cells_wait_until(cells: list[subprocess.Popen], predicate: Callable[[], T], what: str) -> T:
    """:func:`wait_until` with :data:`PROCESSES_S`, looking every :data:`STUDY_POLL_S`; at the ceiling the failure shows every cell's last tick events and stderr."""
    try:
        return wait_until(predicate, what, PROCESSES_S, poll_s=STUDY_POLL_S)
    except AssertionError as exc:
        shown = "\n".join(
            f"cell {proc.args[proc.args.index('--cell-name') + 1]} (running: {proc.poll() is None}), its last "
            f"tick events:\n{_last_ticks(proc)}\nits stderr:\n{_stderr(proc)}"
            for proc in cells
        )
        pytest.fail(f"{exc}\n{shown}", pytrace=False)


def finished(proc: subprocess.Popen, timeout: float = PROCESSES_S) -> str:
    """Wait for a cell's process; its stderr (the test fails, showing it, if the process failed).

    A cell still running after ``timeout`` (a hang guard) is killed, and the failure shows its
    last tick events (what it was doing when it stopped getting anywhere) beside its stderr.
    """
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(
            f"the cell was still running after {timeout} s; its last tick events:\n{_last_ticks(proc)}"
            f"\nits stderr:\n{_stderr(proc)}",
            pytrace=False,
        )
    err = _stderr(proc)
    assert proc.returncode == 0, f"{err}\nits last tick events:\n{_last_ticks(proc)}"
    return err


def study_trials(study: str):
    with PostgresTrialStore(study, readonly=True) as store:
        return store.trials(), store.events()


def tick_events(run_dir: Path, event: str) -> list[dict]:
    lines = (run_dir / "ticks.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip() and f'"{event}"' in line]


def assert_each_trial_once(trials, events, planned: int) -> None:
    """The study's trials are 1..planned, each completed once by the cell that proposed it."""
    assert [t.trial for t in trials] == list(range(1, planned + 1))
    assert all(t.state == "completed" for t in trials), [(t.trial, t.state, t.reason) for t in trials]
    for t in trials:
        history = [e for e in events if e["trial"] == t.trial]
        assert [e["state"] for e in history].count("completed") == 1
        assert [e["state"] for e in history].count("proposed") == 1
        assert {e["cell"] for e in history} == {t.cell}, f"trial {t.trial} was touched by another cell"


def test_three_cells_complete_the_studys_trials_between_them_and_no_more(study, tmp_path):
    planned = 12
    cells = [start_cell(study, name, tmp_path, planned, "--sim-speed", "200") for name in "abc"]
    for proc in cells:
        finished(proc)
    trials, events = study_trials(study)
    assert_each_trial_once(trials, events, planned)
    ran = {name: sum(1 for t in trials if t.cell == name) for name in "abc"}
    assert sum(ran.values()) == planned and all(n >= 1 for n in ran.values()), ran
    numbers = set()
    for name in "abc":
        status = run_status(RunDirectory.open(tmp_path / name))
        assert status["state"] == "completed" and status["study"]["cell"] == name
        assert {c["cell"]: c["completed"] for c in status["study"]["cells"]} == ran
        assert status["trials_completed"] == planned  # the study's count
        numbers.add(RunDirectory.open(tmp_path / name).read()["study"]["number"])
    assert numbers == {0, 1, 2}  # each cell its own number, so its own seed for the strategy


def test_cells_asking_a_model_are_told_each_others_trials_and_steer_clear_of_the_pending_ones(
    study, tmp_path
):
    planned = 9
    cells = [
        start_cell(
            study, name, tmp_path, planned, "--space", "airplane3", "--sim-speed", "100", optimizer="gp"
        )
        for name in "abc"
    ]
    for proc in cells:
        finished(proc)
    trials, events = study_trials(study)
    assert_each_trial_once(trials, events, planned)
    from optimizer.spaces import get_space

    space = get_space("airplane3")
    unit = {t.trial: space.to_unit(space.from_mapping(t.design)) for t in trials}
    with_pending = [t for t in trials if t.proposal.get("pending_trials")]
    assert with_pending, "no ask was given the other cells' trials in progress"
    for t in with_pending:
        for other in t.proposal["pending_trials"]:
            assert trials[other - 1].cell != t.cell
            distance = float(((unit[t.trial] - unit[other]) ** 2).sum() ** 0.5)
            assert distance > 0.05, (
                f"trial {t.trial} asked for {distance:.3f} of the cube from pending {other}"
            )
    # each cell's model was told the others' trials: an ask knew more trials than its cell had run
    for name in "abc":
        own = [t for t in trials if t.cell == name]
        runs_before = {t.trial: sum(1 for o in own if o.trial < t.trial) for t in own}
        assert any(t.proposal["observations"] > runs_before[t.trial] for t in own), name


def test_a_cell_killed_mid_trial_leaves_it_to_its_own_resume_and_the_study_loses_nothing(study, tmp_path):
    planned = 10
    a = start_cell(study, "a", tmp_path, planned, "--sim-speed", "100")
    b = start_cell(study, "b", tmp_path, planned, "--sim-speed", "100")

    def b_building_a_trial_past_the_second():
        none_ended([a, b])
        try:
            with PostgresTrialStore(study, cell="b", readonly=True) as reader:
                current = reader.in_progress()
        except StoreError:  # the study's tables are not made yet
            return None
        return current if current is not None and current.state == "building" and current.trial > 2 else None

    caught = cells_wait_until(
        [a, b], b_building_a_trial_past_the_second, "cell b to be building a trial past the second"
    )
    b.send_signal(signal.SIGKILL)
    b.wait()
    finished(a)
    trials, _ = study_trials(study)
    left = [t for t in trials if t.state != "completed"]
    assert [(t.trial, t.cell) for t in left] == [(caught.trial, "b")], "a touched b's trial, or lost one"
    assert sum(1 for t in trials if t.state == "completed") == planned - 1  # a left b's trial in the count

    resumed = subprocess.run(
        CLI + ["resume", str(tmp_path / "b"), "--quiet"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert resumed.returncode == 0, resumed.stderr
    trials, events = study_trials(study)
    assert_each_trial_once(trials, events, planned)
    redo = [e for e in events if e["trial"] == caught.trial and e["state"] == "building"]
    assert redo[-1]["detail"] == {"attempt": caught.attempts, "redo": True}  # b re-ran it under its own count


def test_the_proxys_cut_ends_a_query_in_flight_on_both_ends(server, study):
    """What the dropped-link test below relies on: a cut is a reset that every end sees, at once.

    A query in flight when the link is cut ends with a lost connection on the client (it must not
    wait for an answer that can never come through), and the server's end of it is gone too.
    """
    from optimizer.stores.postgres_connection import connect

    proxy = LinkProxy(HOST, (server.host, server.port))
    via_proxy = proxy.route(study)
    try:
        db = connect(via_proxy, "cut", "paperbot cut test")
        outcome: list[BaseException | None] = []

        def query() -> None:
            try:
                db.execute("SELECT pg_sleep(10)")
                outcome.append(None)
            except Exception as exc:  # noqa: BLE001 - the test looks at what it was
                outcome.append(exc)

        in_flight = threading.Thread(target=query, daemon=True)
        with admin(server) as watcher:

            def sessions(state: str | None = None) -> int:
                sql = "SELECT count(*) FROM pg_stat_activity WHERE application_name = 'paperbot cut test'"
                if state is not None:
                    sql += f" AND state = '{state}' AND query LIKE '%pg_sleep%'"
                return watcher.execute(sql).fetchone()[0]

            in_flight.start()
            # the server runs the query: it is in flight (pg_sleep(10) outlasts any wait for this)
            wait_until(lambda: sessions("active"), "the server to be running the query")
            proxy.cut()
            in_flight.join(timeout=WAIT_S)
            assert not in_flight.is_alive(), "a query in flight at the cut waited for ever"
            assert outcome and outcome[0] is not None and db.broken, outcome
            assert sessions("active") == 1  # cut mid-query: the server had not finished it
            db.close()
            # the server's backend ends once its pg_sleep returns and it finds the link gone
            wait_until(lambda: sessions() == 0, "the server to drop its end of the cut connection")
    finally:
        proxy.close()


def test_a_dropped_link_parks_the_cells_until_the_server_answers_and_nothing_is_lost(server, study, tmp_path):
    planned = 12
    proxy = LinkProxy(HOST, (server.host, server.port))
    via_proxy = proxy.route(study)
    try:
        cells = [start_cell(via_proxy, name, tmp_path, planned, "--sim-speed", "50") for name in "abc"]

        def completed_so_far() -> int:
            none_ended(cells)
            try:
                trials, _ = study_trials(study)
            except StoreError:  # the study's tables are not made yet
                return 0
            return sum(t.state == "completed" for t in trials)

        # three cell processes start (each imports torch) and run: minutes on a loaded machine
        cells_wait_until(
            cells, lambda: completed_so_far() >= 3, "three trials completed, with every cell at work"
        )
        proxy.cut()
        # every cell notices, parks and tries to reconnect at least once while the link is down

        def failed_a_reconnect(name: str) -> bool:
            none_ended(cells)  # a cell never ends for a lost link: it parks and tries again
            ticks = tmp_path / name / "ticks.jsonl"
            return ticks.exists() and bool(tick_events(tmp_path / name, "store_still_lost"))

        for name in "abc":
            cells_wait_until(
                cells,
                lambda name=name: failed_a_reconnect(name),
                f"cell {name} to fail a reconnect while the link is cut",
            )
        proxy.restore()
        for proc in cells:
            finished(proc)
    finally:
        proxy.close()
    trials, events = study_trials(study)
    assert_each_trial_once(trials, events, planned)
    lost = {name: tick_events(tmp_path / name, "store_lost") for name in "abc"}
    back = {name: tick_events(tmp_path / name, "store_back") for name in "abc"}
    for name in "abc":
        assert lost[name], f"cell {name} did not notice the dropped link"
        assert len(back[name]) == len(lost[name]), f"cell {name} lost the study and did not get it back"
        waited = tick_events(tmp_path / name, "store_wait")
        assert waited and waited[0]["parked"] == "arms parked"
        # it tried while the link was down (the test waited for that), then got through
        assert back[name][0]["tries"] >= 2, (name, back[name])


def test_status_report_and_log_read_a_study_run_and_bad_study_inputs_are_one_line(study, server, tmp_path):
    finished(start_cell(study, "solo", tmp_path, 3))
    run_dir = tmp_path / "solo"
    shown = subprocess.run(CLI + ["status", str(run_dir)], capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0, shown.stderr
    assert "as cell solo" in shown.stdout and "solo: 3 completed, 0 failed" in shown.stdout
    assert "s of wall time so far" in shown.stdout  # the study's, from its events
    study_status = run_status(RunDirectory.open(run_dir))["study"]
    store = PostgresTrialStore(study, cell="solo", readonly=True)
    walls = [e["wall"] for e in store.events()]
    store.close()
    assert study_status["wall_s"] == pytest.approx(max(walls) - min(walls), abs=1e-3)
    assert study_status["wall_s"] > 0
    out = tmp_path / "report"
    report = subprocess.run(
        CLI + ["report", str(run_dir), "--out", str(out)], capture_output=True, text=True, timeout=120
    )
    assert report.returncode == 0, report.stderr
    written = (out / "report.md").read_text()
    assert "as cell solo" in written and "3/3 completed" in written and (out / "reward.png").stat().st_size
    rows = [line for line in report.stdout.splitlines() if " solo " in line and "completed" in line]
    assert len(rows) == 3
    log = subprocess.run(
        CLI + ["log", str(run_dir), "--trial", "2"], capture_output=True, text=True, timeout=60
    )
    assert log.returncode == 0 and "record_trial" in log.stdout, log.stderr
    assert not (run_dir / "trials.sqlite").exists()  # the trials are the study's

    # another space, the same name from another run directory, a name without a study, no server
    with pytest.raises(PlanError, match="its space is 'airplane5', this run's 'airplane3'"):
        plan_run("airplane", trials=3, space="airplane3", study=study, cell_name="x", run_dir=tmp_path / "x")
    with pytest.raises(PlanError, match=f"cell 'solo' is the run in {run_dir}"):
        plan_run("airplane", trials=3, study=study, cell_name="solo", run_dir=tmp_path / "other")
    with pytest.raises(PlanError, match="give --study too"):
        plan_run("airplane", trials=3, cell_name="solo", run_dir=tmp_path / "alone")
    nowhere = f"postgresql://paperbot@{HOST}:{free_port(HOST)}/nowhere"
    refused = subprocess.run(
        CLI + ["run", "airplane", "--study", nowhere, "--run-dir", str(tmp_path / "y")],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert refused.returncode != 0 and len(refused.stderr.strip().splitlines()) == 1, refused.stderr
    assert "cannot connect" in refused.stderr
    for made in ("x", "other", "alone", "y"):
        assert not (tmp_path / made).exists(), f"a refused plan made {made}"
