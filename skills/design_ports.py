"""Reading the trial's design from a port, in the build parameters the cell needs."""

from __future__ import annotations

from enum import StrEnum

from py_trees.ports import PortInformation

from optimizer.spaces.airplane import airplane_fold_parameters
from skills.context import SkillContext


class Side(StrEnum):
    """A wing of the plane (py_trees checks port values with isinstance, so an enum, not a Literal)."""

    LEFT = "left"
    RIGHT = "right"


DESIGN_PORT = PortInformation(dict, required=True, description="the trial's design, {parameter: value}")
SIDE_PORT = PortInformation(Side, required=True, description="which wing: left or right")


def build_parameters(ctx: SkillContext, design: dict[str, float]) -> dict[str, float]:
    """The airplane5 build values (both folds and the release angle) for a design of the run's space."""
    z = ctx.space.validate(design)
    return airplane_fold_parameters(ctx.space_name, z)
