"""The real-cell page's dry runs on emulators and the dashboard page's commands, run as written.

Each runs in a network namespace of the test's own (:mod:`tests.network_namespace`), so that the
pages' addresses (127.0.0.21 and .22 on port 502, the dashboard's 127.0.0.1:8765) are nobody
else's and no packet leaves:

- the airplane's dry run: two xArm controller emulators in the background, ``cell check
  --connect``, one trial;
- the gripper's: two xArm controllers, the GRBL and HX711 firmware emulators, the cell file
  pointed at the pseudo-terminals they printed (as the page tells the user), the check and one
  trial, then once more with the page's cutter fault;
- the dashboard page's ``serve`` lines, and its stop lines on a run in progress;
- the dashboard page's cost benchmark lines, on one trial and one run per setting (on the
  benchmark's own loopback address, 127.0.0.232, outside a namespace).

A line ending in ``&`` is started in the background and, as at a terminal, the next line comes
once it has printed its first line.
"""

from __future__ import annotations

import re
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.docs_pages import REPO, blocks, masked, page_shell, paperbot_command, section, shell_lines
from tests.helpers import WAIT_S, killed_if_left, tick_log_line, wait_until
from tests.network_namespace import private_network

pytestmark = pytest.mark.slow(seconds=150)


#: The real-cell page's dry run on two xArm controller emulators: its first code block, and the
#: line it shows ``cell check --connect`` printing for the folding arm.
REAL_CELL_PAGE = "docs/real-cell.md"
REAL_CELL_BLOCK_AFTER = "Try it against two controller emulators"
REAL_CELL_SHOWN_AFTER = "`cell check --connect` prints, per device, what answered:"


def run_dry_run(
    lines: list[str], cwd: Path, as_typed: Callable[[str, dict[str, str]], str] = lambda line, _: line
) -> dict[str, str]:
    """Each of a page's lines, in order, in ``cwd``, inside a network namespace of the test's own: its outputs.

    A line ending in ``&`` is started in the background and, as at a terminal, the next line comes
    once it has printed its first line (the emulator serving); the background processes are stopped
    (SIGTERM) when the block is done. A ``paperbot`` line is this interpreter's ``paperbot``; any
    other line is given to ``bash``. ``as_typed(line, outputs so far)`` is the line as the user
    types it, where the page tells them to put in what an earlier line printed. A line that fails
    fails the test, with its output. The outputs are keyed by the page's lines.
    """
    background: list[subprocess.Popen] = []
    outputs: dict[str, str] = {}
    with private_network():
        try:
            for n, page_line in enumerate(lines):
                line = as_typed(page_line, outputs)
                if line.endswith(" &"):
                    log = cwd / f"background{n}.log"
                    with log.open("w") as sink:
                        proc = subprocess.Popen(
                            paperbot_command(line[:-2]), cwd=cwd, stdout=sink, stderr=subprocess.STDOUT
                        )
                    background.append(proc)
                    wait_until(
                        lambda log=log, proc=proc: proc.poll() is None and log.read_text().strip(),
                        f"{line!r} to say it serves",
                    )
                    outputs[page_line] = log.read_text()
                    continue
                command = paperbot_command(line) if line.startswith("paperbot ") else ["bash", "-c", line]
                result = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=WAIT_S * 5)
                assert result.returncode == 0, f"{line}\n{result.stdout}\n{result.stderr}"
                outputs[page_line] = result.stdout + result.stderr
        finally:
            for proc in background:
                proc.terminate()
                proc.wait(timeout=WAIT_S)
    return outputs


