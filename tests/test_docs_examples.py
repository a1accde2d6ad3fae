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

The pages' other commands are run by ``tests/test_docs_dry_runs.py`` (the real-cell page's dry
runs on emulators, the dashboard page's serve and stop lines) and ``tests/test_docs_operations.py``
(the overnight page, the study server's set-up, the Python API and the plugin example); every
``paperbot`` command of every page is also parsed with the real argument parser by
``tests/test_docs_site.py``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.docs_pages import REPO, blocks, masked, section
from tests.helpers import unavailable

pytestmark = pytest.mark.slow(seconds=60)

#: (file, the section of it that is run or None for the whole page, the session it belongs to)
PAGES = (
    ("README.md", "## A minute's tour of a run", "tour"),
    ("docs/getting-started.md", None, "getting-started"),
    ("docs/debugging.md", None, "debugging"),
    ("docs/editing-a-tree.md", None, "debugging"),
)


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
