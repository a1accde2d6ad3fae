"""Which tick-log lines ``paperbot log`` shows, and how it prints them.

A :class:`LogFilter` holds every filter of the command (trial, tick, status, node name glob,
session, time window, failures only) and says of each record whether it is shown; the trial and
tick filters are also handed to the reader, which seeks to them through the log's index.
:func:`format_record` prints one record as one line: tick, trial, the cell's clock, the node's own
name, its change of status and its feedback.

Times: on the simulated cell the clock is simulated seconds (``t=1204.3s``); on a real cell it is
the wall clock (``03:12:44.5``). ``--since``/``--until`` take what that column shows: a number
of simulated seconds, or a time of day (``HH:MM[:SS]``, the first such moment at or after the
run's start, so an overnight run's ``02:00`` is the next morning's) or a date and time
(``2026-12-17T02:00``).
"""

from __future__ import annotations

import fnmatch
import json
import time
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from cell.runtime.tree_at_tick import short_paths

STATUSES = ("INVALID", "RUNNING", "SUCCESS", "FAILURE")


class LogQueryError(ValueError):
    """A filter that cannot be understood, said in one line."""


def parse_statuses(text: str | None) -> frozenset[str] | None:
    """``"failure,running"`` -> ``{"FAILURE", "RUNNING"}``; an unknown status is an error naming the known ones."""
    if text is None:
        return None
    wanted = frozenset(part.strip().upper() for part in text.split(",") if part.strip())
    unknown = sorted(wanted - set(STATUSES))
    if unknown or not wanted:
        raise LogQueryError(
            f"--status: unknown status {', '.join(unknown) or repr(text)}; known: {', '.join(STATUSES)}"
        )
    return wanted


def parse_time_bound(text: str | None, run_started_wall: float | None) -> tuple[str, float] | None:
    """A ``--since``/``--until`` value as ``("sim", seconds)`` or ``("wall", unix seconds)``."""
    if text is None:
        return None
    try:
        return "sim", float(text)
    except ValueError:
        pass
    try:
        return "wall", datetime.fromisoformat(text).timestamp()
    except ValueError:
        pass
    try:
        clock = datetime.strptime(text, "%H:%M:%S" if text.count(":") == 2 else "%H:%M").time()
    except ValueError:
        raise LogQueryError(
            f"{text!r} is not a time: give simulated seconds (1204.5), a time of day (02:30, 02:30:15) "
            "or a date and time (2026-12-17T02:30)"
        ) from None
    start = datetime.fromtimestamp(run_started_wall if run_started_wall is not None else time.time())
    moment = datetime.combine(start.date(), clock)
    if moment < start.replace(microsecond=0):
        moment += timedelta(days=1)
    return "wall", moment.timestamp()


def _clock_of(record: dict[str, Any], kind: str) -> float | None:
    value = record.get("sim_time") if kind == "sim" else record.get("wall")
    return float(value) if isinstance(value, int | float) else None


@dataclass(frozen=True)
class LogFilter:
    """The filters of one ``paperbot log`` query; :meth:`shows` applies them to a record."""

    trial: int | None = None
    tick: int | None = None
    statuses: frozenset[str] | None = None
    node: str | None = None  #: a glob over the node's name or path, or a part of its path
    session: int | None = None
    since: tuple[str, float] | None = None
    until: tuple[str, float] | None = None

    def _node_matches(self, path: str) -> bool:
        assert self.node is not None
        if any(c in self.node for c in "*?["):
            return fnmatch.fnmatchcase(path.rsplit(".", 1)[-1], self.node) or fnmatch.fnmatchcase(
                path, self.node
            )
        return self.node in path

    def shows(self, record: dict[str, Any]) -> bool:
        """Whether ``record`` passes every filter (run-level events pass the node and status ones)."""
        if self.trial is not None and record.get("trial") != self.trial:
            return False
        if self.tick is not None and record.get("tick") != self.tick:
            return False
        if self.session is not None and record.get("session") != self.session:
            return False
        status_line = record.get("event") == "status"
        if self.statuses is not None and not (status_line and record.get("to") in self.statuses):
            return False
        if self.node is not None and not (status_line and self._node_matches(str(record.get("node", "")))):
            return False
        for bound, later in ((self.since, True), (self.until, False)):
            if bound is None:
                continue
            at = _clock_of(record, bound[0])
            if at is None or (at < bound[1] if later else at > bound[1]):
                return False
        return True


LOOP_CONDITION = "TrialsRemaining"
"""The trial loop's condition: it fails, by design, once every planned trial is done."""
LOOP_NODE = "KeepRunningUntilFailure"
"""The trial loop itself: it ends when its trial fails, which the condition's failure makes it do."""


class TrialLoopEnd:
    """Tells the trial loop's normal end apart from failures, for ``paperbot log --failures``.

    The rule: when every planned trial is done, the loop's condition (a ``TrialsRemaining`` node)
    goes to FAILURE, and in the same tick its ancestors up to the loop (the nearest
    ``KeepRunningUntilFailure``) go to FAILURE with it (``trials_remaining INVALID -> FAILURE``,
    ``one_trial SUCCESS -> FAILURE``, ``trial_loop RUNNING -> FAILURE``). Those changes are how
    the loop ends, not failures; every other change to FAILURE is one, a trial loop that ends
    because a trial could not be recorded included. Records are read in the log's order, in
    which a node's change comes before its parent's in the same tick, so ``--follow`` applies
    the rule as the lines come.
    """

    def __init__(self) -> None:
        """Nothing seen yet."""
        self._end: tuple[tuple[Any, Any], str] | None = None  # ((session, tick), the condition's path)

    def __call__(self, record: dict[str, Any]) -> bool:
        """Whether ``record`` is part of the loop's normal end."""
        if record.get("event") != "status" or record.get("to") != "FAILURE":
            return False
        when_ = (record.get("session"), record.get("tick"))
        node = str(record.get("node", ""))
        if record.get("behaviour") == LOOP_CONDITION:
            self._end = (when_, node)
            return True
        if self._end is None or self._end[0] != when_ or not self._end[1].startswith(node + "."):
            return False
        if record.get("behaviour") == LOOP_NODE:
            self._end = None  # the loop has ended: what fails above it is a failure
        return True


def when(record: dict[str, Any]) -> str:
    """The record's time: simulated seconds on a simulated cell, else the wall clock's time of day."""
    if record.get("sim_time") is not None:
        return f"t={record['sim_time']:>9.1f}s"
    wall = record.get("wall")
    if wall is None:
        return " " * 12
    return time.strftime("%H:%M:%S", time.localtime(wall)) + f".{int(wall * 10) % 10}  "


def format_record(record: dict[str, Any]) -> str:
    """One line: tick, trial, time, node name, ``FROM -> TO`` and the feedback (or a run-level event)."""
    if record.get("event") == "status":
        return (
            f"tick {record['tick']:>7}  trial {record.get('trial') or '-':>4}  {when(record)}  "
            f"{str(record['node']).rsplit('.', 1)[-1]}  {record['from']} -> {record['to']}"
            + (f"  {short_paths(record['feedback'])}" if record.get("feedback") else "")
        )
    rest = {k: v for k, v in record.items() if k not in ("event", "wall", "traceback")}
    return f"== {record.get('event')}: {json.dumps(rest)}"
