"""Stopping a run at any instant: SIGKILL and resume, one and two SIGINTs, a status that says so."""

from __future__ import annotations

import json
import random
import signal
import sqlite3
import subprocess
from pathlib import Path

import pytest

from cell.runtime.rundir import RunDirectory
from cell.runtime.session import execute, plan_run
from cell.runtime.status import run_status
from optimizer.stores.sqlite import StoreError, TrialRecord, TrialStore, connect_readonly
from tests.helpers import CLI, WAIT_S, tick_log_line, wait_until

pytestmark = pytest.mark.slow(seconds=120)


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    if args[0] == "run":
        args = [*args, "--optimizer", "random"]  # these tests are about stopping, not about thinking
    return subprocess.Popen(
        CLI + args + ["--quiet"], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def completed_trials(run_dir: Path) -> int:
    """How many trials the run's store holds completed (0 before it has a store)."""
    if not (run_dir / "trials.sqlite").exists():
        return 0
    store = TrialStore(run_dir / "trials.sqlite")
    try:
        return store.counts()["completed"]
    finally:
        store.close()


def wait_for_trials(run_dir: Path, n: int) -> None:
    """Until the run's store holds ``n`` completed trials (the event itself, up to the tests' ceiling)."""
    wait_until(lambda: completed_trials(run_dir) >= n, f"{n} completed trials in {run_dir}", poll_s=0.05)


def events_in(run_dir: Path) -> int:
    """How many events the run's store holds (0 while it has none, or no store yet), read without writing."""
    try:
        db = connect_readonly(run_dir / "trials.sqlite")
    except sqlite3.Error:
        return 0
    try:
        return int(db.execute("SELECT COUNT(*) FROM events").fetchone()[0])
    except sqlite3.Error:  # created, tables not yet there
        return 0
    finally:
        db.close()


def event_count(store_file: Path) -> int:
    store = TrialStore(store_file, readonly=True)
    try:
        return len(store.events())
    finally:
        store.close()


def kill_points(rng: random.Random, calm_events: int, kills: int) -> list[int]:
    """``kills`` distinct moments, as counts of store events, drawn from the first 85 % of a calm run's.

    An interrupted run writes at least the events of the uninterrupted one (and more for the attempts it
    redoes), so each point is reached before the run can end.
    """
    return sorted(rng.sample(range(1, int(0.85 * calm_events)), kills))


def kill_at_points_of_progress(run_cmd: list[str], run_dir: Path, cwd: Path, points: list[int]) -> None:
    """Start the run; SIGKILL it once its store holds ``points[0]`` events, resume it, kill it at the next point...

    The count of kills is ``len(points)`` whatever the machine's speed: a kill waits (with a deadline) for
    the run's progress, and for at least one event of the session it ends, so every session gets somewhere.
    The last session runs to the end.
    """
    proc = start(run_cmd, cwd)
    reached = 0
    for point in points:
        target = max(point, reached + 1)

        def reached_target(proc: subprocess.Popen = proc, target: int = target) -> bool:
            assert proc.poll() is None, f"the run ended before {target} events: {proc.communicate()[1]}"
            return events_in(run_dir) >= target

        wait_until(reached_target, f"{target} events in the run's store")
        proc.kill()
        proc.wait()
        reached = events_in(run_dir)
        proc = start(["resume", str(run_dir)], cwd)
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, err


def test_sigkill_at_random_moments_then_resume_ends_with_each_trial_exactly_once(tmp_path):
    # the run the killed one must equal (random search ignores rewards, which differ), and its length in events
    calm = plan_run("airplane", trials=12, seed=5, optimizer="random", run_dir=tmp_path / "calm")
    assert execute(calm).state == "completed"
    calm_designs = [t.design for t in TrialStore(calm.store_file).trials("completed")]
    points = kill_points(random.Random(20), event_count(calm.store_file), kills=4)

    run_dir = tmp_path / "run"
    # 12 trials of about 90 simulated s at 1000x real time: about 1 s of ticking to interrupt
    run_cmd = [
        "run",
        "airplane",
        "--trials",
        "12",
        "--seed",
        "5",
        "--run-dir",
        str(run_dir),
        "--sim-speed",
        "1000",
    ]
    kill_at_points_of_progress(run_cmd, run_dir, tmp_path, points)

    store = TrialStore(run_dir / "trials.sqlite")
    completed = store.trials("completed")
    assert [t.trial for t in completed] == list(range(1, 13))
    assert store.counts()["completed"] == 12 and store.in_progress() is None
    for trial in completed:
        history = store.events(trial.trial)
        proposals = [e for e in history if e["state"] == "proposed"]
        assert len(proposals) == 1, f"trial {trial.trial} proposed {len(proposals)} times"
        assert proposals[0]["detail"]["design"] == trial.design, "a re-run used another design"
        assert [e["state"] for e in history].count("completed") == 1
    status = run_status(RunDirectory.open(run_dir))
    assert status["state"] == "completed" and status["trials_completed"] == 12
    assert len(RunDirectory.open(run_dir).read()["sessions"]) == len(points) + 1  # each kill ended a session

    # the optimizer was rebuilt from the store each time: the killed run asked for exactly the
    # designs of a run that was never interrupted
    assert [t.design for t in completed] == calm_designs


def in_progress(run_dir: Path) -> TrialRecord | None:
    """The trial a running run is on, read as ``status`` reads it (None before its store exists)."""
    try:
        store = TrialStore(run_dir / "trials.sqlite", readonly=True)
    except (StoreError, sqlite3.Error):
        return None
    try:
        return store.in_progress()
    except sqlite3.Error:  # created, tables not yet there
        return None
    finally:
        store.close()


def test_a_trial_killed_in_a_later_build_attempt_keeps_its_attempt_count(tmp_path):
    """kill -9 while a trial is in its second and then its third build attempt, resume each time:
    the trial is not built more often than the tree's num_attempts="3" (its retry goes on counting
    from the store, not from zero), and the run ends as the uninterrupted one."""
    faults = "fold_slip=0.3"  # most builds slip: some trials fail all their attempts
    common = dict(trials=6, seed=4, optimizer="random", faults=faults, max_consecutive_failures=50)
    calm = plan_run("airplane", run_dir=tmp_path / "calm", **common)
    assert execute(calm).state == "completed"
    uninterrupted = TrialStore(calm.store_file, readonly=True).trials()
    target = next(t.trial for t in uninterrupted if t.state == "failed")  # three builds, all failed

    run_dir = tmp_path / "run"
    run_cmd = ["run", "airplane", "--trials", "6", "--seed", "4", "--faults", faults, "--max-failures", "50"]
    run_cmd += ["--run-dir", str(run_dir), "--sim-speed", "1000"]
    proc, killed_in = start(run_cmd, tmp_path), []

    def ended_killing_each_later_attempt() -> bool:
        """One look at the run: True once its last session has ended; kills it in each later attempt of ``target``."""
        nonlocal proc
        if proc.poll() is not None:
            return True
        building = in_progress(run_dir)
        if (
            building is not None
            and building.trial == target
            and building.state == "building"
            and building.attempts >= 2
            and building.attempts not in killed_in
        ):
            proc.kill()
            proc.wait()
            killed_in.append(building.attempts)
            proc = start(["resume", str(run_dir)], tmp_path)
        return False

    # the run and its two resumes: three sessions, so three of the ceiling (each only a hang guard)
    wait_until(ended_killing_each_later_attempt, "the run and its resumes to end", timeout_s=3 * WAIT_S)
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, err
    assert killed_in == [2, 3], f"kills landed in attempts {killed_in} of trial {target}"

    interrupted = TrialStore(run_dir / "trials.sqlite", readonly=True).trials()
    assert interrupted[target - 1].attempts == 3 and interrupted[target - 1].state == "failed"
    assert [(t.state, t.attempts, t.reward) for t in interrupted] == [
        (t.state, t.attempts, t.reward) for t in uninterrupted
    ]


def test_first_sigint_finishes_the_skill_parks_and_pauses_then_resume_completes(tmp_path):
    run_dir = tmp_path / "run"
    # the signal comes while trial 2's paper is loading (20 simulated s, 1 s of wall time at 20x real
    # time): flat out, it could land between two skills, where there is nothing to finish
    args = ["run", "airplane", "--trials", "3", "--seed", "2", "--run-dir", str(run_dir), "--sim-speed", "20"]
    proc = start(args, tmp_path)
    tick_log_line(run_dir, proc, trial=2, behaviour="LoadPaper", to="RUNNING")
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130, err
    status = run_status(RunDirectory.open(run_dir))
    assert status["state"] == "paused" and "arms parked" in status["reason"]
    lines = [json.loads(line) for line in (run_dir / "ticks.jsonl").read_text().splitlines()]
    signal_line = next(line for line in lines if line["event"] == "signal")
    running = signal_line["running"]
    assert running, "a skill was running when the signal came"
    after = [
        line for line in lines if line.get("tick", 0) >= signal_line["tick"] and line["event"] == "status"
    ]
    finished = {
        line["node"] for line in after if line["to"] in ("SUCCESS", "FAILURE") and line["node"] in running
    }
    assert finished == set(running), "the running skill was not allowed to finish"

    resumed = subprocess.run(
        CLI + ["resume", str(run_dir), "--quiet"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert resumed.returncode == 0, resumed.stderr
    status = run_status(RunDirectory.open(run_dir))
    assert status["state"] == "completed" and status["trials_completed"] == 3


def test_second_sigint_halts_at_once(tmp_path):
    run_dir = tmp_path / "run"
    # the first signal comes while the paper is loading, 20 simulated s, 4 s of wall time at 5x real time;
    # the second comes as soon as the run has logged the first: the run is still waiting for that skill
    args = ["run", "airplane", "--trials", "2", "--seed", "2", "--run-dir", str(run_dir), "--sim-speed", "5"]
    proc = start(args, tmp_path)
    loading = tick_log_line(run_dir, proc, event="status", behaviour="LoadPaper", to="RUNNING")
    proc.send_signal(signal.SIGINT)
    first = tick_log_line(run_dir, proc, event="signal", action="finish running skill, park, pause")
    assert first["running"] == [loading["node"]]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130, err
    status = run_status(RunDirectory.open(run_dir))
    assert status["state"] == "paused" and status["reason"] == "halted at once by a second SIGINT"
    lines = [json.loads(line) for line in (run_dir / "ticks.jsonl").read_text().splitlines() if line]
    after = lines[lines.index(first) + 1 :]
    assert any(line["event"] == "signal" and line["action"] == "halt now" for line in after)
    ends = [line["to"] for line in after if line.get("node") == loading["node"]]
    assert ends == ["INVALID"], f"the loading was not halted at once: {ends}"


def test_sighup_from_a_closed_terminal_stops_like_sigterm(tmp_path):
    run_dir = tmp_path / "run"
    proc = start(["run", "airplane", "--trials", "20", "--seed", "3", "--run-dir", str(run_dir)], tmp_path)
    wait_for_trials(run_dir, 1)
    proc.send_signal(signal.SIGHUP)
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130, err
    status = run_status(RunDirectory.open(run_dir))
    assert status["state"] == "paused"
    assert "stopped by SIGHUP" in status["reason"] and "arms parked" in status["reason"]


def test_a_run_killed_at_random_moments_ends_as_the_uninterrupted_run_of_its_seed(tmp_path):
    """Designs, rewards, outcomes and attempt counts equal: the optimizer's and the simulated
    cell's randomness are functions of the seed, the trial and the attempt, not of the sessions,
    and a retry cut off by a kill goes on counting from where it was (no trial gets more build
    attempts than the tree's num_attempts="3", however often it was interrupted)."""
    faults = "misfeed=0.1,fold_slip=0.12,holder_miss=0.1,camera_miss=0.1"
    calm = plan_run(
        "airplane", trials=12, seed=9, optimizer="random", faults=faults, run_dir=tmp_path / "calm"
    )
    assert execute(calm).state == "completed"

    run_dir = tmp_path / "run"
    run_cmd = ["run", "airplane", "--trials", "12", "--seed", "9", "--faults", faults]
    run_cmd += ["--run-dir", str(run_dir), "--sim-speed", "1000"]
    points = kill_points(random.Random(7), event_count(calm.store_file), kills=4)
    kill_at_points_of_progress(run_cmd, run_dir, tmp_path, points)
    assert len(RunDirectory.open(run_dir).read()["sessions"]) == len(points) + 1

    def outcomes(store_file: Path) -> list[tuple]:
        store = TrialStore(store_file, readonly=True)
        try:
            return [(t.trial, t.state, t.design, t.reward, t.attempts) for t in store.trials()]
        finally:
            store.close()

    interrupted = outcomes(run_dir / "trials.sqlite")
    assert interrupted == outcomes(calm.store_file)
    attempts = [t[-1] for t in interrupted]
    assert max(attempts) <= 3 and max(attempts) >= 2, f"attempts {attempts}: retries not exercised"
