"""What every trial store agrees on: the states, the transition rules, the record, the JSON columns.

The SQLite store of a run directory (:mod:`optimizer.stores.sqlite`) and the PostgreSQL store of a study
(:mod:`optimizer.stores.postgres`) keep the same tables and refuse the same changes; this module is
the one definition of those rules, so the two stores cannot drift apart. It is pure: no database,
no clock, no I/O.
"""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

TRIAL_STATES = ("proposed", "building", "measured", "completed", "failed")
IN_PROGRESS = ("proposed", "building", "measured")
FINISHED = ("completed", "failed")
RUN_STATES = ("running", "paused", "completed", "aborted", "failed")

#: The states a trial may be in for it to become each state (``proposed`` is only ever a new trial).
ALLOWED_FROM: dict[str, tuple[str, ...]] = {
    "building": IN_PROGRESS,  # a first attempt, a retry, or a redo after a stop
    "measured": ("building", "measured"),  # measured again: the later measurement wins
    "completed": ("measured",),
    "failed": IN_PROGRESS,
}

#: The trials table's columns in the order :func:`record_from_row` reads them.
COLUMNS = "trial, state, design, proposal, reward, measurement, reason, attempts, created_wall, updated_wall, sim_time"


class StoreError(RuntimeError):
    """A state change that the store refuses (unknown trial, illegal transition)."""


class AllTrialsStartedError(StoreError):
    """A proposal refused because the planned trials are all completed or in progress (a full study)."""


class DesignTakenError(StoreError):
    """A proposal refused because its design repeats one another cell of the study is building.

    Raised from a ``refuse_near`` check inside the proposal's own transaction (no trial number is
    used); :attr:`others` are every design the other cells are building at that moment, so the
    proposing cell can ask again knowing all of them, :attr:`near` the one it repeats and
    :attr:`distance` how near (unit cube).
    """

    def __init__(self, near: TrialRecord, distance: float, others: list[TrialRecord]) -> None:
        super().__init__(
            f"the design is {distance:.4f} from trial {near.trial}'s (cell {near.cell}'s), which is being built"
        )
        self.near, self.distance, self.others = near, distance, others


NearCheck = Callable[[list["TrialRecord"]], "tuple[TrialRecord, float] | None"]
"""A proposal's check of the designs the study's other cells are building: the one its design
repeats and how near (unit cube), or None when it repeats none (:meth:`TrialStoreBase.propose`)."""


def all_started(trial_limit: int, completed: int, in_progress: int) -> AllTrialsStartedError:
    """The refusal of a proposal past ``trial_limit``."""
    return AllTrialsStartedError(
        f"all {trial_limit} planned trials are completed ({completed}) or in progress ({in_progress}): "
        "no trial to propose"
    )


@dataclass(frozen=True)
class TrialRecord:
    """One row of the trials table.

    ``cell`` is the cell that proposed the trial in a study shared by several cells; a run
    directory's SQLite store has one cell and records none (None).
    """

    trial: int
    state: str
    design: dict[str, float]
    proposal: dict[str, Any]
    reward: float | None
    measurement: dict[str, Any] | None
    reason: str | None
    attempts: int
    created_wall: float
    updated_wall: float
    sim_time: float | None
    cell: str | None = None


def encode(value: Any) -> str:
    """A JSON column's text: ``json.dumps``, so NaN and infinities are kept as Python writes them."""
    return json.dumps(value)


def encode_detail(detail: Any) -> str | None:
    """An event's detail column: its JSON text, or NULL for no detail."""
    return json.dumps(detail) if detail is not None else None


def decode(text: str | None) -> Any:
    """A JSON column's value, or None for NULL (and for an empty text, which no store writes)."""
    return json.loads(text) if text else None


