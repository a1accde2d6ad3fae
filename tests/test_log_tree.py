"""``paperbot log``: the whole tree at a tick, rebuilt from the log, against the live tree of the run.

The runs are real runs of the simulated cell with faults, so recoveries and failed attempts are
in the logs. While a run ticks, the test keeps every node's status at chosen ticks from the live
py_trees tree; the tree rebuilt from the tick log afterwards must show exactly those statuses.
"""

from __future__ import annotations

import json
import subprocess

import pytest

from cell.runtime.runner import Runner
from cell.runtime.session import execute, plan_run
from cell.runtime.tree_at_tick import TickNotInLog, render_tree, tree_at
from tests.helpers import CLI, wait_until

pytestmark = pytest.mark.slow(seconds=50)


@pytest.fixture
def live_statuses(monkeypatch):
    """Every node's live status, by tick, for every 97th tick and each tick where a node newly fails."""
    runners: list[Runner] = []
    seen: dict[int, dict[str, str]] = {}
    original = Runner.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        runners.append(self)

    failing: set[str] = set()

    def on_tick(_ctx, tick: int) -> None:
        nodes = list(runners[-1].root.iterate())
        failed = {n.name for n in nodes if n.status.name == "FAILURE"}
        if tick % 97 == 0 or failed - failing:
            seen[tick] = {n.name: n.status.name for n in nodes}
        failing.clear()
        failing.update(failed)

    monkeypatch.setattr(Runner, "__init__", keep)
    return seen, on_tick


def faulty_run(tmp_path, trials: int = 3, task: str = "airplane"):
    return plan_run(task, trials=trials, optimizer="random", seed=3, faults="0.15", run_dir=tmp_path / "run")


def test_the_tree_at_every_tick_is_the_live_tree_of_that_tick(tmp_path, live_statuses):
    seen, on_tick = live_statuses
    run = faulty_run(tmp_path)
    assert execute(run, on_tick=on_tick).state == "completed"
    assert len(seen) > 10
    failures = 0
    for tick, live in seen.items():
        snapshot = tree_at(run.tree_copy, run.tick_log_file, tick=tick)
        rebuilt = {n.path: n.status for n in snapshot.nodes()}
        assert rebuilt == live, tick
        failures += "FAILURE" in live.values()
    assert failures > 0  # the faults made some node fail: the recoveries are in the comparison


def test_a_resumed_run_shows_the_tree_of_the_session_that_tick_belongs_to(tmp_path, live_statuses):
    seen, on_tick = live_statuses
    run = faulty_run(tmp_path, trials=3)
    stop_at = {"tick": None}

    def stop_in_trial_2(ctx, tick):
        on_tick(ctx, tick)
        if ctx.current_trial == 2 and stop_at["tick"] is None:
            stop_at["tick"] = tick
            ctx.stop_request = "a test stops the run"  # as Ctrl-C does: the run pauses

    first = execute(run, on_tick=stop_in_trial_2)
    assert first.state == "paused", first.reason
    assert execute(run, on_tick=on_tick).state == "completed"
    sessions = {json.loads(line).get("session") for line in run.tick_log_file.read_text().splitlines()}
    assert sessions == {0, 1}
    for tick, live in seen.items():
        snapshot = tree_at(run.tree_copy, run.tick_log_file, tick=tick)
        assert {n.path: n.status for n in snapshot.nodes()} == live, tick
    resumed = [t for t in seen if t > stop_at["tick"] + 5]
    assert resumed and tree_at(run.tree_copy, run.tick_log_file, tick=resumed[0]).session == 1


def test_the_tree_when_a_trial_ended_shows_its_recording_and_the_branch_that_failed(tmp_path):
    run = faulty_run(tmp_path)
    assert execute(run).state == "completed"
    recovered = None
    for line in run.tick_log_file.read_text().splitlines():
        record = json.loads(line)
        if record.get("event") == "status" and record["node"].endswith(".rebuild_from_scratch"):
            recovered = record["trial"]  # a trial whose first build attempt failed and recovered
            break
    assert recovered is not None
    snapshot = tree_at(run.tree_copy, run.tick_log_file, trial=recovered)
    by_name = {n.name: n for n in snapshot.nodes()}
    assert snapshot.trial == recovered
    assert by_name["record_trial"].status == "SUCCESS"
    assert by_name["record_trial"].feedback.startswith(f"trial {recovered}: reward")
    assert by_name["build_attempts"].feedback.startswith("succeeded on attempt 2")
    assert by_name["rebuild_from_scratch"].status == "FAILURE"
    assert (
        by_name["trials_remaining"].feedback == f"{recovered - 1}/3 trials completed"
    )  # not the next trial's


