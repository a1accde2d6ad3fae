"""The overnight page, the study server's set-up, the Python API page and the plugin page, run as written.

The overnight page's commands (``nohup``, ``status``, ``tail -f``, ``log --follow``, the systemd
unit's command, the ``--images failed`` soak), the study page's two cells on one study and its
set-up (a role, a database, ``~/.pgpass``, a cell's run) are run on runs of a few trials instead
of the pages' 100 or 3000; the API page's Python block is executed; the plugin page's commands are run and its code is checked against the example
package's own.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.docs_pages import REPO, blocks, page_shell, paperbot_command, without_comments
from tests.helpers import WAIT_S, killed_if_left, unavailable, wait_until

pytestmark = pytest.mark.slow(seconds=60)


#: the overnight page, its commands run on a short run: the page's ``--trials 100`` becomes this
OVERNIGHT_PAGE = "docs/overnight.md"
OVERNIGHT_TRIALS = "--trials 3"
#: a finished trial's journal line, as the overnight page shows them: the reward or why it failed,
#: then the counts, the best so far, the faults and an ETA (none until enough trials are timed)
TRIAL_LINE = re.compile(
    r"trial \d+: (\d+\.\d{3} m|failed \(.+\))  \(\d+/3 completed, \d+ failed, best \d+\.\d{3} m, "
    r"(no faults|\d+ faults? \(.+\))(, ETA \d+:\d\d:\d\d)?\)"
)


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


#: the overnight page's example of a long run that keeps its directory small
SOAK_COMMAND = "paperbot run airplane --trials 3000 --images failed --run-dir runs/soak"


def test_the_overnight_pages_soak_example_keeps_masks_and_no_frame_of_a_completed_trial(tmp_path):
    """The page's ``--images failed`` example, on 2 trials instead of 3000: each completed trial keeps its masks only.

    (That a trial which did not complete keeps its frames too is ``tests/test_run_edges.py``'s.)
    """
    text = (REPO / OVERNIGHT_PAGE).read_text()
    assert f"`{SOAK_COMMAND}`" in text.replace("\n", " ")
    result = subprocess.run(
        paperbot_command(SOAK_COMMAND.replace("--trials 3000", "--trials 2")),
        cwd=tmp_path,
        env=page_shell(tmp_path),
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert result.returncode == 0, result
    kept = {
        folder.name: {file.name for file in folder.iterdir()}
        for folder in (tmp_path / "runs" / "soak" / "trials").iterdir()
    }
    assert kept == {trial: {"landing_near_mask.png", "landing_far_mask.png"} for trial in ("0001", "0002")}, (
        kept
    )


#: the study page's server set-up: the blocks after this heading
STUDY_PAGE, STUDY_SETUP = "docs/study.md", "## Setting up PostgreSQL"
STUDY_HOST = "127.0.0.218"  # this test's own loopback address for its server
STUDY_PASSWORD = "a-password-of-the-lab"
#: libpq's variables that would connect a command otherwise than as the page says
LIBPQ_SETTINGS = ("PGPASSWORD", "PGPASSFILE", "PGHOST", "PGPORT", "PGUSER")


def without_libpq_settings(env: dict[str, str]) -> dict[str, str]:
    """``env`` less libpq's connection variables: a page's command connects by what it says, as on a lab machine."""
    return {name: value for name, value in env.items() if name not in LIBPQ_SETTINGS}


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
        env = {**without_libpq_settings(page_shell(tmp_path)), "HOME": str(home)}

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


def test_the_api_pages_example_runs_as_written(tmp_path, monkeypatch):
    """The Python API page's block, executed in a fresh folder: an ask and a tell, then a five-trial run."""
    ((lang, lines),) = blocks((REPO / "docs" / "api.md").read_text())
    assert lang == "python"
    monkeypatch.chdir(tmp_path)
    names: dict[str, Any] = {}
    exec(compile("\n".join(lines), "docs/api.md", "exec"), names)  # noqa: S102 - the page's own code
    assert names["opt"].last_ask_info and names["z"].shape == (2,)
    assert names["outcome"].state == "completed", names["outcome"]
    assert (tmp_path / "runs" / "demo" / "run.json").is_file()


def test_the_plugin_pages_commands_and_code_are_the_example_packages(tmp_path):
    """The plugin page: its commands run (the package installed as its first line says), its code is the package's.

    ``cell check`` and a two-trial run of the example cell file work; the ``model_xml`` line prints
    the block the page shows; the page's Python and TOML blocks are the package's own source
    (comments aside), so that the page cannot drift from the example it describes.
    """
    from importlib import metadata

    text = (REPO / "docs" / "plugins.md").read_text()
    found = blocks(text)
    commands, model = found[0][1], found[-1][1]
    assert commands[0] == "pip install -e cell/examples/paperbot-dryrun", commands
    try:
        metadata.distribution("paperbot-dryrun")
    except metadata.PackageNotFoundError:
        unavailable("the example plugin is not installed: pip install -e cell/examples/paperbot-dryrun")
    (tmp_path / "cell").symlink_to(REPO / "cell")
    env = page_shell(tmp_path)
    for line in commands[1:]:
        done = subprocess.run(
            ["bash", "-c", line], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=WAIT_S
        )
        assert done.returncode == 0, (line, done.stdout, done.stderr)
    assert "trials     2/2 completed" in done.stdout, done.stdout
    shown = subprocess.run(
        ["bash", "-c", model[0]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=WAIT_S
    )
    assert shown.returncode == 0 and shown.stdout.rstrip().splitlines() == model[1:], (
        shown.stdout,
        model[1:],
    )
    package = REPO / "cell" / "examples" / "paperbot-dryrun"
    source = "\n".join(
        without_comments((package / "pyproject.toml").read_text().splitlines())
        + without_comments((package / "paperbot_dryrun" / "__init__.py").read_text().splitlines())
    )
    for lang, lines in found[1:-1]:
        assert lang in ("python", "toml"), lang
        assert "\n".join(line.strip() for line in without_comments(lines)) in "\n".join(
            line.strip() for line in source.splitlines()
        ), lines


#: the study page's first block: two cells on one study, then a cell's status
STUDY_CELLS_HOST = "127.0.0.219"  # this test's own loopback address for the study's server
STUDY_CELLS_TRIALS = "--trials 4"


@pytest.mark.postgres
def test_the_study_pages_two_cells_share_the_studys_trials_as_written(tmp_path):
    """The page's first block: cell A and cell B at once on one study, then ``status`` of cell A.

    ``db.lab:5432`` is a server of the test's own (role ``lab`` trusted, as a lab's server with
    ``~/.pgpass`` behaves), the study's database ``wing`` made by the first cell, and the page's
    ``--trials 100`` is 4: together the two cells complete exactly 4, and cell A's status shows
    the study's counts and both cells' shares.
    """
    from tests.postgres_server import running_server

    ((_, lines), *_) = blocks((REPO / STUDY_PAGE).read_text())
    cells = [line for line in lines if line.startswith("paperbot run airplane --study ")]
    (status_line,) = [line.split("#")[0].strip() for line in lines if line.startswith("paperbot status ")]
    assert len(cells) == 2 and all("postgresql://lab@db.lab:5432/wing" in line for line in cells), lines
    servers = running_server(STUDY_CELLS_HOST, superuser="lab")
    server = next(servers)
    try:

        def as_typed(line: str) -> list[str]:
            typed = line.replace("db.lab:5432", f"{server.host}:{server.port}")
            return paperbot_command(typed.replace("--trials 100", STUDY_CELLS_TRIALS))

        env = without_libpq_settings(page_shell(tmp_path))
        logs = [tmp_path / f"cell-{n}.out" for n in range(len(cells))]
        with contextlib.ExitStack() as left:
            running = [
                left.enter_context(
                    killed_if_left(
                        subprocess.Popen(
                            as_typed(line),
                            cwd=tmp_path,
                            env=env,
                            stdout=left.enter_context(log.open("w")),
                            stderr=subprocess.STDOUT,
                        )
                    )
                )
                for line, log in zip(cells, logs, strict=True)
            ]
            codes = [cell.wait(timeout=WAIT_S * 3) for cell in running]
        assert codes == [0, 0], [log.read_text()[-2000:] for log in logs]
        status = subprocess.run(
            paperbot_command(status_line),
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert status.returncode == 0, status
        assert "trials     4/4 completed, 0 failed" in status.stdout, status.stdout
        study = f"study      postgresql://lab@{server.host}:{server.port}/wing, as cell cell-a"
        assert study in status.stdout, status.stdout
        shares = dict(re.findall(r"^  cell     (cell-[ab]): (\d+) completed, 0 failed", status.stdout, re.M))
        assert set(shares) == {"cell-a", "cell-b"} and sum(map(int, shares.values())) == 4, status.stdout
    finally:
        servers.close()
