"""A dry-run arm: the :class:`cell.devices.interfaces.Arm` protocol, moving nothing and logging everything.

Each command is logged (logger ``paperbot_dryrun``, and :attr:`ChatterboxArm.commands`) with what
it would do and how long it would take at the entry's speed, and succeeds at once. It has no
sensor: a close of the gripper or the cup answers None ("cannot tell"), so the skills carry on
with "assumed held: no sensor". In a cell with simulated peripherals (the example cell file) the
factory couples it to the simulated world like any real arm, so the simulated sheet is folded
and thrown where the dry-run arm says it went.
"""

from __future__ import annotations

import logging
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from cell.config import WorkspaceConfig
from cell.devices.handles import CommandHandle, done_handle
from cell.devices.interfaces import Pose
from cell.factory import CellParts

log = logging.getLogger("paperbot_dryrun")

#: How long the dry-run tool takes to close or open, or to switch the cup (s), for the log.
TOOL_ACTION_S = 0.5
#: The planned throwing swing's duration (s), for the log.
SWING_S = 1.0


class DryRunArmConfig(BaseModel):
    """An arm that moves nothing: every command is logged with its planned duration and succeeds."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["dryrun_arm"]
    tool: Literal["gripper", "presser"]
    park: tuple[float, float, float]
    speed_mm_s: float = Field(150.0, gt=0.0, le=1000.0, description="the speed its moves are planned at")
    workspace: WorkspaceConfig = WorkspaceConfig()


class ChatterboxArm:
    """The dry-run arm (``name``, tool ``tool``), parked at ``park``, planning moves at ``speed_mm_s``."""

    def __init__(self, name: str, tool: str, park: Pose, speed_mm_s: float) -> None:
        """An arm at its park pose with an empty command log."""
        self.name = name
        self.tool = tool
        self.park = park
        self.speed_mm_s = speed_mm_s
        self.pose = park
        self.commands: list[str] = []  #: every command, as logged

    def _say(self, description: str, planned_s: float, result: Any = None) -> CommandHandle:
        line = f"{self.name}: {description}, planned {planned_s:.2f} s"
        self.commands.append(line)
        log.info(line)
        return done_handle(f"{self.name} {description}", result)

    def move_to(self, pose: Pose, speed_mm_s: float | None = None) -> CommandHandle:
        """Log the move and its duration at the given (or the entry's) speed."""
        distance = self.pose.distance_to(pose)
        planned = distance / (speed_mm_s or self.speed_mm_s)
        self.pose = pose
        where = f"({pose.x:.1f}, {pose.y:.1f}, {pose.z:.1f}, yaw {pose.yaw:.1f})"
        return self._say(f"move to {where}, {distance:.1f} mm", planned)

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        """Log the close or open; a close cannot tell whether anything is held (None)."""
        return self._say(f"gripper {'close' if closed else 'open'}", TOOL_ACTION_S, None if closed else False)

    def set_suction(self, on: bool) -> CommandHandle:
        """Log the cup switching; switched on it cannot tell whether anything is held (None)."""
        return self._say(f"suction {'on' if on else 'off'}", TOOL_ACTION_S, None if on else False)

    def swing_and_release(self, release_deg: float) -> CommandHandle:
        """Log the throw; it "releases" as planned."""
        return self._say(f"throw, release at {release_deg:.1f} deg", SWING_S, True)

    def home(self) -> CommandHandle:
        """Log the move back to the park pose."""
        planned = self.pose.distance_to(self.park) / self.speed_mm_s
        self.pose = self.park
        return self._say("home", planned)

    def halt(self) -> None:
        """Nothing moves: log it."""
        self.commands.append(f"{self.name}: halt")
        log.info("%s: halt", self.name)

    @property
    def error_code(self) -> int:
        """A dry-run arm has no controller error."""
        return 0


def build_dryrun_arm(role: str, config: DryRunArmConfig, parts: CellParts) -> ChatterboxArm:
    """The builder paperbot's factory calls for a ``dryrun_arm`` entry (it adds the safety guard)."""
    return ChatterboxArm(role, config.tool, Pose(*config.park), config.speed_mm_s)
