"""Moved to :mod:`cell.sheet.cut_pattern`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`cell.sheet.cut_pattern` instead.
"""

import warnings

from cell.sheet.cut_pattern import (  # noqa: F401
    CUT_Z_MM,
    FEED_MM_MIN,
    LINE_WIDTH_MM,
    PLUNGE_MM_MIN,
    SAFE_Z_MM,
    CutPath,
    CutPattern,
    Point,
    cut_paths,
    pixel_of,
    render_png,
    to_gcode,
    to_sheet_frame,
    to_svg,
)

__all__ = [
    "CUT_Z_MM",
    "CutPath",
    "CutPattern",
    "FEED_MM_MIN",
    "LINE_WIDTH_MM",
    "PLUNGE_MM_MIN",
    "Point",
    "SAFE_Z_MM",
    "cut_paths",
    "pixel_of",
    "render_png",
    "to_gcode",
    "to_sheet_frame",
    "to_svg",
]

warnings.warn(
    "cell.devices.cut_pattern moved to cell.sheet.cut_pattern; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
