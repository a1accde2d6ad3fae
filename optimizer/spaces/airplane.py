"""The paper airplane's design spaces: airplane5 (two independent folds) and airplane3 (mirrored).

Use :func:`airplane5` or :func:`airplane3` for the space a strategy optimises over (or
``optimizer.spaces.get_space``), and :func:`airplane_fold_parameters` to turn a design of either
space into the five values the cell builds. Numpy only: nothing here knows about the cell.

What the parameters mean (the sheet is 216 x 279 mm, a short edge forward as the nose edge;
the same meaning as :mod:`cell.sheet.airplane_folds` and the simulated physics):

``left_fold_mm`` [20, 150] mm
    Where the left crease starts on the nose edge, measured along that edge from the sheet's
    left long edge (the left nose corner). 108 is the centre of the nose edge; beyond it the
    crease starts on the right half.
``left_fold_deg`` [0, 70] deg
    The crease's angle to the long edges. 0: parallel to them (a strip ``left_fold_mm`` wide
    is folded over the whole length); growing angles swing the crease outwards, towards the
    left edge, so that it cuts an ever shorter triangle off the corner. The classic dart's first
    fold (corner onto the centre line) is 108 mm at 45 deg.
``right_fold_mm``, ``right_fold_deg``
    The same for the right fold, measured from the right long edge (mirror image).
``release_deg`` [0, 90] deg
    The angle along the throwing swing at which the gripper lets go: early releases throw
    upwards and slowly, late ones faster and flatter (the cell maps it to speed and angle).

Feasible set (:class:`FoldConstraint`), beyond the box:

1. *The creases do not cross.* Both start on the nose edge and, with angles >= 0, run apart
   as they go aft, so they meet on the sheet only if their start points pass each other:
   ``left_fold_mm + right_fold_mm <= 216``.
2. *Each folded corner stays on its own half of the sheet.* Folding reflects the corner across
   the crease; it lands ``2 fold_mm cos^2(fold_deg)`` in from its own long edge, and that must
   not pass the centre line (108 mm), where it would run over the other wing's fold (the folds
   would cross each other) and, further on, off the sheet.

:meth:`FoldConstraint.project` returns the nearest feasible design in the box, nearest in the
box-normalised metric (each parameter divided by its range, so millimetres and degrees weigh
alike), found by an exact reduction to one dimension plus a dense grid and a local refinement
(see the method); it returns designs that satisfy both conditions and leaves feasible designs
untouched.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from optimizer.spaces.design_space import DesignSpace

SHEET_WIDTH_MM = 216.0
SHEET_LENGTH_MM = 279.0
HALF_WIDTH_MM = SHEET_WIDTH_MM / 2.0

FOLD_MM_BOUNDS = (20.0, 150.0)
FOLD_DEG_BOUNDS = (0.0, 70.0)
RELEASE_DEG_BOUNDS = (0.0, 90.0)

AIRPLANE5_NAMES = ("left_fold_mm", "left_fold_deg", "right_fold_mm", "right_fold_deg", "release_deg")
AIRPLANE3_NAMES = ("fold_mm", "fold_deg", "release_deg")

#: Designs whose violation (mm) is at most this are feasible as they are; projections land inside.
FEASIBLE_MM = 1e-9
#: Grid points per fold position in the projection (before the local refinement).
PROJECTION_GRID = 1025


def corner_reach_mm(fold_mm: np.ndarray, fold_deg: np.ndarray) -> np.ndarray:
    """How far in from its own long edge the folded corner lands, ``2 fold_mm cos^2(fold_deg)``."""
    c = np.cos(np.radians(fold_deg))
    return 2.0 * np.asarray(fold_mm, float) * c * c


class FoldConstraint:
    """The folds do not cross and each folded corner stays on its own half (see the module docstring).

    ``folds`` gives the column indices ``(position, angle)`` of each fold in a design; with one
    fold and ``mirrored=True`` the other fold is its mirror image (airplane3). ``low`` and
    ``high`` are the space's bounds, which :meth:`project` keeps.
    """

    def __init__(
        self,
        folds: Sequence[tuple[int, int]],
        low: Sequence[float],
        high: Sequence[float],
        mirrored: bool = False,
    ) -> None:
        """Set up the constraint for designs laid out as ``folds`` within ``[low, high]``.

        Raises ``ValueError`` for a layout it cannot serve, or bounds that leave no feasible fold.
        """
        if mirrored and len(folds) != 1:
            raise ValueError("a mirrored fold constraint takes exactly one fold")
        if not mirrored and len(folds) != 2:
            raise ValueError("a fold constraint takes the left and the right fold")
        self.folds = tuple((int(p), int(a)) for p, a in folds)
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.mirrored = mirrored
        for fold in self.folds:
            p, a = fold
            if self._position_range(fold)[0] > self._position_range(fold)[1]:
                raise ValueError("no fold position in the bounds keeps the corner on its half")
            if self.low[a] < 0.0 or self.high[a] >= 90.0:
                raise ValueError("fold angles must lie in [0, 90) degrees")
            if self.low[p] <= 0.0:
                raise ValueError("fold positions must be positive")

    # -- checking -------------------------------------------------------------------------------

    def _parts(self, z: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Crossing overlap and each fold's corner overshoot (mm, positive = violated)."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        positions = [z[:, p] for p, _ in self.folds]
        overshoot = [corner_reach_mm(z[:, p], z[:, a]) - HALF_WIDTH_MM for p, a in self.folds]
        total_position = 2.0 * positions[0] if self.mirrored else positions[0] + positions[1]
        return total_position - SHEET_WIDTH_MM, overshoot

    def violation(self, z: np.ndarray) -> np.ndarray:
        """Millimetres by which each design breaks the two conditions (0 when feasible)."""
        crossing, overshoot = self._parts(z)
        return np.maximum(crossing, 0.0) + sum(np.maximum(o, 0.0) for o in overshoot)

    def describe(self, z: np.ndarray) -> str:
        """Why one design is infeasible, as a sentence (or that it is feasible)."""
        arr = np.asarray(z, dtype=float).reshape(1, -1)
        crossing, overshoot = self._parts(arr)
        reasons = []
        if crossing[0] > FEASIBLE_MM:
            if self.mirrored:
                reasons.append(
                    f"the creases cross: each starts {arr[0, self.folds[0][0]]:g} mm from its edge, "
                    f"past the middle of the {SHEET_WIDTH_MM:g} mm nose edge"
                )
            else:
                pl, pr = arr[0, self.folds[0][0]], arr[0, self.folds[1][0]]
                reasons.append(
                    f"the creases cross: they start {pl:g} mm and {pr:g} mm from their edges, "
                    f"{pl + pr:g} mm together on a {SHEET_WIDTH_MM:g} mm nose edge"
                )
        sides = (
            ("the folded corner",) if self.mirrored else ("the folded left corner", "the folded right corner")
        )
        for side, (p, a), over in zip(sides, self.folds, overshoot, strict=True):
            if over[0] > FEASIBLE_MM:
                reasons.append(
                    f"{side} ({arr[0, p]:g} mm at {arr[0, a]:g} deg) lands {over[0]:.1f} mm past the "
                    "centre line, over the other wing's fold"
                )
        return "; ".join(reasons) if reasons else "the folds are feasible"

    # -- projecting -----------------------------------------------------------------------------

    def project(self, z: np.ndarray) -> np.ndarray:
        """Nearest feasible designs in the box-normalised metric; feasible designs come back unchanged.

        Exact reduction: for a given fold position ``a`` the best angle is the requested one
        pushed up just enough that the corner stays on its half, ``theta >= acos(sqrt(54 / a))``
        (``cos^2`` falls as the angle grows), then clipped to the box. That leaves a cost
        ``h(a)`` per fold, and the crossing condition ``a_L + a_R <= 216`` couples only the
        positions. With ``H(t) = min_{a <= t} h(a)`` the problem is
        ``min_t H_L(t) + H_R(216 - t)``: one dimension. It is solved on a grid of
        ``PROJECTION_GRID`` positions per fold, then refined by golden-section search around
        the grid optimum; every candidate evaluated is feasible by construction.
        """
        arr = np.atleast_2d(np.asarray(z, dtype=float))
        out = np.clip(arr, self.low, self.high)
        bad = self.violation(out) > FEASIBLE_MM
        if np.any(bad):
            out[bad] = self._project_rows(out[bad])
        return out

    def _fold_cost(
        self, fold: tuple[int, int], z0: np.ndarray, a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Best angles and normalised squared distances of the folds of designs ``z0`` (n, d) moved to ``a``.

        ``a`` is ``(G,)`` (the same positions for every design) or ``(n, 1)``; results are ``(n, G)``
        or ``(n, 1)``.
        """
        p, k = fold
        wa = 1.0 / (self.high[p] - self.low[p]) ** 2
        wt = 1.0 / (self.high[k] - self.low[k]) ** 2
        a0, t0 = z0[:, p : p + 1], z0[:, k : k + 1]
        # A hair inside the corner condition, so that rounding never leaves it violated.
        ratio = np.clip((HALF_WIDTH_MM / 2.0 - 1e-9) / np.maximum(a, 1e-12), 0.0, 1.0)
        theta_min = np.degrees(np.arccos(np.sqrt(ratio)))
        theta = np.clip(np.maximum(t0, theta_min), self.low[k], self.high[k])
        return theta, wa * (a - a0) ** 2 + wt * (theta - t0) ** 2

    def _position_range(self, fold: tuple[int, int]) -> tuple[float, float]:
        """Positions for which some angle in the box keeps the corner on its half."""
        p, k = fold
        c2 = math.cos(math.radians(self.high[k])) ** 2
        cap = min(self.high[p], (HALF_WIDTH_MM / 2.0 - 1e-9) / c2)
        if self.mirrored:
            cap = min(cap, HALF_WIDTH_MM)
        return self.low[p], cap

    def _project_rows(self, z0: np.ndarray) -> np.ndarray:
        """Project infeasible designs ``z0`` (n, d), already inside the box (see :meth:`project`)."""
        out = z0.copy()
        n = z0.shape[0]
        rows = np.arange(n)

        def cost_of(fold: tuple[int, int], designs: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
            return lambda x: self._fold_cost(fold, designs, x)[1]

        if self.mirrored:
            fold = self.folds[0]
            lo, hi = self._position_range(fold)
            grid = np.linspace(lo, hi, PROJECTION_GRID)
            a = _golden_refine(cost_of(fold, z0), grid, cost_of(fold, z0)(grid))
            out[:, fold[0]] = a
            out[:, fold[1]] = self._fold_cost(fold, z0, a[:, None])[0][:, 0]
            return out

        left, right = self.folds
        (lo_l, hi_l), (lo_r, hi_r) = self._position_range(left), self._position_range(right)
        total = SHEET_WIDTH_MM - 1e-9
        grid_l = np.linspace(lo_l, hi_l, PROJECTION_GRID)
        grid_r = np.linspace(lo_r, hi_r, PROJECTION_GRID)
        cost_l, cost_r = cost_of(left, z0)(grid_l), cost_of(right, z0)(grid_r)
        # Separable optimum first: where it keeps the creases apart, it is the answer.
        a_l = _golden_refine(cost_of(left, z0), grid_l, cost_l)
        a_r = _golden_refine(cost_of(right, z0), grid_r, cost_r)
        cross = a_l + a_r > total
        if np.any(cross):
            zc, idx = z0[cross], rows[: int(cross.sum())]
            # H(t) = min over a <= t of each fold's cost; the optimum uses up the nose edge.
            run_l, arg_l = _running_min(cost_l[cross])
            run_r, arg_r = _running_min(cost_r[cross])
            j = np.searchsorted(grid_r, total - grid_l, side="right") - 1
            combined = np.where(j >= 0, run_l + run_r[:, np.clip(j, 0, None)], np.inf)
            best = np.argmin(combined, axis=1)
            cand_cost = combined[idx, best]
            cand_l = grid_l[arg_l[idx, best]]
            cand_r = grid_r[arg_r[idx, np.clip(j[best], 0, None)]]
            # Refine along the crossing boundary a_L + a_R = 216, where the optimum lies
            # whenever each fold's cost falls towards its own optimum.
            lo_line, hi_line = max(lo_l, total - hi_r), min(hi_l, total - lo_r)
            if lo_line < hi_line:

                def on_line(x: np.ndarray) -> np.ndarray:
                    return self._fold_cost(left, zc, x)[1] + self._fold_cost(right, zc, total - x)[1]

                line = np.linspace(lo_line, hi_line, PROJECTION_GRID)
                x = _golden_refine(on_line, line, on_line(line))
                line_cost = on_line(x[:, None])[:, 0]
                better = line_cost < cand_cost
                cand_l = np.where(better, x, cand_l)
                cand_r = np.where(better, total - x, cand_r)
            a_l[cross], a_r[cross] = cand_l, cand_r
        out[:, left[0]], out[:, right[0]] = a_l, a_r
        out[:, left[1]] = self._fold_cost(left, z0, a_l[:, None])[0][:, 0]
        out[:, right[1]] = self._fold_cost(right, z0, a_r[:, None])[0][:, 0]
        return out


def _running_min(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Running minimum along each row of ``values`` and the column where it was attained."""
    run = np.minimum.accumulate(values, axis=1)
    idx = np.broadcast_to(np.arange(values.shape[1]), values.shape)
    arg = np.maximum.accumulate(np.where(values <= run, idx, 0), axis=1)
    return run, arg


def _golden_refine(
    f: Callable[[np.ndarray], np.ndarray], grid: np.ndarray, values: np.ndarray, iters: int = 60
) -> np.ndarray:
    """Per row, golden-section search of ``f`` in the grid cells around that row's best grid point.

    ``grid`` is ``(G,)``, ``values = f(grid)`` is ``(n, G)`` and ``f`` maps ``(n, 1)`` points to
    ``(n, 1)`` values. Returns ``(n,)`` positions, never worse than the best grid point.
    """
    n = values.shape[0]
    k = np.argmin(values, axis=1)
    a = grid[np.maximum(k - 1, 0)]
    b = grid[np.minimum(k + 1, grid.size - 1)]
    g = (math.sqrt(5.0) - 1.0) / 2.0

    def ev(x: np.ndarray) -> np.ndarray:
        return f(x[:, None])[:, 0]

    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = ev(x1), ev(x2)
    for _ in range(iters):
        go_left = f1 <= f2  # the minimum lies in [a, x2]
        b = np.where(go_left, x2, b)
        a = np.where(go_left, a, x1)
        xn = np.where(go_left, b - g * (b - a), a + g * (b - a))
        fn = ev(xn)
        x1, x2, f1, f2 = (
            np.where(go_left, xn, x2),
            np.where(go_left, x1, xn),
            np.where(go_left, fn, f2),
            np.where(go_left, f1, fn),
        )
    best_x = np.where(f1 <= f2, x1, x2)
    best_f = np.minimum(f1, f2)
    return np.where(best_f <= values[np.arange(n), k], best_x, grid[k])


def airplane5() -> DesignSpace:
    """Both folds free plus the release angle: the paper's 5-parameter airplane."""
    low = [
        FOLD_MM_BOUNDS[0],
        FOLD_DEG_BOUNDS[0],
        FOLD_MM_BOUNDS[0],
        FOLD_DEG_BOUNDS[0],
        RELEASE_DEG_BOUNDS[0],
    ]
    high = [
        FOLD_MM_BOUNDS[1],
        FOLD_DEG_BOUNDS[1],
        FOLD_MM_BOUNDS[1],
        FOLD_DEG_BOUNDS[1],
        RELEASE_DEG_BOUNDS[1],
    ]
    return DesignSpace(
        names=AIRPLANE5_NAMES,
        low=np.array(low),
        high=np.array(high),
        units=("mm", "deg", "mm", "deg", "deg"),
        constraint=FoldConstraint([(0, 1), (2, 3)], low, high),
        description="paper airplane: left fold, right fold (position on the nose edge, angle), release angle",
    )


def airplane3() -> DesignSpace:
    """One fold mirrored onto both wings plus the release angle: the paper's 3-parameter airplane.

    The position's upper bound is the middle of the nose edge (108 mm): further, the mirrored
    creases would cross at the nose.
    """
    low = [FOLD_MM_BOUNDS[0], FOLD_DEG_BOUNDS[0], RELEASE_DEG_BOUNDS[0]]
    high = [HALF_WIDTH_MM, FOLD_DEG_BOUNDS[1], RELEASE_DEG_BOUNDS[1]]
    return DesignSpace(
        names=AIRPLANE3_NAMES,
        low=np.array(low),
        high=np.array(high),
        units=("mm", "deg", "deg"),
        constraint=FoldConstraint([(0, 1)], low, high, mirrored=True),
        description="symmetric paper airplane: one fold mirrored on both wings, release angle",
    )


def airplane_fold_parameters(space_name: str, z: np.ndarray | Sequence[float]) -> dict[str, float]:
    """The five airplane5 build values for a design of ``space_name`` (airplane3 is mirrored)."""
    arr = np.asarray(z, dtype=float).reshape(-1)
    if space_name == "airplane5":
        if arr.size != 5:
            raise ValueError(f"an airplane5 design has 5 values, got {arr.size}")
        return {name: float(v) for name, v in zip(AIRPLANE5_NAMES, arr, strict=True)}
    if space_name == "airplane3":
        if arr.size != 3:
            raise ValueError(f"an airplane3 design has 3 values, got {arr.size}")
        fold_mm, fold_deg, release = (float(v) for v in arr)
        return {
            "left_fold_mm": fold_mm,
            "left_fold_deg": fold_deg,
            "right_fold_mm": fold_mm,
            "right_fold_deg": fold_deg,
            "release_deg": release,
        }
    raise ValueError(f"no airplane fold parameters for space {space_name!r}; known: airplane5, airplane3")
