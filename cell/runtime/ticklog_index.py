"""The tick log's index: where each trial's lines and every few hundred ticks start in ticks.jsonl.

A night's log grows to hundreds of megabytes (about 70 KB a trial); ``paperbot log RUN --trial
1500`` must not read all of it. The session that writes the log (it holds the run's lock) also
writes ``ticks.index.jsonl``, one small JSON line per *segment*: a run of log lines stamped with
one trial, begun when the trial stamp changes, when a session starts, and every
:data:`TICKS_PER_ENTRY` ticks::

    {"offset": 1048576, "tick": 52000, "trial": 731, "session": 2, "n": 1604}

``offset`` is the byte position in ticks.jsonl of the segment's first line; the segment ends
where the next entry starts; ``n`` counts the session's entries from 0. Readers seek to the
segments they need and never load the log.

The index is a hint that is checked, never trusted blindly. An entry is used only if the log
line at its offset is whole and carries the entry's session, tick and trial (a kill between the
index line and the log line leaves one that does not match). A segment's trial label is trusted
only when the next entry follows it without a gap (the same session's next ``n``, or the next
session's first entry): where entries were lost, where the log was written by a version
without an index, and in the last segment, the reader scans instead. The index line is flushed
before the log line it points at, so the index is never behind the log.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

INDEX_SUFFIX = ".index.jsonl"
"""The index of ``ticks.jsonl`` is ``ticks.index.jsonl`` beside it."""

TICKS_PER_ENTRY = 500
"""A new entry at least every this many ticks, so ``--tick N`` seeks close to N within a long trial."""


def index_path(log_path: str | Path) -> Path:
    """The index file of the tick log at ``log_path``."""
    log_path = Path(log_path)
    return log_path.with_name(log_path.stem + INDEX_SUFFIX)


@dataclass(frozen=True)
class IndexEntry:
    """The start of a segment: log lines of one session, stamped with one trial."""

    offset: int
    tick: int | None
    trial: int | None
    session: int
    number: int  # the session's entries count from 0: a gap means entries were lost

    def followed_by(self, other: IndexEntry) -> bool:
        """Whether ``other`` is the entry right after this one (no entry lost between them)."""
        if other.session == self.session:
            return other.number == self.number + 1
        return other.session == self.session + 1 and other.number == 0


class IndexWriter:
    """Appends entries to the index as the tick log writes lines (used by :class:`~cell.runtime.ticklog.TickLog`)."""

    def __init__(self, path: str | Path, session: int) -> None:
        """Append to ``path`` (created if needed); entries of session ``session``."""
        self.path = Path(path)
        self._file: IO[str] = self.path.open("a", encoding="utf-8")
        if ends_torn(self.path):
            self._file.write("\n")  # a kill mid-entry: start on a fresh line
        self._session = session
        self._trial: int | None = None
        self._tick: int | None = None
        self._entries = 0

    def before_line(self, offset: int, tick: int | None, trial: int | None) -> None:
        """Called with the byte offset of the log line about to be written, and its tick and trial."""
        new_segment = (
            self._entries == 0
            or trial != self._trial
            or (tick is not None and (self._tick is None or tick >= self._tick + TICKS_PER_ENTRY))
        )
        if not new_segment:
            return
        self._trial, self._tick = trial, tick if tick is not None else self._tick
        entry = {"offset": offset, "tick": tick, "trial": trial, "session": self._session, "n": self._entries}
        self._entries += 1
        self._file.write(json.dumps(entry) + "\n")
        self._file.flush()  # before the log line it points at: the index is never behind the log

    def flush(self) -> None:
        """Flush what is written (each entry already is, as it is written)."""
        self._file.flush()

    def close(self) -> None:
        """Flush and close."""
        self._file.close()


def ends_torn(path: Path) -> bool:
    """Whether the file's last line lacks its newline (a process killed while writing it)."""
    with path.open("rb") as f:
        f.seek(0, 2)
        if f.tell() == 0:
            return False
        f.seek(-1, 2)
        return f.read(1) != b"\n"


def read_index(log_path: str | Path) -> list[IndexEntry]:
    """The entries of the tick log's index that match the log, in offset order (none: scan the log).

    Each entry is checked against the log line at its offset (whole, same session and tick);
    where two entries share an offset (a session killed before its first line), the later wins.
    """
    log_path = Path(log_path)
    path = index_path(log_path)
    if not path.exists() or not log_path.exists():
        return []
    by_offset: dict[int, IndexEntry] = {}
    with path.open(encoding="utf-8", errors="replace") as f:
        for raw in f:
            try:
                data = json.loads(raw)
                entry = IndexEntry(
                    int(data["offset"]), data["tick"], data["trial"], int(data["session"]), int(data["n"])
                )
            except (ValueError, KeyError, TypeError):
                continue  # a torn entry
            by_offset[entry.offset] = entry
    entries = sorted(by_offset.values(), key=lambda e: e.offset)
    size = log_path.stat().st_size
    with log_path.open("rb") as log:
        return [e for e in entries if e.offset < size and _matches(log, e)]


def _matches(log: IO[bytes], entry: IndexEntry) -> bool:
    """Whether the log line at ``entry.offset`` starts there, is whole, and has the entry's session, tick and trial."""
    if entry.offset > 0:
        log.seek(entry.offset - 1)
        if log.read(1) != b"\n":
            return False
    else:
        log.seek(0)
    raw = log.readline()
    if not raw.endswith(b"\n"):
        return False
    try:
        line = json.loads(raw)
    except ValueError:
        return False
    return isinstance(line, dict) and (line.get("session"), line.get("tick"), line.get("trial")) == (
        entry.session,
        entry.tick,
        entry.trial,
    )


@dataclass(frozen=True)
class Span:
    """A byte range of the log; ``known``: all its lines carry ``trial`` (else the reader scans it)."""

    start: int
    end: int | None  # None: to the end of the file
    trial: int | None
    known: bool


def spans(entries: list[IndexEntry]) -> Iterator[Span]:
    """Cut the log into spans at its checked entries; a span is known only where no entry is missing after it."""
    if not entries:
        yield Span(0, None, None, known=False)
        return
    if entries[0].offset > 0:
        yield Span(0, entries[0].offset, None, known=False)
    for here, after in zip(entries, entries[1:], strict=False):
        yield Span(here.offset, after.offset, here.trial, known=here.followed_by(after))
    yield Span(entries[-1].offset, None, entries[-1].trial, known=False)  # later entries may be lost
