"""The kirigami gripper's design space, gripper4: four cuts in a 3 x 3 inch diamond, and its feasible set.

Use :func:`gripper4` for the space a strategy optimises over. This module defines the design
parameters, the sheet they are defined on and the feasible set; where the cuts of a design lie on
the sheet (what the cutter, the simulated physics and the report draw) is the sheet's geometry,
:mod:`cell.sheet.gripper_cuts`. Numpy only: nothing here knows about the cell.

The sheet and its frame
-----------------------
A square sheet of side ``SHEET_SIDE_MM`` = 76.2 mm (3 in, the paper's size) turned 45 degrees
into a diamond. Diamond frame, origin at the sheet's centre, in mm:

- ``x`` runs along the **pulling diagonal**: the two arms grasp the corners ``(+-D, 0)`` and pull
  them apart along ``x``; ``D = SHEET_SIDE_MM / sqrt(2)`` = 53.88 mm is the half-diagonal;
- ``y`` runs along the **cross diagonal**, the other one, from corner ``(0, -D)`` to ``(0, +D)``;
  the load cells of the pull test sit on it, one each side of the pulling axis;
- the sheet is ``|x| + |y| <= D``.

All four cuts are straight slits parallel to the cross diagonal (along ``y``), so the pull opens
them (the paper's parameterisation, "functionally equivalent" to the kirigami shell gripper of
Yang, Vella and Holmes, Sci. Robot. 2021, where the cuts also run across the stretch):

``side_cut_offset_mm`` (d) [3, 40] mm
    Distance of each side cut from the cross diagonal (the central axis that carries the
    central cuts), measured along the pulling diagonal: the side cuts lie on ``x = -d`` and
    ``x = +d``. It is also the width of the paper strips between a side cut and the central cuts.
``central_cut_length_mm`` (Lc) [5, 45] mm
    Length of each of the two central cuts. They lie on the cross diagonal ``x = 0``, one each
    side of the pulling axis: ``y in [g/2, g/2 + Lc]`` and ``y in [-g/2 - Lc, -g/2]``.
``side_cut_length_mm`` (Ls) [10, 90] mm
    Length of each side cut; a side cut is centred on the pulling axis: ``y in [-Ls/2, Ls/2]``
    on ``x = +-d``.
``central_gap_mm`` (g) [3, 60] mm
    The gap between the two central cuts, centred on the pulling axis: the paper bridge at the
    sheet's centre that joins the two halves of the sheet.

Feasible set (:class:`GripperCutConstraint`), beyond the box:

1. *The cuts do not cross or touch each other.* The side cuts are parallel to the central cuts
   and ``d >= 3 mm`` away from them (``2 d >= 6 mm`` from each other), and the two central cuts,
   on one line, keep the gap ``g >= 3 mm`` between their inner ends: both are bounds of the box.
2. *Every cut stays at least* ``EDGE_MARGIN_MM`` *= 3 mm from the sheet's edge* (measured
   perpendicular to the edge; the paper: "do not get too close to the edge of the paper"). A
   point ``(x, y)`` is ``(D - |x| - |y|) / sqrt(2)`` from the nearest edge, and a cut's farthest
   points are its ends, so with ``B = D - sqrt(2) * EDGE_MARGIN_MM`` = 49.64 mm:

   - central cuts: ``g / 2 + Lc <= B``;
   - side cuts: ``d + Ls / 2 <= B``.

The two conditions are linear and act on disjoint pairs of parameters, ``(g, Lc)`` and
``(d, Ls)``. :meth:`GripperCutConstraint.project` returns the nearest feasible design in the
box-normalised metric (each parameter divided by its range, as the strategies' unit cube sees
it): per pair, the Euclidean projection onto a box cut by one half-plane, solved exactly from the
KKT conditions (see the method). Feasible designs come back unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from optimizer.spaces.design_space import DesignSpace

SHEET_SIDE_MM = 76.2  #: 3 inches (the paper's sheet)
HALF_DIAGONAL_MM = SHEET_SIDE_MM / math.sqrt(2.0)  #: D = 53.88 mm, centre to each corner
EDGE_MARGIN_MM = 3.0  #: least distance of any cut from the sheet's edge (and of cuts from each other)
#: Largest ``|x| + |y|`` of a cut point: ``EDGE_MARGIN_MM`` from the edge, perpendicular to it.
CUT_REACH_MM = HALF_DIAGONAL_MM - math.sqrt(2.0) * EDGE_MARGIN_MM

GRIPPER4_NAMES = ("side_cut_offset_mm", "central_cut_length_mm", "side_cut_length_mm", "central_gap_mm")
GRIPPER4_LOW = (EDGE_MARGIN_MM, 5.0, 10.0, EDGE_MARGIN_MM)
GRIPPER4_HIGH = (40.0, 45.0, 90.0, 60.0)

#: Designs whose violation (mm) is at most this are feasible as they are; projections land inside.
FEASIBLE_MM = 1e-9
#: Projections aim this far inside the edge margin, so that rounding never leaves them outside.
_INSIDE_MM = 1e-9

# Column indices of the two constrained pairs: (offset, side length) and (gap, central length).
_D, _LC, _LS, _G = 0, 1, 2, 3
#: The two conditions as ``a . (z[i], z[j]) <= CUT_REACH_MM``: (columns, coefficients, what).
_CONDITIONS = (
    ((_G, _LC), (0.5, 1.0), "central cuts"),
    ((_D, _LS), (1.0, 0.5), "side cuts"),
)


class GripperCutConstraint:
    """Every cut at least ``EDGE_MARGIN_MM`` from the sheet's edge (see the module docstring).

    ``low`` and ``high`` are the space's bounds, which :meth:`project` keeps; the bounds also keep
    the cuts apart from each other.
    """

    def __init__(self, low: Sequence[float], high: Sequence[float]) -> None:
        """Set up the constraint for designs within ``[low, high]`` (gripper4 column order).

        Raises ``ValueError`` for bounds under which no design keeps its cuts inside the margin.
        """
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        if self.low.shape != (4,) or self.high.shape != (4,):
            raise ValueError("a gripper cut constraint takes the four gripper4 bounds")
        for cols, coef, what in _CONDITIONS:
            if float(np.dot(coef, self.low[list(cols)])) > CUT_REACH_MM:
                raise ValueError(
                    f"no design in the bounds keeps the {what} {EDGE_MARGIN_MM:g} mm from the edge"
                )

    # -- checking -------------------------------------------------------------------------------

    def _overshoot(self, z: np.ndarray) -> np.ndarray:
        """``(n, 2)``: how far (in ``|x| + |y|``, mm) the central and side cut ends pass the margin."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        return np.stack(
            [z[:, i] * a + z[:, j] * b - CUT_REACH_MM for (i, j), (a, b), _ in _CONDITIONS], axis=1
        )

    def violation(self, z: np.ndarray) -> np.ndarray:
        """Millimetres by which each design's cut ends come closer to the edge than the margin (0: feasible).

        Measured perpendicular to the edge (``overshoot / sqrt(2)``), summed over the two kinds of cut.
        """
        return np.maximum(self._overshoot(z), 0.0).sum(axis=1) / math.sqrt(2.0)

    def describe(self, z: np.ndarray) -> str:
        """Why one design is infeasible, as a sentence (or that it is feasible)."""
        arr = np.asarray(z, dtype=float).reshape(1, -1)
        over = self._overshoot(arr)[0]
        d, lc, ls, g = arr[0]
        reasons = []
        if over[0] > FEASIBLE_MM:
            reasons.append(
                f"the central cuts' outer ends ({g / 2 + lc:.1f} mm from the centre along the cross diagonal) "
                f"are {EDGE_MARGIN_MM - over[0] / math.sqrt(2):.1f} mm from the sheet's edge, under the "
                f"{EDGE_MARGIN_MM:g} mm margin: central_gap_mm / 2 + central_cut_length_mm must be at most {CUT_REACH_MM:.2f}"
            )
        if over[1] > FEASIBLE_MM:
            reasons.append(
                f"the side cuts' ends ({d:.1f} mm along the pulling diagonal, {ls / 2:.1f} mm across) are "
                f"{EDGE_MARGIN_MM - over[1] / math.sqrt(2):.1f} mm from the sheet's edge, under the "
                f"{EDGE_MARGIN_MM:g} mm margin: side_cut_offset_mm + side_cut_length_mm / 2 must be at most {CUT_REACH_MM:.2f}"
            )
        return "; ".join(reasons) if reasons else "the cuts are feasible"

    # -- projecting -----------------------------------------------------------------------------

    def project(self, z: np.ndarray) -> np.ndarray:
        """Nearest feasible designs in the box-normalised metric; feasible designs come back unchanged.

        Exact: the conditions act on disjoint pairs, so the projection splits into two problems
        ``min sum_k w_k (p_k - q_k)^2`` subject to ``a . p <= b`` and the box, with weights
        ``w_k = 1 / range_k^2`` and ``a > 0``. By the KKT conditions the solution is
        ``p(lam) = clip(q - lam a / w, low, high)`` with the multiplier ``lam >= 0`` the root of
        ``phi(lam) = a . p(lam) - b``, which falls piecewise linearly in ``lam`` (each coordinate
        falls until it reaches its lower bound). The root is found exactly between the sorted
        breakpoints where coordinates reach their bounds. The target is ``b`` minus a hair, so
        the result satisfies the condition after rounding.
        """
        arr = np.atleast_2d(np.asarray(z, dtype=float))
        out = np.clip(arr, self.low, self.high)
        w = 1.0 / (self.high - self.low) ** 2
        for cols, coef, _ in _CONDITIONS:
            idx = list(cols)
            a = np.asarray(coef, dtype=float)
            q = out[:, idx]
            bad = q @ a > CUT_REACH_MM + FEASIBLE_MM
            if np.any(bad):
                out[np.ix_(bad, idx)] = _project_halfplane_box(
                    q[bad], a, CUT_REACH_MM - _INSIDE_MM, self.low[idx], self.high[idx], w[idx]
                )
        return out


