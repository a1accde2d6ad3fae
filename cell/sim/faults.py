"""The random source that draws the simulated cell's faults at the cell file's rates.

The rates and their meaning are :mod:`cell.devices.fault_rates`. Faults are drawn from their own
random stream, seeded from the run's seed, so a run's fault sequence is repeatable and independent
of the optimizer's and the physics' random draws.
"""

from __future__ import annotations

import numpy as np

from cell.devices.fault_rates import AIRPLANE_FAULTS, FAULT_KINDS, GRIPPER_FAULTS, FaultRates
from cell.sim.random_streams import KeyedStream

__all__ = ["AIRPLANE_FAULTS", "FAULT_KINDS", "GRIPPER_FAULTS", "FaultInjector", "FaultRates"]


class FaultInjector:
    """Draws the simulated cell's faults at the configured rates."""

    def __init__(self, rates: FaultRates, seed: int) -> None:
        """Use ``rates`` and a random stream derived from ``seed``."""
        self.rates = rates
        self.stream = KeyedStream(seed, 0xFA17)
        self.counts: dict[str, int] = dict.fromkeys(FAULT_KINDS, 0)

    def happens(self, kind: str) -> bool:
        """Draw whether one operation of ``kind`` faults."""
        fault = bool(self.stream.rng.random() < getattr(self.rates, kind))
        self.counts[kind] += fault
        return fault

    def arm_error_during(self, motion_seconds: float) -> float | None:
        """For a motion of ``motion_seconds``, the fraction of it at which an arm error strikes, or None."""
        if self.rates.arm_error <= 0.0 or motion_seconds <= 0.0:
            return None
        if self.rates.arm_error >= 1.0:  # certain within any minute: strike every motion half-way
            self.counts["arm_error"] += 1
            return 0.5
        rate_per_s = -np.log1p(-self.rates.arm_error) / 60.0
        when = self.stream.rng.exponential(1.0 / rate_per_s)
        if when >= motion_seconds:
            return None
        self.counts["arm_error"] += 1
        return float(when / motion_seconds)