@pytest.mark.port502
@pytest.mark.netns
def test_the_real_cell_pages_dry_run_on_two_emulated_xarms_works_as_written(tmp_path):
    """The page's four lines, in order: two emulators in the background, ``cell check --connect``, one trial.

    Run inside a network namespace of the test's own, so the page's 127.0.0.21 and .22 (port 502)
    are nobody else's.
    """
    text = (REPO / REAL_CELL_PAGE).read_text()
    lang, lines = blocks(text[text.index(REAL_CELL_BLOCK_AFTER) :])[0]
    shown = text[text.index(REAL_CELL_SHOWN_AFTER) :].split("`")[3]
    assert lang == "" and len(lines) == 4 and shown.startswith("folder "), (lines, shown)
    (tmp_path / "cell").symlink_to(REPO / "cell")  # the page's paths are relative to the repository
    outputs = run_dry_run(lines, tmp_path)
    first, second, check, run = lines
    assert "on 127.0.0.21: commands :502" in outputs[first] and "on 127.0.0.22" in outputs[second]
    assert masked(shown) in [masked(line) for line in outputs[check].splitlines()], outputs[check]
    assert "state      completed (all planned trials completed)" in outputs[run], outputs[run]
    assert "trials     1/1 completed, 0 failed" in outputs[run], outputs[run]


#: The gripper's dry run on the real-cell page: the block after this sentence, and the lines the
#: page shows ``cell check --connect`` answering, in the block after the next.
GRIPPER_BLOCK_AFTER = "A dry run of the whole gripper cell on emulators"
#: what the load-cell board's check may read differently from run to run: its measured rate, and
#: the sign of a force that rounds to zero
_READING = ((re.compile(r"\b\d+\.\d Hz\b"), "# Hz"), (re.compile(r"[+-](0\.000 N)"), r"\1"))
#: the page's claim about a cutter that refuses the 12th line: the run with ``--seed 1`` logs this
GRBL_FAULT_LOGGED = "cut_failed: cutter: GRBL error:33 at line 16 'G0 X61.762 Y43.182': invalid target"


def reading_masked(line: str) -> str:
    for pattern, replacement in _READING:
        line = pattern.sub(replacement, line)
    return masked(line)


def printed_pty(announcement: str) -> str:
    """The pseudo-terminal a firmware emulator's first line names (``... emulator on /dev/pts/N ...``)."""
    found = re.search(r" on (/dev/pts/\d+) ", announcement)
    assert found, announcement
    return found.group(1)


def as_printed(text: str, printed: dict[str, str]) -> str:
    """``text`` with each of the page's pseudo-terminal paths replaced by the one its emulator printed.

    In one pass: the emulators' paths are whatever the system gave them, so one may be another's
    page path (the cutter's on ``/dev/pts/1``), which a second replacement would change again.
    """
    return re.sub("|".join(map(re.escape, printed)), lambda found: printed[found.group(0)], text)


def gripper_dry_run(lines: list[str], cwd: Path) -> dict[str, str]:
    """The page's gripper block, run as a user does: the cell file pointed at the paths the emulators printed.

    The page's ``sed`` line names ``/dev/pts/0`` for the cutter and ``/dev/pts/1`` for the load
    cells, and tells the user to put in the paths the emulators printed; so does this.
    """
    grbl = next(line for line in lines if "emulate grbl" in line)
    hx711 = next(line for line in lines if "emulate hx711" in line)

    def as_typed(line: str, outputs: dict[str, str]) -> str:
        if not line.startswith("sed "):
            return line
        assert "port: /dev/pts/0|" in line and "port: /dev/pts/1|" in line, line
        printed = {"/dev/pts/0": printed_pty(outputs[grbl]), "/dev/pts/1": printed_pty(outputs[hx711])}
        return as_printed(line, printed)

    (cwd / "cell").symlink_to(REPO / "cell")  # the page's paths are relative to the repository
    return run_dry_run(lines, cwd, as_typed)


