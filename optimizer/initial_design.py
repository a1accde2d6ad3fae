"""The space-filling start of the model-based strategies (``gp``, ``ensemble``): a scrambled Sobol sequence.

A model needs a few designs spread over the whole space before it can say anything; a scrambled
Sobol sequence covers the box more evenly than uniform draws of the same number. The scramble is
seeded from the optimizer's seed on a stream of its own, so a run's initial designs depend on
nothing but its seed. Points are projected onto the feasible set, as every strategy's are.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.quasirandom import SobolEngine

from optimizer.space import DesignSpace

_SOBOL_STREAM = 0x50B0  # apart from the asks' random streams


def sobol_design(space: DesignSpace, n: int, seed: int) -> np.ndarray:
    """``n`` feasible designs ``(n, d)`` in physical units: the first points of a scrambled Sobol sequence."""
    if n < 1:
        raise ValueError(f"initial design: n must be >= 1, got {n}")
    scramble_seed = int(np.random.default_rng([int(seed), _SOBOL_STREAM]).integers(2**31))
    engine = SobolEngine(space.dim, scramble=True, seed=scramble_seed)
    return space.project(space.from_unit(engine.draw(n, dtype=torch.float64).numpy()))


def initial_ask(
    designs: np.ndarray, ask_index: int, n_observations: int, space: DesignSpace, rng: np.random.Generator
) -> tuple[np.ndarray, dict[str, object]] | None:
    """The design of an ask while a strategy's start lasts, with its ``last_ask_info``; None after.

    ``ask_index`` counts asks from 0 (observations so far plus asks since the last tell, minus
    one), so a re-asked trial gets the same point. The start lasts for the Sobol points and, since
    a model needs two observations, until two have been told (uniform draws beyond the points).
    """
    if ask_index < len(designs) or n_observations < 2:
        design = designs[ask_index] if ask_index < len(designs) else space.sample(rng)
        return np.array(design, dtype=float), {"branch": "initial", "index": ask_index}
    return None


__all__ = ["initial_ask", "sobol_design"]
