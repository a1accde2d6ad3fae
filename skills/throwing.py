"""Throw the plane: grasp it by its holder, swing, and let go at the design's release angle."""

from __future__ import annotations

from py_trees.ports import PortInformation

from cell.devices.handles import DeviceFault
from cell.devices.safety import Swing
from cell.sheet.airplane_folds import HOLDER_GRIP_MM, HOLDER_SPOT_MM
from skills.base import DeviceSkill, Step, expect_held
from skills.cell_steps import above, move, on_sheet
from skills.design_ports import DESIGN_PORT, build_parameters


class Throw(DeviceSkill):
    """Take the plane by its holder, move to the throwing pose, swing and release."""

    TASKS = frozenset({"airplane"})

    INPUT_PORTS = {"design": DESIGN_PORT}
    OUTPUT_PORTS = {"release_deg": PortInformation(float, required=False, description="release angle used")}
    ACTION = "throwing"

    def plan(self) -> list[Step]:
        """Open, approach the holder, grasp, lift, go to the throwing pose, swing and release."""
        cell = self.airplane_cell()
        folder = cell.folder
        self._release = build_parameters(self.ctx, self.get_input("design"))["release_deg"]
        holder = on_sheet(cell, HOLDER_SPOT_MM, height_mm=12.0)

        def released(results: list) -> DeviceFault | None:
            ok = bool(results[0])
            return None if ok else DeviceFault("throw", folder.name, "swing finished with nothing released")

        return [
            Step("open gripper", lambda: folder.set_gripper(False)),
            move(folder, above(holder), "move above the holder"),
            move(folder, holder, "lower onto the holder"),
            Step(
                "grasp the holder",
                lambda: folder.set_gripper(True, object_mm=HOLDER_GRIP_MM),
                expect_held(folder.name, "holder_miss", "no holder to grasp on the plane"),
            ),
            move(folder, above(holder, 120.0), "lift the plane"),
            move(folder, cell.throw_pose, "move to the throwing pose"),
            Step(
                f"swing, release at {self._release:.1f} deg",
                lambda: folder.swing_and_release(self._release),
                released,
                motions=((folder, Swing(self._release)),),
            ),
        ]

    def finish(self) -> None:
        """Report the release angle."""
        self._set_output("release_deg", float(self._release))
