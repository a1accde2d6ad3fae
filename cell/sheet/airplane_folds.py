"""Geometry of the airplane folds on the sheet: what the fold parameters mean, in millimetres.

Sheet frame: the 216 x 279 mm US-letter sheet lies flat, x across its width (0 at the left
edge), y along its length (0 at the tail edge, 279 at the nose edge).

A wing fold brings one nose corner of the sheet over onto the sheet. Its crease is a straight
line that starts on the nose edge (y = 279) ``fold_mm`` in from its own long edge and runs
towards the tail at ``fold_deg`` to the long edges, swinging outwards (0: parallel to the long
edge, a strip ``fold_mm`` wide folded over its whole length; larger angles cut a shorter
triangle off the corner). This is the meaning the simulated physics uses
(:mod:`cell.sim.airplane_folding`); the classic dart's first fold, corner onto the centre line,
is ``fold_mm = 108, fold_deg = 45``.

The robot makes a fold by laying the corner on its mirror image across the crease
(:func:`corner_target`); the simulated world reads the fold back from where the corner was
laid (:func:`fold_from_crease`). Both directions are exact inverses.
"""

from __future__ import annotations

import math

SHEET_WIDTH_MM = 216.0
SHEET_LENGTH_MM = 279.0
CENTRE_X_MM = SHEET_WIDTH_MM / 2.0
HOLDER_SPOT_MM = (CENTRE_X_MM, SHEET_LENGTH_MM - 60.0)
"""Where the throwing holder is stuck on the folded plane: on the centre line, 60 mm aft of the
nose edge (the simulated physics' ``HOLDER_FROM_NOSE_MM``: where one holds a dart to throw it)."""
HOLDER_GRIP_MM = 8.0
"""How wide the 3D-printed holder is across the throwing gripper's fingers: what the gripper
closes onto to take the plane, thick enough for a real gripper to feel it held (a sheet is not)."""

_SIGN = {"left": -1.0, "right": 1.0}


def _sign(side: str) -> float:
    try:
        return _SIGN[side]
    except KeyError:
        raise ValueError(f"side must be 'left' or 'right', not {side!r}") from None


def corner_position(side: str) -> tuple[float, float]:
    """The nose corner a wing fold picks up (sheet mm)."""
    return (0.0 if _sign(side) < 0 else SHEET_WIDTH_MM), SHEET_LENGTH_MM


def crease_on_nose_edge(side: str, fold_mm: float, fold_deg: float) -> tuple[float, tuple[float, float]]:
    """The crease in the plane's own terms, the one fold geometry both frames are made from.

    Returns where the crease starts on the nose edge, as a signed distance from the centre line
    (positive towards the right edge), and its unit direction as (aft, towards the right edge)
    components. The simulated physics works in this frame (:mod:`cell.sim.airplane_folding`);
    :func:`fold_line` puts the same crease in the sheet frame.
    """
    s = _sign(side)
    a = math.radians(fold_deg)
    return s * (CENTRE_X_MM - fold_mm), (math.cos(a), s * math.sin(a))


def crease_length(side: str, fold_mm: float, fold_deg: float) -> float:
    """Length (mm) of the crease on the sheet, from the nose edge to where it leaves the sheet.

    It leaves through the tail edge or through a long edge, whichever it meets first: its own
    long edge ``fold_mm`` away when it swings outwards, the far one when it swings inwards.
    """
    _sign(side)
    t = math.radians(fold_deg)
    along, outward = math.cos(t), math.sin(t)  # per unit crease length: aft, towards own edge
    ends = [SHEET_LENGTH_MM / along] if along > 1e-12 else []
    if outward > 1e-12:
        ends.append(fold_mm / outward)
    elif outward < -1e-12:
        ends.append((SHEET_WIDTH_MM - fold_mm) / -outward)
    return min(ends) if ends else 0.0


def fold_line(side: str, fold_mm: float, fold_deg: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The crease as (point on the nose edge, unit direction pointing towards the tail)."""
    offset, (aft, rightwards) = crease_on_nose_edge(side, fold_mm, fold_deg)
    return (CENTRE_X_MM + offset, SHEET_LENGTH_MM), (rightwards, -aft)


def reflect(
    point: tuple[float, float], line: tuple[tuple[float, float], tuple[float, float]]
) -> tuple[float, float]:
    """Mirror image of ``point`` across ``line`` (a point and a unit direction)."""
    (px, py), (dx, dy) = line
    vx, vy = point[0] - px, point[1] - py
    along = vx * dx + vy * dy
    return px + 2 * along * dx - vx, py + 2 * along * dy - vy


def corner_target(side: str, fold_mm: float, fold_deg: float) -> tuple[float, float]:
    """Where the corner must be laid for the crease to fall on the fold line (sheet mm)."""
    return reflect(corner_position(side), fold_line(side, fold_mm, fold_deg))


def crease_segment(
    side: str, fold_mm: float, fold_deg: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The part of the crease that lies on the sheet: from the nose edge to where it leaves the sheet."""
    (px, py), (dx, dy) = fold_line(side, fold_mm, fold_deg)
    t = crease_length(side, fold_mm, fold_deg)
    return (px, py), (px + t * dx, py + t * dy)


def fold_from_crease(
    corner_xy: tuple[float, float], laid_xy: tuple[float, float], side: str
) -> tuple[float, float]:
    """The (fold_mm, fold_deg) of the crease made by laying ``corner_xy`` at ``laid_xy``.

    The crease is the perpendicular bisector of the two points.
    """
    s = _sign(side)
    (cx, cy), (lx, ly) = corner_xy, laid_xy
    mx, my = (cx + lx) / 2.0, (cy + ly) / 2.0
    nx, ny = lx - cx, ly - cy
    if math.hypot(nx, ny) < 1e-9:
        raise ValueError("the corner was laid where it started: no crease")
    dx, dy = -ny, nx  # along the crease
    if dy > 0:
        dx, dy = -dx, -dy  # point towards the tail
    if abs(dy) < 1e-12:
        raise ValueError("the crease runs parallel to the nose edge")
    t = (SHEET_LENGTH_MM - my) / dy
    x_nose = mx + t * dx
    fold_mm = CENTRE_X_MM - s * (x_nose - CENTRE_X_MM)
    norm = math.hypot(dx, dy)
    fold_deg = math.degrees(math.atan2(s * dx / norm, -dy / norm))
    return fold_mm, fold_deg
