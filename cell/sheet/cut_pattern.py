"""The cut pattern of a kirigami gripper: vector paths in mm, and what a cutter takes (SVG, PNG, G-code).

Use :func:`cut_paths` to turn a gripper4 design into a :class:`CutPattern`, then :func:`to_svg`
(a vector file for the run record or a vector cutter), :func:`render_png` (what the paper's Cricut
Maker 3 took: an image of black cut lines on white) or :func:`to_gcode` (a GRBL drag-knife
plotter, which unlike the Cricut speaks an open protocol: the ``grbl_cutter`` of a cell file).
The pattern is kept as vector paths in mm, so every output records exactly what was cut.

Frame: the square sheet as it lies on the cutter's mat, axis-aligned, in mm: origin at its
lower-left corner, ``X`` to the right, ``Y`` up, the sheet ``[0, 76.2] x [0, 76.2]``. The
diamond frame of :mod:`cell.sheet.gripper_cuts` (``x`` the pulling diagonal, ``y`` the cross
diagonal, origin at the centre) maps onto it as ``X = 38.1 + (x - y) / sqrt(2)``,
``Y = 38.1 + (x + y) / sqrt(2)``: the arms grasp the lower-left and upper-right corners, and the
cuts run parallel to the diagonal from the lower-right to the upper-left corner.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import cv2
import numpy as np

from cell.sheet.gripper_cuts import GRIPPER4_NAMES, SHEET_SIDE_MM, cut_segments
from optimizer.spaces.gripper import gripper4

Point = tuple[float, float]

#: Line width of the drawn cuts (SVG stroke and PNG lines), mm: about a drag knife's kerf.
LINE_WIDTH_MM = 0.2
#: G-code defaults for a drag knife in 120 g/m^2 paper on a sticky mat.
SAFE_Z_MM = 3.0  #: knife up: clear of the sheet
CUT_Z_MM = -0.3  #: knife down: through the paper (0.14 mm) into the mat's adhesive layer
FEED_MM_MIN = 600.0  #: cutting feed
PLUNGE_MM_MIN = 120.0  #: knife-down feed


@dataclass(frozen=True)
class CutPath:
    """One polyline to cut: its name, its points (mm, sheet frame) and whether it closes on itself."""

    name: str
    points: tuple[Point, ...]
    closed: bool = False


@dataclass(frozen=True)
class CutPattern:
    """What to cut for one design: the four cuts, then the sheet's outline (mm, sheet frame).

    ``paths`` is in cutting order: the cuts first, the outline last, so the sheet stays held by
    the mat until everything inside it is cut.
    """

    paths: tuple[CutPath, ...]
    side_mm: float
    design: tuple[tuple[str, float], ...]  #: the gripper4 values it was made from

    @property
    def cuts(self) -> tuple[CutPath, ...]:
        """The four cuts (without the outline)."""
        return tuple(p for p in self.paths if p.name != "outline")

    @property
    def outline(self) -> CutPath:
        """The sheet's outline (a closed square)."""
        return next(p for p in self.paths if p.name == "outline")


def to_sheet_frame(x: float, y: float, side_mm: float = SHEET_SIDE_MM) -> Point:
    """A point of the diamond frame (mm, centre origin, ``x`` the pulling diagonal) in the sheet frame."""
    h = side_mm / 2.0
    return (h + (x - y) / math.sqrt(2.0), h + (x + y) / math.sqrt(2.0))


def cut_paths(design: Mapping[str, float]) -> CutPattern:
    """The cut pattern of a gripper4 design; raises :class:`optimizer.spaces.design_space.DesignError` if infeasible."""
    values = gripper4().validate(design)
    paths = [
        CutPath(name, tuple(to_sheet_frame(x, y) for x, y in segment))
        for name, segment in cut_segments(values).items()
    ]
    s = SHEET_SIDE_MM
    paths.append(CutPath("outline", ((0.0, 0.0), (s, 0.0), (s, s), (0.0, s), (0.0, 0.0)), closed=True))
    return CutPattern(
        paths=tuple(paths),
        side_mm=s,
        design=tuple((n, float(v)) for n, v in zip(GRIPPER4_NAMES, values, strict=True)),
    )


