"""Where the kirigami gripper's four cuts lie on its sheet: the segments the cutter cuts.

The sheet, its diamond frame (``x`` the pulling diagonal, ``y`` the cross diagonal, origin at the
centre, ``D`` = 53.88 mm the half-diagonal) and the meaning of the four parameters are those of the
design space, :mod:`optimizer.spaces.gripper`, whose feasible set is stated on the same sheet; the
sheet's size is therefore defined there and read here. This module turns a design into the cuts'
positions, which the cutter (:mod:`cell.sheet.cut_pattern`), the simulated pull test
(:mod:`cell.sim.gripper`) and the report draw on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from optimizer.spaces.gripper import EDGE_MARGIN_MM, GRIPPER4_NAMES, HALF_DIAGONAL_MM, SHEET_SIDE_MM

__all__ = ["EDGE_MARGIN_MM", "GRIPPER4_NAMES", "HALF_DIAGONAL_MM", "SHEET_SIDE_MM", "cut_segments"]


def cut_segments(design: Mapping[str, float] | Sequence[float]) -> dict[str, tuple[tuple[float, float], ...]]:
    """Where the four cuts of a design lie: ``{name: ((x0, y0), (x1, y1))}`` in the diamond frame (mm).

    Names: ``central_upper`` (``y > 0``), ``central_lower``, ``side_left`` (``x = -d``),
    ``side_right`` (``x = +d``); the frame is the module docstring's (``x`` the pulling diagonal).
    """
    if isinstance(design, Mapping):
        d, lc, ls, g = (float(design[n]) for n in GRIPPER4_NAMES)
    else:
        d, lc, ls, g = (float(v) for v in np.asarray(design, dtype=float).reshape(-1))
    return {
        "central_upper": ((0.0, g / 2.0), (0.0, g / 2.0 + lc)),
        "central_lower": ((0.0, -g / 2.0 - lc), (0.0, -g / 2.0)),
        "side_left": ((-d, -ls / 2.0), (-d, ls / 2.0)),
        "side_right": ((d, -ls / 2.0), (d, ls / 2.0)),
    }
