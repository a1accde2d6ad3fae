"""Real device drivers for the gripper cell's serial peripherals (the hardware side of the devices layer).

Use these on the real cell in place of the simulated devices of :mod:`cell.sim`: each command
returns a :class:`~cell.devices.handles.CommandHandle` at once and a driver thread resolves it,
exactly as a simulated device's would. Constructing a driver touches no hardware; ``open()``
connects (a behaviour's ``setup()``), ``close()`` disconnects.

- :class:`SerialLoadCells`: two HX711 load cells printing ``millis,left,right`` over USB serial
  (:mod:`cell.drivers.load_cells`).
- :class:`GrblCutter`: a GRBL drag-knife cutter streaming G-code (:mod:`cell.drivers.grbl_cutter`).

Both are tested against firmware emulators on real pseudo-terminals (:mod:`cell.emulators.hx711`,
:mod:`cell.emulators.grbl`).
"""

from cell.drivers.grbl_cutter import GrblCutter, GrblStatus
from cell.drivers.grbl_gcode import GcodeError, prepare_gcode
from cell.drivers.load_cells import LineStats, LoadCellCalibration, Recording, SerialLoadCells
from cell.drivers.serial_lines import LineAssembler

__all__ = [
    "GcodeError",
    "GrblCutter",
    "GrblStatus",
    "LineAssembler",
    "LineStats",
    "LoadCellCalibration",
    "Recording",
    "SerialLoadCells",
    "prepare_gcode",
]
