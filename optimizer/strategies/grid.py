"""Grid search, the paper's "Grid Search" baseline: a fixed grid visited one point per trial.

What the paper fixes: for a budget of 100 trials, 5-5-4 points per parameter for 3 parameters,
3-3-3-4 for 4 and 3-3-3-2-2 for 5 (:data:`PAPER_COUNTS`), applied in the space's parameter
order. What it leaves open, and what this module does:

- Where the points lie: at cell centres (``points="centres"``, the default): the range of a
  parameter with ``k`` points is cut into ``k`` equal cells and each point is a cell's centre,
  so two points per parameter sit at 1/4 and 3/4 of the range rather than at both extremes,
  and every point stands for an equal share of the box. ``points="edges"`` puts ``k`` points
  from the lower to the upper bound inclusive instead.
- The visiting order: a shuffle seeded by the optimizer's seed (``order="shuffled"``, the
  default), because the 4- and 5-parameter grids hold 108 points, more than the 100-trial
  budget, and a lexicographic order would leave a whole slab of the last parameter unvisited.
  ``order="lexicographic"`` (last parameter fastest) is available.
- Infeasible points are projected onto the feasible set (``space.project``); points that
  project onto the same design are visited once.
- Which point an ask returns: the first point in the visiting order whose design has not been
  told yet (skipping those handed out by earlier asks since the last tell). A trial that failed
  and was never told is therefore visited again later; a run rebuilt from its trial store asks
  for the same points.
- Beyond the grid (every point told): uniform random designs, like the random baseline.
- Pending designs (``ask(pending=...)``, other cells' unmeasured ones) are accepted and
  ignored: the grid has its own schedule (the visiting order and which points were told), and a
  cell's asks since the last tell already step through distinct points.
- Other numbers of parameters (or ``counts=None`` for them): as equal counts as possible whose
  product stays within ``budget`` (100), e.g. 10-10 for 2 parameters; ``counts=`` overrides.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace

PAPER_COUNTS: dict[int, tuple[int, ...]] = {3: (5, 5, 4), 4: (3, 3, 3, 4), 5: (3, 3, 3, 2, 2)}
BUDGET = 100
_ORDER_STREAM = 0x6121D  # the shuffle's random stream, apart from the asks'


def default_counts(dim: int, budget: int = BUDGET) -> tuple[int, ...]:
    """Points per parameter: the paper's for 3-5 parameters, else near-equal counts within ``budget``."""
    if dim < 1:
        raise ValueError("grid: the space needs at least one parameter")
    if budget == BUDGET and dim in PAPER_COUNTS:
        return PAPER_COUNTS[dim]
    base = max(1, math.floor(budget ** (1.0 / dim) + 1e-9))
    counts = [base] * dim
    for i in range(dim - 1, -1, -1):  # raise the last parameters first while the product fits
        if math.prod(counts) // counts[i] * (counts[i] + 1) <= budget:
            counts[i] += 1
    return tuple(counts)


def grid_axes(space: DesignSpace, counts: Sequence[int], points: str = "centres") -> list[np.ndarray]:
    """The values of each parameter on the grid, in the space's units."""
    axes = []
    for low, high, k in zip(space.low, space.high, counts, strict=True):
        if points == "centres":
            unit = (np.arange(k) + 0.5) / k
        elif points == "edges":
            unit = np.array([0.5]) if k == 1 else np.linspace(0.0, 1.0, k)
        else:
            raise ValueError(f"grid: points must be 'centres' or 'edges', got {points!r}")
        axes.append(low + unit * (high - low))
    return axes


class GridSearch(Optimizer):
    """One grid point per trial, in a seeded shuffled (or lexicographic) order; random beyond the grid.

    Options: ``counts`` (points per parameter; default the paper's for a 100-trial budget),
    ``points`` ("centres" or "edges"), ``order`` ("shuffled" or "lexicographic").
    ``self.points`` holds the grid's (projected, de-duplicated) designs in visiting order.
    """

    name = "grid"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        counts: Sequence[int] | None = None,
        points: str = "centres",
        order: str = "shuffled",
    ) -> None:
        """A grid over ``space``; see the module docstring for the choices behind each option."""
        super().__init__(space, seed)
        self.counts = tuple(int(k) for k in counts) if counts is not None else default_counts(space.dim)
        if len(self.counts) != space.dim or any(k < 1 for k in self.counts):
            raise ValueError(
                f"grid: counts {list(self.counts)} must give one count >= 1 per parameter ({space.dim})"
            )
        if order not in ("shuffled", "lexicographic"):
            raise ValueError(f"grid: order must be 'shuffled' or 'lexicographic', got {order!r}")
        self.points_placement = points
        self.order = order
        raw = np.array(list(itertools.product(*grid_axes(space, self.counts, points))), dtype=float)
        if order == "shuffled":
            raw = raw[np.random.default_rng([self.seed, _ORDER_STREAM]).permutation(len(raw))]
        projected = space.project(raw)
        _, first = np.unique(np.round(space.to_unit(projected), 9), axis=0, return_index=True)
        self.points = projected[np.sort(first)]
        self._told = np.zeros(len(self.points), dtype=bool)

    @property
    def grid_size(self) -> int:
        """Number of distinct grid designs."""
        return len(self.points)

    def _match(self, z: np.ndarray) -> int | None:
        """Index of the grid point equal to ``z`` (within the space's tolerance), or None."""
        close = np.all(np.abs(self.points - z) <= self.space.tolerance * np.maximum(1.0, np.abs(z)), axis=1)
        hits = np.flatnonzero(close)
        return int(hits[0]) if hits.size else None

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        pending = np.flatnonzero(~self._told)
        k = self._asks_since_tell - 1  # asks already handed out since the last tell
        if k < len(pending):
            index = int(pending[k])
            self.last_ask_info = {"branch": "grid", "grid_index": index, "grid_size": self.grid_size}
            return self.points[index].copy()
        self.last_ask_info = {"branch": "random", "reason": "every grid point has been told"}
        return self.space.sample(rng)

    def _observe(self, z: np.ndarray, reward: float) -> None:
        index = self._match(z)
        if index is not None:
            self._told[index] = True


__all__ = ["PAPER_COUNTS", "GridSearch", "default_counts", "grid_axes"]
