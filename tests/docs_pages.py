"""What the documentation tests share: a page's code blocks, its lines as a shell runs them, output compared masked.

A page's code blocks are read as written (:func:`blocks`, :func:`shell_lines`); a ``paperbot``
line is run as this interpreter's ``paperbot`` (:func:`paperbot_command`), any other line by a
shell whose PATH has this venv first (:func:`page_shell`); what may differ from machine to machine
(tick numbers, simulated times by a few ms) is masked before output is compared (:func:`masked`).
"""

from __future__ import annotations

import os
import re
import shlex
import sys
from pathlib import Path

from tests.helpers import CLI

REPO = Path(__file__).resolve().parents[1]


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


def page_shell(cwd: Path) -> dict[str, str]:
    """The environment of a user's shell in ``cwd``: this venv's ``paperbot`` first on PATH."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


def without_comments(lines: list[str]) -> list[str]:
    """Code lines less their ``#`` comments and trailing blanks, empty lines dropped."""
    return [code for code in (line.split("#")[0].rstrip() for line in lines) if code.strip()]
