"""An emulated HX711 load-cell board on a pseudo-terminal: two cells printed as ``millis,left,right``.

>>> from cell.emulators.hx711 import HX711Firmware, LoadCells
>>> with HX711Firmware(LoadCells(42800, 43150), noise_counts=20) as board:  # doctest: +SKIP
...     cells = SerialLoadCells(board.port, ...)  # the real driver, on /dev/pts/N

Modules, one concept each: :mod:`.firmware` (the board's output and its scripted misbehaviour),
:mod:`.faults` (the ``--faults`` plan) and :mod:`.serve` (``paperbot emulate hx711``).
"""

from cell.emulators.hx711.faults import HX711FaultPlan
from cell.emulators.hx711.firmware import HX711Firmware, LoadCells, SentSample
from cell.emulators.hx711.serve import serve

__all__ = ["HX711FaultPlan", "HX711Firmware", "LoadCells", "SentSample", "serve"]
