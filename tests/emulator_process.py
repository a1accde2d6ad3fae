"""A ``paperbot emulate ...`` command running as a subprocess, and the line it printed on starting.

Every emulator prints one line when it is serving (what it is, where, its faults); the tests read
that line (waiting on it, not on a clock), talk to the emulator, and stop it with SIGINT (exit
code 0) or, on the way out, kill it.
"""

from __future__ import annotations

import queue
import signal
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from tests.helpers import CLI, WAIT_S

REPO = Path(__file__).resolve().parents[1]


class EmulatorProcess:
    """A running ``paperbot emulate ARGS...`` and the one line it printed on starting (:attr:`announcement`)."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [*CLI, "emulate", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO
        )
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()
        self.announcement = self._lines.get(timeout=WAIT_S)

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line.rstrip("\n"))

    def next_line(self, timeout_s: float = WAIT_S) -> str:
        """The next line the emulator prints after its announcement."""
        return self._lines.get(timeout=timeout_s)

    def interrupt(self) -> int:
        """Send SIGINT and return the exit code."""
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(timeout=WAIT_S)

    def kill(self) -> None:
        """Kill it if it still runs."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@contextmanager
def emulator_process(*args: str) -> Iterator[EmulatorProcess]:
    """``paperbot emulate ARGS...`` for the ``with`` block, killed after it if still running."""
    emulator = EmulatorProcess(list(args))
    try:
        yield emulator
    finally:
        emulator.kill()