def to_svg(pattern: CutPattern) -> str:
    """The pattern as an SVG document in mm (``width``/``height`` in mm, ``viewBox`` in mm, ``Y`` down).

    One ``<path>`` per cut path, named by its ``id``; black strokes, no fill.
    """
    s = pattern.side_mm

    def fmt(v: float) -> str:
        return f"{v:.4f}".rstrip("0").rstrip(".")

    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{fmt(s)}mm" height="{fmt(s)}mm" '
        f'viewBox="0 0 {fmt(s)} {fmt(s)}">',
        "  <title>PaperBot kirigami gripper: "
        + ", ".join(f"{n} = {v:.2f}" for n, v in pattern.design)
        + "</title>",
    ]
    for path in pattern.paths:
        pts = path.points[:-1] if path.closed else path.points
        d = " ".join(f"{'M' if i == 0 else 'L'} {fmt(x)} {fmt(s - y)}" for i, (x, y) in enumerate(pts)) + (
            " Z" if path.closed else ""
        )
        lines.append(
            f'  <path id={quoteattr("cut-" + path.name.replace("_", "-"))} d="{d}" fill="none" '
            f'stroke="black" stroke-width="{fmt(LINE_WIDTH_MM)}"/>'
        )
    lines.append("</svg>")
    return "\n".join(lines) + "\n"


def pixel_of(point: Point, size_px: int, side_mm: float = SHEET_SIDE_MM) -> tuple[int, int]:
    """``(column, row)`` of a sheet-frame point in a ``size_px`` square image of the sheet (row 0 at the top)."""
    x, y = point
    scale = (size_px - 1) / side_mm
    return int(round(x * scale)), int(round((side_mm - y) * scale))


def render_png(pattern: CutPattern, path: str | Path, dpi: int = 300) -> np.ndarray:
    """Draw the pattern as the Cricut takes it, write it to ``path`` and return the image.

    A white square image of the sheet, ``round(side / 25.4 * dpi)`` pixels a side (900 at
    300 dpi), with every cut path and the outline drawn in black, ``LINE_WIDTH_MM`` wide (at
    least one pixel). The image is 8-bit grey with the physical size in its pixel count.
    """
    if dpi <= 0:
        raise ValueError(f"dpi must be positive, got {dpi}")
    size = int(round(pattern.side_mm / 25.4 * dpi))
    image = np.full((size, size), 255, dtype=np.uint8)
    thickness = max(1, int(round(LINE_WIDTH_MM / 25.4 * dpi)))
    for p in pattern.paths:
        pts = np.array([pixel_of(q, size, pattern.side_mm) for q in p.points], dtype=np.int32)
        cv2.polylines(image, [pts.reshape(-1, 1, 2)], p.closed, 0, thickness, cv2.LINE_8)
    target = Path(path)
    if not cv2.imwrite(str(target), image):
        raise OSError(f"could not write the cut image to {target}")
    return image


def to_gcode(
    pattern: CutPattern,
    feed_mm_min: float = FEED_MM_MIN,
    plunge_mm_min: float = PLUNGE_MM_MIN,
    safe_z_mm: float = SAFE_Z_MM,
    cut_z_mm: float = CUT_Z_MM,
    origin_mm: Point = (0.0, 0.0),
) -> list[str]:
    """G-code lines (no line endings) for a GRBL drag-knife cutter: the cuts, then the outline.

    ``G21`` (mm), ``G90`` (absolute), the knife raised to ``safe_z_mm`` for every ``G0`` travel
    and lowered to ``cut_z_mm`` at ``plunge_mm_min`` before each ``G1`` cut at ``feed_mm_min``;
    the sheet's lower-left corner at ``origin_mm`` on the machine (where it lies on the mat).
    Ends with the knife up, back at the origin, ``M2``. Comments are in parentheses (GRBL drops
    them). Blade-offset compensation of the drag knife is left to the cutter's own settings: the
    cuts are straight and the outline's corners only round by the offset (about 0.25 mm).
    """
    ox, oy = origin_mm

    def xy(p: Point) -> str:
        return f"X{p[0] + ox:.3f} Y{p[1] + oy:.3f}"

    lines = [
        "(PaperBot kirigami gripper: " + ", ".join(f"{n} {v:.2f}" for n, v in pattern.design) + ")",
        "G21",
        "G90",
        f"G0 Z{safe_z_mm:.3f}",
    ]
    for path in pattern.paths:
        lines.append(f"({path.name})")
        lines.append(f"G0 {xy(path.points[0])}")
        lines.append(f"G1 Z{cut_z_mm:.3f} F{plunge_mm_min:.0f}")
        for i, p in enumerate(path.points[1:]):
            lines.append(f"G1 {xy(p)}" + (f" F{feed_mm_min:.0f}" if i == 0 else ""))
        lines.append(f"G0 Z{safe_z_mm:.3f}")
    lines.append(f"G0 {xy((0.0, 0.0))}")
    lines.append("M2")
    return lines
