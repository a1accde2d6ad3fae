"""The simulated airplane cell's shared physical state: the sheet, the holder, the plane in flight.

The simulated devices do not know what a paper airplane is; they move, grip and suck, and this
world works out what those actions did to the paper, with the geometry of real folding:

- closing the gripper on the table within ``GRASP_RADIUS_MM`` of a free top corner grasps it;
  the corner then follows the gripper;
- opening the gripper lays the corner down: the crease is the perpendicular bisector of the
  corner's start and the point where it was laid (folding a corner onto a point creases the
  paper along that line);
- the presser pressing along a crease (both ends of its stroke within ``PRESS_TOLERANCE_MM`` of
  the line) makes it permanent; a holder does not stick on an unpressed, springy fold;
- the released plane flies with the physics of :mod:`cell.sim.airplane_folding` and
  :mod:`cell.sim.airplane_throw`, using the fold parameters read back from the creases actually
  made, with the cell's folding calibration bias and repeatability scatter
  (:func:`cell.sim.airplane_throw.built_folds`) applied on top.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from cell.devices.handles import DeviceFault
from cell.devices.interfaces import Landing, Pose
from cell.sheet.airplane_folds import (
    HOLDER_SPOT_MM,
    SHEET_LENGTH_MM,
    SHEET_WIDTH_MM,
    corner_position,
    fold_from_crease,
)
from cell.sim.airplane_folding import fold_plane
from cell.sim.airplane_throw import AirplaneCellConditions, Flight, built_folds, throw_plane
from cell.sim.faults import FaultInjector
from cell.sim.random_streams import KeyedStream
from cell.sim.timing import FailAt

if TYPE_CHECKING:
    from cell.sim.arm import ArmBody

GRASP_RADIUS_MM = 8.0
PRESS_TOLERANCE_MM = 4.0
TABLE_CONTACT_MM = 5.0


@dataclass
class Crease:
    """One fold made on the sheet: which corner, where it started and where it was laid (sheet mm)."""

    side: str
    corner_xy: tuple[float, float]
    laid_xy: tuple[float, float]
    pressed: bool = False

    def distance_to_line(self, x: float, y: float) -> float:
        """Distance in mm from a sheet point to the crease line."""
        cx, cy = self.corner_xy
        lx, ly = self.laid_xy
        mx, my = (cx + lx) / 2.0, (cy + ly) / 2.0
        nx, ny = lx - cx, ly - cy  # normal of the crease
        norm = math.hypot(nx, ny) or 1.0
        return abs((x - mx) * nx + (y - my) * ny) / norm


@dataclass
class Sheet:
    """The sheet on the table (or in a gripper)."""

    creases: dict[str, Crease] = field(default_factory=dict)
    grasped_corner: str | None = None
    will_slip: bool = False
    spoiled: str | None = None
    holder_attached: bool = False
    held_by_holder: bool = False


@dataclass
class PlaneOnRunway:
    """A plane thrown onto the runway: its flight and when it comes to rest (simulated s)."""

    flight: Flight
    lands_at: float
    in_background: bool = False
    planform_mm: tuple[tuple[float, float], ...] = ()  #: its folded outline (s back from the nose, y)
    rest_heading_rad: float | None = (
        None  #: where its nose points on the floor (the cameras' first look draws it)
    )
    grey: float = 0.0  #: how bright its paper looks to the cameras


class AirplaneWorld:
    """What the simulated devices act on; see the module docstring."""

    def __init__(
        self,
        sheet_origin_mm: tuple[float, float],
        table_z_mm: float,
        conditions: AirplaneCellConditions,
        seed: int,
        faults: FaultInjector,
        rack_pose: Pose,
        bin_pose: Pose,
        on_holder_taken: Callable[[], None] | None = None,
    ) -> None:
        """A world with an empty table; flight noise drawn from a stream derived from ``seed``."""
        self.faults = faults
        self.rack_pose = rack_pose
        self.bin_pose = bin_pose
        self.on_holder_taken = on_holder_taken
        self.sheet_origin_mm = sheet_origin_mm
        self.table_z_mm = table_z_mm
        self.conditions = conditions
        self.sheet: Sheet | None = None
        self.cup: str | None = None  # what the presser's suction cup holds: "holder", "sheet" or None
        self.planes: list[PlaneOnRunway] = []
        self.flights: list[Flight] = []
        self.discarded_sheets = 0
        self.stream = KeyedStream(seed, 0xF11E)

    # -- frames ---------------------------------------------------------------------------------

    def to_sheet(self, pose: Pose) -> tuple[float, float]:
        """Cell-frame pose to sheet-frame (x, y) in mm."""
        return pose.x - self.sheet_origin_mm[0], pose.y - self.sheet_origin_mm[1]

    def to_cell(self, x: float, y: float, z: float | None = None) -> Pose:
        """Sheet-frame point to a cell-frame pose at table height (or ``z``)."""
        return Pose(
            x + self.sheet_origin_mm[0], y + self.sheet_origin_mm[1], self.table_z_mm if z is None else z
        )

    def on_table(self, pose: Pose) -> bool:
        """Whether a tool at ``pose`` touches the table top."""
        return pose.z - self.table_z_mm <= TABLE_CONTACT_MM

    # -- feeder ---------------------------------------------------------------------------------

    def deliver_sheet(self) -> bool:
        """A fed sheet lands on the table; False if the table is not clear."""
        if self.sheet is not None:
            return False
        self.sheet = Sheet()
        return True

    # -- folding --------------------------------------------------------------------------------

    def grasp_corner(self, pose: Pose) -> str | None:
        """Close the gripper at ``pose``: grasp the free corner there, if any."""
        if self.sheet is None or self.sheet.spoiled or not self.on_table(pose):
            return None
        x, y = self.to_sheet(pose)
        for side in ("left", "right"):
            if side in self.sheet.creases:
                continue
            cx, cy = corner_position(side)
            if math.hypot(x - cx, y - cy) <= GRASP_RADIUS_MM:
                self.sheet.grasped_corner = side
                return side
        return None

    def release_corner(self, pose: Pose) -> Crease | None:
        """Open the gripper at ``pose``: lay the grasped corner down there and crease the sheet."""
        if self.sheet is None or self.sheet.grasped_corner is None:
            return None
        side = self.sheet.grasped_corner
        self.sheet.grasped_corner = None
        crease = Crease(side, corner_position(side), self.to_sheet(pose))
        self.sheet.creases[side] = crease
        return crease

    def slip_corner(self) -> None:
        """The corner slips from the gripper mid-fold: the sheet is crumpled and unusable."""
        if self.sheet is not None:
            self.sheet.grasped_corner = None
            self.sheet.will_slip = False
            self.sheet.spoiled = "corner slipped from the gripper mid-fold"

    def press_stroke(self, start: Pose, end: Pose) -> str | None:
        """The presser moved along the table from ``start`` to ``end``: press the crease it followed."""
        if self.sheet is None or not (self.on_table(start) and self.on_table(end)):
            return None
        a, b = self.to_sheet(start), self.to_sheet(end)
        if math.hypot(a[0] - b[0], a[1] - b[1]) < 20.0:
            return None
        for side, crease in self.sheet.creases.items():
            if max(crease.distance_to_line(*a), crease.distance_to_line(*b)) <= PRESS_TOLERANCE_MM:
                crease.pressed = True
                return side
        return None

    # -- holder and throw -----------------------------------------------------------------------

    def plane_ready(self) -> str | None:
        """None if the sheet is a finished, pressed plane; otherwise why not."""
        if self.sheet is None:
            return "no sheet on the table"
        if self.sheet.spoiled:
            return f"sheet is spoiled ({self.sheet.spoiled})"
        missing = [s for s in ("left", "right") if s not in self.sheet.creases]
        if missing:
            return f"{' and '.join(missing)} fold not made"
        loose = [s for s, c in self.sheet.creases.items() if not c.pressed]
        if loose:
            return f"{' and '.join(loose)} crease not pressed flat"
        return None

    def holder_spot(self) -> tuple[float, float]:
        """Where the holder goes on the folded plane (sheet frame)."""
        return HOLDER_SPOT_MM

    def attach_holder(self, pose: Pose) -> str | None:
        """Suction released at ``pose`` with a holder in the cup: stick it on; else say why not."""
        if self.cup != "holder":
            return "no holder in the suction cup"
        self.cup = None
        problem = self.plane_ready()
        if problem is None and self.on_table(pose):
            hx, hy = self.holder_spot()
            x, y = self.to_sheet(pose)
            if math.hypot(x - hx, y - hy) <= 15.0:
                assert self.sheet is not None
                self.sheet.holder_attached = True
                return None
            problem = "holder placed off the plane's centre line"
        return f"holder did not stick: {problem or 'released above the table'}"

    def grasp_holder(self, pose: Pose) -> bool:
        """Gripper closed at ``pose``: take the plane by its holder."""
        if self.sheet is None or not self.sheet.holder_attached:
            return False
        hx, hy = self.holder_spot()
        x, y = self.to_sheet(pose)
        if math.hypot(x - hx, y - hy) > GRASP_RADIUS_MM * 2:
            return False
        self.sheet.held_by_holder = True
        return True

    def release_plane(self, release_deg: float, now: float) -> Flight | None:
        """The throwing swing let go at ``release_deg``: the plane flies; returns its flight."""
        if self.sheet is None or not self.sheet.held_by_holder:
            return None
        made: dict[str, float] = {}
        for side, crease in self.sheet.creases.items():
            made[f"{side}_fold_mm"], made[f"{side}_fold_deg"] = fold_from_crease(
                crease.corner_xy, crease.laid_xy, side
            )
        plane = fold_plane(*built_folds(made, self.stream.rng, self.conditions))
        flight = throw_plane(plane, release_deg, self.stream.rng, self.conditions)
        self.sheet = None
        self.planes.append(PlaneOnRunway(flight, now + flight.flight_time_s, planform_mm=plane.planform_mm))
        self.flights.append(flight)
        return flight

    def pick_sheet(self, pose: Pose) -> bool:
        """Suction switched on at ``pose`` on the table: lift the sheet lying there."""
        if self.sheet is None or self.cup is not None or not self.on_table(pose):
            return False
        x, y = self.to_sheet(pose)
        if not (0.0 <= x <= SHEET_WIDTH_MM and 0.0 <= y <= SHEET_LENGTH_MM):
            return False
        self.cup = "sheet"
        return True

    def drop_from_cup(self, over_bin: bool) -> str | None:
        """Suction switched off: a sheet over the bin is discarded; a holder falls. Returns what fell."""
        held, self.cup = self.cup, None
        if held == "sheet" and over_bin:
            self.sheet = None
            self.discarded_sheets += 1
        elif held == "sheet":
            self.cup = None  # dropped back onto the table, still there
        return held

    # -- what the arms' actions do (the ArmWorld hooks of cell.sim.arm) ---------------------------

    def gripper_closed(self, arm: ArmBody) -> bool:
        """Close on a free corner (drawing once whether it will slip mid-fold), or on the holder."""
        corner = self.grasp_corner(arm.pose)
        if corner and self.sheet is not None:
            self.sheet.will_slip = self.faults.happens("fold_slip")
        return bool(corner) or self.grasp_holder(arm.pose)

    def gripper_opened(self, arm: ArmBody) -> None:
        """Lay the grasped corner down (creasing the sheet)."""
        self.release_corner(arm.pose)

    def suction_switched(self, arm: ArmBody, on: bool) -> bool:
        """Pick a holder at the rack (it may be lost) or the sheet on the table; release over the plane or bin."""
        if on:
            if arm.pose.distance_to(self.rack_pose) < 5.0:
                if self.on_holder_taken is not None:  # the attaching skill counts the rack's holders
                    self.on_holder_taken()
                if self.faults.happens("holder_miss"):
                    return False  # the holder fell back into the rack's tray: lost
                self.cup = "holder"
                return True
            return self.pick_sheet(arm.pose)
        if self.cup == "holder":
            self.attach_holder(arm.pose)
        elif self.cup == "sheet":
            self.drop_from_cup(over_bin=arm.pose.distance_to(self.bin_pose) < 30.0)
        return False

    def motion_starting(self, arm: ArmBody, target: Pose) -> FailAt | None:
        """A corner drawn to slip does so half-way through the carry."""
        sheet = self.sheet
        if arm.tool == "gripper" and sheet is not None and sheet.grasped_corner and sheet.will_slip:
            fault = DeviceFault("fold_slip", arm.name, "sheet corner slipped from the gripper mid-fold")
            return 0.5, fault, self.slip_corner
        return None

    def motion_done(self, arm: ArmBody, start: Pose, end: Pose) -> None:
        """A presser stroke along the table presses the crease it followed."""
        if arm.tool == "presser":
            self.press_stroke(start, end)

    def arm_stopped(self, arm: ArmBody) -> None:
        """An arm that stops while holding a corner loses it."""
        if arm.tool == "gripper" and self.sheet is not None and self.sheet.grasped_corner:
            self.slip_corner()

    def swing_released(self, arm: ArmBody, release_deg: float, now: float) -> bool:
        """The plane flies if the gripper held it."""
        return self.release_plane(release_deg, now) is not None

    # -- runway ---------------------------------------------------------------------------------

    def newest_landing(self, now: float) -> Landing | None | str:
        """The newest plane at rest that is not in the background; "flying" if it is still in the air."""
        fresh = [p for p in self.planes if not p.in_background]
        if not fresh:
            return None
        plane = fresh[-1]
        if plane.lands_at > now:
            return "flying"
        return Landing(plane.flight.distance_m, plane.flight.lateral_m, 1.0)

    def absorb_into_background(self) -> int:
        """The runway is cleared: its planes are picked up (kept in ``planes`` for the record); returns how many."""
        fresh = [p for p in self.planes if not p.in_background]
        for plane in fresh:
            plane.in_background = True
        return len(fresh)
