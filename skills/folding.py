"""Folding skills: fold one wing by laying a corner onto its target, press the crease flat.

A fold is made the way the paper's cell makes it: the parallel gripper grasps the sheet's top
corner, carries it over and lays it down at the point that is its mirror image across the
desired crease line, then the presser arm runs along the crease. The corner target and the
crease segment come from the design's fold parameters (:mod:`cell.sheet.airplane_folds`).
"""

from __future__ import annotations

from cell.devices.interfaces import Pose
from cell.sheet.airplane_folds import corner_position, corner_target, crease_segment
from skills.base import DeviceSkill, Step, expect_held
from skills.cell_steps import above, move, on_sheet
from skills.design_ports import DESIGN_PORT, SIDE_PORT, build_parameters

LIFT_MM = 60.0


def _fold_values(build: dict[str, float], side: str) -> tuple[float, float]:
    return build[f"{side}_fold_mm"], build[f"{side}_fold_deg"]


class Fold(DeviceSkill):
    """Fold one wing: grasp its top corner, lay it on the target, release (crease not yet pressed)."""

    TASKS = frozenset({"airplane"})

    INPUT_PORTS = {"side": SIDE_PORT, "design": DESIGN_PORT}
    ACTION = "folding"

    def action_label(self) -> str:
        """``"folding {side} wing"``, the side from the ``side`` port."""
        return f"folding {self.get_input('side')} wing"

    def plan(self) -> list[Step]:
        """Open, approach the corner, grasp, lift, carry over the target, lay down, release, retreat."""
        cell, side = self.airplane_cell(), self.get_input("side")
        pos_mm, angle_deg = _fold_values(build_parameters(self.ctx, self.get_input("design")), side)
        folder = cell.folder
        corner = on_sheet(cell, corner_position(side))
        target = on_sheet(cell, corner_target(side, pos_mm, angle_deg))
        midway = Pose((corner.x + target.x) / 2, (corner.y + target.y) / 2, cell.table_z_mm + LIFT_MM)
        return [
            Step("open gripper", lambda: folder.set_gripper(False)),
            move(folder, above(corner), "move above the corner"),
            move(folder, corner, "lower onto the corner"),
            Step(
                "close gripper on the corner",
                lambda: folder.set_gripper(True),
                expect_held(
                    folder.name, "fold_slip", f"{side} corner not grasped (gripper closed on nothing)"
                ),
            ),
            move(folder, midway, "lift the corner over"),
            move(folder, above(target, 5.0), "carry the corner above its target"),
            move(folder, target, "lay the corner on its target"),
            Step("release the corner", lambda: folder.set_gripper(False)),
            move(folder, above(target), "retreat"),
        ]


class PressCrease(DeviceSkill):
    """Press one wing's crease flat with the soft presser tool, end to end."""

    TASKS = frozenset({"airplane"})

    INPUT_PORTS = {"side": SIDE_PORT, "design": DESIGN_PORT}
    ACTION = "pressing"

    def action_label(self) -> str:
        """``"pressing {side} crease"``, the side from the ``side`` port."""
        return f"pressing {self.get_input('side')} crease"

    def plan(self) -> list[Step]:
        """Approach one end of the crease, lower, stroke to the other end, lift."""
        cell, side = self.airplane_cell(), self.get_input("side")
        pos_mm, angle_deg = _fold_values(build_parameters(self.ctx, self.get_input("design")), side)
        start_xy, end_xy = crease_segment(side, pos_mm, angle_deg)
        presser = cell.presser
        start, end = on_sheet(cell, start_xy), on_sheet(cell, end_xy)
        return [
            move(presser, above(start), "move above the crease"),
            move(presser, start, "lower the presser"),
            move(presser, end, "press along the crease", speed_mm_s=80.0),
            move(presser, above(end), "lift the presser"),
        ]
