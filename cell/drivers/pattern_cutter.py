"""The gripper cell's cutter on a GRBL drag-knife plotter: a design in, its cut pattern out on the mat.

The cell's :class:`~cell.devices.interfaces.Cutter` takes a design; the GRBL driver
(:class:`~cell.drivers.grbl_cutter.GrblCutter`) takes G-code lines. :class:`PatternCutter` is
the step between them: the design's cut pattern (:func:`cell.sheet.cut_pattern.cut_paths`)
becomes G-code with the cell file's knife, feed and sheet origin
(:func:`cell.sheet.cut_pattern.to_gcode`), which the driver checks line by line the way GRBL
would and streams. Nothing else is added: the G-code a trial's cut sends is exactly the one
those two functions write for its design, so a run's record (``cut.svg``, ``cut.png``) and the
cut agree.

:meth:`PatternCutter.recover` is the driver's way out of an alarm lock (soft reset, ``$X`` or
``$H``), for the tree's recovery branch; a cutter that boots locked refuses its first cut with
``cutter_locked`` and that branch unlocks it.

In a cell whose arms (or some of them) are simulated, the sheet the real cutter cut must also
appear on the simulated mat: ``check_mat`` is asked before each cut (it raises the fault that
refuses it) and ``on_sheet_cut`` is told each design cut, as the IPP feeder's ``on_sheet_fed``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cell.devices.handles import CommandHandle, DeviceFault, HandleState, failed_handle
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.grbl_cutter import GrblCutter
from cell.sheet.cut_pattern import cut_paths, to_gcode
from optimizer.spaces.design_space import DesignError


@dataclass(frozen=True)
class KnifeSettings:
    """How a design's pattern is cut: the knife's heights and feeds, and where the sheet lies on the mat."""

    feed_mm_min: float = 600.0  #: cutting feed
    plunge_mm_min: float = 120.0  #: knife-down feed
    up_z_mm: float = 3.0  #: knife up, for travel
    down_z_mm: float = -0.3  #: knife down, through the sheet
    sheet_origin_mm: tuple[float, float] = (0.0, 0.0)  #: the sheet's lower-left corner, cutter coordinates


class PatternCutter:
    """A :class:`~cell.devices.interfaces.Cutter` that cuts each design's pattern on a GRBL plotter."""

    def __init__(
        self,
        name: str,
        grbl: GrblCutter,
        knife: KnifeSettings,
        *,
        check_mat: Callable[[], None] | None = None,
        on_sheet_cut: Callable[[dict[str, float]], None] | None = None,
    ) -> None:
        """Cut through ``grbl`` with ``knife``; ``check_mat``/``on_sheet_cut`` tie it to a simulated mat."""
        self.name = name
        self.grbl = grbl
        self.knife = knife
        self.check_mat = check_mat
        self.on_sheet_cut = on_sheet_cut
        self.address = f"grbl at {grbl.port}"
        self.cuts = 0  #: sheets cut since construction
        self.last_gcode: list[str] = []  #: the G-code of the newest cut

    # -- lifecycle --------------------------------------------------------------------------------

    def open(self) -> None:
        """Connect and wake GRBL; DeviceOpenError naming the port if it does not answer.

        A controller in alarm lock opens (the driver logs it): the first cut is refused with
        ``cutter_locked`` and the tree's recovery unlocks it.
        """
        try:
            self.grbl.open()
        except DeviceFault as fault:
            raise DeviceOpenError(self.name, self.grbl.port, fault.message) from None

    def close(self) -> None:
        """Halt a job in progress and close the port (never raises)."""
        self.grbl.close()

    def describe(self) -> dict[str, Any]:
        """What GRBL says of itself now, for ``paperbot cell check --connect``."""
        handle = self.grbl.status()
        while handle.poll() is HandleState.PENDING:
            time.sleep(0.005)
        state = handle.result.state if handle.state is HandleState.DONE else None
        error = "" if handle.fault is None else f"not answering: {handle.fault.message}"
        if self.grbl.locked:
            error = f"alarm lock ({self.grbl.lock_reason}): the run's recovery unlocks it"
        return {"version": self.grbl.version or "", "state": state, "error": error}

    # -- commands ---------------------------------------------------------------------------------

    def gcode_for(self, design: dict[str, float]) -> list[str]:
        """The G-code lines that cut ``design`` with these knife settings (raises DesignError if infeasible)."""
        k = self.knife
        return to_gcode(
            cut_paths(design),
            feed_mm_min=k.feed_mm_min,
            plunge_mm_min=k.plunge_mm_min,
            safe_z_mm=k.up_z_mm,
            cut_z_mm=k.down_z_mm,
            origin_mm=k.sheet_origin_mm,
        )

    def cut(self, design: dict[str, float]) -> CommandHandle:
        """Cut ``design``'s pattern; the result is True once GRBL is idle after the last line.

        Fails at once (nothing sent) with ``cut_rejected`` for a design with no pattern or G-code
        GRBL would refuse, with ``cutter_locked`` while GRBL is in its alarm lock, or with the
        fault ``check_mat`` raises; otherwise with the driver's faults (``cut_failed``,
        ``cutter_timeout``, ``cutter_disconnected``...). Cancelling halts the knife.
        """
        description = f"{self.name} cut"
        try:
            lines = self.gcode_for(design)
        except DesignError as exc:
            return failed_handle(
                description, DeviceFault("cut_rejected", self.name, f"no cut pattern: {exc}")
            )
        if self.check_mat is not None:
            try:
                self.check_mat()
            except DeviceFault as fault:
                return failed_handle(description, fault)
        self.last_gcode = lines
        inner = self.grbl.cut(lines)
        cut_design = dict(design)

        def poll(handle: CommandHandle) -> None:
            state = inner.poll()
            if state is HandleState.PENDING:
                handle.set_progress(inner.progress)
            elif state is HandleState.FAILED:
                assert inner.fault is not None
                handle.fail(inner.fault)
            elif state is HandleState.DONE:
                self.cuts += 1
                if self.on_sheet_cut is not None:
                    try:
                        self.on_sheet_cut(cut_design)
                    except DeviceFault as fault:
                        handle.fail(fault)
                        return
                handle.succeed(True)

        return CommandHandle(description, poll_hook=poll, cancel_hook=lambda _: inner.cancel())

    def recover(self) -> CommandHandle:
        """Bring GRBL out of an alarm lock or a stuck state to ``Idle`` (see :meth:`GrblCutter.recover`)."""
        return self.grbl.recover()
