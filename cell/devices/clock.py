"""Clocks: the time base that skills, timeouts and the runner read.

The real cell runs on :class:`WallClock`. The simulated cell runs on :class:`SimClock`, which
the runner advances by one tick period per tick, so a trial takes about 100 s of simulated time
but a few seconds of wall time. Everything that measures durations (``Timeout`` decorators,
simulated devices, the tick log) reads the cell's clock, never ``time.time()`` directly.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from typing import Any, Protocol


class Clock(Protocol):
    """A monotonic source of seconds."""

    def now(self) -> float:
        """Seconds since an arbitrary origin; never decreases."""
        ...


class WallClock:
    """Real time (``time.monotonic``), for the real cell."""

    simulated = False

    def now(self) -> float:
        """Seconds of monotonic wall time."""
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of real time (the runner's pacing and its waits for a lost study)."""
        time.sleep(seconds)


class SimClock:
    """Simulated time that only moves when :meth:`advance` is called."""

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        """Start the clock at ``start`` seconds."""
        self._now = float(start)
        self._lock = threading.Lock()
        self._held: list[Future[Any]] = []

    def hold(self, work: Future[Any]) -> None:
        """Real work a simulated device waits on (image processing on a worker thread).

        While it runs, the runner lets simulated time pass only as fast as wall time, as it does
        while the optimizer thinks: a simulated cell never gets ahead of its own computation.
        """
        with self._lock:
            self._held = [f for f in self._held if not f.done()] + [work]

    def held_work(self) -> list[Future[Any]]:
        """The held work still running."""
        with self._lock:
            self._held = [f for f in self._held if not f.done()]
            return list(self._held)

    def now(self) -> float:
        """Current simulated seconds."""
        return self._now

    def advance(self, seconds: float) -> float:
        """Move simulated time forward by ``seconds`` (>= 0) and return the new time."""
        if seconds < 0:
            raise ValueError("a clock cannot go backwards")
        with self._lock:
            self._now += seconds
            return self._now
