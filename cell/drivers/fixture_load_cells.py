"""The pull-test fixture's load cells as the gripper cell sees them, over the HX711 serial driver.

:class:`~cell.drivers.load_cells.SerialLoadCells` is the driver (strict line parsing, board-clock
timing, tare, rate checks); :class:`FixtureLoadCells` gives it the cell's
:class:`~cell.devices.interfaces.LoadCells` face and lifecycle: a tare of the cell file's
length, ``open()`` refusing with a one-line :class:`~cell.devices.lifecycle.DeviceOpenError`
naming the port, and ``describe()`` for ``paperbot cell check --connect``. Each side's
calibration (counts per newton from a known weight) comes from the cell file; the zero offsets
are re-measured by every tare, as the paper tares before each pull test.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from cell.devices.handles import CommandHandle, DeviceFault, HandleState
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.load_cells import SerialLoadCells


class FixtureLoadCells:
    """A :class:`~cell.devices.interfaces.LoadCells` over an HX711 board on a serial port."""

    def __init__(self, name: str, driver: SerialLoadCells, tare_s: float = 0.5) -> None:
        """The fixture's cells read through ``driver``; each tare averages ``tare_s`` of board time."""
        self.name = name
        self.driver = driver
        self.tare_s = tare_s
        self.address = f"hx711 at {driver.port}"

    def open(self) -> None:
        """Open the port and wait for the board's first valid sample; DeviceOpenError if none comes."""
        try:
            self.driver.open()
        except DeviceFault as fault:
            raise DeviceOpenError(self.name, self.driver.port, fault.message) from None

    def close(self) -> None:
        """Stop reading and close the port (never raises)."""
        self.driver.close()

    def describe(self, samples: int = 16) -> dict[str, Any]:
        """A short recording (``samples`` samples): the board's sample rate and each cell's reading now.

        For ``paperbot cell check --connect``: the rate shows the RATE pin (80 Hz, not 10), the
        readings (newtons, with the cell file's calibration and zero) show a cell that is
        unplugged or mis-calibrated before a run relies on it.
        """
        handle = self.driver.record(samples)
        while handle.poll() is HandleState.PENDING:
            time.sleep(0.005)
        if handle.fault is not None:
            return {"state": None, "error": f"no recording: {handle.fault.message}"}
        t, left, right = handle.result
        rate = (len(t) - 1) / float(t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float("nan")
        stats = self.driver.stats
        return {
            "version": "",
            "state": f"{rate:.1f} Hz, left {float(np.mean(left)):+.3f} N, right {float(np.mean(right)):+.3f} N",
            "error": f"{stats.rejected} line(s) rejected, the last: {stats.last_reject}"
            if stats.rejected
            else "",
        }

    def tare(self) -> CommandHandle:
        """Zero both cells from ``tare_s`` of samples; the result is the new offsets in counts."""
        return self.driver.tare(self.tare_s)

    def record(self, n_samples: int = 240) -> CommandHandle:
        """Record the next ``n_samples`` samples; the result is ``(t_s, left_n, right_n)`` in newtons."""
        return self.driver.record(n_samples)
