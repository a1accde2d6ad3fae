"""Attach the sticky holder that the throwing gripper takes the plane by (the paper's 3D-printed holder)."""

from __future__ import annotations

from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.interfaces import Arm, HolderRack
from cell.sheet.airplane_folds import HOLDER_SPOT_MM
from skills.base import DeviceSkill, Step, expect_held
from skills.cell_steps import above, move, on_sheet


class AttachHolder(DeviceSkill):
    """Pick a holder from the rack with the suction cup and press it onto the folded plane.

    A holder lost on the way (the cup reports no vacuum) is a ``holder_miss`` fault: retrying
    the skill takes the next holder from the rack. Each pick takes one off the rack's count (held
    or lost); an empty rack is a ``holders_out`` fault, which pauses the run until a person refills
    it (:data:`skills.context.STOP_THE_RUN`).
    """

    TASKS = frozenset({"airplane"})

    ACTION = "attaching holder"

    def plan(self) -> list[Step]:
        """Rack, suck, lift, carry over the plane, press down, release, lift."""
        cell = self.airplane_cell()
        presser, rack = cell.presser, cell.holders
        slot = rack.slot_pose()
        spot = on_sheet(cell, HOLDER_SPOT_MM)
        if rack.holders_left <= 0:
            empty = DeviceFault("holders_out", rack.name, "the holder rack is empty")
            return [Step("take a holder from the rack", lambda: failed_handle("take a holder", empty))]
        return [
            move(presser, above(slot), "move above the holder rack"),
            move(presser, slot, "lower onto the next holder"),
            Step(
                "suction on",
                lambda: _pick(rack, presser),
                expect_held(
                    presser.name,
                    "holder_miss",
                    f"no holder on the suction cup ({rack.holders_left - 1} left)",
                ),
            ),
            move(presser, above(slot), "lift the holder"),
            move(presser, above(spot), "carry the holder over the plane"),
            move(presser, spot, "press the holder onto the plane"),
            Step("suction off", lambda: presser.set_suction(False)),
            move(presser, above(spot), "lift clear"),
        ]


def _pick(rack: HolderRack, presser: Arm) -> CommandHandle:
    """Switch the cup on at the rack: the holder under it leaves the rack's count, held or not."""
    rack.take_one()
    return presser.set_suction(True)
