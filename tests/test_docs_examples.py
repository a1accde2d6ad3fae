"""The documentation's worked examples, run as written on the simulated cell, their shown output checked.

The README's section "A minute's tour of a run", the page ``docs/getting-started.md``, and the
pages ``docs/debugging.md`` ("Debugging a run tick by tick") and ``docs/editing-a-tree.md``
("Editing a tree to add a recovery step"), the last two one session, are sessions at a shell:
each ``$ command`` line of their code blocks is run (in order, each session in a fresh folder
beside a copy of ``trees/``), a ``diff`` block is applied to the file the page copied, and every
output line the page shows must appear in the command's output (stdout and stderr as a terminal
shows them), in order (``...`` alone skips lines, and a line's ``...`` ends what must match of it). Tick numbers may differ by a few
from machine to machine (the tree ticks on while the simulated clock waits for the camera
pipeline), and the page says so: numbers are compared masked, and a tick the page names
in a later command is replaced by the tick the run really had on the line the page shows.

The real-cell page's two dry runs are run as written too, in a network namespace of the test's
own (:mod:`tests.network_namespace`), so that the page's addresses and port 502 are nobody
else's: the airplane's (two xArm controller emulators in the background, ``cell check
--connect``, one trial) and the gripper's (two xArm controllers, the GRBL and HX711 firmware
emulators, the cell file pointed at the pseudo-terminals they printed, as the page says, then
the check and one trial, and once more with the page's cutter fault). The overnight page's
commands (``nohup``, ``status``, ``tail -f``, ``log --follow``, the systemd unit's command) and the
study page's server set-up (a role, a database, ``~/.pgpass``, a cell) are run on runs of three
trials instead of the pages' 100. Every ``paperbot`` command of every page is also parsed with
the real argument parser by ``tests/test_docs_site.py``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.helpers import CLI, WAIT_S, unavailable, wait_until
from tests.network_namespace import private_network

pytestmark = pytest.mark.slow(seconds=100)

REPO = Path(__file__).resolve().parents[1]
#: (file, the section of it that is run or None for the whole page, the session it belongs to)
PAGES = (
    ("README.md", "## A minute's tour of a run", "tour"),
    ("docs/getting-started.md", None, "getting-started"),
    ("docs/debugging.md", None, "debugging"),
    ("docs/editing-a-tree.md", None, "debugging"),
)


def section(text: str, heading: str | None) -> str:
    if heading is None:
        return text
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end != -1 else None]


def blocks(text: str) -> list[tuple[str, list[str]]]:
    """The fenced code blocks of ``text``: (language, lines)."""
    found = re.findall(r"```(\w*)\n(.*?)```", text, flags=re.S)
    return [(lang, body.splitlines()) for lang, body in found]


#: what may differ from machine to machine: tick numbers, times on the simulated clock by a few ms,
#: and so how many status changes a log holds (a skill done within one tick logs no RUNNING)
_VARYING = (
    (re.compile(r"\b\d+ transitions\b"), "# transitions"),
    (re.compile(r"\(\d+ bytes\b"), "(# bytes"),
    (re.compile(r"\btick(\s+)\d+"), r"tick\1#"),
    (re.compile(r"\bt=\s*\d+\.\d+s"), "t=#s"),
    (re.compile(r"\b\d+\.\d+ s\b"), "# s"),
    (re.compile(r"\b\d+m\d+s\b"), "#m#s"),
)


def masked(line: str) -> str:
    for pattern, replacement in _VARYING:
        line = pattern.sub(replacement, line)
    return re.sub(r"\s+", " ", line).strip()


def expect_in_order(shown: list[str], actual: list[str]) -> dict[str, str]:
    """Every shown line (masked; ``...`` lines skipped, a line's ``...`` ends its prefix) in ``actual``, in order.

    Returns the tick numbers of the page's lines mapped to those of the matching output lines.
    """
    ticks: dict[str, str] = {}
    at = 0
    for line in shown:
        if line.strip() == "...":
            continue
        prefix = "..." in line
        want = masked(line.split("...")[0]) if prefix else masked(line)
        for k in range(at, len(actual)):
            got = masked(actual[k])
            if got.startswith(want) if prefix else got == want:
                for shown_tick, real_tick in zip(
                    re.findall(r"\btick\s+(\d+)", line),
                    re.findall(r"\btick\s+(\d+)", actual[k]),
                    strict=False,
                ):
                    ticks.setdefault(shown_tick, real_tick)
                at = k + 1
                break
        else:
            raise AssertionError(
                f"line of the page not in the output (in order):\n{line}\n--- output:\n" + "\n".join(actual)
            )
    return ticks


def apply_diff(path: Path, diff: list[str]) -> None:
    old = "\n".join(line[1:] for line in diff if line.startswith(("-", " "))) + "\n"
    new = "\n".join(line[1:] for line in diff if line.startswith(("+", " "))) + "\n"
    text = path.read_text()
    assert text.count(old) == 1, f"the page's diff does not apply to {path.name}"
    path.write_text(text.replace(old, new))


def test_the_readme_tour_getting_started_debugging_and_tree_editing_work_as_written(tmp_path):
    if shutil.which("dot") is None:
        unavailable(
            "Graphviz's dot is not installed (apt-get install graphviz): getting started draws a tree with it"
        )
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    env["PYTHONUNBUFFERED"] = "1"  # stdout and stderr in the order a terminal shows them
    env.pop("DISPLAY", None)
    ticks: dict[str, dict[str, str]] = {}
    copied: dict[str, Path] = {}
    ran = 0
    for page, heading, session in PAGES:
        folder = tmp_path / session
        if not folder.exists():
            shutil.copytree(
                REPO / "trees", folder / "trees", ignore=shutil.ignore_patterns("__pycache__", "*.py")
            )
        seen = ticks.setdefault(session, {})
        for lang, lines in blocks(section((REPO / page).read_text(), heading)):
            if lang == "diff":
                assert session in copied, f"{page}: a diff before the file it edits was copied"
                apply_diff(copied[session], lines)
                continue
            commands = [i for i, line in enumerate(lines) if line.startswith("$ ")]
            for n, i in enumerate(commands):
                command = lines[i][2:]
                for shown_tick, real_tick in seen.items():
                    command = re.sub(rf"\b{shown_tick}\b", real_tick, command)
                shown = lines[i + 1 : commands[n + 1] if n + 1 < len(commands) else len(lines)]
                result = subprocess.run(
                    command,
                    shell=True,
                    cwd=folder,
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                    timeout=300,
                )
                assert result.returncode == 0, f"{page}: {command}\n{result.stdout}"
                ran += 1
                seen.update(expect_in_order(shown, result.stdout.splitlines()))
                if command.startswith("cp "):
                    copied[session] = folder / command.split()[-1]
    assert ran >= 17
    assert (tmp_path / "tour" / "runs" / "first" / "answer.json").is_file()
    assert (tmp_path / "getting-started" / "my_airplane.png").is_file()
    assert (tmp_path / "debugging" / "runs" / "faulty.btlog").is_file() and (
        tmp_path / "debugging" / "runs" / "faulty-report" / "report.md"
    ).is_file()


#: The real-cell page's dry run on two xArm controller emulators: its first code block, and the
#: line it shows ``cell check --connect`` printing for the folding arm.
REAL_CELL_PAGE = "docs/real-cell.md"
REAL_CELL_BLOCK_AFTER = "Try it against two controller emulators"
REAL_CELL_SHOWN_AFTER = "`cell check --connect` prints, per device, what answered:"


def paperbot_command(line: str) -> list[str]:
    """A page's ``paperbot ...`` line as this interpreter's command (the venv's ``paperbot``, whatever PATH says)."""
    words = shlex.split(line)
    assert words[0] == "paperbot", line
    return [*CLI, *words[1:]]


def shell_lines(lines: list[str]) -> list[str]:
    """A code block's lines with the shell's ``\\`` continuations joined: one command per line."""
    joined: list[str] = []
    pending = ""
    for line in lines:
        if line.endswith("\\"):
            pending += line[:-1]
            continue
        joined.append(pending + line)
        pending = ""
    assert not pending, lines
    return joined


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
        cutter, load_cells = printed_pty(outputs[grbl]), printed_pty(outputs[hx711])
        return line.replace("port: /dev/pts/0|", f"port: {cutter}|").replace(
            "port: /dev/pts/1|", f"port: {load_cells}|"
        )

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
    cutter, load_cells = (printed_pty(outputs[lines[k]]) for k in (2, 3))
    expected = [
        reading_masked(line.replace("/dev/pts/0", cutter).replace("/dev/pts/1", load_cells)) for line in shown
    ]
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


#: the overnight page, its commands run on a short run: the page's ``--trials 100`` becomes this
OVERNIGHT_PAGE = "docs/overnight.md"
OVERNIGHT_TRIALS = "--trials 3"
#: a finished trial's journal line, as the overnight page shows them: the reward or why it failed,
#: then the counts, the best so far, the faults and an ETA (none until enough trials are timed)
TRIAL_LINE = re.compile(
    r"trial \d+: (\d+\.\d{3} m|failed \(.+\))  \(\d+/3 completed, \d+ failed, best \d+\.\d{3} m, "
    r"(no faults|\d+ faults? \(.+\))(, ETA \d+:\d\d:\d\d)?\)"
)


def page_shell(cwd: Path) -> dict[str, str]:
    """The environment of a user's shell in ``cwd``: this venv's ``paperbot`` first on PATH."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


def test_the_overnight_pages_commands_work_as_written_on_a_short_run(tmp_path):
    """The page's first block at a shell, on a run of three trials; then its systemd unit's command, twice.

    ``nohup paperbot run ... &`` returns at once; ``paperbot status`` exits 0 as soon as the
    process has marked its directory (the run says it is starting, or where it is); ``tail -f`` shows one line per finished trial, in the
    form of the page's example lines, until it is interrupted as a user does (SIGINT);
    ``paperbot log --follow --failures`` returns when the run ends. The unit's ``ExecStart`` makes
    the run the first time and resumes it after (a completed run: nothing to do, exit 0); the exit
    codes it does not restart are the CLI's own for bad input, too many failures, a device that
    would not open and a pause.
    """
    from cell.runtime.cli import EXIT_ABORTED, EXIT_CELL, EXIT_PAUSED, EXIT_USAGE

    text = (REPO / OVERNIGHT_PAGE).read_text()
    found = blocks(text)
    lines = [line for line in found[0][1] if line.strip()]
    assert lines[0] == "mkdir -p runs" and lines[1].startswith("nohup paperbot run airplane --trials 100 "), (
        lines
    )
    env = page_shell(tmp_path)

    def at_shell(line: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["bash", "-c", line.replace("--trials 100", OVERNIGHT_TRIALS)],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )

    for line in lines[:2]:
        assert at_shell(line).returncode == 0, line
    night = tmp_path / "runs" / "night"
    # the process marks its directory within a second of the ``&`` (its interpreter's start-up):
    # a user's next line comes later than that, the test's once the mark is there
    wait_until(
        lambda: (night / "starting").exists() or (night / "run.json").exists(),
        "the run to mark its directory",
    )
    status = at_shell(lines[2])
    assert status.returncode == 0 and status.stdout.startswith("runs/night"), status
    tail, follow = lines[3], lines[4]
    assert tail.startswith("tail -f runs/night.out") and follow.startswith(
        "paperbot log runs/night --follow"
    ), lines
    watched = tmp_path / "tail.out"
    with watched.open("w") as sink:
        watching = subprocess.Popen(["bash", "-c", f"exec {tail}"], cwd=tmp_path, env=env, stdout=sink)
    try:
        wait_until(lambda: "trial 3: " in watched.read_text(), "tail -f to show the third trial's line")
    finally:
        watching.send_signal(signal.SIGINT)
        watching.wait(timeout=WAIT_S)
    trial_lines = [line for line in watched.read_text().splitlines() if line.startswith("trial ")]
    assert [line.split(":")[0] for line in trial_lines] == ["trial 1", "trial 2", "trial 3"], trial_lines
    assert all(TRIAL_LINE.fullmatch(line) for line in trial_lines), trial_lines
    shown = [line for line in found[1][1] if line.startswith("trial ")]
    assert shown and all(
        TRIAL_LINE.fullmatch(line.replace("/8 completed", "/3 completed")) for line in shown
    ), shown
    followed = at_shell(follow)
    assert followed.returncode == 0, followed
    assert "state      completed" in at_shell("paperbot status runs/night").stdout

    (unit,) = (body for lang, body in found if lang == "ini")
    settings = dict(line.split("=", 1) for line in unit if "=" in line and not line.startswith("#"))
    assert {int(code) for code in settings["RestartPreventExitStatus"].split()} == {
        EXIT_USAGE,
        EXIT_ABORTED,
        EXIT_CELL,
        EXIT_PAUSED,
    }
    start = shlex.split(settings["ExecStart"])
    assert start[:2] == ["/bin/sh", "-c"], start
    script = start[2].replace(".venv/bin/paperbot", str(Path(sys.executable).parent / "paperbot"))
    service = tmp_path / "service"
    (service / "runs").mkdir(parents=True)
    first, again = (
        subprocess.run(
            ["/bin/sh", "-c", script.replace("--trials 100", OVERNIGHT_TRIALS)],
            cwd=service,
            env=env,
            capture_output=True,
            text=True,
            timeout=WAIT_S * 2,
        )
        for _ in range(2)
    )
    assert first.returncode == 0 and "trials     3/3 completed" in first.stdout, first
    assert again.returncode == 0 and "nothing to resume" in again.stderr, again


#: the study page's server set-up: the blocks after this heading
STUDY_PAGE, STUDY_SETUP = "docs/study.md", "## Setting up PostgreSQL"
STUDY_HOST = "127.0.0.218"  # this test's own loopback address for its server
STUDY_PASSWORD = "a-password-of-the-lab"


@pytest.mark.postgres
def test_the_study_pages_server_setup_works_as_written(tmp_path):
    """The page's role, database, ``~/.pgpass`` and first cell, on a server made as Debian makes one.

    The server is the test's own, in place of ``apt install postgresql``: superuser ``postgres``,
    trusted on its Unix socket (Debian's ``peer``: the ``postgres`` account), a password over the
    network. ``sudo -u postgres`` is run as ``runuser`` (or as this user when not root), with the
    server's socket and port in ``PGHOST``/``PGPORT``; ``createuser --pwprompt`` is given the
    password on its input (no terminal). ``db.lab:5432`` is the server's address, the page's
    ``--trials 100`` is 3, and ``pip install`` is already done (psycopg is what the server needs
    here too). The cell's run then completes on the password in ``~/.pgpass``; without that file
    the same command is refused for want of a password.
    """
    from tests.postgres_server import running_server

    text = (REPO / STUDY_PAGE).read_text()
    (_, server_lines), (_, cell_lines) = blocks(text[text.index(STUDY_SETUP) :])[:2]
    assert server_lines[0].startswith("sudo apt install postgresql"), server_lines
    assert cell_lines[1].startswith("pip install -e '.[study]'"), cell_lines
    servers = running_server(STUDY_HOST, superuser="postgres", host_auth="scram-sha-256")
    server = next(servers)
    try:
        address = f"{server.host}:{server.port}"
        tools = {
            "PATH": f"{server.bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
            "PGHOST": str(server.root),
            "PGPORT": str(server.port),
        }
        as_postgres = " ".join([*server.as_user, "env", *(f"{k}={v}" for k, v in tools.items())])
        for line in server_lines[1:]:
            command = line.split("#")[0].strip()
            assert command.startswith("sudo -u postgres "), line
            made = subprocess.run(
                f"{as_postgres} {command.removeprefix('sudo -u postgres ')}",
                shell=True,
                input=f"{STUDY_PASSWORD}\n{STUDY_PASSWORD}\n",
                capture_output=True,
                text=True,
                timeout=WAIT_S,
                start_new_session=True,  # no terminal: createuser reads the password from its input
            )
            assert made.returncode == 0, (line, made.stderr)
        home, stranger = tmp_path / "home", tmp_path / "stranger"
        home.mkdir()
        stranger.mkdir()
        env = {**page_shell(tmp_path), "HOME": str(home)}
        for name in ("PGPASSWORD", "PGPASSFILE", "PGHOST", "PGPORT", "PGUSER"):
            env.pop(name, None)

        def as_typed(line: str) -> str:
            typed = line.replace("db.lab:5432", address).replace("THE_PASSWORD", STUDY_PASSWORD)
            return typed.replace("--trials 100", OVERNIGHT_TRIALS)

        pgpass, _, run = cell_lines
        refused = subprocess.run(
            ["bash", "-c", as_typed(run)],
            cwd=tmp_path,
            env={**env, "HOME": str(stranger)},
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert refused.returncode != 0 and "password" in refused.stderr, refused
        for line in (pgpass, run):
            done = subprocess.run(
                ["bash", "-c", as_typed(line)],
                cwd=tmp_path,
                env=env,
                capture_output=True,
                text=True,
                timeout=WAIT_S * 2,
            )
            assert done.returncode == 0, (line, done.stdout, done.stderr)
        assert oct((home / ".pgpass").stat().st_mode & 0o777) == "0o600"
        assert "state      completed (all planned trials completed)" in done.stdout, done.stdout
        assert "trials     3/3 completed, 0 failed" in done.stdout, done.stdout
    finally:
        servers.close()
