r"""Devices on a serial port that speak text lines: the port's opening and closing, and whole lines.

:class:`SerialLineDevice` is the base of the drivers of such devices (the GRBL cutter, the HX711
load cells): it opens the port through pyserial (a device path or a URL such as ``socket://h:p``)
with the fault a driver names for a port that cannot be opened, closes it without raising, and
gives the ``with`` block and :attr:`~SerialLineDevice.is_open`. What a driver does once the port
is open (waking the board, its reader thread) stays the driver's.

Use :class:`LineAssembler` wherever a serial peripheral sends text lines: feed it whatever
``read()`` returned and it hands back only the lines that are complete. Why not pyserial's
``readline()``: on a timeout it returns the fragment read so far, without its ``\n``, and a
driver that parses it reads ``1012,12`` out of ``1012,1234,5678``. Here a fragment stays inside
the assembler until its terminator arrives, and is never returned on its own.

Decoding happens per complete line with ``errors="replace"``, so reset garbage (``\xff``...) or
a multi-byte character split across reads cannot raise; it turns into ``U+FFFD``, which a
strict parser then rejects. A run of bytes with no terminator (a board spewing noise) cannot
grow the buffer without bound: past ``max_line_bytes`` the fragment is dropped, the rest of that
line up to the next terminator is skipped too (it is no line either), and :attr:`overflows`
counts it.
"""

from __future__ import annotations

from typing import ClassVar, Self

import serial

from cell.devices.handles import DeviceFault


class SerialLineDevice:
    """The port's lifecycle, once for every serial line driver: open, close, ``with``, :attr:`is_open`.

    A subclass sets :attr:`DISCONNECTED` (the fault kind of a port that cannot be opened), calls
    this constructor, keeps the open port in ``_serial`` (``None`` while closed), and implements
    :meth:`open` and :meth:`close` with :meth:`_open_port` and :meth:`_close_port`.
    """

    #: ``DeviceFault.kind`` raised when the port cannot be opened, e.g. ``"cutter_disconnected"``.
    DISCONNECTED: ClassVar[str]

    def __init__(self, port: str, baud: int, name: str, read_timeout_s: float) -> None:
        """The device on ``port`` (a path or a pyserial URL) at ``baud``, called ``name`` in faults and logs.

        ``read_timeout_s``: how long one ``read()`` of the port waits, so that a reader thread
        sees a stop request within it. Nothing is opened yet.
        """
        self.port = port
        self.baud = baud
        self.name = name
        self.read_timeout_s = read_timeout_s
        self._serial: serial.SerialBase | None = None

    def open(self) -> None:
        """Open the port and make the device ready (the subclass's)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the port; never raises (the subclass's)."""
        raise NotImplementedError

    def _open_port(self) -> serial.SerialBase:
        """The port opened through pyserial; :class:`DeviceFault` (:attr:`DISCONNECTED`) if it cannot be."""
        try:
            return serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceFault(self.DISCONNECTED, self.name, f"cannot open {self.port}: {exc}") from exc

    @staticmethod
    def _close_port(port: serial.SerialBase | None) -> None:
        """Close ``port`` if there is one; a port that fails to close is closed as far as we care."""
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def __enter__(self) -> Self:
        """Open on entering a ``with`` block."""
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close on leaving it."""
        self.close()

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close`."""
        return self._serial is not None


class LineAssembler:
    """Collects serial bytes and returns the complete lines among them, never a fragment."""

    def __init__(self, max_line_bytes: int = 256, terminators: bytes = b"\n") -> None:
        r"""Split on any byte of ``terminators`` (``b"\n"``: a trailing ``\r`` is stripped too).

        ``terminators=b"\r\n"`` makes each of ``\r`` and ``\n`` end a line, as GRBL reads its
        input (so ``"\r\n"`` is a line followed by an empty one).
        """
        if max_line_bytes < 1:
            raise ValueError(f"max_line_bytes must be positive, got {max_line_bytes}")
        if not terminators:
            raise ValueError("at least one terminator byte is needed")
        self.max_line_bytes = max_line_bytes
        self._terminators = frozenset(terminators)
        self._pending = bytearray()
        self._skipping = False  # inside an over-long line: drop bytes up to its terminator
        self.overflows = 0  #: over-long lines dropped so far

    def feed(self, data: bytes) -> list[str]:
        """Add ``data`` and return the lines it completed, in order, without their terminators."""
        lines: list[str] = []
        for byte in data:
            if byte in self._terminators:
                if self._skipping:
                    self._skipping = False
                else:
                    raw = bytes(self._pending)
                    if self._terminators == {0x0A} and raw.endswith(b"\r"):
                        raw = raw[:-1]
                    lines.append(raw.decode("ascii", errors="replace"))
                self._pending.clear()
            elif not self._skipping:
                self._pending.append(byte)
                if len(self._pending) > self.max_line_bytes:
                    self._pending.clear()
                    self._skipping = True
                    self.overflows += 1
        return lines

    @property
    def pending(self) -> bytes:
        """The incomplete line held back so far (empty when the last byte ended a line)."""
        return bytes(self._pending)

    def clear(self) -> None:
        """Forget the held-back fragment (after flushing the port: its start is gone)."""
        self._pending.clear()
        self._skipping = False
