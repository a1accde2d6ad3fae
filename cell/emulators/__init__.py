"""Emulators of the cell's devices at their own protocols, for tests and dry runs without hardware.

An emulator speaks the real device's wire protocol, so the real driver and the vendor's own SDK
run against it unmodified, with faults injected on request:

- :mod:`cell.emulators.xarm`: a UFACTORY xArm 7 controller on loopback TCP (command port 502,
  report port 30002); ``paperbot emulate xarm``;
- :mod:`cell.emulators.grbl`: the GRBL 1.1h drag-knife cutter on a pseudo-terminal;
  ``paperbot emulate grbl``;
- :mod:`cell.emulators.hx711`: the pull-test fixture's HX711 load-cell board on a
  pseudo-terminal; ``paperbot emulate hx711``.

Beside them: :mod:`.pty_device` (the pty a firmware thread drives), :mod:`.fault_spec` (the
firmware emulators' ``--faults`` grammar) and :mod:`.foreground` (serving from a shell until
Ctrl-C).
"""
