"""Simulated peripherals of the gripper cell: the cutter and the two load cells, on the simulated clock.

Timing coefficients (simulated seconds): a cut takes ``CUT_S`` (a drag-knife plotter cutting a
3 inch sheet, loading it from its stock included), a recovery of the cutter ``RECOVER_S`` (a
controller's soft reset and unlock), a tare ``TARE_S``, and a recording its samples at 80 Hz. Faults: ``cut_fail`` tears the sheet (the cut handle fails, the torn sheet is
left on the mat and must be discarded), ``loadcell_timeout`` silences the cells part-way
through a recording.
"""

from __future__ import annotations

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault
from cell.sim.faults import FaultInjector
from cell.sim.gripper_world import GripperWorld
from cell.sim.timing import TimedCommand

CUT_S = 45.0
RECOVER_S = 2.5
TARE_S = 0.5
SAMPLE_RATE_HZ = 80.0


class SimCutter:
    """A cutter that takes a fresh sheet from its stock and cuts the design's pattern."""

    def __init__(self, name: str, clock: Clock, world: GripperWorld, faults: FaultInjector) -> None:
        """A cutter putting its cut sheets on ``world``'s mat."""
        self.name = name
        self.clock = clock
        self.world = world
        self.faults = faults
        self.cuts = 0
        self.recoveries = 0

    def cut(self, design: dict[str, float]) -> CommandHandle:
        """Cut one sheet (``CUT_S``); refused while the mat still holds a sheet."""
        description = f"{self.name} cut"
        if not self.world.mat_is_clear():
            handle = CommandHandle(description)
            handle.fail(
                DeviceFault("mat_occupied", self.name, "a sheet is still on the mat: take it off first")
            )
            return handle
        torn = self.faults.happens("cut_fail")
        fail_at = None
        if torn:
            fault = DeviceFault("cut_failed", self.name, "the knife tore the sheet")
            fail_at = (1.0, fault, lambda: self.world.sheet_cut(design, torn=True))

        def done() -> bool:
            self.world.sheet_cut(design, torn=False)
            self.cuts += 1
            return True

        return TimedCommand(self.clock, description, CUT_S, done, fail_at).handle

    def recover(self) -> CommandHandle:
        """Reset the cutter (``RECOVER_S``); the simulated cutter has no lock, so it always comes back."""
        self.recoveries += 1
        return TimedCommand(self.clock, f"{self.name} recover", RECOVER_S, lambda: True).handle


class SimLoadCells:
    """The two load cells under the fixture's object halves."""

    def __init__(self, name: str, clock: Clock, world: GripperWorld, faults: FaultInjector) -> None:
        """Cells reading ``world``'s pull tests."""
        self.name = name
        self.clock = clock
        self.world = world
        self.faults = faults

    def tare(self) -> CommandHandle:
        """Zero both cells (``TARE_S``)."""
        return TimedCommand(self.clock, f"{self.name} tare", TARE_S, lambda: (0.0, 0.0)).handle

    def record(self, n_samples: int = 240) -> CommandHandle:
        """Record ``n_samples`` at 80 Hz from now; the result is ``(t_s, left_n, right_n)``."""
        started = self.clock.now()
        fail_at = None
        if self.faults.happens("loadcell_timeout"):
            fault = DeviceFault(
                "loadcell_timeout", self.name, "no sample for 0.5 s: the serial stream went silent"
            )
            fail_at = (0.6, fault, None)

        def done() -> tuple:
            return self.world.recorded_traces(started, n_samples)

        duration = n_samples / SAMPLE_RATE_HZ
        return TimedCommand(
            self.clock, f"{self.name} record {n_samples} samples", duration, done, fail_at
        ).handle
