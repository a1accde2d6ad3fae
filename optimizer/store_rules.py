"""What every trial store agrees on: the states, the transition rules, the record, the JSON columns.

The SQLite store of a run directory (:mod:`optimizer.store`) and the PostgreSQL store of a study
(:mod:`optimizer.store_postgres`) keep the same tables and refuse the same changes; this module is
the one definition of those rules, so the two stores cannot drift apart. It is pure: no database,
no clock, no I/O.
"""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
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


class TrialTransitions(ABC):
    """The state changes every store offers, in terms of the one transition each store implements.

    A store's :meth:`_transition` checks and applies one change in one committed transaction;
    these verbs say which change, so the SQLite and PostgreSQL stores record a measurement, a
    completion and a failure the same way.
    """

    @abstractmethod
    def _transition(
        self, trial: int, new_state: str, sim_time: float | None, detail: Any = None, **columns: Any
    ) -> None:
        """Move ``trial`` to ``new_state`` (checked against :data:`ALLOWED_FROM`), setting ``columns``."""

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
