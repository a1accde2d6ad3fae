"""``paperbot emulate hx711``: an emulated load-cell board on a pty, until SIGINT or SIGTERM.

The board prints ``millis,left,right`` at 80 Hz for two idle cells: the slopes of
``cell/examples/gripper-real.yaml`` (42800 and 43150 counts per newton), zero offsets and
:data:`NOISE_COUNTS` of white noise, so ``paperbot cell check --connect`` reads about 0 N on each
side and a pull test records no force (nothing pulls on an emulated fixture). The one line it
prints names the pty to put in the cell file's ``port``.
"""

from __future__ import annotations

from cell.emulators.foreground import serve_until_signalled
from cell.emulators.hx711.faults import HX711FaultPlan
from cell.emulators.hx711.firmware import HX711Firmware, LoadCells

#: The board's cells: the example cell file's calibration, at rest on zero.
CALIBRATION = LoadCells(42800.0, 43150.0)
NOISE_COUNTS = 20.0  #: the standard deviation of the counts' noise (about 0.5 mN)


def serve(faults: str | None = None) -> None:
    """Serve one emulated board with the faults of spec ``faults`` until stopped (bad spec: ValueError)."""
    plan = HX711FaultPlan.parse(faults)
    with HX711Firmware(CALIBRATION, noise_counts=NOISE_COUNTS, **plan.firmware_options()) as board:
        serve_until_signalled(
            f"HX711 load-cell board emulator on {board.port} ({board.rate_hz:g} Hz); faults {plan.describe()}"
        )
