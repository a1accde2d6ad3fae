"""Reading the tick log through its index: the same records as a full scan, whatever happened to the index."""

from __future__ import annotations

import json
import random
import subprocess
from pathlib import Path

import pytest

from cell.runtime.session import execute, plan_run
from cell.runtime.ticklog_index import TICKS_PER_ENTRY, index_path, read_index
from cell.runtime.ticklog_reader import read_tick_log
from tests.helpers import CLI


def scan(log: Path) -> list[dict]:
    """Every whole line of the log, the slow and obviously right way."""
    records = []
    for raw in log.read_bytes().splitlines():
        try:
            records.append(json.loads(raw))
        except ValueError:
            continue
    return records


def same_as_scan(log: Path, trials: list[int], ticks: list[int]) -> None:
    everything = scan(log)
    assert list(read_tick_log(log)) == everything
    for trial in trials:
        expected = [r for r in everything if r.get("trial") == trial]
        assert expected, f"trial {trial} has no lines"
        assert list(read_tick_log(log, trial=trial)) == expected, f"trial {trial}"
    for tick in ticks:
        assert list(read_tick_log(log, tick=tick)) == [r for r in everything if r.get("tick") == tick], tick
    both = [r for r in everything if r.get("trial") == trials[0] and r.get("tick") == ticks[0]]
    assert list(read_tick_log(log, trial=trials[0], tick=ticks[0])) == both


@pytest.fixture(scope="module")
def two_session_run(tmp_path_factory) -> Path:
    """A 6-trial run with faults, stopped after 3 trials and resumed: two sessions in one log."""
    path = tmp_path_factory.mktemp("log") / "run"
    run = plan_run("airplane", trials=6, seed=3, optimizer="random", faults="0.1", run_dir=path)
    stop_after = {"n": 0}

    def on_tick(ctx, tick):
        if ctx.trials_recorded >= 3 and not stop_after["n"]:
            stop_after["n"] = tick
            import os
            import signal

            os.kill(os.getpid(), signal.SIGINT)

    assert execute(run, on_tick=on_tick).state == "paused"
    assert execute(run).state == "completed"
    return path


def test_the_writer_indexes_every_trial_and_session(two_session_run):
    log = two_session_run / "ticks.jsonl"
    entries = read_index(log)
    assert entries[0].offset == 0 and {e.session for e in entries} == {0, 1}
    assert {e.trial for e in entries} >= set(range(1, 7))
    records = scan(log)
    assert max(r.get("tick", 0) for r in records) > TICKS_PER_ENTRY  # the tick entries are exercised
    ticks = [e.tick for e in entries if e.tick is not None]
    assert ticks == sorted(ticks), "ticks go on across sessions"


def test_indexed_reads_equal_a_full_scan(two_session_run):
    log = two_session_run / "ticks.jsonl"
    ticks = sorted({r["tick"] for r in scan(log) if "tick" in r})
    rng = random.Random(0)
    same_as_scan(log, trials=list(range(1, 7)), ticks=[ticks[0], ticks[-1], *rng.sample(ticks, 20)])


def test_a_damaged_or_missing_index_only_costs_speed(two_session_run, tmp_path):
    log = tmp_path / "ticks.jsonl"
    log.write_bytes((two_session_run / "ticks.jsonl").read_bytes())
    index = (two_session_run / "ticks.index.jsonl").read_text().splitlines()
    ticks = sorted({r["tick"] for r in scan(log) if "tick" in r})[::97]
    rng = random.Random(1)
    damages = {
        "missing": [],
        "every other entry lost": index[::2],
        "torn and garbage lines": [*index[:5], '{"offset": 12', "not json", *index[5:]],
        "offsets that point mid-line": [
            json.dumps({**json.loads(e), "offset": json.loads(e)["offset"] + rng.randint(1, 40)})
            for e in index
        ],
        "the trial stamps swapped": [
            json.dumps({**json.loads(e), "trial": 7 - (json.loads(e)["trial"] or 7)}) for e in index
        ],
        "written by an older version (entries start late)": index[len(index) // 2 :],
    }
    for what, lines in damages.items():
        index_path(log).unlink(missing_ok=True)
        if what != "missing":
            index_path(log).write_text("\n".join(lines) + "\n")
        try:
            same_as_scan(log, trials=[1, 4, 6], ticks=ticks)
        except AssertionError as exc:
            raise AssertionError(f"index {what}: {exc}") from None


def test_a_torn_log_line_is_skipped_and_the_next_session_indexes_a_fresh_line(two_session_run, tmp_path):
    log = tmp_path / "run" / "ticks.jsonl"
    log.parent.mkdir()
    for name in ("ticks.jsonl", "ticks.index.jsonl"):
        (log.parent / name).write_bytes((two_session_run / name).read_bytes())
    with log.open("ab") as f:
        f.write(b'{"event": "status", "session": 1, "tick": 99999, "tri')  # a kill mid-line
    from cell.runtime.ticklog import TickLog

    writer = TickLog(log, session=2)
    writer.event("run_started", kind="resume")
    writer.close()
    assert scan(log)[-1]["event"] == "run_started"
    assert list(read_tick_log(log))[-1]["event"] == "run_started"
    assert read_index(log)[-1].session == 2


def test_paperbot_log_trial_and_tick_print_what_the_log_holds(two_session_run):
    records = scan(two_session_run / "ticks.jsonl")
    out = subprocess.run(
        CLI + ["log", str(two_session_run), "--trial", "4", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert [json.loads(line) for line in out.stdout.splitlines()] == [
        r for r in records if r.get("trial") == 4
    ]
