"""Emulators of the cell's devices at their own protocols, for tests and dry runs without hardware.

An emulator speaks the real device's wire protocol, so the real driver and the vendor's own SDK
run against it unmodified: :mod:`cell.emulators.xarm` is a UFACTORY xArm 7 controller on
loopback TCP (command port 502, report port 30002), with injectable faults.
"""
