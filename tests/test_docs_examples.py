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

The real-cell page's dry run (two xArm controller emulators in the background, ``cell check
--connect``, one trial) is run as written too, in a network namespace of the test's own
(:mod:`tests.network_namespace`), so that the page's addresses and port 502 are nobody else's.
The page's other blocks (the gripper's dry run, whose pseudo-terminal paths the emulators
choose) and the commands of the other pages (an overnight run, a study on a lab's server) are
parsed with the real argument parser by ``tests/test_docs_site.py``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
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


@pytest.mark.port502
@pytest.mark.netns
def test_the_real_cell_pages_dry_run_on_two_emulated_xarms_works_as_written(tmp_path):
    """The page's four lines, in order: two emulators in the background, ``cell check --connect``, one trial.

    Run inside a network namespace of the test's own, so the page's 127.0.0.21 and .22 (port 502)
    are nobody else's. A line ending in ``&`` is started in the background and, as at a terminal,
    the next line comes once it has printed its first line (the emulator listening).
    """
    text = (REPO / REAL_CELL_PAGE).read_text()
    lang, lines = blocks(text[text.index(REAL_CELL_BLOCK_AFTER) :])[0]
    shown = text[text.index(REAL_CELL_SHOWN_AFTER) :].split("`")[3]
    assert lang == "" and len(lines) == 4 and shown.startswith("folder "), (lines, shown)
    (tmp_path / "cell").symlink_to(REPO / "cell")  # the page's paths are relative to the repository
    background: list[subprocess.Popen] = []
    outputs: dict[str, str] = {}
    with private_network():
        try:
            for n, line in enumerate(lines):
                if line.endswith(" &"):
                    log = tmp_path / f"background{n}.log"
                    with log.open("w") as sink:
                        proc = subprocess.Popen(
                            paperbot_command(line[:-2]), cwd=tmp_path, stdout=sink, stderr=subprocess.STDOUT
                        )
                    background.append(proc)
                    wait_until(
                        lambda log=log, proc=proc: proc.poll() is None and log.read_text().strip(),
                        f"{line!r} to say it listens",
                    )
                    outputs[line] = log.read_text()
                    continue
                result = subprocess.run(
                    paperbot_command(line), cwd=tmp_path, capture_output=True, text=True, timeout=WAIT_S * 5
                )
                assert result.returncode == 0, f"{line}\n{result.stdout}\n{result.stderr}"
                outputs[line] = result.stdout + result.stderr
        finally:
            for proc in background:
                proc.terminate()
                proc.wait(timeout=WAIT_S)
    first, second, check, run = lines
    assert "on 127.0.0.21: commands :502" in outputs[first] and "on 127.0.0.22" in outputs[second]
    assert masked(shown) in [masked(line) for line in outputs[check].splitlines()], outputs[check]
    assert "state      completed (all planned trials completed)" in outputs[run], outputs[run]
    assert "trials     1/1 completed, 0 failed" in outputs[run], outputs[run]
