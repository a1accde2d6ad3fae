"""The simulated cell's random streams, keyed so that a run's randomness does not depend on its interruptions.

Each simulated device or world draws from its own :class:`KeyedStream` (faults, build and throw
noise, camera noise, load-cell noise). A stream starts from the session's seed, and at the start
of every build attempt it is re-keyed on ``(run seed, stream, trial, attempt)``: what happens to
trial 12's second attempt is then the same whether the run went straight through or was killed
and resumed three times before it.
"""

from __future__ import annotations

import numpy as np


class KeyedStream:
    """A numpy Generator that can be re-keyed on (run seed, trial, attempt)."""

    def __init__(self, seed: int, stream: int) -> None:
        """Start from ``seed`` (the session's); ``stream`` tells this device's draws from the others'."""
        self.stream = int(stream)
        self.rng = np.random.default_rng([int(seed), self.stream])

    def begin_attempt(self, run_seed: int, trial: int, attempt: int) -> None:
        """Draw from now on from the stream of ``(run_seed, stream, trial, attempt)``."""
        self.rng = np.random.default_rng([int(run_seed), self.stream, int(trial), int(attempt)])
