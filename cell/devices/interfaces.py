"""Typed interfaces of the cells' devices: arms, paper feeder, holder rack, cameras, cutter, load cells.

Each device is a small protocol whose commands return a :class:`~cell.devices.handles.CommandHandle`
at once; nothing here blocks. A simulated implementation lives in :mod:`cell.sim`, and a real
driver implements the same protocol, so the skills cannot tell them apart. The cells that hold
these devices, :class:`~cell.devices.cells.AirplaneCell` and
:class:`~cell.devices.cells.GripperCell`, are in :mod:`cell.devices.cells` (importing them from
here still works until release 0.2, with a DeprecationWarning).

Coordinates: one cell frame in millimetres, z up, origin at the corner of the folding table;
angles in degrees. The sheet lies flat on the table at ``AirplaneCell.sheet_origin_mm`` with its
short edge (216 mm) along x and its long edge (279 mm) along y. The runway starts at the throwing
arm and runs along its +x axis; landing positions are in metres on the runway floor.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from cell.devices.handles import CommandHandle

__all__ = [
    "AirplaneCell",  # noqa: F822 - moved to cell.devices.cells, given by __getattr__ until release 0.2
    "Arm",
    "Cutter",
    "GripperCell",  # noqa: F822 - moved to cell.devices.cells, given by __getattr__ until release 0.2
    "HolderRack",
    "Landing",
    "LoadCells",
    "PaperFeeder",
    "Pose",
    "RunwayCameras",
]

_MOVED_TO_CELLS = ("AirplaneCell", "GripperCell")
"""The names that moved to :mod:`cell.devices.cells`, still given here (see ``__getattr__``) until release 0.2."""


def __getattr__(name: str) -> Any:
    """``AirplaneCell`` and ``GripperCell``, which moved to :mod:`cell.devices.cells`: warn, then give them.

    The old import, ``from cell.devices.interfaces import AirplaneCell``, works until release 0.2.
    """
    if name not in _MOVED_TO_CELLS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(
        f"cell.devices.interfaces.{name} moved to cell.devices.cells.{name}; "
        "the old name goes in release 0.2",
        DeprecationWarning,
        stacklevel=2,
    )
    from cell.devices import cells  # here, not at the top: cells imports this module

    return getattr(cells, name)


@dataclass(frozen=True)
class Pose:
    """A tool pose in the cell frame: position in mm and rotation about z in degrees."""

    x: float
    y: float
    z: float
    yaw: float = 0.0

    def distance_to(self, other: Pose) -> float:
        """Straight-line distance in mm."""
        return ((self.x - other.x) ** 2 + (self.y - other.y) ** 2 + (self.z - other.z) ** 2) ** 0.5


@dataclass(frozen=True)
class Landing:
    """Where a thrown plane came to rest, as the cameras saw it."""

    x_m: float
    y_m: float
    confidence: float


@runtime_checkable
class Arm(Protocol):
    """One robot arm with its tool (parallel gripper, or presser with suction cup)."""

    name: str

    def move_to(self, pose: Pose, speed_mm_s: float | None = None) -> CommandHandle:
        """Move the tool to ``pose`` (checked against the workspace before anything moves)."""
        ...

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        """Close or open the parallel gripper.

        Closing is onto an object about ``object_mm`` thick across the fingers (0: a sheet of
        paper). The result when closing: True held, False closed onto nothing, None when the arm
        cannot tell (no sensor for an object that thin: a real xArm Gripper cannot feel a 0.1 mm
        sheet). Opening answers False.
        """
        ...

    def set_suction(self, on: bool) -> CommandHandle:
        """Switch the suction cup; the result is True if something is held."""
        ...

    def swing_and_release(self, release_deg: float) -> CommandHandle:
        """Throwing swing about the shoulder, opening the gripper when the arm passes ``release_deg``."""
        ...

    def home(self) -> CommandHandle:
        """Clear any controller error and move to the park pose."""
        ...

    def halt(self) -> None:
        """Stop any motion now (pre-emption, second Ctrl-C)."""
        ...

    @property
    def error_code(self) -> int:
        """The controller's error code, 0 when healthy."""
        ...


@runtime_checkable
class PaperFeeder(Protocol):
    """The printer that feeds one blank sheet onto the folding table."""

    name: str

    def feed_sheet(self) -> CommandHandle:
        """Feed one sheet; fails with a ``misfeed`` fault when no sheet arrives."""
        ...


@runtime_checkable
class HolderRack(Protocol):
    """The rack of 3D-printed holders with double-sided tape, picked by suction."""

    name: str

    @property
    def holders_left(self) -> int:
        """Holders still in the rack."""
        ...

    def slot_pose(self) -> Pose:
        """Pose of the next holder, for the suction cup to pick it."""
        ...


@runtime_checkable
class RunwayCameras(Protocol):
    """The ceiling cameras over the runway."""

    name: str

    def capture_background(self) -> CommandHandle:
        """Take a new background of the runway (what is on the floor now becomes background)."""
        ...

    def locate_landing(self) -> CommandHandle:
        """Find the newest plane on the runway; the result is a :class:`Landing`."""
        ...


@runtime_checkable
class Cutter(Protocol):
    """The cutter of the gripper cell: cuts a fresh sheet from its stock along a vector path."""

    name: str

    def cut(self, design: dict[str, float]) -> CommandHandle:
        """Take a fresh sheet and cut the design's pattern; fails with ``cut_failed`` on a torn cut."""
        ...

    def recover(self) -> CommandHandle:
        """Bring the cutter back to a state in which it cuts (out of an alarm lock, a stuck job)."""
        ...


@runtime_checkable
class LoadCells(Protocol):
    """The two parallel load cells of the pull-test fixture."""

    name: str

    def tare(self) -> CommandHandle:
        """Zero both cells (before each pull test)."""
        ...

    def record(self, n_samples: int = 240) -> CommandHandle:
        """Record ``n_samples`` at 80 Hz; the result is ``(t_s, left_n, right_n)`` arrays in newtons."""
        ...
