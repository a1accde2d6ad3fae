"""Moved to :mod:`optimizer.spaces.gripper`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.spaces.gripper` instead.
"""

import warnings

from optimizer.spaces.gripper import (  # noqa: F401
    CUT_REACH_MM,
    EDGE_MARGIN_MM,
    FEASIBLE_MM,
    GRIPPER4_HIGH,
    GRIPPER4_LOW,
    GRIPPER4_NAMES,
    HALF_DIAGONAL_MM,
    SHEET_SIDE_MM,
    GripperCutConstraint,
    gripper4,
)

__all__ = [
    "CUT_REACH_MM",
    "EDGE_MARGIN_MM",
    "FEASIBLE_MM",
    "GRIPPER4_HIGH",
    "GRIPPER4_LOW",
    "GRIPPER4_NAMES",
    "GripperCutConstraint",
    "HALF_DIAGONAL_MM",
    "SHEET_SIDE_MM",
    "gripper4",
]

warnings.warn(
    "optimizer.gripper_space moved to optimizer.spaces.gripper; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