@pytest.mark.port502
@pytest.mark.netns
def test_the_real_cell_pages_gripper_dry_run_on_four_emulators_works_as_written(tmp_path):
    """Two xArm controllers, the GRBL cutter and the HX711 board, ``cell check --connect``, one trial.

    The four lines ``cell check`` prints are the page's, with the paths the emulators printed (and
    the board's measured rate and the sign of a zero reading masked); the trial completes. Then the
    page's cutter fault: the same block with ``paperbot emulate grbl --faults error:33@12`` and the
    run ``--seed 1`` logs the page's ``cut_failed`` line, and its trial still completes.
    """
    text = (REPO / REAL_CELL_PAGE).read_text()
    after = text[text.index(GRIPPER_BLOCK_AFTER) :]
    (lang, raw), (_, shown) = blocks(after)[:2]
    lines = shell_lines(raw)
    assert lang == "" and [line.split()[:3] for line in lines[:4]] == [
        ["paperbot", "emulate", "xarm"]
    ] * 2 + [
        ["paperbot", "emulate", "grbl"],
        ["paperbot", "emulate", "hx711"],
    ], lines
    check = next(line for line in lines if " cell check " in f" {line} ")
    run = lines[-1]
    assert run.startswith("paperbot run gripper ") and "--trials 1" in run, run
    for fault in ("--faults error:33@12", "--seed 1"):
        assert fault in after, f"the page no longer shows {fault!r}"

    (tmp_path / "clean").mkdir()
    outputs = gripper_dry_run(lines, tmp_path / "clean")
    printed = {"/dev/pts/0": printed_pty(outputs[lines[2]]), "/dev/pts/1": printed_pty(outputs[lines[3]])}
    expected = [reading_masked(as_printed(line, printed)) for line in shown]
    answered = [reading_masked(line) for line in outputs[check].splitlines()]
    assert all(line in answered for line in expected), (shown, outputs[check])
    assert "state      completed (all planned trials completed)" in outputs[run], outputs[run]
    assert "trials     1/1 completed, 0 failed" in outputs[run], outputs[run]

    faulty = [line.replace("emulate grbl &", "emulate grbl --faults error:33@12 &") for line in lines]
    faulty[-1] = f"{run} --seed 1"
    (tmp_path / "fault").mkdir()
    outputs = gripper_dry_run(faulty, tmp_path / "fault")
    assert "faults error:33@12" in outputs[faulty[2]], outputs[faulty[2]]
    assert GRBL_FAULT_LOGGED in outputs[faulty[-1]], outputs[faulty[-1]]
    assert "(1/1 completed, 0 failed, best 0.000 N, 1 fault (cut_failed 1)," in outputs[faulty[-1]]
    (tick_log,) = (tmp_path / "fault" / "runs").glob("gripper-*/ticks.jsonl")
    assert any("cut_retry" in line and "succeeded on attempt 2 of 3" in line for line in tick_log.open()), (
        tick_log
    )


WEB_PAGE = "docs/watching-from-a-browser.md"


