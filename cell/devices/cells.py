"""The cells: each task's devices on one clock, and the lifecycle every cell shares.

A cell is what a run drives: :class:`AirplaneCell` (fold, throw, watch the runway) or
:class:`GripperCell` (cut, pull-test the kirigami gripper). Both are :class:`Cell`: the runner and
the skills begin a build attempt, halt the arms, open and close the devices the same way, whatever
the task, and only the skills of one task reach its own devices (``cell.folder``, ``cell.cutter``).
The devices themselves are the protocols of :mod:`cell.devices.interfaces`;
:mod:`cell.factory` builds a cell from a cell file.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import KW_ONLY, dataclass
from typing import Any

from cell.devices.clock import Clock
from cell.devices.interfaces import Arm, Cutter, HolderRack, LoadCells, PaperFeeder, Pose, RunwayCameras
from cell.devices.lifecycle import close_devices, open_devices


@dataclass
class Cell(ABC):
    """What every cell has and does: devices on one clock, attempts, halting, opening and closing.

    A subclass is a dataclass that declares its devices (and their poses) as fields and says
    which of them are :attr:`arms` and which it opens (:attr:`devices`). The fields here are
    keyword-only, so that a cell's constructor takes the clock and then its devices first.
    """

    clock: Clock
    _: KW_ONLY
    kind: str = "sim"  #: "sim", "real" or "mixed" (the cell file's ``kind``)
    fault_counts: dict[str, int] | None = None  #: simulated cells: faults injected so far, by kind
    random_streams: tuple[Any, ...] = ()  #: simulated devices' streams, re-keyed per build attempt
    run_seed: int = 0

    @property
    @abstractmethod
    def arms(self) -> tuple[Arm, ...]:
        """Every arm, for parking and halting."""

    @property
    @abstractmethod
    def devices(self) -> tuple[object, ...]:
        """Every device, in the order they are opened."""

    def begin_attempt(self, trial: int, attempt: int) -> None:
        """A build attempt starts: simulated devices draw its randomness from (run seed, trial, attempt)."""
        for stream in self.random_streams:
            stream.begin_attempt(self.run_seed, trial, attempt)

    def halt(self) -> None:
        """Stop every arm now."""
        for arm in self.arms:
            arm.halt()

    def open(self) -> None:
        """Open every device that talks to hardware (DeviceOpenError names the first that cannot)."""
        open_devices(self.devices)

    def close(self) -> list[str]:
        """Release every device connection; returns the problems met (never raises)."""
        return close_devices(reversed(self.devices))


@dataclass
class GripperCell(Cell):
    """The devices of the kirigami gripper cell, and the clock they run on.

    Frame: the fixture's object is centred at ``fixture_pose``; the sheet's pulling diagonal lies
    along x there, so its pulled corners are ``corner_offset_mm`` either side in x.
    """

    left_arm: Arm
    right_arm: Arm
    cutter: Cutter
    load_cells: LoadCells
    mat_pose: Pose = Pose(450.0, -300.0, 0.0)
    fixture_pose: Pose = Pose(450.0, 0.0, 0.0)
    corner_offset_mm: float = 53.88
    bin_pose: Pose = Pose(150.0, -350.0, 120.0)
    object_size_cm: float = 5.0

    @property
    def arms(self) -> tuple[Arm, ...]:
        """Both arms, for parking and halting."""
        return (self.left_arm, self.right_arm)

    @property
    def devices(self) -> tuple[object, ...]:
        """Every device, in the order they are opened."""
        return (self.left_arm, self.right_arm, self.cutter, self.load_cells)


@dataclass
class AirplaneCell(Cell):
    """The devices of the airplane cell, and the clock they run on."""

    folder: Arm
    presser: Arm
    feeder: PaperFeeder
    holders: HolderRack
    cameras: RunwayCameras
    sheet_origin_mm: tuple[float, float] = (300.0, -108.0)
    table_z_mm: float = 0.0
    bin_pose: Pose = Pose(150.0, -350.0, 120.0)
    throw_pose: Pose = Pose(0.0, 0.0, 450.0)

    @property
    def arms(self) -> tuple[Arm, ...]:
        """Both arms, for parking and halting."""
        return (self.folder, self.presser)

    @property
    def devices(self) -> tuple[object, ...]:
        """Every device, in the order they are opened."""
        return (self.folder, self.presser, self.feeder, self.holders, self.cameras)
