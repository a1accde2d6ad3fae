"""Reading the tick log: a stream of its records, seeking through its index to the part asked for.

``paperbot log`` and the tools after it read a log that may hold millions of lines. Records
are yielded one at a time (memory stays constant however long the log), and a query for one
trial or one tick reads only the segments the index (:mod:`cell.runtime.ticklog_index`) points
at, so it costs the same on the first night's log and on the twentieth. Lines torn by a kill
are skipped.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from cell.runtime.ticklog_index import read_index, spans


def read_tick_log(
    path: str | Path, *, trial: int | None = None, tick: int | None = None
) -> Iterator[dict[str, Any]]:
    """Yield the log's records in file order: all of them, or those of ``trial`` and/or ``tick``.

    Run-level events (``run_started``, ``signal``...) carry no trial: a ``trial`` query leaves
    them out. A missing log yields nothing.
    """
    path = Path(path)
    if not path.exists():
        return
    with path.open("rb") as log:
        if trial is not None:
            wanted = [s for s in spans(read_index(path)) if not s.known or s.trial == trial]
            for span in wanted:
                for record in _records(log, span.start, span.end):
                    if record.get("trial") == trial and (tick is None or record.get("tick") == tick):
                        yield record
        elif tick is not None:
            yield from _records_of_tick(log, path, tick)
        else:
            yield from _records(log, 0, None)


def _records_of_tick(log: IO[bytes], path: Path, tick: int) -> Iterator[dict[str, Any]]:
    """The records of one tick: from the last index entry before it, until a later tick shows up.

    Ticks go on across sessions, so the log's tick numbers only grow.
    """
    start = 0
    for entry in read_index(path):  # each one checked: its line has that tick, at that offset
        if entry.tick is not None and entry.tick < tick:
            start = entry.offset
    for record in _records(log, start, None):
        at = record.get("tick")
        if at == tick:
            yield record
        elif isinstance(at, int) and at > tick:
            return


def _records(log: IO[bytes], start: int, end: int | None) -> Iterator[dict[str, Any]]:
    """Parse the whole lines from byte ``start`` up to ``end`` (None: the end of the file)."""
    log.seek(start)
    position = start
    for raw in log:
        if end is not None and position >= end:
            return
        position += len(raw)
        try:
            record = json.loads(raw)
        except ValueError:
            continue  # a line torn by a kill (or cut by a full disk)
        if isinstance(record, dict):
            yield record


def follow_tick_log(
    path: str | Path, *, live: Callable[[], bool], poll_s: float = 0.5
) -> Iterator[dict[str, Any]]:
    """Yield the log's records as they are written, like ``tail -f``: all of them, then each new one.

    At the end of the log it waits ``poll_s`` and looks again while ``live()`` says the run is
    still being written (a session holds it); once it is not, the rest is read and the iteration
    ends. A line still being written is held back until it is whole.
    """
    path = Path(path)
    while not path.exists():
        if not live():
            return
        time.sleep(poll_s)
    with path.open("rb") as log:
        pending = b""
        while True:
            chunk = log.readline()
            if not chunk:
                if not live():
                    chunk = log.readline()  # what was written before the session let go
                    if not chunk:
                        return
                else:
                    time.sleep(poll_s)
                    continue
            pending += chunk
            if not pending.endswith(b"\n"):
                continue  # the writer is mid-line: wait for the rest
            raw, pending = pending, b""
            try:
                record = json.loads(raw)
            except ValueError:
                continue  # a line torn by a kill
            if isinstance(record, dict):
                yield record


def read_session_of_tick(path: str | Path, tick: int) -> Iterator[dict[str, Any]]:
    """The log's records from the start of the session that ``tick`` belongs to, to the end of the log.

    A session builds its tree afresh, so what the tree looked like at a tick depends only on that
    session's lines: the index's first entry of the session (checked, as every entry) says where
    they start. Where the index cannot tell (entries lost, a log without one), from the start.
    """
    path = Path(path)
    if not path.exists():
        return
    entries = read_index(path)
    session = None
    for entry in entries:
        if entry.tick is not None and entry.tick <= tick:
            session = entry.session
    start = next((e.offset for e in entries if e.session == session and e.number == 0), 0)
    with path.open("rb") as log:
        yield from _records(log, start, None)
