"""``paperbot emulate grbl``: an emulated GRBL 1.1h cutter on a pty, until SIGINT or SIGTERM.

The firmware boots when the host first writes, losing what it wrote, as an Arduino GRBL that
the opening of its port resets (DTR) does; so the driver's wake-up sees the banner. The one line
it prints names the pty to put in the cell file's ``port`` and the build info ``$I`` reports.
"""

from __future__ import annotations

from cell.emulators.foreground import serve_until_signalled
from cell.emulators.grbl.faults import GrblFaultPlan
from cell.emulators.grbl.firmware import GrblFirmware


def serve(faults: str | None = None) -> None:
    """Serve one emulated GRBL with the faults of spec ``faults`` until stopped (bad spec: ValueError)."""
    plan = GrblFaultPlan.parse(faults)
    with GrblFirmware(reboot_on_open=True, **plan.firmware_options()) as grbl:
        serve_until_signalled(
            f"GRBL 1.1h emulator on {grbl.port} (build info {grbl.build_info}); faults {plan.describe()}"
        )
