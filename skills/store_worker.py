"""The trial store, off the tick thread: every change and read of a ticking run goes through here.

A store call can wait on a disk (SQLite's ``synchronous=FULL`` commit) or on a network (a study
in PostgreSQL, up to the connection's timeouts). While a run ticks, the store is used only by
one :class:`~cell.devices.worker_thread.WorkerThread`, in submission order:

- :meth:`StoreWorker.submit` runs a job that the tree waits for (a proposal, an attempt, a
  measurement, a completion): the node polls the Future and returns RUNNING meanwhile, so the
  rule "the proposal is committed before anything is built" holds without the tick waiting.
- :meth:`StoreWorker.post` runs a job nobody waits for (a fault event, a retry count); the first
  one that fails is raised on the tick thread by :meth:`StoreWorker.raise_if_failed`, so a full
  disk or a lost study ends or parks the run as a failed call on the tick did.
- :attr:`StoreWorker.view` is what the store said after the last job: the counts, this cell's
  trial in progress, what other cells are building, the last finished trial. Conditions
  (``TrialsRemaining``) and progress displays read it without waiting. Each job refreshes it
  before its Future resolves, so a node that waited for its own change sees it in the view.

``inline=True`` runs every job on the caller's thread, as the runner did before this module:
the baseline of ``tests/benchmarks/tick_duration.py``, never a run's setting.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import TypeVar

from cell.devices.worker_thread import WorkerThread, run_now
from optimizer.stores.rules import StoreError, TrialRecord, TrialStoreBase

T = TypeVar("T")


@dataclass(frozen=True)
class StoreView:
    """What the store held after the last job: the reads the tick needs without waiting."""

    counts: dict[str, int]
    in_progress: TrialRecord | None  # this cell's trial in progress
    others_in_progress: tuple[TrialRecord, ...]  # other cells' (a study); () with one cell
    last_finished: TrialRecord | None  # this cell's latest completed or failed trial

    @classmethod
    def read(cls, store: TrialStoreBase) -> StoreView:
        """Read the view from ``store`` now (on the store's thread)."""
        return cls(
            counts=store.counts(),
            in_progress=store.in_progress(),
            others_in_progress=tuple(store.others_in_progress()),
            last_finished=store.last_finished(),
        )


class StoreWorker:
    """The one user of a run's trial store while it ticks (see the module docstring)."""

    def __init__(self, store: TrialStoreBase, inline: bool = False) -> None:
        """Take over ``store``; its view is read once now, before the first tick."""
        self.store = store
        self.inline = inline
        self._thread = None if inline else WorkerThread("trial-store")
        self._posted_failure: BaseException | None = None
        self.view = StoreView.read(store)

    def submit(self, job: Callable[[TrialStoreBase], T]) -> Future[T]:
        """Run ``job(store)`` on the store's thread, then refresh the view; its Future at once."""
        if self._thread is None:
            return run_now(self._run, job)
        return self._thread.submit(self._run, job)

    def post(self, job: Callable[[TrialStoreBase], object]) -> None:
        """Run ``job(store)`` in order with the rest, nobody waiting; a failure is kept for the tick."""
        self.submit(job).add_done_callback(self._keep_failure)

    def refresh(self) -> StoreView:
        """Read the view again and wait for it: after the store was changed from outside (before ticking)."""
        self.submit(lambda _store: None).result()
        return self.view

    def raise_if_failed(self) -> None:
        """Raise, once, the first failure of a posted job (the runner calls this every tick)."""
        failure, self._posted_failure = self._posted_failure, None
        if failure is not None:
            raise failure

    def forget_failures(self) -> None:
        """Drop a posted job's failure (the study was lost and is back: those events are gone with it)."""
        self._posted_failure = None

    def in_flight(self) -> list[Future[object]]:
        """The store's jobs not finished yet (a simulated clock waits for them in wall time)."""
        return [] if self._thread is None else self._thread.in_flight()

    def idle(self) -> bool:
        """True when no job is queued or running: the view holds every change submitted."""
        return self._thread is None or self._thread.idle()

    def busy_for(self) -> float:
        """How long the job now running has been running, in seconds (0 when idle)."""
        return 0.0 if self._thread is None else self._thread.busy_for()

    def close(self, timeout: float | None = None) -> bool:
        """Finish the queued jobs and end the thread; False if a job still hangs after ``timeout``."""
        return True if self._thread is None else self._thread.close(timeout)

    def _run(self, job: Callable[[TrialStoreBase], T]) -> T:
        try:
            result = job(self.store)
        except StoreError:  # a refused change changed nothing, but others' trials may have moved
            self.view = StoreView.read(self.store)
            raise
        self.view = StoreView.read(self.store)
        return result

    def _keep_failure(self, future: Future[object]) -> None:
        failure = future.exception()
        if failure is not None and self._posted_failure is None:
            self._posted_failure = failure
