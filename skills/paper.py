"""Paper handling skills: load a blank sheet from the printer, discard a spoiled one into the bin."""

from __future__ import annotations

from cell.sheet.airplane_folds import SHEET_LENGTH_MM, SHEET_WIDTH_MM
from skills.base import DeviceSkill, Step, expect_held
from skills.cell_steps import above, move, on_sheet


class LoadPaper(DeviceSkill):
    """Feed one blank sheet onto the folding table (fails on a misfeed; retry to load another)."""

    TASKS = frozenset({"airplane"})

    ACTION = "loading paper"

    def plan(self) -> list[Step]:
        """One step: the printer feeds a sheet."""
        feeder = self.airplane_cell().feeder
        return [
            Step("feed a blank sheet", feeder.feed_sheet, expect_held(feeder.name, "misfeed", "no sheet fed"))
        ]


class DiscardSheet(DeviceSkill):
    """Lift whatever sheet is on the table with the suction cup and drop it in the bin.

    Succeeds without carrying anything when the cup finds no sheet, so it is safe as a first
    recovery step and at the start of a run.
    """

    TASKS = frozenset({"airplane"})

    ACTION = "discarding sheet"

    def plan(self) -> list[Step]:
        """Empty the cup over the bin, approach the sheet, suck, carry it to the bin, release."""
        cell = self.airplane_cell()
        presser = cell.presser
        grip_point = on_sheet(cell, (SHEET_WIDTH_MM * 0.5, SHEET_LENGTH_MM * 0.3))
        self._picked: bool | None = None  # whether the cup found a sheet: None until it has tried

        def picked(results: list) -> None:
            self._picked = bool(results[0])

        def carrying() -> bool:  # until the cup has tried, the script is as if it finds a sheet
            return self._picked is not False

        def found_none() -> bool:  # nothing on the table: switch off and lift clear instead of carrying
            return self._picked is False

        return [
            move(presser, cell.bin_pose, "move over the bin"),
            Step(
                "suction off over the bin (drops a holder left on the cup)",
                lambda: presser.set_suction(False),
            ),
            move(presser, above(grip_point), "move above the sheet"),
            move(presser, grip_point, "lower the suction cup"),
            Step("suction on", lambda: presser.set_suction(True), after=picked),
            move(presser, above(grip_point, 80.0), "lift the sheet", when=carrying),
            move(presser, cell.bin_pose, "carry to the bin", when=carrying),
            Step("suction off", lambda: presser.set_suction(False), when=carrying),
            Step("suction off", lambda: presser.set_suction(False), when=found_none),
            move(presser, above(grip_point), "lift clear", when=found_none),
        ]

    def finish(self) -> None:
        """Say whether a sheet was discarded."""
        self.feedback_message = "sheet discarded" if self._picked else "no sheet on the table"
