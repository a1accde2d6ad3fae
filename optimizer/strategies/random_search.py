"""Uniform random search over the feasible set: the paper's "Random Sampling" baseline."""

from __future__ import annotations

import numpy as np

from optimizer.base import Optimizer


class RandomSearch(Optimizer):
    """Each ask is a uniform draw from the feasible set, independent of what was told.

    Pending designs (``ask(pending=...)``) are accepted and ignored: independent uniform draws
    are already spread, and two of them coincide with probability 0.
    """

    name = "random"

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        self.last_ask_info = {"branch": "random"}
        return self.space.sample(rng)
