"""A pseudo-terminal that a firmware thread drives: the serial port of an emulated board.

Each firmware emulator (:mod:`cell.emulators.grbl`, :mod:`cell.emulators.hx711`) owns a pty
pair: its thread plays the firmware on the master end, and :attr:`PtyDevice.port` is the slave's
device path (``/dev/pts/N``), which a driver opens with pyserial exactly as it would open
``/dev/ttyACM0``. So the real driver code (termios, ``select``, partial reads, flushing) runs
against scripted firmware: split lines, garbage, silence, a pulled cable.
"""

from __future__ import annotations

import errno
import os
import select
import threading
import tty
from typing import Self


class PtyDevice:
    """A pseudo-terminal whose master end a firmware thread drives; subclasses implement :meth:`_run`."""

    def __init__(self, name: str) -> None:
        """Create the pty pair (the thread starts with :meth:`start`)."""
        self.name = name
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)  # on Linux this sets the slave's line discipline: no echo, no CRLF mapping
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)  #: the device path a driver opens
        self.dropped_bytes = 0  #: bytes the host was not reading fast enough to take
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._fd_lock = threading.Lock()

    def start(self) -> Self:
        """Start the firmware thread."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._guarded_run, name=f"{self.name}-firmware", daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the firmware thread and close both ends of the pty."""
        self._stopping.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_fds()

    def unplug(self) -> None:
        """Close the master end now, as pulling the USB cable would: the driver's reads fail."""
        self._stopping.set()
        self._close_fds()

    def __enter__(self) -> Self:
        """Start on entering a ``with`` block."""
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        """Stop on leaving it."""
        self.stop()

    def write(self, data: bytes) -> int:
        """Write to the host without blocking; what does not fit is dropped (a USB device does the same)."""
        with self._fd_lock:
            if self._closed:
                return 0
            try:
                written = os.write(self._master, data)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    return 0
                raise
        self.dropped_bytes += len(data) - written
        return written

    def read(self, timeout_s: float) -> bytes:
        """What the host sent, waiting up to ``timeout_s`` for something (``b""`` if nothing)."""
        if self._closed:
            return b""
        try:
            ready, _, _ = select.select([self._master], [], [], timeout_s)
        except (OSError, ValueError):  # closed under us by unplug()
            return b""
        if not ready:
            return b""
        with self._fd_lock:
            if self._closed:
                return b""
            try:
                return os.read(self._master, 4096)
            except BlockingIOError:
                return b""
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    return b""
                raise

    def _guarded_run(self) -> None:
        try:
            self._run()
        except OSError:
            if not self._stopping.is_set():
                raise

    def _run(self) -> None:
        raise NotImplementedError(f"{type(self).__name__} must implement _run")

    def _close_fds(self) -> None:
        with self._fd_lock:
            if self._closed:
                return
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
