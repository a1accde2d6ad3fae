"""What every skill can reach: the cell, its clock, the optimizer, the trial store, the run's plan.

The runner builds one :class:`SkillContext` per run and the tree registry binds it into every
node (``functools.partial(cls, context=ctx)``), so nodes can be constructed without a context
(``paperbot tree check`` / ``show``) and only touch devices once ticked.

Nothing a node does on the tick may wait on a disk or a network: the context's workers do that
work and the node polls. :attr:`SkillContext.store_worker` is the trial store's one user while
the run ticks (:mod:`skills.store_worker`); :meth:`SkillContext.file_job` writes a trial's files
(images, cut patterns, force traces); :meth:`SkillContext.check_job` runs a motion script's
safety check. A simulated clock holds each job (:meth:`cell.devices.clock.SimClock.hold`), so
simulated time passes at wall speed while the cell waits on one.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from cell.devices.cells import Cell
from cell.devices.clock import Clock
from cell.devices.handles import DeviceFault
from cell.devices.worker_thread import WorkerThread, run_now
from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace
from optimizer.stores.rules import TrialStoreBase
from skills.store_worker import StoreWorker

T = TypeVar("T")

IMAGE_MODES = ("all", "masks", "failed")
"""What camera images a trial keeps in ``RUN_DIR/trials/NNNN/`` (``paperbot run --images``): every
landing frame and change mask (about 150 kB a trial), the masks only (a few kB), or the frames of
the trials that did not complete only (a completed trial's frames are dropped as it completes)."""

STOP_THE_RUN = {
    "emergency_stop": "release it",
    "paper_out": "refill the paper tray",
    "cutter_disconnected": "reconnect the cutter's serial cable",
    "loadcell_disconnected": "reconnect the load cells' serial cable",
    "holders_out": "refill the holder rack (set its count in the cell file)",
}
"""Fault kinds after which nothing may move until a person acts (and what they must do): the run
pauses at once, arms untouched, and ``paperbot resume`` goes on once it is done."""


class _Renamed:
    """A context attribute's old name: reads and writes the new one, with a DeprecationWarning (until release 0.2)."""

    def __init__(self, new: str) -> None:
        self.new = new

    def __set_name__(self, owner: type, name: str) -> None:
        self.old = name

    def _warn(self) -> None:
        warnings.warn(
            f"SkillContext.{self.old} is now SkillContext.{self.new}; the old name goes in release 0.2",
            DeprecationWarning,
            stacklevel=3,
        )

    def __get__(self, context: Any, owner: type | None = None) -> Any:
        if context is None:
            return self
        self._warn()
        return getattr(context, self.new)

    def __set__(self, context: Any, value: Any) -> None:
        self._warn()
        setattr(context, self.new, value)


@dataclass
class SkillContext:
    """Shared state of one run, reachable from every node."""

    cell: Cell  # the task's cell: skills.base.Skill.airplane_cell() / gripper_cell() give it typed
    optimizer: Optimizer
    space: DesignSpace
    space_name: str
    store: TrialStoreBase
    trials_planned: int
    max_consecutive_failures: int = 5
    thinker: ThreadPoolExecutor = field(
        default_factory=lambda: ThreadPoolExecutor(1, thread_name_prefix="optimizer")
    )
    current_trial: int | None = None
    design_future: Future[np.ndarray] | None = None  # the optimizer's ask on the thinker: the next design
    ask_started_at: float = 0.0
    ask_done_at: float = 0.0
    other_cells_in_progress: list[int] = field(
        default_factory=list
    )  # trials other cells built as the ask began
    ask_observations: int = 0  # the trials the optimizer had been told when the ask began
    artifacts_dir: Path | None = None  # where skills save what a trial made (RUN_DIR/trials)
    images: str = "all"  # the camera images a trial keeps: all, masks (no frames), failed (IMAGE_MODES)
    last_fault: DeviceFault | None = None
    abort_reason: str | None = None
    stop_request: str | None = None  # a fault that stops the run now (see record_fault)
    redo_attempt: bool = False  # a trial resumed after a stop: its next attempt redoes the interrupted one
    trials_recorded: int = 0  # trials completed or failed in this session (progress displays poll this)
    session_ending: bool = False  # the runner is halting the tree to end the session (retry counts are kept)
    carried_failures: dict[str, int] = field(default_factory=dict)  # retry counts of the resumed trial
    stats: dict[str, Any] = field(default_factory=lambda: {"optimizer_wait_s": 0.0, "faults": {}})
    told: set[int] = field(default_factory=set)  # the completed trials the optimizer has been told
    proposal_refused: str | None = None  # why the store refused the last proposal (a full study), else None
    inline_io: bool = False  # store and file work on the tick thread, as before workers (benchmark baseline)
    store_worker: StoreWorker = field(init=False)
    files: WorkerThread | None = field(init=False, default=None)
    motion_checks: WorkerThread | None = field(init=False, default=None)

    pending_ask = _Renamed("design_future")  #: the old name of :attr:`design_future`, until release 0.2
    ask_pending = _Renamed("other_cells_in_progress")  #: the old name of :attr:`other_cells_in_progress`

    def __post_init__(self) -> None:
        """Start the workers the tick hands its waits to (none with ``inline_io``)."""
        self.store_worker = StoreWorker(self.store, inline=self.inline_io)
        if not self.inline_io:
            self.files = WorkerThread("trial-files")
            self.motion_checks = WorkerThread("motion-checks")

    # -- work off the tick thread ----------------------------------------------------------------

    def store_job(self, job: Callable[[TrialStoreBase], T]) -> Future[T]:
        """Run ``job(store)`` on the store's thread; the node polls the Future (held by a simulated clock)."""
        return self._held(self.store_worker.submit(job))

    def file_job(self, job: Callable[..., T], *args: Any) -> Future[T]:
        """Write a trial's file(s) with ``job(*args)`` on the files' thread."""
        return self._held(_run_on(self.files, job, *args))

    def trial_completed_files(self, trial: int) -> Future[list[Path]] | None:
        """With ``images`` ``failed``, drop a completed trial's landing frames on the files' thread (after its saves)."""
        if self.images != "failed" or self.artifacts_dir is None:
            return None
        from cell.vision.landing import drop_frames

        return self.file_job(drop_frames, self.artifacts_dir / f"{trial:04d}")

    def check_job(self, job: Callable[..., T], *args: Any) -> Future[T]:
        """Run a motion script's safety check ``job(*args)`` on the checks' thread."""
        return self._held(_run_on(self.motion_checks, job, *args))

    def work_in_flight(self) -> list[Future[Any]]:
        """Every store, file and check job not finished yet."""
        workers = [w for w in (self.files, self.motion_checks) if w is not None]
        return self.store_worker.in_flight() + [f for w in workers for f in w.in_flight()]

    def close_workers(self, timeout: float | None = None) -> list[str]:
        """Finish the queued work and end the workers; names those still hung after ``timeout`` s each."""
        hung = [] if self.store_worker.close(timeout) else ["trial-store"]
        for worker in (self.files, self.motion_checks):
            if worker is not None and not worker.close(timeout):
                hung.append(worker.name)
        return hung

    def close(self, timeout: float | None = None) -> list[str]:
        """End the thinker and the workers (queued store changes are made first), then close the store.

        The store is closed only once its worker has ended: closing a connection another thread is
        using can crash the interpreter. Returns the names of the workers still hung after
        ``timeout`` s each (the store is left open if its own worker is one of them).
        """
        self.thinker.shutdown(wait=True)
        hung = self.close_workers(timeout)
        if "trial-store" not in hung:
            self.store.close()
        return hung

    def _held(self, future: Future[T]) -> Future[T]:
        hold = getattr(self.cell.clock, "hold", None)
        if hold is not None and not future.done():
            hold(future)
        return future

    # -- the optimizer and the store agree (several cells may write one study) ------------------

    def tell(self, trial: int, design: dict[str, float], reward: float) -> None:
        """Tell the optimizer a completed trial's reward, once (the trial's number is remembered)."""
        if trial in self.told:
            return
        self.optimizer.tell(np.asarray(self.space.from_mapping(design)), float(reward))
        self.told.add(trial)

    def catch_up(self) -> int:
        """Tell the optimizer the completed trials it has not been told, in trial order; returns how many.

        With one cell the tree has told every completed trial itself and this finds none. In a
        study several cells share, it tells this cell's optimizer what the other cells measured
        since its last ask (and a trial whose tell a lost connection interrupted). It reads the
        store: call it on the store's thread (:meth:`store_job`) or outside the ticking.
        """
        fresh = self.store.completed_not_in(self.told)
        for record in fresh:
            self.tell(record.trial, record.design, float(record.reward))  # type: ignore[arg-type]
        return len(fresh)

    def all_trials_started(self) -> tuple[bool, str]:
        """(no more trials to start, what the count is): the trial loop's test.

        Done when the completed trials reach the plan, or, in a study, when the completed ones and
        those other cells are building reach it and this cell has none of its own in progress (a
        trial it must finish after a stop). One cell: completed against planned, as always.
        """
        view = self.store_worker.view  # what the store said after its last job: the tick never waits
        done = view.counts["completed"]
        others = len(view.others_in_progress)
        said = f"{done}/{self.trials_planned} trials completed" + (
            f", {others} in progress on other cells" if others else ""
        )
        if done >= self.trials_planned:
            return True, said
        return done + others >= self.trials_planned and view.in_progress is None, said

    def keep_measured_trial(self) -> int | None:
        """A trial a stop caught ``measured`` keeps its measurement: complete it and tell it (what RecordTrial does).

        Returns its number, or None when this cell's trial in progress (if any) is not measured.
        It changes the store: call it on the store's thread (:meth:`store_job`) or outside the ticking.
        """
        caught = self.store.in_progress()
        if caught is None or caught.state != "measured" or caught.reward is None:
            return None
        self.store.complete(caught.trial, sim_time=self.sim_time)
        self.tell(caught.trial, caught.design, float(caught.reward))
        self.trial_completed_files(caught.trial)
        return caught.trial

    @property
    def clock(self) -> Clock:
        """The cell's clock (simulated or wall)."""
        return self.cell.clock

    @property
    def sim_time(self) -> float | None:
        """Simulated seconds for the records of a simulated cell; None on the wall clock (records carry wall time)."""
        return self.cell.clock.now() if getattr(self.cell.clock, "simulated", False) else None

    # -- retry counts that outlive the process (trees.builtins.RetryMemory) ----------------------

    def resume_trial(self, events: list[dict[str, Any]]) -> None:
        """Pick up a trial a stop interrupted: load the retry counts its last session left in ``events``.

        Each retry node still counting when the session ended starts its first run in this session
        from that count, so a trial never gets more attempts than its tree allows however often
        the run was interrupted. ``events`` are the trial's, as the store lists them.
        """
        kept: dict[str, int] = {}
        for event in events:
            if event["state"] == "retry_count":
                kept[event["detail"]["node"]] = int(event["detail"]["failures"])
        self.carried_failures = {node: n for node, n in kept.items() if n > 0}

    def recall_failures(self, node: str) -> int:
        """The count ``node`` starts from: the one carried over from a stopped session, once; else 0."""
        return self.carried_failures.pop(node, 0)

    def remember_failures(self, node: str, failures: int) -> None:
        """Keep ``node``'s failure count with the current trial's events (outside a trial: nothing)."""
        if self.current_trial is None:
            return
        self.carried_failures.pop(node, None)
        trial, sim_time = self.current_trial, self.sim_time
        detail = {"node": node, "failures": failures}
        self.store_worker.post(lambda store: store.note(trial, "retry_count", detail, sim_time=sim_time))

    def record_fault(self, fault: DeviceFault, node: str) -> None:
        """Remember a fault for the trial's failure reason, count it, and append it to the store's events.

        A fault that no recovery may touch (:data:`STOP_THE_RUN`: an emergency stop, an empty paper tray) asks the
        runner to stop the run at once, the arms left where they are.
        """
        self.last_fault = fault
        if fault.kind in STOP_THE_RUN and self.stop_request is None:
            self.stop_request = (
                f"{fault.kind} on {fault.device} ({node}): {fault.message}; {STOP_THE_RUN[fault.kind]}"
            )
        faults = self.stats["faults"]
        faults[fault.kind] = faults.get(fault.kind, 0) + 1
        trial, sim_time = self.current_trial, self.sim_time
        detail = {"kind": fault.kind, "device": fault.device, "message": fault.message, "node": node}
        self.store_worker.post(lambda store: store.note(trial, "fault", detail, sim_time=sim_time))


def _run_on(worker: WorkerThread | None, job: Callable[..., T], *args: Any) -> Future[T]:
    """``job(*args)`` on ``worker``, or at once on this thread when there is none (``inline_io``)."""
    return worker.submit(job, *args) if worker is not None else run_now(job, *args)
