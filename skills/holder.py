"""Attach the sticky holder that the throwing gripper takes the plane by (the paper's 3D-printed holder)."""

from __future__ import annotations

from cell.sheet.airplane_folds import HOLDER_SPOT_MM
from skills.base import DeviceSkill, Step, expect_held
from skills.cell_steps import above, move, on_sheet


class AttachHolder(DeviceSkill):
    """Pick a holder from the rack with the suction cup and press it onto the folded plane.

    A holder lost on the way (the cup reports no vacuum) is a ``holder_miss`` fault: retrying
    the skill takes the next holder from the rack.
    """

    TASKS = frozenset({"airplane"})

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}
    ACTION = "attaching holder"

    def plan(self) -> list[Step]:
        """Rack, suck, lift, carry over the plane, press down, release, lift."""
        cell = self.ctx.cell
        presser, rack = cell.presser, cell.holders
        slot = rack.slot_pose()
        spot = on_sheet(cell, HOLDER_SPOT_MM)
        return [
            move(presser, above(slot), "move above the holder rack"),
            move(presser, slot, "lower onto the next holder"),
            Step(
                "suction on",
                lambda: presser.set_suction(True),
                expect_held(
                    presser.name, "holder_miss", f"no holder on the suction cup ({rack.holders_left} left)"
                ),
            ),
            move(presser, above(slot), "lift the holder"),
            move(presser, above(spot), "carry the holder over the plane"),
            move(presser, spot, "press the holder onto the plane"),
            Step("suction off", lambda: presser.set_suction(False)),
            move(presser, above(spot), "lift clear"),
        ]
