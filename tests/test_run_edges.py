"""The edges a kill, disk and signal campaign finds: a full disk at a session's end or start, a dead
run shown running, a closed terminal, a signal during start-up, an inverted cell file."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import termios
from pathlib import Path

import pytest

from cell.runtime.cli import main as cli_main
from cell.runtime.rundir import LOCK_FILE, RunDirectory
from cell.runtime.runner import Runner, RunOutcome
from cell.runtime.session import execute, plan_run
from cell.runtime.status import run_status
from optimizer.stores.sqlite import TrialStore
from tests.helpers import AIRPLANE_SIM_CELL_YAML, ALIAS_BOMB_YAML, CLI, WAIT_S, wait_until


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
    for holder in (
        "",
        json.dumps({"pid": os.getpid(), "host": os.uname().nodename, "command": "run", "since": 0}),
    ):
        run_dir = said_running(tmp_path / str(len(holder)), holder)
        status = run_status(RunDirectory.open(run_dir))
        assert status["state"] == "running" and status["stale"] is True, holder
        shown = cli("status", str(run_dir))
        assert shown.returncode == 0 and "the process is gone" in shown.stdout


def fill(disk: Path) -> None:
    """Leave ``disk`` (a tmpfs) with no free byte."""
    with (disk / f"filler{len(list(disk.iterdir()))}").open("wb", buffering=0) as filler:
        with contextlib.suppress(OSError):
            while True:
                filler.write(b"\0" * 4096)
    assert shutil.disk_usage(disk).free == 0


def test_a_run_whose_trials_complete_but_whose_end_cannot_be_recorded_fails_in_one_line(
    small_disk, monkeypatch, capsys
):
    run = plan_run("airplane", trials=2, seed=3, optimizer="random", run_dir=small_disk / "run")
    ran = Runner.run

    def then_fill(runner: Runner) -> RunOutcome:
        outcome = ran(runner)
        assert outcome.state == "completed"
        fill(small_disk)  # the disk fills as the session ends: its record cannot be written
        return outcome

    monkeypatch.setattr(Runner, "run", then_fill)
    assert cli_main(["resume", str(run.path), "--quiet"]) == 1
    reason = capsys.readouterr().err.strip().splitlines()[-1]
    assert reason.startswith("failed: all planned trials completed; not recorded: "), reason
    assert "No space left on device" in reason and reason.endswith("(free space, then paperbot resume)")
    assert "ended" not in run.read()["sessions"][-1]


def test_resume_on_a_full_disk_is_one_line_and_changes_nothing(small_disk):
    run = plan_run("airplane", trials=2, seed=3, optimizer="random", run_dir=small_disk / "run")
    writer = TrialStore(run.store_file)  # a WAL written, and kept open by a reader (status, a dashboard)
    writer.set_run_state("paused", "stopped")
    reader = TrialStore(run.store_file, readonly=True)
    writer.close()
    try:
        reader.counts()
        before = run.run_file.read_bytes()
        fill(small_disk)
        line = one_line(cli("resume", str(run.path), "--quiet"), 2)
    finally:
        reader.close()
    assert "run.json: the session cannot be recorded: no space left on device (0 bytes free)" in line, line
    assert line.endswith("(nothing was started)"), line
    assert run.run_file.read_bytes() == before
    assert not list(run.path.glob("run.json*.tmp"))


CELL = AIRPLANE_SIM_CELL_YAML
ALIAS_BOMB = ALIAS_BOMB_YAML


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            CELL.replace("FOLDER", ", workspace: {x: [700, -700]}"),
            ":4: devices.folder.workspace.x: Value error, low 700 must be below high -700 (give [low, high])",
        ),
        (
            CELL.replace("FOLDER", ", speed_mm_s: .nan"),
            ":4: devices.folder.speed_mm_s: Input should be a finite number",
        ),
        (
            CELL.replace("FOLDER", ", workspace: {z: [-5, .nan]}"),
            ":4: devices.folder.workspace.z.1: Input should be a finite number",
        ),
        (ALIAS_BOMB + CELL.replace("FOLDER", ""), ":5: YAML aliases expand this value to 66,430 values"),
    ],
    ids=["inverted-workspace", "nan", "nan-in-workspace", "alias-bomb"],
)
def test_a_bad_cell_file_is_one_line_from_check_and_run_and_nothing_is_created(tmp_path, text, message):
    cell = tmp_path / "lab.yaml"
    cell.write_text(text)
    assert message in one_line(cli("cell", "check", str(cell)), 2)
    run_dir = tmp_path / "runs" / "one"
    assert message in one_line(cli("run", "airplane", "--cell", str(cell), "--run-dir", str(run_dir)), 2)
    assert not (tmp_path / "runs").exists()


def test_a_number_that_is_not_one_is_one_line_with_argparse_exit_code(tmp_path):
    line = one_line(cli("run", "airplane", "--trials", "abc", "--run-dir", str(tmp_path / "run")), 2)
    assert line == "paperbot: --trials: 'abc' is not a whole number"
    assert (
        one_line(cli("run", "airplane", "--sim-speed", "fast"), 2)
        == "paperbot: --sim-speed: 'fast' is not a number"
    )
    assert not (tmp_path / "run").exists()


def trial_files(run: RunDirectory) -> dict[int, set[str]]:
    return {
        int(folder.name): {f.name for f in folder.iterdir()} for folder in (run.path / "trials").iterdir()
    }


MASKS = {"landing_near_mask.png", "landing_far_mask.png"}
FRAMES = {"landing_near.jpg", "landing_far.jpg"}


def test_images_masks_keeps_no_frame_and_a_resume_keeps_the_setting(tmp_path):
    result = cli("run", "airplane", "--trials", "1", "--optimizer", "random", "--images", "masks", "--quiet",
                 "--run-dir", str(tmp_path / "run"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    run = RunDirectory.open(tmp_path / "run")
    assert run.read()["images"] == "masks"
    run.update(trials_planned=2)  # and paused, as a stop leaves it: the resume runs trial 2
    store = TrialStore(run.store_file)
    store.set_run_state("paused", "stopped")
    store.close()
    assert cli("resume", str(run.path), "--quiet").returncode == 0
    assert trial_files(run) == {1: MASKS, 2: MASKS}


def test_images_failed_drops_a_trials_frames_as_it_completes_and_all_keeps_them(tmp_path):
    kept = plan_run("airplane", trials=2, seed=5, optimizer="random", run_dir=tmp_path / "all")
    assert execute(kept).state == "completed"
    assert trial_files(kept) == {1: MASKS | FRAMES, 2: MASKS | FRAMES}
    run = plan_run(
        "airplane", trials=1, seed=5, optimizer="random", run_dir=tmp_path / "run", images="failed"
    )
    assert execute(run).state == "completed"
    assert trial_files(run) == {1: MASKS}
    # a trial a stop caught measured, its frames saved: not completed yet, so they are still there;
    # the resume completes it from its measurement and drops them
    store = TrialStore(run.store_file)
    trial = store.propose(store.trials("completed")[0].design)
    store.begin_attempt(trial)
    store.mark_measured(trial, 4.25, {"x_m": 4.25})
    store.close()
    folder = run.path / "trials" / f"{trial:04d}"
    shutil.copytree(kept.path / "trials" / "0001", folder)
    run.update(trials_planned=2)
    assert execute(run).state == "completed"
    assert trial_files(run) == {1: MASKS, 2: MASKS}


def run_on_a_terminal(run_dir: Path, trials: int, controlling: bool, stderr_file: Path | None = None):
    """``paperbot run`` with a pseudo-terminal as its stdout (and stderr, unless ``stderr_file``).

    ``controlling``: the terminal is the process's controlling terminal (it is a session of its
    own), so closing the terminal's master side hangs it up: the kernel sends it SIGHUP, as when
    a terminal window or an SSH session is closed. Returns (process, master side).
    """
    master, slave = os.openpty()

    def take_terminal() -> None:  # in the child, after its setsid: the terminal becomes its own
        fcntl.ioctl(1, termios.TIOCSCTTY, 0)

    err = stderr_file.open("w") if stderr_file is not None else slave
    args = ["run", "airplane", "--trials", str(trials), "--optimizer", "random", "--sim-speed", "30"]
    process = subprocess.Popen(
        [*CLI, *args, "--run-dir", str(run_dir)],
        stdin=subprocess.DEVNULL,
        stdout=slave,
        stderr=err,
        start_new_session=True,
        preexec_fn=take_terminal if controlling else None,
    )
    os.close(slave)
    if stderr_file is not None:
        err.close()
    return process, master


def read_until(master: int, shown: bytes) -> None:
    """Read the terminal until ``shown`` is on it (a live display redraws: any part of the output)."""
    seen = b""

    def more() -> bool:
        nonlocal seen
        if select.select([master], [], [], 1.0)[0]:
            seen += os.read(master, 65536)
        return shown in seen

    wait_until(more, f"{shown!r} on the terminal")


def test_a_hang_up_of_the_terminal_pauses_the_run_with_exit_130_although_the_terminal_is_gone(tmp_path):
    process, master = run_on_a_terminal(tmp_path / "run", trials=40, controlling=True)
    try:
        read_until(master, b"1/40")  # the live display: a trial done
    finally:
        os.close(master)  # the terminal goes away mid-run: SIGHUP, and every write to it fails
    assert process.wait(timeout=WAIT_S) == 130
    status = run_status(RunDirectory.open(tmp_path / "run"))
    assert status["state"] == "paused" and status["reason"] == "stopped by SIGHUP; arms parked"


def test_a_hang_up_says_paused_on_stderr_without_a_traceback_when_stdout_was_the_terminal(tmp_path):
    log = tmp_path / "stderr.txt"
    process, master = run_on_a_terminal(tmp_path / "run", trials=40, controlling=True, stderr_file=log)
    try:
        wait_until(lambda: "trial 1: " in log.read_text(), "trial 1's line")
    finally:
        os.close(master)
    assert process.wait(timeout=WAIT_S) == 130
    said = log.read_text()
    assert "Traceback" not in said and said.splitlines()[-1].startswith(
        "paused (stopped by SIGHUP; arms parked): continue with"
    ), said
    assert run_status(RunDirectory.open(tmp_path / "run"))["state"] == "paused"


def test_a_terminal_gone_without_a_hang_up_leaves_the_run_to_complete(tmp_path):
    process, master = run_on_a_terminal(tmp_path / "run", trials=4, controlling=False)
    try:
        read_until(master, b"1/4")
    finally:
        os.close(master)  # not the controlling terminal: no SIGHUP, only writes that fail
    assert process.wait(timeout=WAIT_S) == 0
    status = run_status(RunDirectory.open(tmp_path / "run"))
    assert status["state"] == "completed" and status["trials_completed"] == 4


def loaded(pid: int, library: str) -> bool:
    """Whether process ``pid`` has mapped ``library`` (its imports have come that far)."""
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("moment", ["imports", "checks", "planned"])
def test_a_signal_before_the_run_starts_is_one_line_and_leaves_nothing(tmp_path, signum, moment):
    run_dir = tmp_path / "runs" / "one"
    args = ["run", "airplane", "--trials", "2", "--optimizer", "random", "--run-dir", str(run_dir)]
    process = subprocess.Popen([*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if moment == "imports":  # numpy's core is loaded: the command's modules are still loading
        wait_until(lambda: loaded(process.pid, "_multiarray_umath"), "numpy loaded in the child")
    elif moment == "checks":  # the starting marker: the tree, the cell and the optimizer are being checked
        wait_until(lambda: (run_dir / "starting").exists(), "the starting marker")
    else:  # run.json written, the session not begun: the store, the cell, the tree being made
        wait_until(lambda: (run_dir / "run.json").exists(), "run.json")
    process.send_signal(signum)
    _out, err = process.communicate(timeout=WAIT_S)
    # Once planned, the run announces its directory; a signal may come just before or just after
    # that line, so it may precede the one line of the interruption (nothing else may).
    announced = f"run directory: {run_dir}\n"
    if moment == "planned" and err.startswith(announced):
        err = err.removeprefix(announced)
    result = subprocess.CompletedProcess(process.args, process.returncode, _out, err)
    line = one_line(result, 128 + signum)
    assert line.startswith(f"paperbot: interrupted by {signal.Signals(signum).name}"), line
    assert not (tmp_path / "runs").exists()
