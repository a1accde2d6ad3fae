"""The simulated gripper cell's shared physical state: the cut sheet, the fixture, the pull.

The simulated arms (:class:`cell.sim.arm.SimArm`) and the cutter and load cells
(:mod:`cell.sim.gripper_devices`) act on this world; it decides what their actions did:

- the cutter leaves a cut sheet on its mat (``mat_pose``);
- closing a gripper within ``GRASP_RADIUS_MM`` of the sheet on the mat lifts it (it may be
  drawn to drop mid-carry: a ``sheet_drop`` fault); opening it over the fixture lays it there,
  over the bin discards it, anywhere else drops it on the floor;
- on the fixture, closing a gripper at one of the two pulled corners grasps that corner;
- when both arms hold a corner and move outwards along the pulling axis, the pull test runs:
  its load-cell traces come from the pull-test physics of :mod:`cell.sim.gripper` for the
  design that was cut and the object on the fixture, and a recording that overlaps the pull
  returns them (a recording with no pull returns the cells' noise about zero).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from cell.devices.handles import DeviceFault
from cell.devices.interfaces import Pose
from cell.sim.faults import FaultInjector
from cell.sim.gripper import GripperCellConditions, pull_test
from cell.sim.random_streams import KeyedStream
from cell.sim.timing import FailAt

if TYPE_CHECKING:
    from cell.sim.arm import ArmBody

GRASP_RADIUS_MM = 8.0
PLACE_RADIUS_MM = 10.0
PULL_MIN_MM = 10.0  #: an outward move along the axis this long, with both corners held, is a pull


@dataclass
class CutSheet:
    """A sheet that was cut: its design, where it is, and who holds it."""

    design: dict[str, float]
    location: str = "mat"  # mat | carried | fixture | floor
    spoiled: str | None = None
    will_drop: bool = False
    carried_by: str | None = None
    corners_held: set[str] = field(default_factory=set)
    pulls: int = 0


@dataclass
class Pull:
    """A pull test in progress or done: when it started and what the load cells will read."""

    started_at: float
    time_s: np.ndarray
    left_n: np.ndarray
    right_n: np.ndarray
    true_grip_force_n: float


class GripperWorld:
    """What the gripper cell's devices act on; see the module docstring."""

    def __init__(
        self,
        mat_pose: Pose,
        fixture_pose: Pose,
        corner_offset_mm: float,
        bin_pose: Pose,
        object_size_cm: float,
        faults: FaultInjector,
        seed: int,
        conditions: GripperCellConditions | None = None,
    ) -> None:
        """An empty cell with ``object_size_cm`` on the fixture; physics noise drawn from ``seed``."""
        self.mat_pose = mat_pose
        self.fixture_pose = fixture_pose
        self.corner_offset_mm = corner_offset_mm
        self.bin_pose = bin_pose
        self.object_size_cm = object_size_cm
        self.faults = faults
        self.conditions = conditions or GripperCellConditions()
        self.sheet: CutSheet | None = None
        self.pull: Pull | None = None
        self.discarded = 0
        self.dropped = 0
        self._pulling: dict[str, float] = {}
        self.stream = KeyedStream(seed, 0x6219)

    # -- cutter ---------------------------------------------------------------------------------

    def sheet_cut(self, design: dict[str, float], torn: bool) -> None:
        """The cutter put a freshly cut sheet on its mat (torn if the knife failed)."""
        self.sheet = CutSheet(dict(design), spoiled="torn by the knife" if torn else None)

    def mat_is_clear(self) -> bool:
        """Whether the cutter's mat is free for the next cut."""
        return self.sheet is None or self.sheet.location != "mat"

    # -- corners --------------------------------------------------------------------------------

    def corner_pose(self, which: str) -> Pose:
        """Pose of a pulled corner on the fixture ("left" at -x, "right" at +x)."""
        sign = -1.0 if which == "left" else 1.0
        f = self.fixture_pose
        return Pose(f.x + sign * self.corner_offset_mm, f.y, f.z)

    def _corner_at(self, pose: Pose) -> str | None:
        for which in ("left", "right"):
            if pose.distance_to(self.corner_pose(which)) <= GRASP_RADIUS_MM:
                return which
        return None

    # -- the ArmWorld hooks of cell.sim.arm -----------------------------------------------------

    def gripper_closed(self, arm: ArmBody) -> bool:
        """Lift the sheet from the mat, or grasp a corner of the sheet on the fixture."""
        sheet = self.sheet
        if sheet is None:
            return False
        if sheet.location == "mat" and arm.pose.distance_to(self.mat_pose) <= GRASP_RADIUS_MM:
            sheet.location, sheet.carried_by = "carried", arm.name
            sheet.will_drop = self.faults.happens("sheet_drop")
            return True
        if sheet.location == "fixture":
            corner = self._corner_at(arm.pose)
            if corner is not None:
                sheet.corners_held.add(arm.name)
                return True
        return False

    def gripper_opened(self, arm: ArmBody) -> None:
        """Let go of the carried sheet (on the fixture, in the bin, or on the floor), or of a corner."""
        sheet = self._let_go_of_corner(arm)
        if sheet is not None and sheet.location == "carried" and sheet.carried_by == arm.name:
            sheet.carried_by = None
            if arm.pose.distance_to(self.fixture_pose) <= PLACE_RADIUS_MM:
                sheet.location = "fixture"
            elif arm.pose.distance_to(self.bin_pose) <= 30.0:
                self.sheet = None
                self.discarded += 1
            else:
                self._drop()

    def suction_switched(self, arm: ArmBody, on: bool) -> bool:
        """The gripper cell's arms have no suction cups."""
        return False

    def motion_starting(self, arm: ArmBody, target: Pose) -> FailAt | None:
        """A carried sheet drawn to drop does so mid-move; both corners pulled outwards start the pull."""
        sheet = self.sheet
        if sheet is None:
            return None
        if sheet.location == "carried" and sheet.carried_by == arm.name and sheet.will_drop:
            return (
                0.5,
                DeviceFault("sheet_drop", arm.name, "the cut sheet slipped out of the gripper"),
                self._drop,
            )
        if sheet.location == "fixture" and arm.name in sheet.corners_held:
            outward = (target.x - arm.pose.x) * (1.0 if arm.pose.x > self.fixture_pose.x else -1.0)
            if outward >= PULL_MIN_MM:
                self._pulling[arm.name] = arm.clock.now()
                if len(self._pulling) == 2 and len(sheet.corners_held) == 2:
                    self._start_pull(min(self._pulling.values()))
        return None

    def motion_done(self, arm: ArmBody, start: Pose, end: Pose) -> None:
        """Nothing: carried sheets follow the gripper implicitly."""

    def arm_stopped(self, arm: ArmBody) -> None:
        """An arm that stops drops what it carries and lets go of its corner."""
        sheet = self._let_go_of_corner(arm)
        if sheet is not None and sheet.location == "carried" and sheet.carried_by == arm.name:
            self._drop()

    def swing_released(self, arm: ArmBody, release_deg: float, now: float) -> bool:
        """No throwing in this cell."""
        return False

    # -- the pull -------------------------------------------------------------------------------

    def _let_go_of_corner(self, arm: ArmBody) -> CutSheet | None:
        """``arm`` no longer holds a corner (nor pulls); returns the sheet, if there is one."""
        if self.sheet is not None:
            self.sheet.corners_held.discard(arm.name)
            self._pulling.pop(arm.name, None)
        return self.sheet

    def _drop(self) -> None:
        if self.sheet is not None:
            self.sheet.location, self.sheet.carried_by = "floor", None
            self.dropped += 1

    def _start_pull(self, started_at: float) -> None:
        sheet = self.sheet
        assert sheet is not None
        sheet.pulls += 1
        self._pulling.clear()
        if sheet.spoiled:  # a torn sheet grips nothing: the cells see their noise only
            self.pull = None
            return
        result = pull_test(sheet.design, self.object_size_cm, self.stream.rng, self.conditions)
        traces = result.traces
        self.pull = Pull(started_at, traces.time_s, traces.left_n, traces.right_n, result.true_grip_force_n)

    def recorded_traces(self, started_at: float, n_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the load cells record from ``started_at``: the pull's traces if one began then, else noise."""
        c = self.conditions
        t = np.arange(n_samples) / c.sample_rate_hz
        pull = self.pull
        if pull is not None and abs(pull.started_at - started_at) <= 0.5 and pull.left_n.size >= n_samples:
            return t, pull.left_n[:n_samples].copy(), pull.right_n[:n_samples].copy()
        noise = c.noise_sd_n * self.stream.rng.standard_normal((2, n_samples))
        return t, noise[0], noise[1]

    def forces_at(self, now: float) -> tuple[float, float]:
        """The forces (N) on the left and right load cells at time ``now``: the pull's, else none.

        What a real load cell stands under at that moment, for emulated load-cell boards that
        sample the simulated pull test as a real board samples the physical one.
        """
        pull = self.pull
        if pull is None or now < pull.started_at:
            return 0.0, 0.0
        k = int((now - pull.started_at) * self.conditions.sample_rate_hz)
        if k >= pull.left_n.size:
            return 0.0, 0.0
        return float(pull.left_n[k]), float(pull.right_n[k])
