"""Arm recovery: clear controller errors and park both arms."""

from __future__ import annotations

from skills.base import DeviceSkill, Step
from skills.cell_steps import home_all


class HomeArms(DeviceSkill):
    """Clear any arm error and move both arms to their park poses, together."""

    ACTION = "homing arms"

    def plan(self) -> list[Step]:
        """One step with both arms homing at once."""
        return [home_all(self.ctx.cell.arms, "home both arms")]
