"""Simulated peripherals of the airplane cell (feeder, holder rack) on the simulated clock.

Each command returns a :class:`~cell.devices.handles.CommandHandle` whose completion time is set
from the device's speed (stated below) and is resolved when a poll finds the simulated clock
past it; its physical effect is then applied to the :class:`~cell.sim.world.AirplaneWorld`.
Faults are drawn by a :class:`~cell.sim.faults.FaultInjector`. The arms are
:class:`cell.sim.arm.SimArm`. Durations are chosen so that one airplane trial takes about the
paper's 100 s.

Timing coefficients (simulated seconds):
- sheet feed 20 s (an inkjet printer printing a blank page).

The cameras are :class:`cell.sim.cameras.SimCameras`. A cell file may set other durations
(``feed_s``, and the cameras' ``background_s``, ``locate_s``), e.g. for a
quick dry run of real arms beside simulated peripherals, where the cell runs on the wall clock.
"""

from __future__ import annotations

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault
from cell.sim.faults import FaultInjector
from cell.sim.timing import TimedCommand
from cell.sim.world import AirplaneWorld

FEED_S = 20.0


class SimFeeder:
    """The printer feeding blank sheets."""

    def __init__(
        self, name: str, clock: Clock, world: AirplaneWorld, faults: FaultInjector, feed_s: float = FEED_S
    ) -> None:
        """A feeder that puts sheets into ``world``, one every ``feed_s`` seconds."""
        self.name = name
        self.feed_s = feed_s
        self.clock = clock
        self.world = world
        self.faults = faults
        self.sheets_fed = 0

    def feed_sheet(self) -> CommandHandle:
        """Feed one sheet (``feed_s``); a misfeed fails at the end of the feed."""
        description = f"{self.name} feed sheet"
        fail_at = None
        if self.faults.happens("misfeed"):
            fail_at = (1.0, DeviceFault("misfeed", self.name, "no sheet reached the table"), None)

        def deliver() -> bool:
            if not self.world.deliver_sheet():
                raise DeviceFault(
                    "table_occupied", self.name, "the table is not clear: a sheet is already there"
                )
            self.sheets_fed += 1
            return True

        return TimedCommand(self.clock, description, self.feed_s, deliver, fail_at).handle