def record_from_row(row: Sequence[Any], cell: str | None = None) -> TrialRecord:
    """The record of a trials row read as :data:`COLUMNS`."""
    return TrialRecord(
        trial=row[0],
        state=row[1],
        design=json.loads(row[2]),
        proposal=json.loads(row[3]),
        reward=row[4],
        measurement=decode(row[5]),
        reason=row[6],
        attempts=row[7],
        created_wall=row[8],
        updated_wall=row[9],
        sim_time=row[10],
        cell=cell,
    )


def event_from_row(row: Sequence[Any]) -> dict[str, Any]:
    """An events row ``(id, trial, state, wall, sim_time, detail)`` as the dict that ``events()`` returns."""
    return {
        "id": row[0],
        "trial": row[1],
        "state": row[2],
        "wall": row[3],
        "sim_time": row[4],
        "detail": decode(row[5]),
    }


def proposed_detail(design: dict[str, float], proposal: dict[str, Any] | None) -> dict[str, Any]:
    """The ``proposed`` event's detail: the design and what the optimizer said about it."""
    return {"design": design, **(proposal or {})}


def missing_trial(trial: int) -> StoreError:
    """The error for a trial number that is not in the store."""
    return StoreError(f"trial {trial} does not exist")


def busy(trial: int) -> StoreError:
    """The error for a proposal while ``trial`` is still in progress."""
    return StoreError(f"trial {trial} is still in progress: finish or fail it before proposing another")


def check_transition(trial: int, state: str | None, new_state: str) -> None:
    """Refuse (StoreError) a change of ``trial``, now in ``state`` (None: no such trial), to ``new_state``."""
    if state is None:
        raise missing_trial(trial)
    if state not in ALLOWED_FROM[new_state]:
        raise StoreError(f"trial {trial} is {state}: cannot become {new_state}")


def next_attempt(done: int, redo: bool) -> tuple[int, dict[str, Any]]:
    """The attempt number a build starts after ``done`` attempts, and its ``building`` event's detail.

    ``redo``: the attempt a stop interrupted starts over under its own number (the count stays),
    so an interrupted and resumed trial counts its attempts as a run that never stopped.
    """
    attempts = done if redo and done > 0 else done + 1
    return attempts, {"attempt": attempts, **({"redo": True} if attempts == done else {})}


def check_run_state(state: str) -> None:
    """Refuse (StoreError) a run state that is not one of :data:`RUN_STATES`."""
    if state not in RUN_STATES:
        raise StoreError(f"unknown run state {state!r}")


