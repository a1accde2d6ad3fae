"""An emulated UFACTORY xArm 7 controller that the unmodified ``xarm-python-sdk`` talks to.

>>> from cell.emulators.xarm import XArmEmulator, FaultPlan
>>> with XArmEmulator("127.0.0.23", faults=FaultPlan.parse("collision@3")) as emu:  # doctest: +SKIP
...     arm = XArmAPI("127.0.0.23", is_radian=False, do_not_open=True, forbid_uds=True)
...     arm.connect()

Modules, one concept each: :mod:`.protocol` (frames, registers, report packets),
:mod:`.motion` (trajectories and their timing), :mod:`.end_effectors` (gripper, vacuum cup),
:mod:`.faults` (the fault plan), :mod:`.controller` (the controller's state machine) and
:mod:`.server` (sockets, threads, :func:`serve` for ``paperbot emulate xarm``).
"""

from cell.emulators.xarm.controller import ControllerSnapshot, XArmController
from cell.emulators.xarm.faults import FAULT_KINDS, FaultPlan
from cell.emulators.xarm.server import ReceivedCommand, XArmEmulator, serve

__all__ = [
    "FAULT_KINDS",
    "ControllerSnapshot",
    "FaultPlan",
    "ReceivedCommand",
    "XArmController",
    "XArmEmulator",
    "serve",
]
