"""Handling the cut gripper sheet: take it off the cutter's mat, lay it on the fixture, discard it."""

from __future__ import annotations

from cell.devices.interfaces import Pose
from skills.base import DeviceSkill, Step, expect_held
from skills.cell_steps import above, move


class PickSheet(DeviceSkill):
    """The left arm takes the cut sheet off the cutter's mat."""

    TASKS = frozenset({"gripper"})

    ACTION = "picking the cut sheet"

    def plan(self) -> list[Step]:
        """Open, approach the mat, lower, close on the sheet, lift."""
        cell = self.gripper_cell()
        arm, mat = cell.left_arm, cell.mat_pose
        return [
            Step("open gripper", lambda: arm.set_gripper(False)),
            move(arm, above(mat), "move above the mat"),
            move(arm, mat, "lower onto the sheet"),
            Step(
                "grasp the sheet",
                lambda: arm.set_gripper(True),
                expect_held(arm.name, "sheet_missing", "no sheet on the mat"),
            ),
            move(arm, above(mat), "lift the sheet"),
        ]


class PlaceOnFixture(DeviceSkill):
    """The left arm carries the sheet over the fixture and lays it centred on the object."""

    TASKS = frozenset({"gripper"})

    ACTION = "placing the sheet on the fixture"

    def plan(self) -> list[Step]:
        """Carry, lower, release, lift clear."""
        cell = self.gripper_cell()
        arm, fixture = cell.left_arm, cell.fixture_pose
        return [
            move(arm, above(fixture), "carry the sheet over the fixture"),
            move(arm, fixture, "lower onto the object"),
            Step("release the sheet", lambda: arm.set_gripper(False)),
            move(arm, above(fixture), "lift clear"),
        ]


class DiscardCutSheet(DeviceSkill):
    """Put whatever sheet is on the fixture or the mat into the bin (a dropped one stays on the floor).

    Both grippers open first (letting go of any corner); the left arm then tries the fixture,
    then the mat; a grasp that closes on nothing moves on. Safe as a first recovery step.
    """

    TASKS = frozenset({"gripper"})

    ACTION = "discarding the sheet"

    def plan(self) -> list[Step]:
        """Open both, then look for the sheet on the fixture and on the mat, binning the first found."""
        cell = self.gripper_cell()
        arm = cell.left_arm
        self._found: str | None = None

        def try_at(where: str, pose: Pose) -> list[Step]:
            def grasped(results: list) -> None:
                # None: the arm cannot feel a sheet; carry it to the bin as if held (a miss costs a trip)
                if results[0] is not False and self._found is None:
                    self._found = where
                    # carry it to the bin right after lifting; skip the remaining searches
                    self._steps[self._index + 2 :] = [
                        move(arm, cell.bin_pose, "carry to the bin"),
                        Step("release into the bin", lambda: arm.set_gripper(False)),
                    ]

            return [
                move(arm, pose, f"lower onto the {where}"),
                Step(f"grasp at the {where}", lambda: arm.set_gripper(True), after=grasped),
                move(arm, above(pose), f"lift from the {where}"),
                Step("open gripper", lambda: arm.set_gripper(False)),
            ]

        return [
            Step("open both grippers", lambda: [a.set_gripper(False) for a in cell.arms]),
            move(arm, above(cell.fixture_pose), "move above the fixture"),
            *try_at("fixture", cell.fixture_pose),
            move(arm, above(cell.mat_pose), "move above the mat"),
            *try_at("mat", cell.mat_pose),
        ]

    def finish(self) -> None:
        """Say what was discarded."""
        self.feedback_message = (
            f"sheet from the {self._found} discarded" if self._found else "no sheet to discard"
        )
