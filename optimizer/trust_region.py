"""A TuRBO-style trust region: where a local strategy looks next, grown on success, shrunk on failure.

After Eriksson et al., "Scalable Global Optimization via Local Bayesian Optimization" (NeurIPS
2019, TuRBO-1). The region is a box of side ``length`` (unit-cube coordinates, the same in every
dimension) centred on the best design observed so far. After ``success_tolerance`` improvements
in a row it doubles (up to ``max_length``), after ``failure_tolerance`` trials in a row without
an improvement it halves; when it would fall below ``min_length`` it restarts at
``initial_length``. An improvement is a reward above the best so far by more than
``1e-3 * |best|`` (TuRBO's rule).

Why a strategy wants one: a surrogate fitted on the whole space spends its resolution on the
whole space. Fitted on the designs near the best one, with inputs rescaled to the region, the same
networks resolve the neighbourhood of an optimum finely enough to climb into it, while the
region's growth on success keeps the search moving when the landscape allows.

The state is a pure function of the sequence of rewards (:meth:`TrustRegion.update` in trial
order), so a strategy rebuilt from a trial store has the same region as one that never stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

INITIAL_LENGTH = 0.8
MIN_LENGTH = 0.5**7
MAX_LENGTH = 1.6
SUCCESS_TOLERANCE = 3


@dataclass
class TrustRegion:
    """Side length and success/failure counters; :meth:`update` after every observation."""

    dim: int
    initial_length: float = INITIAL_LENGTH
    min_length: float = MIN_LENGTH
    max_length: float = MAX_LENGTH
    success_tolerance: int = SUCCESS_TOLERANCE
    failure_tolerance: int | None = None  # TuRBO: max(4, dim)
    length: float = INITIAL_LENGTH
    successes: int = 0
    failures: int = 0
    restarts: int = 0
    best: float = -math.inf

    def __post_init__(self) -> None:
        """Check the lengths and set TuRBO's failure tolerance where none is given."""
        if not 0 < self.min_length <= self.initial_length <= self.max_length:
            raise ValueError("trust region: 0 < min_length <= initial_length <= max_length is required")
        if self.failure_tolerance is None:
            self.failure_tolerance = max(4, self.dim)
        if self.success_tolerance < 1 or self.failure_tolerance < 1:
            raise ValueError("trust region: success and failure tolerances must be >= 1")
        self.length = self.initial_length

    def update(self, reward: float) -> None:
        """Count one observation: grow, shrink or restart the region as TuRBO does."""
        improved = reward > self.best + 1e-3 * abs(self.best) if math.isfinite(self.best) else True
        self.best = max(self.best, reward)
        if improved:
            self.successes, self.failures = self.successes + 1, 0
        else:
            self.successes, self.failures = 0, self.failures + 1
        if self.successes >= self.success_tolerance:
            self.length, self.successes = min(2.0 * self.length, self.max_length), 0
        elif self.failures >= (self.failure_tolerance or 1):
            self.length, self.failures = self.length / 2.0, 0
            if self.length < self.min_length:
                self.length = self.initial_length
                self.restarts += 1

    def observe_initial(self, reward: float) -> None:
        """Note a reward of the initial design: it sets the best so far but counts for nothing."""
        self.best = max(self.best, reward)

    def bounds(self, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The region around ``centre`` (unit cube), clipped to the cube: ``(low, high)``."""
        half = self.length / 2.0
        return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


__all__ = ["TrustRegion"]
