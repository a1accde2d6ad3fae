"""The tick log: one JSON line per behaviour status change, written with structlog to ticks.jsonl.

Each line carries what a person debugging a night's run needs to answer "what was the tree
doing at tick N of trial T, and why did it fail"::

    {"event": "status", "session": 0, "tick": 5312, "trial": 12,
     "node": "airplane_run.trial_loop.one_trial.trial_steps.build_attempts...fold_left_wing",
     "behaviour": "Fold", "from": "RUNNING", "to": "FAILURE",
     "feedback": "fold_slip: folder: sheet corner slipped from the gripper mid-fold",
     "wall": 1765612800.123, "sim_time": 1204.3}

``sim_time`` is null on a cell that runs on the wall clock (real devices). Run-level events
(``run_started``, ``signal``, ``run_ended``) use the same file. Each line is flushed as it is
written, so a ``kill -9`` loses at most the line in progress. Beside the log the writer keeps
its index (``ticks.index.jsonl``, :mod:`cell.runtime.ticklog_index`), which lets a reader seek
to one trial or one tick of a log of any length.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import py_trees
import structlog
from py_trees.common import Status

from cell.runtime.ticklog_index import IndexWriter, ends_torn, index_path


class _CountingFile:
    """A binary file written as text, counting the bytes written so each line's offset is known."""

    def __init__(self, path: Path) -> None:
        self._file: IO[bytes] = path.open("ab")
        self.offset = self._file.tell()

    def write(self, text: str) -> None:
        data = text.encode("utf-8")
        self._file.write(data)
        self.offset += len(data)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _stamp_wall(_logger: Any, _method: str, event_dict: dict[str, Any]) -> dict[str, Any]:
    """Structlog processor: every line carries ``wall`` (a status line brings its tick's own)."""
    event_dict.setdefault("wall", time.time())
    return event_dict


def _open_logger(stream: Any) -> Any:
    """A structlog logger writing one JSON line per event to ``stream``.

    structlog does for the log what it is for: context bound once (the session, then each caller's
    own) travels with every event, and a processor chain stamps the wall time and renders the
    line, so a caller logs only what its event is about.
    """
    return structlog.wrap_logger(
        structlog.WriteLogger(stream),
        processors=[_stamp_wall, structlog.processors.JSONRenderer(sort_keys=False)],
        wrapper_class=structlog.BoundLogger,
        cache_logger_on_first_use=True,
    )


class TickLog:
    """Writes status changes of a tree to a JSON-lines file."""

    def __init__(self, path: str | Path, session: int) -> None:
        """Append to ``path`` (created if needed) for session number ``session``."""
        self.path = Path(path)
        self._file = _CountingFile(self.path)
        if ends_torn(self.path):  # a kill mid-line: the next session starts on a fresh line
            self._file.write("\n")
            self._file.flush()
        self._index = IndexWriter(index_path(self.path), session)
        self._log = _open_logger(self._file).bind(session=session)
        self._last: dict[Any, Status] = {}
        self._trial: Callable[[], int | None] = lambda: None
        self._tick = 0
        self._wall = 0.0
        self._sim: float | None = 0.0
        self._written = 0
        self.lines = 0
        self.write_error: OSError | None = None  #: the first failed write (a full disk); logging stops there

    def _guarded(self, write: Callable[[], None]) -> bool:
        """Run ``write``; the first OSError (ENOSPC...) is raised, so the run ends, and later writes are skipped.

        After a failed write the file may hold a torn line: the next session starts a fresh one.
        """
        if self.write_error is not None:
            return False
        try:
            write()
        except OSError as exc:
            self.write_error = exc
            raise
        return True

    def event(self, event: str, **fields: Any) -> None:
        """A run-level event line (skipped once a write has failed)."""

        def write() -> None:
            self._index.before_line(self._file.offset, fields.get("tick"), None)
            self._log.info(event, **fields)

        if self._guarded(write):
            self.lines += 1

    def replay(self, record: dict[str, Any]) -> None:
        """Append a record as given, indexed as the runner's lines are (for tools that convert or replay logs).

        ``record`` is a line of a tick log (``event``, ``tick``, ``trial``...); its ``session`` is
        replaced by this log's.
        """
        fields = {k: v for k, v in record.items() if k not in ("event", "session")}

        def write() -> None:
            self._index.before_line(self._file.offset, fields.get("tick"), fields.get("trial"))
            self._log.info(record.get("event", "status"), **fields)

        if self._guarded(write):
            self.lines += 1

    def attach(self, root: py_trees.behaviour.Behaviour, trial: Callable[[], int | None]) -> None:
        """Watch every behaviour of ``root``; ``trial`` gives the trial number to stamp on each line.

        Ticks are observed through :meth:`tick`; halts (``stop``, which a parent calls when it
        restarts or pre-empts a child, and which py_trees' tick does not yield) are observed by
        wrapping each behaviour's ``stop``, so no transition is lost, not even a node that
        finishes, is reset and finishes again within one tick.
        """
        self._trial = trial
        for node in root.iterate():
            self._wrap_stop(node)

    def _wrap_stop(self, node: py_trees.behaviour.Behaviour) -> None:
        original = node.stop

        def stop(new_status: Status = Status.INVALID) -> None:
            original(new_status)
            try:
                self._written += self._check(node)
            except OSError:
                pass  # a halt must complete; the failed write is kept in write_error and ends the run

        node.stop = stop  # type: ignore[method-assign]

    def tick(self, tick: int, root: py_trees.behaviour.Behaviour, sim_time: float | None) -> int:
        """Tick ``root`` once, logging every status change; returns how many lines were written.

        ``sim_time`` is the simulated cell's clock, None for a cell on the wall clock (``wall`` is
        always there).
        """
        self._tick, self._wall = tick, time.time()
        self._sim = round(sim_time, 3) if sim_time is not None else None
        self._written = 0
        for node in root.tick():
            self._written += self._check(node)
        if self._written:
            self._guarded(self._file.flush)
        self.lines += self._written
        return self._written

    def _check(self, node: py_trees.behaviour.Behaviour) -> int:
        status = node.status
        before = self._last.get(node.id, Status.INVALID)
        if status is before:
            return 0
        self._last[node.id] = status
        trial = self._trial()

        def write() -> None:
            self._index.before_line(self._file.offset, self._tick, trial)
            self._log.info(
                "status",
                tick=self._tick,
                trial=trial,
                node=node.name,
                behaviour=type(node).__name__,
                **{"from": before.name, "to": status.name},
                feedback=node.feedback_message,
                wall=self._wall,
                sim_time=self._sim,
            )

        return int(self._guarded(write))

    def close(self) -> None:
        """Flush and close the log and its index (a failed flush is kept in :attr:`write_error`, not raised)."""
        for file in (self._index, self._file):
            try:
                file.flush()
            except OSError as exc:
                self.write_error = self.write_error or exc
            try:
                file.close()
            except OSError:
                pass  # the buffered bytes are lost; the store, not the log, is the run's record
