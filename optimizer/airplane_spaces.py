"""Moved to :mod:`optimizer.spaces.airplane`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.spaces.airplane` instead.
"""

import warnings

from optimizer.spaces.airplane import (  # noqa: F401
    AIRPLANE3_NAMES,
    AIRPLANE5_NAMES,
    FEASIBLE_MM,
    FOLD_DEG_BOUNDS,
    FOLD_MM_BOUNDS,
    HALF_WIDTH_MM,
    PROJECTION_GRID,
    RELEASE_DEG_BOUNDS,
    SHEET_LENGTH_MM,
    SHEET_WIDTH_MM,
    FoldConstraint,
    airplane3,
    airplane5,
    airplane_fold_parameters,
    corner_reach_mm,
)

__all__ = [
    "AIRPLANE3_NAMES",
    "AIRPLANE5_NAMES",
    "FEASIBLE_MM",
    "FOLD_DEG_BOUNDS",
    "FOLD_MM_BOUNDS",
    "FoldConstraint",
    "HALF_WIDTH_MM",
    "PROJECTION_GRID",
    "RELEASE_DEG_BOUNDS",
    "SHEET_LENGTH_MM",
    "SHEET_WIDTH_MM",
    "airplane3",
    "airplane5",
    "airplane_fold_parameters",
    "corner_reach_mm",
]

warnings.warn(
    "optimizer.airplane_spaces moved to optimizer.spaces.airplane; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
