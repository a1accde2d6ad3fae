"""A worker thread that runs jobs one at a time, in the order they were submitted.

The tick thread never waits on a disk, a network or a long computation (DESIGN.md, "Rules that
keep it sound"): it submits such work here and polls the :class:`~concurrent.futures.Future` it
gets back, as it polls a device's command handle. One thread per kind of work (the trial store,
the trial's files, the motion checks) keeps each kind in order: a trial's measurement is
committed after its proposal, and a file is written before the next one of the same trial.

The thread is a daemon: a job that hangs (a store whose server stopped answering) never keeps
the process from exiting, and nothing on the halt path waits for it.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

T = TypeVar("T")

_STOP = object()


class WorkerThread:
    """One daemon thread running submitted jobs in order; each job's outcome is a Future."""

    def __init__(self, name: str) -> None:
        """Start the thread, named ``name`` (it shows in a stack dump of a stalled run)."""
        self.name = name
        self._jobs: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._in_flight: list[Future[Any]] = []
        self._lock = threading.Lock()
        self._busy_since: float | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, job: Callable[..., T], *args: Any, **kwargs: Any) -> Future[T]:
        """Queue ``job(*args, **kwargs)``; returns at once with the Future of its result."""
        future: Future[T] = Future()
        with self._lock:
            if self._closed:
                raise RuntimeError(f"worker {self.name} is closed")
            self._in_flight.append(future)
        self._jobs.put((future, job, args, kwargs))
        return future

    def in_flight(self) -> list[Future[Any]]:
        """The jobs submitted and not finished yet, oldest first."""
        with self._lock:
            self._in_flight = [f for f in self._in_flight if not f.done()]
            return list(self._in_flight)

    def idle(self) -> bool:
        """True when every submitted job has finished."""
        return not self.in_flight()

    def busy_for(self, now: float | None = None) -> float:
        """Seconds the job now running has been running (0 when idle): how long a stall has lasted."""
        started = self._busy_since
        return 0.0 if started is None else (time.monotonic() if now is None else now) - started

    def close(self, timeout: float | None = None) -> bool:
        """Run what is queued, then end the thread; True if it ended within ``timeout`` seconds.

        A job that hangs past ``timeout`` is left to its daemon thread: the caller goes on.
        """
        with self._lock:
            if not self._closed:
                self._closed = True
                self._jobs.put(_STOP)
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            if item is _STOP:
                return
            future, job, args, kwargs = item
            if not future.set_running_or_notify_cancel():
                continue
            self._busy_since = time.monotonic()
            try:
                result = job(*args, **kwargs)
            except BaseException as exc:  # noqa: BLE001 - handed to whoever polls the future
                future.set_exception(exc)
            else:
                future.set_result(result)
            finally:
                self._busy_since = None


def run_now(job: Callable[..., T], *args: Any) -> Future[T]:
    """Run ``job(*args)`` on this thread and return its outcome as a finished Future.

    For a caller that has no worker (a benchmark's baseline that does the I/O on the tick, as the
    runner once did): the same Future to poll, without the thread.
    """
    future: Future[T] = Future()
    try:
        future.set_result(job(*args))
    except BaseException as exc:  # noqa: BLE001 - handed to whoever polls the future
        future.set_exception(exc)
    return future
