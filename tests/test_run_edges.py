"""The edges a kill, disk and signal campaign finds: a full disk at a session's end or start, a dead
run shown running, a closed terminal, a signal during start-up, an inverted cell file."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from cell.runtime.rundir import LOCK_FILE, RunDirectory
from cell.runtime.session import plan_run
from cell.runtime.status import run_status
from optimizer.store import TrialStore

CLI = [sys.executable, "-m", "cell.runtime.cli"]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=300)


def one_line(result: subprocess.CompletedProcess, exit_code: int) -> str:
    assert result.returncode == exit_code, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paperbot: "), result.stderr
    return lines[0]


def said_running(tmp_path: Path, holder: str) -> Path:
    """A run whose store says ``running``, just ticked, whose lock file holds ``holder`` and no lock."""
    run = plan_run("airplane", trials=2, seed=1, optimizer="random", run_dir=tmp_path / "run")
    store = TrialStore(run.store_file)
    store.set_run_state("running")
    store.close()
    run.tick_log_file.write_text("")  # a tick a moment ago: the minute without ticks is not what tells
    (run.path / LOCK_FILE).write_text(holder)
    return run.path


def test_a_run_said_running_whose_lock_nobody_holds_is_stale_at_once(tmp_path):
    # the holder's record lost (a full disk truncated it), or naming a pid now another process's
    for holder in ("", json.dumps({"pid": os.getpid(), "host": os.uname().nodename, "command": "run", "since": 0})):
        run_dir = said_running(tmp_path / str(len(holder)), holder)
        status = run_status(RunDirectory.open(run_dir))
        assert status["state"] == "running" and status["stale"] is True, holder
        shown = cli("status", str(run_dir))
        assert shown.returncode == 0 and "the process is gone" in shown.stdout