def test_log_at_tick_draws_names_statuses_and_the_running_branch(tmp_path):
    run = faulty_run(tmp_path, trials=1)
    assert execute(run).state == "completed"
    fold = next(
        json.loads(line)
        for line in run.tick_log_file.read_text().splitlines()
        if '"fold_left_wing"' in line or '.fold_left_wing"' in line and '"to": "RUNNING"' in line
    )
    result = subprocess.run(
        CLI + ["log", str(run.path), "--at-tick", str(fold["tick"])],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith(f"tick {fold['tick']}  session 0  trial 1  t=")
    assert lines[1] == ">> [*] airplane_run  (Sequence)"
    folding = next(line for line in lines if "] fold_left_wing  (Fold)" in line)
    assert folding.startswith(">> ") and "[*] fold_left_wing  (Fold)  folding left wing" in folding
    assert any("[-] throw_plane  (Throw)" in line and not line.startswith(">>") for line in lines)
    assert not any("airplane_run.run_all_trials" in line for line in lines[1:])  # names, not dotted paths
    only = subprocess.run(
        CLI + ["log", str(run.path), "--tick", str(fold["tick"]), "--tree", "--status", "running", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    tree = json.loads(only.stdout)
    assert tree["tick"] == fold["tick"] and {n["status"] for n in tree["nodes"]} >= {"RUNNING", "SUCCESS"}


def test_a_tick_outside_the_log_is_one_line_naming_the_log(tmp_path):
    run = faulty_run(tmp_path, trials=1)
    assert execute(run).state == "completed"
    last = max(json.loads(line).get("tick") or 0 for line in run.tick_log_file.read_text().splitlines())
    with pytest.raises(TickNotInLog, match="is after the log's last tick"):
        tree_at(run.tree_copy, run.tick_log_file, tick=last + 10)
    with pytest.raises(TickNotInLog, match="no status change of trial 7"):
        tree_at(run.tree_copy, run.tick_log_file, trial=7)
    result = subprocess.run(CLI + ["log", str(run.path), "--at-tick", "0"], capture_output=True, text=True)
    assert (
        result.returncode != 0
        and result.stderr.count("\n") == 1
        and "before the log's first" in result.stderr
    )
    assert render_tree(tree_at(run.tree_copy, run.tick_log_file, tick=last)).count("\n") > 20


def log_lines(run, *options: str) -> list[str]:
    result = subprocess.run(
        CLI + ["log", str(run.path), *options], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()


def test_log_filters_by_status_node_glob_session_and_time(tmp_path):
    run = faulty_run(tmp_path, trials=2)
    assert execute(run).state == "completed"
    records = [json.loads(line) for line in run.tick_log_file.read_text().splitlines()]
    changes = [r for r in records if r.get("event") == "status"]

    failed = [json.loads(x) for x in log_lines(run, "--status", "failure", "--json")]
    assert failed == [r for r in changes if r["to"] == "FAILURE"] and failed

    folds = [json.loads(x) for x in log_lines(run, "--node", "fold_*_wing", "--json")]
    assert folds and folds == [
        r for r in changes if r["node"].rsplit(".", 1)[-1] in ("fold_left_wing", "fold_right_wing")
    ]
    part = [
        json.loads(x) for x in log_lines(run, "--node", "press_left", "--json")
    ]  # no glob: a part of the path
    assert part == [r for r in changes if "press_left" in r["node"]]

    middle = sorted(r["sim_time"] for r in changes)[len(changes) // 2]
    late = [
        json.loads(x) for x in log_lines(run, "--since", str(middle), "--until", str(middle + 30), "--json")
    ]
    assert late and all(middle <= r["sim_time"] <= middle + 30 for r in late)
    assert len(late) == sum(
        1 for r in records if r.get("sim_time") is not None and middle <= r["sim_time"] <= middle + 30
    )

    assert log_lines(run, "--session", "1") == []  # one session only
    assert len(log_lines(run, "--session", "0", "--json")) == len(records)
    bad = subprocess.run(CLI + ["log", str(run.path), "--status", "stuck"], capture_output=True, text=True)
    assert bad.returncode != 0 and "unknown status STUCK" in bad.stderr and bad.stderr.count("\n") == 1


def test_log_follow_prints_a_live_run_as_it_goes_and_ends_with_it(tmp_path):
    run_dir = tmp_path / "live"
    running = subprocess.Popen(
        CLI
        + ["run", "airplane", "--trials", "2", "--optimizer", "random", "--seed", "5"]
        + ["--sim-speed", "40", "--run-dir", str(run_dir), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until(lambda: (run_dir / "ticks.jsonl").exists(), "the run to start its tick log")
        follow = subprocess.run(
            CLI + ["log", str(run_dir), "--follow", "--json"], capture_output=True, text=True, timeout=120
        )
        assert running.wait(timeout=120) == 0, running.stderr.read()
    finally:
        running.kill()
    assert follow.returncode == 0, follow.stderr
    followed = [json.loads(x) for x in follow.stdout.splitlines()]
    written = [json.loads(x) for x in (run_dir / "ticks.jsonl").read_text().splitlines()]
    assert followed == written  # every line, once, in order, up to the end of the run
    assert followed[-1]["event"] == "run_ended"
