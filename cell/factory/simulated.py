"""Builders of the simulated device types, the task's simulated world they act on, and its couplings.

Imported only for a cell with a ``sim_*`` device. :func:`airplane_world` and :func:`gripper_world`
put the task's world and its fault injector into the cell's :class:`~cell.factory.CellParts`
before any device is built; each ``build_sim_<type>`` then builds its device on that world. The
couplings (:func:`couple_arm`, :func:`sheet_on_simulated_table`, :func:`cutter_mat_hooks`) let a
real device of a mixed cell tell the world what it did: there the sheet exists only in the
simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cell.config import SimArmConfig, SimCamerasConfig, SimCutterConfig, SimFeederConfig, SimLoadCellsConfig
from cell.devices.handles import DeviceFault
from cell.devices.interfaces import Arm, Pose
from cell.factory import CellParts, _workspace
from cell.sheet.gripper_cuts import HALF_DIAGONAL_MM
from cell.sim.airplane_throw import AirplaneCellConditions
from cell.sim.arm import SimArm
from cell.sim.cameras import SimCameras
from cell.sim.devices import SimFeeder
from cell.sim.faults import FaultInjector
from cell.sim.gripper_devices import SimCutter, SimLoadCells
from cell.sim.gripper_world import GripperWorld
from cell.sim.world import AirplaneWorld
from cell.sim.world_coupling import WorldCoupledArm


def airplane_world(parts: CellParts, conditions: AirplaneCellConditions | None = None) -> AirplaneWorld:
    """The airplane task's simulated world (and fault injector), put into ``parts``."""
    config = parts.config
    parts.faults = FaultInjector(config.faults, parts.seed)
    world = AirplaneWorld(
        config.sheet_origin_mm,  # type: ignore[union-attr]
        config.table_z_mm,  # type: ignore[union-attr]
        conditions or AirplaneCellConditions(),
        parts.seed,
        faults=parts.faults,
        rack_pose=Pose(*config.devices.holders.slot),  # type: ignore[union-attr]
        bin_pose=Pose(*config.bin),
    )
    parts.world = world
    parts.streams += [parts.faults.stream, world.stream]
    return world


def gripper_world(parts: CellParts, object_size_cm: float) -> GripperWorld:
    """The gripper task's simulated world (object ``object_size_cm`` on the fixture), put into ``parts``."""
    config = parts.config
    parts.faults = FaultInjector(config.faults, parts.seed)
    world = GripperWorld(
        Pose(*config.mat),  # type: ignore[union-attr]
        Pose(*config.fixture),  # type: ignore[union-attr]
        HALF_DIAGONAL_MM,
        Pose(*config.bin),
        object_size_cm,
        parts.faults,
        parts.seed,
    )
    parts.world = world
    parts.streams += [parts.faults.stream, world.stream]
    return world


def build_sim_arm(role: str, config: SimArmConfig, parts: CellParts) -> SimArm:
    """A simulated xArm 7 acting on the world (the factory puts it behind the guard)."""
    return SimArm(
        role,
        config.tool,
        parts.clock,
        parts.world,
        parts.faults,
        park=Pose(*config.park),
        workspace=_workspace(config),
        speed_mm_s=config.speed_mm_s,
    )


def build_sim_feeder(role: str, config: SimFeederConfig, parts: CellParts) -> SimFeeder:
    """The simulated printer: a sheet on the simulated table after ``feed_s``."""
    return SimFeeder(role, parts.clock, parts.world, parts.faults, feed_s=config.feed_s)


def build_sim_cameras(role: str, config: SimCamerasConfig, parts: CellParts) -> SimCameras:
    """The simulated ceiling cameras: frames rendered from the world's runway."""
    cameras = SimCameras(
        role,
        parts.clock,
        parts.world,
        parts.faults,
        parts.seed,
        background_s=config.background_s,
        locate_s=config.locate_s,
        rig_seed=parts.run_seed,
    )
    parts.streams.append(cameras.stream)
    return cameras


def build_sim_cutter(role: str, config: SimCutterConfig, parts: CellParts) -> SimCutter:
    """The simulated cutter: the design's sheet on the simulated mat."""
    return SimCutter(role, parts.clock, parts.world, parts.faults)


def build_sim_load_cells(role: str, config: SimLoadCellsConfig, parts: CellParts) -> SimLoadCells:
    """The simulated load cells, reading the world's pull test."""
    return SimLoadCells(role, parts.clock, parts.world, parts.faults)


def couple_arm(arm: Arm, config: Any, parts: CellParts) -> WorldCoupledArm:
    """A real arm of a mixed cell, telling the simulated world what it did (the world answers what it holds)."""
    return WorldCoupledArm(arm, parts.world, parts.clock, config.tool, Pose(*config.park))


def sheet_on_simulated_table(role: str, parts: CellParts) -> Callable[[], None]:
    """A real feeder's hook in a mixed cell: the sheet it fed appears on the simulated table."""
    world = parts.world

    def sheet_on_table() -> None:
        if not world.deliver_sheet():
            raise DeviceFault("table_occupied", role, "the printer fed a sheet but the table was not clear")

    return sheet_on_table


def cutter_mat_hooks(role: str, parts: CellParts) -> dict[str, Callable[..., None]]:
    """A real cutter's hooks in a mixed cell: the simulated mat must be clear, and the cut sheet lands on it."""
    world = parts.world

    def mat_clear() -> None:
        if not world.mat_is_clear():
            raise DeviceFault("mat_occupied", role, "a sheet is still on the mat: take it off first")

    def sheet_on_mat(design: dict[str, float]) -> None:
        world.sheet_cut(design, torn=False)

    return {"check_mat": mat_clear, "on_sheet_cut": sheet_on_mat}
