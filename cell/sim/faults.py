"""Fault rates of the simulated cell, and the random source that draws them.

Rates are probabilities per operation, except ``arm_error`` which is per minute of arm motion
(servo and collision trips happen per operating time, not per command):

- ``misfeed``: the printer feeds no sheet (per feed);
- ``fold_slip``: the gripper loses the sheet corner while folding (per fold);
- ``holder_miss``: the suction cup drops the holder on its way from the rack (per pick);
- ``camera_miss``: the cameras find no plane in view (per measurement);
- ``arm_error``: an arm stops with a controller error (per minute of motion, either arm);
- ``cut_fail``: the cutter's knife tears the sheet (per cut; gripper cell);
- ``sheet_drop``: the gripper loses the cut sheet while carrying it (per carry; gripper cell);
- ``loadcell_timeout``: the load cells' serial stream goes silent during a recording (per recording).

Faults are drawn from their own random stream, seeded from the run's seed, so a run's fault
sequence is repeatable and independent of the optimizer's and the physics' random draws.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cell.sim.random_streams import KeyedStream

AIRPLANE_FAULTS = ("misfeed", "fold_slip", "holder_miss", "camera_miss")
GRIPPER_FAULTS = ("cut_fail", "sheet_drop", "loadcell_timeout")
FAULT_KINDS = (*AIRPLANE_FAULTS, "arm_error", *GRIPPER_FAULTS)


class FaultRates(BaseModel):
    """How often each fault happens in the simulated cell (0 = never)."""

    model_config = ConfigDict(extra="forbid")

    misfeed: float = Field(0.0, ge=0.0, le=1.0, description="probability per sheet fed")
    fold_slip: float = Field(0.0, ge=0.0, le=1.0, description="probability per fold")
    holder_miss: float = Field(0.0, ge=0.0, le=1.0, description="probability per holder pick")
    camera_miss: float = Field(0.0, ge=0.0, le=1.0, description="probability per measurement")
    arm_error: float = Field(0.0, ge=0.0, le=1.0, description="probability per minute of arm motion")
    cut_fail: float = Field(0.0, ge=0.0, le=1.0, description="probability per cut")
    sheet_drop: float = Field(0.0, ge=0.0, le=1.0, description="probability per carry of a cut sheet")
    loadcell_timeout: float = Field(0.0, ge=0.0, le=1.0, description="probability per load-cell recording")

    @classmethod
    def uniform(cls, rate: float) -> FaultRates:
        """Every fault at the same rate (the ``--faults RATE`` shorthand)."""
        return cls(**{kind: rate for kind in FAULT_KINDS})

    @classmethod
    def parse_shorthand(cls, text: str) -> FaultRates:
        """Parse ``--faults``: ``0.1`` for all, or ``misfeed=0.1,camera_miss=0.05``; each rate in [0, 1]."""
        text = text.strip()
        if not text:
            raise ValueError("--faults: empty; give a RATE for all, or KIND=RATE,... (0 turns faults off)")

        def rate(value: str, what: str) -> float:
            try:
                number = float(value)
            except ValueError:
                raise ValueError(f"--faults: rate '{value}' for {what} is not a number") from None
            if not 0.0 <= number <= 1.0:  # also refuses nan
                raise ValueError(f"--faults: rate {value} for {what} must be in [0, 1]")
            return number

        if "=" not in text and "," not in text:
            try:
                float(text)
            except ValueError:
                pass
            else:
                return cls.uniform(rate(text, "every fault"))
        values: dict[str, float] = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            name, sep, value = part.partition("=")
            if not sep or name.strip() not in FAULT_KINDS:
                raise ValueError(
                    f"--faults: '{part}' is not RATE or KIND=RATE with KIND one of {', '.join(FAULT_KINDS)}"
                )
            values[name.strip()] = rate(value.strip(), name.strip())
        return cls(**values)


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
