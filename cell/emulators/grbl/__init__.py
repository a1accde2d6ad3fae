"""An emulated GRBL 1.1h drag-knife cutter on a pseudo-terminal, answering as the stock firmware does.

>>> from cell.emulators.grbl import GrblFirmware
>>> with GrblFirmware(errors={12: 33}) as grbl:  # doctest: +SKIP
...     cutter = GrblCutter(grbl.port)  # the real driver, on /dev/pts/N

Modules, one concept each: :mod:`.firmware` (the firmware's state machine, a port of grbl's
sources), :mod:`.faults` (the ``--faults`` plan) and :mod:`.serve` (``paperbot emulate grbl``).
The host end the emulator's own tests read it through is ``tests/grbl_terminal.py``.
"""

from cell.emulators.grbl.faults import GrblFaultPlan
from cell.emulators.grbl.firmware import BANNER, GrblFirmware
from cell.emulators.grbl.serve import serve

__all__ = ["BANNER", "GrblFaultPlan", "GrblFirmware", "serve"]
