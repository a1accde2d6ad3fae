"""The ``fixed`` strategy: ask for the same given design every time.

Not an optimizer: it re-measures one design, for example the best design of a run on another
object (the paper's Table I measures the 5 cm gripper on 1.5 cm and 8 cm objects), or a design a
person wrote down. ``paperbot run gripper --optimizer fixed --design-from RUN_DIR`` uses the best
completed trial of that run; the Python API takes ``design={name: value}``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace


class FixedDesign(Optimizer):
    """Every ask is ``design`` (validated against the space when the strategy is made).

    Pending designs (``ask(pending=...)``) are accepted and ignored: re-measuring the one design
    is the point, on every cell.
    """

    name = "fixed"
    same_design_distance = 0.0  # re-measuring the one design on every cell is the point: never a repeat

    def __init__(self, space: DesignSpace, seed: int = 0, design: Mapping[str, float] | None = None) -> None:
        """Re-measure ``design``, a ``{parameter: value}`` mapping of ``space``'s names."""
        super().__init__(space, seed)
        if design is None:
            raise ValueError("the fixed strategy needs a design (--design-from RUN_DIR, or design={...})")
        self.design = space.validate(dict(design))

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        self.last_ask_info = {"branch": "fixed"}
        return self.design.copy()