@pytest.mark.netns
def test_the_browser_pages_serve_and_stop_commands_work_as_written(tmp_path):
    """The dashboard page's ``serve`` lines and its three stop lines, on two runs, in a network namespace of its own.

    The stop block, a line at a time on a run in progress: ``stop`` pauses it as Ctrl-C does
    (exit 130). ``paperbot serve runs`` then answers on the page's http://127.0.0.1:8765/ with
    both runs and their states, ``serve runs/night runs/day --port 8800`` on port 8800 with the
    two it names. ``resume`` goes on; ``stop --after-trial`` pauses the resumed session once its
    trial is recorded, and says why; ``resume`` again completes the run.
    """
    httpx = pytest.importorskip("httpx")
    pytest.importorskip("starlette", reason="the dashboard needs the web extra: pip install -e '.[web]'")
    from tests.web_processes import start_run

    found = blocks((REPO / WEB_PAGE).read_text())
    serve_lines, stop_lines = [line.split("#")[0].strip() for line in found[0][1]], found[1][1]
    assert serve_lines[0] == "pip install -e '.[web]'" and len(serve_lines) == 3, serve_lines
    stop, stop_after, resume = (line.split("#")[0].strip() for line in stop_lines)
    assert stop == "paperbot stop runs/night" and resume == "paperbot resume runs/night", stop_lines
    runs = tmp_path / "runs"
    runs.mkdir()
    env = page_shell(tmp_path)

    def at_shell(line: str, timeout_s: float = WAIT_S) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["bash", "-c", line], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout_s
        )

    def background(line: str) -> subprocess.Popen:
        return subprocess.Popen(
            ["bash", "-c", f"exec {line}"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def answering(url: str, proc: subprocess.Popen) -> dict[str, Any]:
        def answers() -> dict[str, Any] | None:
            assert proc.poll() is None, f"paperbot serve ended: {proc.communicate()}"
            try:
                return httpx.get(url, timeout=5).json()
            except httpx.TransportError:
                return None

        return wait_until(answers, f"paperbot serve answering on {url}")

    with private_network():
        with (
            killed_if_left(start_run(runs / "night", trials=3, sim_speed=4)) as night,
            killed_if_left(start_run(runs / "day", trials=1, sim_speed=None)) as day,
        ):
            tick_log_line(runs / "night", night, trial=1)
            assert at_shell(stop).returncode == 0
            assert night.wait(timeout=WAIT_S) == 130, night.communicate()
            assert day.wait(timeout=WAIT_S * 2) == 0, day.communicate()
        for line, url in (
            (serve_lines[1], "http://127.0.0.1:8765/runs.json"),
            (serve_lines[2], "http://127.0.0.1:8800/runs.json"),
        ):
            with killed_if_left(background(line)) as serving:
                shown = answering(url, serving)
                assert {name: run["state"] for name, run in shown.items()} == {
                    "night": "paused",
                    "day": "completed",
                }
                serving.terminate()
                serving.wait(timeout=WAIT_S)
        assert "paused" in at_shell("paperbot status runs/night").stdout
        with killed_if_left(background(resume)) as resumed:
            tick_log_line(runs / "night", resumed, session=1)
            asked = at_shell(stop_after)
            assert asked.returncode == 0, asked
            assert resumed.wait(timeout=WAIT_S * 2) == 130, resumed.communicate()
        status = at_shell("paperbot status runs/night").stdout
        assert "paused" in status and "after the trial" in status, status
        finished = at_shell(resume, timeout_s=WAIT_S * 3)
        assert finished.returncode == 0 and "trials     3/3 completed" in finished.stdout, finished


#: the dashboard page's measurements of what watching costs a run, and the block of their commands
WEB_COST_SECTION = "## What it costs a run"
WEB_COST_SCRIPT = "python tests/benchmarks/dashboard_cost.py"


def test_the_browser_pages_cost_benchmark_lines_run_and_print_both_settings(tmp_path):
    """Each ``dashboard_cost.py`` line of the page, on 1 trial and 1 run per setting: alone and watched, each a figure.

    The page's figures are from its lines as written (more trials, more runs); here each line is
    run small to show that it runs and prints what the page's table is made of: per setting, the
    wall milliseconds per tick and the runner's overhead per tick, with the watchers it names.
    """
    import shlex
    import shutil
    import sys

    from tests.helpers import unavailable

    text = section((REPO / WEB_PAGE).read_text(), WEB_COST_SECTION)
    (lines,) = [body for _, body in blocks(text) if body and body[0].startswith(WEB_COST_SCRIPT)]
    assert len(lines) == 3 and all(line.startswith(WEB_COST_SCRIPT) for line in lines), lines
    figure = r"\s+(\d+\.\d+)"
    for line in lines:
        words = shlex.split(line)
        for option in ("--trials", "--repeats"):
            words[words.index(option) + 1] = "1"
        clients = words[words.index("--clients") + 1] if "--clients" in words else "sse"
        if clients == "chromium" and not (shutil.which("chromium") and shutil.which("chromedriver")):
            unavailable(
                "Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)"
            )
        result = subprocess.run(
            [sys.executable, *words[1:]], cwd=REPO, capture_output=True, text=True, timeout=WAIT_S * 3
        )
        assert result.returncode == 0, (line, result.stdout[-2000:], result.stderr[-2000:])
        assert f"1 trials per run, 1 runs each, 3 {clients} watchers" in result.stdout, result.stdout
        for setting in ("alone", "watched"):
            row = re.search(rf"^{setting}{figure}{figure}$", result.stdout, re.M)
            assert row and float(row.group(1)) > 0 and float(row.group(2)) > 0, (setting, result.stdout)