class TrialStoreBase(ABC):
    """What every trial store offers: the one type the session, the skills and the readers use.

    A store's :meth:`_transition` checks and applies one change in one committed transaction;
    the verbs below say which change, so the SQLite and PostgreSQL stores record a measurement, a
    completion and a failure the same way. The reads each store implements are declared here too.

    ``cell`` names the cell whose trials this store changes: None for a run directory's SQLite
    store (one cell, unnamed), the cell's name in a study that several cells share.
    """

    cell: str | None = None

    @abstractmethod
    def _transition(
        self, trial: int, new_state: str, sim_time: float | None, detail: Any = None, **columns: Any
    ) -> None:
        """Move ``trial`` to ``new_state`` (checked against :data:`ALLOWED_FROM`), setting ``columns``."""

    # -- what each store implements (docstrings in optimizer.stores.sqlite, the reference) ------------------

    @abstractmethod
    def propose(
        self,
        design: dict[str, float],
        proposal: dict[str, Any] | None = None,
        sim_time: float | None = None,
        trial_limit: int | None = None,
        refuse_near: NearCheck | None = None,
    ) -> int:
        """Record a new trial with its design before anything is built; returns its number.

        ``trial_limit``: refuse (:class:`AllTrialsStartedError`), in the same transaction, when
        that many trials are completed or in progress already (several cells filling one study).
        ``refuse_near``: called, in the same transaction and after every earlier proposal of the
        study is visible, with the trials the other cells are building; when it names one that
        the design repeats, the proposal is refused with :class:`DesignTakenError`, no number used.
        A store of one cell has no other cells: the check always passes.
        """

    @abstractmethod
    def begin_attempt(self, trial: int, sim_time: float | None = None, redo: bool = False) -> int:
        """A build attempt starts; returns its number."""

    @abstractmethod
    def note(self, trial: int | None, what: str, detail: Any = None, sim_time: float | None = None) -> None:
        """Append an event that is not a state change."""

    @abstractmethod
    def set_run_state(self, state: str, reason: str | None = None) -> None:
        """Append the run's new state."""

    @abstractmethod
    def run_state(self) -> tuple[str, str | None] | None:
        """The run's latest state and its reason, or None before it started."""

    @abstractmethod
    def get(self, trial: int) -> TrialRecord:
        """One trial; StoreError if there is none."""

    @abstractmethod
    def trials(self, state: str | None = None) -> list[TrialRecord]:
        """All trials in order, or those in ``state``."""

    @abstractmethod
    def completed_numbers(self) -> set[int]:
        """The numbers of the completed trials (any cell's): no record decoded, cheap at every ask."""

    def completed_not_in(self, known: set[int]) -> list[TrialRecord]:
        """The completed trials whose numbers are not in ``known``, in trial order.

        What a cell's optimizer has not been told yet (:meth:`skills.context.SkillContext.catch_up`,
        before every ask): only those records are read and decoded, so the cost of an ask does not
        grow with the trials stored before it (a resumed run of thousands of trials).
        """
        # membership tests only: ``known`` may be the context's own set, which the tick adds to
        return [self.get(n) for n in sorted(n for n in self.completed_numbers() if n not in known)]

    @abstractmethod
    def in_progress(self) -> TrialRecord | None:
        """The trial in progress of this store's cell, if any."""

    @abstractmethod
    def last_finished(self) -> TrialRecord | None:
        """The latest finished trial of this store's cell."""

    @abstractmethod
    def counts(self) -> dict[str, int]:
        """Number of trials in each state."""

    @abstractmethod
    def best(self) -> TrialRecord | None:
        """The completed trial with the highest reward."""

    @abstractmethod
    def event_span(self) -> tuple[float, float] | None:
        """The wall times (epoch s) of the first and the latest event recorded, None before any.

        In a study these are every cell's: the span is the study's wall time so far.
        """

    @abstractmethod
    def consecutive_failures(self) -> int:
        """The failures of this store's cell since its last success."""

    @abstractmethod
    def events(self, trial: int | None = None) -> list[dict[str, Any]]:
        """The event history (all, or of one trial)."""

    @abstractmethod
    def close(self) -> None:
        """Close the store."""

    def __enter__(self) -> TrialStoreBase:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- what several cells on one store need; one cell needs none of it --------------------------

    def others_in_progress(self) -> list[TrialRecord]:
        """The trials other cells are building (proposed, building, measured): none with one cell."""
        return []

    def own(self, records: list[TrialRecord]) -> list[TrialRecord]:
        """Those of ``records`` that this cell ran (all of them in a one-cell store)."""
        return [r for r in records if r.cell is None or r.cell == self.cell]

    @abstractmethod
    def reconnect(self) -> None:
        """Open the store's connection again after it was lost."""

    def mark_measured(
        self, trial: int, reward: float, measurement: dict[str, Any], sim_time: float | None = None
    ) -> None:
        """The reward was measured (not yet told to the optimizer)."""
        reward = float(reward)
        self._transition(
            trial,
            "measured",
            sim_time,
            measurement,
            reward=None if math.isnan(reward) else reward,  # NaN is NULL (what SQLite stores for it)
            measurement=encode(measurement),
        )

    def complete(self, trial: int, sim_time: float | None = None) -> None:
        """The measured trial is recorded for good (and told to the optimizer)."""
        self._transition(trial, "completed", sim_time)

    def fail(self, trial: int, reason: str, sim_time: float | None = None) -> None:
        """Retries and recovery are exhausted: the trial ends ``failed`` with ``reason``."""
        self._transition(trial, "failed", sim_time, {"reason": reason}, reason=reason)
