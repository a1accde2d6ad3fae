"""The space-filling start of the model-based strategies (``gp``, ``ensemble``): a scrambled Sobol sequence.

A model needs a few designs spread over the whole space before it can say anything; a scrambled
Sobol sequence covers the box more evenly than uniform draws of the same number. The scramble is
seeded from the optimizer's seed on a stream of its own, so a run's initial designs depend on
nothing but its seed. Points are projected onto the feasible set, as every strategy's are. An
ask given pending designs (other cells' unmeasured ones) skips the Sobol points among them
(:func:`initial_ask`), so cells sharing a study build different points of the same sequence.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch.quasirandom import SobolEngine

from optimizer.spaces.design_space import DesignSpace

if TYPE_CHECKING:
    from optimizer.base import Optimizer

_SOBOL_STREAM = 0x50B0  # apart from the asks' random streams


def sobol_design(space: DesignSpace, n: int, seed: int) -> np.ndarray:
    """``n`` feasible designs ``(n, d)`` in physical units: the first points of a scrambled Sobol sequence."""
    if n < 1:
        raise ValueError(f"initial design: n must be >= 1, got {n}")
    scramble_seed = int(np.random.default_rng([int(seed), _SOBOL_STREAM]).integers(2**31))
    engine = SobolEngine(space.dim, scramble=True, seed=scramble_seed)
    return space.project(space.from_unit(engine.draw(n, dtype=torch.float64).numpy()))


def initial_ask(
    designs: np.ndarray,
    ask_index: int,
    n_observations: int,
    space: DesignSpace,
    rng: np.random.Generator,
    pending: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, object]] | None:
    """The design of an ask while a strategy's start lasts, with its ``last_ask_info``; None after.

    ``ask_index`` counts asks from 0 (observations so far plus asks since the last tell, minus
    one), so a re-asked trial gets the same point. The start lasts for the Sobol points and, since
    a model needs two observations, until two have been told (uniform draws beyond the points).

    ``pending`` (designs ``(k, d)`` other cells are building, see
    :attr:`~optimizer.base.Optimizer.pending`): a Sobol point that is pending is skipped for the
    next one that is not, so that cells sharing a study and its seed, which hold the same Sobol
    sequence, build different points of it. A point is pending when a pending design equals it
    exactly, as stored or as an ask returns it (after projection): the other cell got it from
    the same sequence, so the numbers are the same, and a tolerance could skip a distinct point.
    When every remaining point is pending the ask is a uniform draw, as beyond the points. Which
    ask is in the start is decided by ``ask_index`` alone, as without pending designs;
    ``last_ask_info["index"]`` is the point actually given (``ask_index`` for a uniform draw) and
    ``skipped_pending`` how many points were skipped. Without pending designs nothing changes.
    """
    if ask_index < len(designs) or n_observations < 2:
        index = ask_index
        if pending is not None and len(pending) and index < len(designs):
            taken = _pending_points(designs, space, pending)
            while index < len(designs) and taken[index]:
                index += 1
        design = designs[index] if index < len(designs) else space.sample(rng)
        info: dict[str, object] = {"branch": "initial", "index": index if index < len(designs) else ask_index}
        if index != ask_index:
            info["skipped_pending"] = index - ask_index
        return np.array(design, dtype=float), info
    return None


def strategy_initial_ask(
    strategy: Optimizer, designs: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, dict[str, object]] | None:
    """:func:`initial_ask` for the ask ``strategy`` is making (or fitting for): its index, observations and pending designs."""
    ask_index = strategy.n_observations + strategy.asks_since_tell - 1
    return initial_ask(designs, ask_index, strategy.n_observations, strategy.space, rng, strategy.pending)


def _pending_points(designs: np.ndarray, space: DesignSpace, pending: np.ndarray) -> np.ndarray:
    """Which Sobol points (rows of ``designs``) equal a pending design exactly, stored or projected."""
    pending = np.asarray(pending, dtype=float).reshape(-1, space.dim)
    taken = np.zeros(len(designs), dtype=bool)
    for points in (designs, space.project(designs)):
        taken |= np.any(np.all(points[:, None, :] == pending[None, :, :], axis=2), axis=1)
    return taken


__all__ = ["initial_ask", "sobol_design", "strategy_initial_ask"]
