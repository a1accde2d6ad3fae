"""Stop signals, counted the moment they arrive, and the halt a second one sets off at once.

The first SIGINT, SIGTERM or SIGHUP asks the runner to finish the running skill, park and pause
(it acts between ticks). The second must halt the arms *now*, whatever the tick thread is doing:
a Python signal handler runs only when the main thread gets back to the interpreter, which a
call stuck in C (a socket read, SQLite's busy wait) may not do for seconds. So the C-level
handler's wake-up byte (:func:`signal.set_wakeup_fd`) is read by a watcher thread of its own,
which counts the signals and, on the second, halts every device from fresh threads, one per
device: a device that stopped answering delays only its own halt. The halt path takes no lock
that a stalled call could hold (neither the store's, nor the tick's) and waits on nothing but
the halts themselves, for at most :data:`HALT_WAIT_S`. The runner still halts the tree and the
cell on its next tick, as before; a halt is idempotent.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable
from types import FrameType
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""A closed terminal or SSH session (SIGHUP) stops a run as SIGTERM does: finish the skill, park, pause."""

HALT_WAIT_S = 0.05
"""How long the watcher waits for the devices' halts to return before it lets them finish alone
(each runs on its own thread; a halt command is sent at once, this is only how long it is followed)."""


def halt_devices(devices: Iterable[Any], wait_s: float = HALT_WAIT_S) -> list[str]:
    """Call every device's ``halt()`` at once, each on its own thread; the names not back within ``wait_s``."""
    started = []
    for device in devices:
        thread = threading.Thread(
            target=_halt_quietly, args=(device,), name=f"halt-{device.name}", daemon=True
        )
        thread.start()
        started.append((device.name, thread))
    deadline = time.monotonic() + wait_s
    for _name, thread in started:
        thread.join(max(0.0, deadline - time.monotonic()))
    return [name for name, thread in started if thread.is_alive()]


def _halt_quietly(device: Any) -> None:
    with contextlib.suppress(Exception):  # a halt that fails must not stop the other devices' halts
        device.halt()


class StopSignals:
    """Counts stop signals as they arrive and halts ``devices()`` at once on the second one.

    Use as a context manager around the ticking, on the main thread. ``count`` and
    ``signal_name`` are what the runner reads between ticks; ``halted_at`` (monotonic seconds) and
    ``not_confirmed`` say when the watcher halted the devices and which halts had not returned.
    """

    def __init__(self, devices: Callable[[], Iterable[Any]]) -> None:
        """``devices()`` gives the devices to halt (read when the second signal comes)."""
        self._devices = devices
        self.count = 0
        self.signal_name = ""
        self.halted_at: float | None = None
        self.not_confirmed: list[str] = []
        self._previous: dict[int, Any] = {}
        self._previous_wakeup = -1
        self._reader: socket.socket | None = None
        self._writer: socket.socket | None = None
        self._watcher: threading.Thread | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        """The Python-level handler: counts only where no watcher reads the wake-up bytes."""
        if self._watcher is None:
            self.received(signum)

    def received(self, signum: int) -> None:
        """One more stop signal; the second halts the devices now, on this thread."""
        if signum not in STOP_SIGNALS:
            return
        self.count += 1
        self.signal_name = signal.Signals(signum).name
        if self.count == 2:
            self.not_confirmed = halt_devices(self._devices())
            self.halted_at = time.monotonic()

    def __enter__(self) -> StopSignals:
        """Install the handlers and the watcher (main thread only, as :func:`signal.signal` requires)."""
        self._previous = {s: signal.signal(s, self) for s in STOP_SIGNALS}
        self._reader, self._writer = socket.socketpair()
        self._reader.settimeout(None)  # blocking for good: the xArm SDK sets a default socket timeout
        self._writer.setblocking(False)
        try:
            self._previous_wakeup = signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        except ValueError:  # not the main thread: the Python handler counts
            self._close_sockets()
            return self
        self._watcher = threading.Thread(target=self._watch, name="stop-signals", daemon=True)
        self._watcher.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Put the previous handlers and wake-up fd back and end the watcher."""
        if self._watcher is not None:
            signal.set_wakeup_fd(self._previous_wakeup)
            assert self._writer is not None
            with contextlib.suppress(OSError):
                self._writer.shutdown(socket.SHUT_RDWR)  # wakes the watcher's recv with b""
            self._watcher.join()
            self._watcher = None
        self._close_sockets()
        for s, handler in self._previous.items():
            signal.signal(s, handler)

    def _watch(self) -> None:
        assert self._reader is not None
        while True:
            try:
                data = self._reader.recv(64)
            except TimeoutError:  # only where a library set a default timeout after the pair was made
                continue
            except OSError:
                return
            if not data:
                return
            for signum in data:
                self.received(signum)

    def _close_sockets(self) -> None:
        for sock in (self._reader, self._writer):
            if sock is not None:
                sock.close()
        self._reader = self._writer = None
