"""A run's page, live: server-sent events that carry its fragments whenever its files change.

The stream looks at the run's files (run.json, the store and its journal, the tick log) every
:data:`POLL_S`; when one changed it reads the run again (on a worker thread: the reads never hold
up the server's loop) and sends one ``update`` event: ``{"status": {...}, "html": {id: fragment}}``.
The readings are shared (:class:`SharedViews`): however many pages follow a run, it is read once
per change of its files, and at most :data:`READ_SHARE` of the time. The runs list follows
every served run the same way (:func:`changes`).
A comment line every :data:`KEEPALIVE_S` keeps proxies from closing a quiet stream. The stream
ends when the client goes away.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anyio
import anyio.to_thread

from cell.runtime.web import render
from cell.runtime.web.runs import RunView, view

POLL_S = 0.5
KEEPALIVE_S = 15.0
WATCHED = ("run.json", "trials.sqlite", "trials.sqlite-wal", "ticks.jsonl", "starting")


def fingerprint(path: Path) -> tuple[Any, ...]:
    """What changes whenever the run records something: each watched file's size and modification time."""
    marks = []
    for name in WATCHED:
        try:
            st = (path / name).stat()
            marks.append((st.st_size, st.st_mtime_ns))
        except OSError:
            marks.append(None)
    return tuple(marks)


READ_SHARE = 0.1
"""At most this share of the time goes to reading a run: after a read that took S seconds, the
run is read again no sooner than S / READ_SHARE later (its pages show the previous reading until
then). A reading rebuilds the tree from the session's part of the tick log, so it grows with the
session; this keeps a long night's run from costing the machine more as it goes."""


@dataclass(frozen=True)
class Reading:
    """One reading of a run: the files' fingerprint it was made for, what it read, when it ended and what it cost."""

    mark: tuple[Any, ...]
    view: RunView
    ended: float
    cost_s: float


class SharedViews:
    """The latest reading of each run: every stream of a run shares it, one read per change, at most :data:`READ_SHARE` of the time."""

    def __init__(
        self, read: Callable[[Path], RunView] = view, clock: Callable[[], float] = time.monotonic
    ) -> None:
        """Read runs with ``read`` (:func:`cell.runtime.web.runs.view`), timed on ``clock``."""
        self._read, self._clock = read, clock
        self._lock = threading.Lock()
        self._latest: dict[Path, Reading] = {}
        self._reading: dict[Path, threading.Lock] = {}

    def get(self, path: Path, mark: tuple[Any, ...]) -> Reading:
        """The reading of ``path`` for files in state ``mark``: read now, or the latest one if it is that, or too recent."""
        with self._lock:
            reading = self._reading.setdefault(path, threading.Lock())
        with reading:  # a second stream of the run waits for the first one's read and takes it
            latest = self._latest.get(path)
            if latest is not None and (
                latest.mark == mark or self._clock() - latest.ended < latest.cost_s / READ_SHARE
            ):
                return latest
            started = self._clock()
            run_view = self._read(path)
            ended = self._clock()
            self._latest[path] = Reading(mark, run_view, ended, ended - started)
            return self._latest[path]


VIEWS = SharedViews()


def update(name: str, run_view: RunView, query: str = "") -> dict[str, Any]:
    """The event's data: the status in brief and every fragment."""
    status = run_view.status
    return {
        "status": {
            "state": status.get("state"),
            "trials_completed": status.get("trials_completed"),
            "trials_failed": status.get("trials_failed"),
            "tick": run_view.tree_tick,
            "running": run_view.running[-1] if run_view.running else None,
        },
        "html": render.fragments(name, run_view, query),
    }


def sse(event: str, data: dict[str, Any]) -> str:
    """One server-sent event."""
    return f"event: {event}\ndata: {json.dumps(data)}\n\n"


async def events(
    name: str, path: Path, query: str, disconnected: Callable[[], Any], poll_s: float = POLL_S
) -> AsyncIterator[str]:
    """A run's updates, one per change of its files, until ``await disconnected()`` says the client left."""

    def read(mark: tuple[Any, ...]) -> tuple[tuple[Any, ...], dict[str, Any]]:
        reading = VIEWS.get(path, mark)
        return reading.mark, update(name, reading.view, query)

    async for chunk in changes(lambda: fingerprint(path), read, disconnected, poll_s):
        yield chunk


def list_fingerprint(runs: Callable[[], dict[str, Path]]) -> tuple[Any, ...]:
    """The runs list's: the runs served and each one's files."""
    return tuple((name, fingerprint(path)) for name, path in sorted(runs().items()))


async def changes(
    mark: Callable[[], tuple[Any, ...]],
    read: Callable[[tuple[Any, ...]], tuple[tuple[Any, ...], dict[str, Any]]],
    disconnected: Callable[[], Any],
    poll_s: float = POLL_S,
) -> AsyncIterator[str]:
    """An ``update`` event each time ``mark()`` changes (a keep-alive comment meanwhile).

    ``read(mark)`` answers (the mark its data is for, the data): a reading made for an earlier
    mark (one too recent to be made again) is not sent twice; the mark is asked for again at the
    next poll. After a read that took S seconds the next poll waits S / :data:`READ_SHARE`.
    """
    sent: tuple[Any, ...] | None = None
    quiet_since = time.monotonic()
    yield "retry: 2000\n\n"
    while not await disconnected():
        now = await anyio.to_thread.run_sync(mark)
        pause = poll_s
        if now != sent:
            started = time.monotonic()
            made_for, data = await anyio.to_thread.run_sync(read, now)
            pause = max(poll_s, (time.monotonic() - started) / READ_SHARE)  # the runs list's bound too
            if made_for != sent:
                sent = made_for
                yield sse("update", data)
                quiet_since = time.monotonic()
        if time.monotonic() - quiet_since > KEEPALIVE_S:
            yield ": keep-alive\n\n"
            quiet_since = time.monotonic()
        await anyio.sleep(pause)
