"""Output to a terminal that may go away: a closed terminal must never change a run's exit or state.

When the terminal of ``paperbot run`` or ``resume`` goes away (its window closed, its SSH
session dropped: a real hang-up), the process gets SIGHUP, which pauses the run as SIGTERM does,
and every write to the terminal from then on fails (EIO on a gone pseudo-terminal, EPIPE on a
closed pipe). :func:`output_may_go` makes ``sys.stdout`` and ``sys.stderr`` streams that, on such
a failure, point their file descriptor at ``/dev/null`` and carry on: the progress display, the
status printed at the end and the final line go nowhere, and the exit code is the run's own
(130 for a paused run). Only ``run`` and ``resume`` use it: a reader such as ``log --follow |
head`` should end when its reader does.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
from collections.abc import Iterator
from typing import IO, Any

GONE = frozenset({errno.EIO, errno.EPIPE, errno.ENXIO, errno.EBADF})
"""The errors of a write to a terminal or pipe that is no longer there."""


class GoneSafeStream:
    """A text stream whose writes and flushes, once its terminal is gone, go to ``/dev/null``."""

    def __init__(self, stream: IO[str]) -> None:
        """Wrap ``stream`` (everything else is the stream's own)."""
        self._stream = stream
        self.gone = False

    def write(self, text: str) -> int:
        """Write ``text``; nothing (without an error) once the terminal is gone."""
        try:
            return self._stream.write(text)
        except OSError as exc:
            self._went(exc)
            return len(text)

    def flush(self) -> None:
        """Flush; nothing (without an error) once the terminal is gone."""
        try:
            self._stream.flush()
        except OSError as exc:
            self._went(exc)

    def _went(self, exc: OSError) -> None:
        if exc.errno not in GONE:
            raise exc
        self.gone = True
        devnull = open(os.devnull, "w")  # noqa: SIM115 - it replaces the stream for the process's life
        with contextlib.suppress(OSError, ValueError):  # the descriptor too: C code, and the exit's flush
            os.dup2(devnull.fileno(), self._stream.fileno())
        self._stream = devnull

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


@contextlib.contextmanager
def output_may_go() -> Iterator[None]:
    """``sys.stdout`` and ``sys.stderr`` as :class:`GoneSafeStream` while the block runs (then as they were)."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = GoneSafeStream(sys.stdout), GoneSafeStream(sys.stderr)  # type: ignore[assignment]
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved
