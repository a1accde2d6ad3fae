"""The host end of an emulated GRBL, for checking its answers line by line.

:class:`GrblTerminal` opens a :class:`~cell.emulators.grbl.firmware.GrblFirmware`'s pty with
pyserial and reads what the firmware says as lines, the way a person at a serial console (or
GRBL's own ``simple_stream.py``) would: send a line, read up to its ``ok`` or ``error:N``. The
tests of the emulator use it to compare the firmware's answers with the stock firmware's. A read
returns as soon as its line came; its ceiling (:data:`~tests.helpers.WAIT_S` by default) only
keeps a firmware that never answers from hanging the test, on however loaded a machine.
"""

from __future__ import annotations

import time
from collections import deque

import serial

from cell.drivers.serial_lines import LineAssembler
from cell.emulators.grbl.firmware import GrblFirmware
from tests.helpers import WAIT_S


class GrblTerminal:
    """The host end of a :class:`GrblFirmware` for tests that check its answers line by line.

    Open it before starting the firmware to read its boot banner: pyserial flushes what arrived
    before the port was opened.
    """

    def __init__(self, firmware: GrblFirmware) -> None:
        """Open the firmware's pty as a serial port."""
        self.port = serial.serial_for_url(firmware.port, baudrate=115200, timeout=0.005)
        self._lines = LineAssembler()
        self._ready: deque[str] = deque()

    def close(self) -> None:
        """Close the port."""
        self.port.close()

    def __enter__(self) -> GrblTerminal:
        """Use in a ``with`` block."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close on leaving it."""
        self.close()

    def write(self, data: bytes) -> None:
        """Send raw bytes (realtime commands, partial lines)."""
        self.port.write(data)

    def read_until(self, last: str | tuple[str, ...], timeout_s: float = WAIT_S) -> list[str]:
        """The non-empty lines received up to and including one that starts with ``last``.

        Raises ``AssertionError`` (with what came) if none does within ``timeout_s``.
        """
        prefixes = (last,) if isinstance(last, str) else last
        got: list[str] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while self._ready:
                line = self._ready.popleft()
                if line:
                    got.append(line)
                    if line.startswith(prefixes):
                        return got
            data = self.port.read(self.port.in_waiting or 1)
            self._ready.extend(text.strip() for text in self._lines.feed(data))
        raise AssertionError(f"no line starting with {prefixes} within {timeout_s:g} s; got {got}")

    def read_for(self, seconds: float) -> list[str]:
        """Every non-empty line received within ``seconds``."""
        got: list[str] = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline or self._ready:
            while self._ready:
                line = self._ready.popleft()
                if line:
                    got.append(line)
            if time.monotonic() < deadline:
                data = self.port.read(self.port.in_waiting or 1)
                self._ready.extend(text.strip() for text in self._lines.feed(data))
        return got

    def send(self, line: str, timeout_s: float = WAIT_S) -> list[str]:
        """Send one line; return what came up to its ``ok`` or ``error:N`` (messages included)."""
        self.port.write(line.encode("ascii") + b"\n")
        return self.read_until(("ok", "error:"), timeout_s)

    def status(self, timeout_s: float = WAIT_S) -> str:
        """Send ``?`` and return the status report."""
        self.port.write(b"?")
        return self.read_until("<", timeout_s)[-1]

    def wait_until_still(self, timeout_s: float = WAIT_S) -> str:
        """Poll ``?`` until the machine is not moving; return that status report."""
        deadline = time.monotonic() + timeout_s
        while True:
            report = self.status(timeout_s)
            if not report.startswith(("<Run", "<Hold:1", "<Home", "<Jog")) or time.monotonic() > deadline:
                return report
            time.sleep(0.005)

    def reset(self, timeout_s: float = WAIT_S, settle_s: float = 0.03) -> list[str]:
        """Send a soft reset; return what came up to the banner and within ``settle_s`` after it."""
        self.port.write(b"\x18")
        got = self.read_until("Grbl ", timeout_s)
        return got + self.read_for(settle_s)
