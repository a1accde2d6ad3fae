"""Importing UFACTORY's xArm SDK so that several processes can do it at once, and quietly.

Two things the SDK does when it is imported that a cell controller must not inherit:

- it creates its log directory, ``~/.UFACTORY/log/xarm/sdk``, by checking that it is absent and
  then calling ``os.makedirs`` (``xarm/core/utils/log.py``). Two processes importing it for the
  first time on a machine (two cells on one host, two pytest-xdist workers) race between the
  check and the call, and the loser's import fails with ``FileExistsError``;
- it prints its version on stdout, which is the CLI's output (JSON for ``status --json``).

:func:`prepare_sdk_import` makes the directory first, race-free (``exist_ok``), so the SDK's own
check finds it; :func:`quiet_sdk_import` does that and keeps the version line off stdout. Every
import of the SDK in the product goes through the latter.

The SDK also logs, from its own threads, through two loggers with stream handlers of their own
(``xarm/core/utils/log.py``: ``[SDK][ERROR][...] - - report thread is break...`` and the
``origin.print`` lines such as ``[motion_enable], xArm is not ready to move``). While a
:class:`SdkLogRoute` is entered (a run's session) those records are kept for the run's tick log
instead of reaching a stream, also when the SDK is first imported after the route began; the
SDK's handlers are put back when the last route ends.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
import threading
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

SDK_LOG_MODULE = "xarm.core.utils.log"
SDK_LOGGERS = ("logger", "origin_logger")
"""The SDK's loggers, as attributes of its log module: ``[SDK]...`` lines, and its ``origin.print`` lines."""


def sdk_log_directory() -> Path:
    """Where the SDK keeps its log (the SDK's own expression: the user's home, ``.UFACTORY/log/xarm/sdk``)."""
    return Path(os.path.join(os.path.expanduser("~"), ".UFACTORY", "log", "xarm", "sdk"))


def prepare_sdk_import() -> None:
    """Create the SDK's log directory if it is missing, safely when other processes do the same.

    A directory that cannot be made (a read-only home) is left for the SDK's import to report
    in its own words.
    """
    with contextlib.suppress(OSError):
        os.makedirs(sdk_log_directory(), exist_ok=True)


@contextlib.contextmanager
def quiet_sdk_import() -> Iterator[None]:
    """Wrap the SDK's import: its log directory made first, its version line kept off stdout.

    An SDK imported while a :class:`SdkLogRoute` is entered logs to that route from then on.
    """
    prepare_sdk_import()
    with contextlib.redirect_stdout(io.StringIO()):
        yield
    with _routes_lock:
        if _routes:
            _take_over_sdk_loggers()


_routes_lock = threading.Lock()
_routes: list[SdkLogRoute] = []  #: the routes entered, newest last; the newest one gets the records
_saved: list[tuple[logging.Logger, list[logging.Handler], bool]] | None = None
"""The SDK loggers' own handlers and propagate flags while they log to the routes."""


class _ToNewestRoute(logging.Handler):
    """The handler the SDK's loggers have while routed: each record to the newest route."""

    def emit(self, record: logging.LogRecord) -> None:
        with _routes_lock:
            route = _routes[-1] if _routes else None
        if route is not None:
            route.records.append(record)


_TO_ROUTE = _ToNewestRoute()


def _sdk_loggers() -> list[logging.Logger]:
    module = sys.modules.get(SDK_LOG_MODULE)
    found = [getattr(module, name, None) for name in SDK_LOGGERS] if module is not None else []
    return [logger for logger in found if isinstance(logger, logging.Logger)]


def _take_over_sdk_loggers() -> None:
    """Give the SDK's loggers the route handler alone, not propagating (under ``_routes_lock``)."""
    global _saved
    loggers = _sdk_loggers()
    if _saved is not None or not loggers:
        return
    _saved = [(logger, list(logger.handlers), logger.propagate) for logger in loggers]
    for logger in loggers:
        for handler in list(logger.handlers):
            logger.removeHandler(handler)
        logger.addHandler(_TO_ROUTE)
        logger.propagate = False


def _give_back_sdk_loggers() -> None:
    """Put the SDK's own handlers and propagate flags back (under ``_routes_lock``)."""
    global _saved
    for logger, handlers, propagate in _saved or []:
        logger.removeHandler(_TO_ROUTE)
        for handler in handlers:
            logger.addHandler(handler)
        logger.propagate = propagate
    _saved = None


class SdkLogRoute:
    """While entered, what the xArm SDK logs (from any thread) is kept in :attr:`records`, not printed.

    The owner takes the records with :meth:`drain` on its own thread (the tick's) and writes them
    where they belong (the run's tick log). Routes may be entered by several sessions of one
    process; the newest one entered gets the records, and the SDK's handlers come back when the
    last one is left. Records not drained when the route is left are dropped.
    """

    def __init__(self) -> None:
        """A route, not yet entered."""
        self.records: deque[logging.LogRecord] = deque()

    def __enter__(self) -> SdkLogRoute:
        with _routes_lock:
            _routes.append(self)
            _take_over_sdk_loggers()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        with _routes_lock:
            if self in _routes:
                _routes.remove(self)
            if not _routes:
                _give_back_sdk_loggers()

    def drain(self) -> list[logging.LogRecord]:
        """The records logged since the last drain, oldest first."""
        taken: list[logging.LogRecord] = []
        while True:
            try:
                taken.append(self.records.popleft())
            except IndexError:
                return taken


def sdk_log_fields(record: logging.LogRecord) -> dict[str, object]:
    """A record of the SDK's log as the fields of a tick log ``sdk_log`` event."""
    try:
        message = record.getMessage()
    except (TypeError, ValueError):  # arguments that do not fit the format: both, as given
        message = f"{record.msg} {record.args}"
    return {
        "level": record.levelname,
        "message": message,
        "logger": record.name,
        "source": f"{record.filename}:{record.lineno}",
        "wall": record.created,
    }


__all__ = [
    "SdkLogRoute",
    "prepare_sdk_import",
    "quiet_sdk_import",
    "sdk_log_directory",
    "sdk_log_fields",
]
