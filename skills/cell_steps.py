"""Small step builders shared by the skills: poses on the sheet, moves from above, homing."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from cell.devices.cells import AirplaneCell
from cell.devices.interfaces import Arm, Pose
from cell.devices.safety import Home, MoveTo
from skills.base import Step

APPROACH_MM = 40.0


def above(pose: Pose, height_mm: float = APPROACH_MM) -> Pose:
    """The same pose ``height_mm`` higher."""
    return Pose(pose.x, pose.y, pose.z + height_mm, pose.yaw)


def on_sheet(cell: AirplaneCell, xy: tuple[float, float], height_mm: float = 0.0) -> Pose:
    """Cell-frame pose of a point given in sheet millimetres, ``height_mm`` above the table."""
    ox, oy = cell.sheet_origin_mm
    return Pose(ox + xy[0], oy + xy[1], cell.table_z_mm + height_mm)


def move(
    arm: Arm, pose: Pose, label: str, speed_mm_s: float | None = None, when: Callable[[], bool] | None = None
) -> Step:
    """A step moving ``arm`` to ``pose`` (only if ``when`` says so, see :attr:`Step.when`)."""
    return moves(label, (arm, pose, speed_mm_s), when=when)


def moves(
    label: str, *targets: tuple[Arm, Pose, float | None], when: Callable[[], bool] | None = None
) -> Step:
    """A step moving several arms at once, each ``(arm, pose, speed_mm_s or None)``."""
    motions = tuple((arm, MoveTo(pose, speed)) for arm, pose, speed in targets)
    return Step(
        label, lambda: [arm.move_to(m.pose, m.speed_mm_s) for arm, m in motions], motions=motions, when=when
    )


def home_all(arms: Sequence[Arm], label: str) -> Step:
    """A step homing every arm of ``arms`` together (clears controller errors, then parks)."""
    return Step(label, lambda: [arm.home() for arm in arms], motions=tuple((arm, Home()) for arm in arms))