def _project_halfplane_box(
    q: np.ndarray, a: np.ndarray, b: float, lo: np.ndarray, hi: np.ndarray, w: np.ndarray
) -> np.ndarray:
    """Rows ``q`` (n, k) inside the box projected onto ``{p : a . p <= b, lo <= p <= hi}`` (``a > 0``).

    Minimises ``sum w (p - q)^2``; see :meth:`GripperCutConstraint.project` for the method. The
    set must be non-empty (``a . lo <= b``).
    """
    n, k = q.shape
    step = a / w  # each coordinate moves by -lam * step until it reaches its lower bound
    breaks = (q - lo) / step  # (n, k): the multiplier at which coordinate j reaches lo[j]
    order = np.argsort(breaks, axis=1)
    lam_sorted = np.take_along_axis(breaks, order, axis=1)
    # phi at lam = 0 and at each breakpoint; slope of phi between breakpoints.
    lam_all = np.concatenate([np.zeros((n, 1)), lam_sorted], axis=1)  # (n, k + 1)
    p_at = np.clip(q[:, None, :] - lam_all[:, :, None] * step[None, None, :], lo, hi)
    phi = p_at @ a - b  # (n, k + 1), non-increasing along axis 1
    # First breakpoint index where phi <= 0 (exists: at the last one every coordinate is at lo).
    first = np.argmax(phi <= 0.0, axis=1)
    j = np.maximum(first - 1, 0)
    rows = np.arange(n)
    lam0, phi0 = lam_all[rows, j], phi[rows, j]
    lam1, phi1 = lam_all[rows, first], phi[rows, first]
    span = phi0 - phi1
    frac = np.where(span > 0.0, phi0 / np.where(span > 0.0, span, 1.0), 0.0)
    lam = np.where(first == 0, 0.0, lam0 + frac * (lam1 - lam0))
    return np.clip(q - lam[:, None] * step[None, :], lo, hi)


def gripper4() -> DesignSpace:
    """The paper's four-cut kirigami gripper (see the module docstring for the geometry)."""
    low, high = np.array(GRIPPER4_LOW), np.array(GRIPPER4_HIGH)
    return DesignSpace(
        names=GRIPPER4_NAMES,
        low=low,
        high=high,
        units=("mm", "mm", "mm", "mm"),
        constraint=GripperCutConstraint(low, high),
        description=(
            "kirigami gripper: 3 x 3 in diamond pulled along one diagonal, four cuts across it "
            "(side cut offset, central cut length, side cut length, central gap)"
        ),
    )
