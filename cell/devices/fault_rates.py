"""The fault rates a cell file may set (``faults:``), for the simulated devices to draw from.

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

The rates are part of the cell file's schema, so they live here, below the simulator: a cell of
real devices validates its file without importing :mod:`cell.sim` (which draws the faults,
:class:`cell.sim.faults.FaultInjector`). A real device's faults are its own; the emulators'
``--faults`` inject them on the wire instead.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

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
