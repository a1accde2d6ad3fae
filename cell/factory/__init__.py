"""Build a cell from its validated cell file: each role's device from the device-type table.

A cell file names each device by role and type (:mod:`cell.config`); the table
:data:`cell.config.DEVICE_TYPES` (and the plug-ins of :mod:`cell.device_types`) gives each type's
builder, which this package calls with the cell's :class:`CellParts`. The built-in builders live
in :mod:`cell.factory.real` (the drivers of :mod:`cell.drivers`) and :mod:`cell.factory.simulated`
(the simulated devices of :mod:`cell.sim`), each imported only when a cell of its types is built:
a cell file without ``sim_*`` devices builds no simulated world and imports nothing from
``cell/sim``. Nothing under ``cell/sim`` or ``cell/drivers`` imports this package, so the
simulator and the drivers know nothing of cell files.

Every arm, whatever its type, is wrapped in the safety guard
(:class:`~cell.devices.safety.GuardedArm`): its workspace box always, its joint limits when the
arm's mount in the cell is known (every ``xarm``; an arm entry with a ``base``).

A cell may mix real and simulated devices (``cell_kind`` ``mixed``): the simulated devices act on
the task's simulated world, so then a real arm is coupled to that world
(:class:`~cell.sim.world_coupling.WorldCoupledArm`), the sheet an ``ipp_feeder`` feeds appears on
the simulated table and the sheet a ``grbl_cutter`` cuts on the simulated mat. A cell whose
devices are all simulated runs on the simulated clock; any real device puts the whole cell on the
wall clock.

Nothing is connected here: :meth:`AirplaneCell.open` connects, when the run starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cell.config import TOOL_TCP_OFFSET_MM, AirplaneCellConfig, AnyCellConfig, GripperCellConfig
from cell.devices.cells import AirplaneCell, GripperCell
from cell.devices.clock import Clock, SimClock, WallClock
from cell.devices.interfaces import Arm, Pose
from cell.devices.safety import ArmMount, GuardedArm, SwingGeometry, Workspace
from cell.sheet.gripper_cuts import HALF_DIAGONAL_MM

if TYPE_CHECKING:
    from cell.sim.airplane_throw import AirplaneCellConditions


@dataclass
class CellParts:
    """What a device builder is given besides its own entry: the whole cell and what its devices share.

    ``world`` and ``faults`` exist only in a cell with a simulated device (the task's simulated
    world and its fault injector, :mod:`cell.factory.simulated`); a builder of a real device
    couples to the world only when there is one. Simulated devices add their keyed random
    streams to ``streams`` (re-keyed per build attempt).
    """

    config: AnyCellConfig
    seed: int
    run_seed: int
    clock: Clock
    world: Any | None = None
    faults: Any | None = None
    streams: list[Any] = field(default_factory=list)

    @property
    def coupled(self) -> bool:
        """Whether the cell has a simulated world that real devices must tell what they did."""
        return self.world is not None


def _workspace(config: Any) -> Workspace:
    ws = config.workspace
    return Workspace(ws.x, ws.y, ws.z)


def _tcp_offset(config: Any) -> float:
    offset = getattr(config, "tcp_offset_mm", None)
    return offset if offset is not None else TOOL_TCP_OFFSET_MM[config.tool]


def arm_mount(config: Any) -> ArmMount | None:
    """The arm's mount in the cell, for the joint-limit check; None for an arm entry without ``base``."""
    if getattr(config, "base", None) is None:
        return None
    swing = getattr(config, "swing", None)  # an arm that throws says how it swings
    return ArmMount(
        base=tuple(config.base),  # type: ignore[arg-type]
        tcp_offset_mm=_tcp_offset(config),
        joint_limits_deg=tuple(tuple(r) for r in config.joint_limits_deg),  # type: ignore[misc]
        swing=SwingGeometry(swing.joint, swing.direction, swing.windup_deg, swing.end_deg)
        if swing is not None
        else SwingGeometry(),
    )


def guard_arm(arm: Arm, config: Any) -> GuardedArm:
    """``arm`` behind the safety guard of its entry (workspace, park, and the mount when known)."""
    joints = getattr(arm, "joints_deg", None)
    return GuardedArm(arm, _workspace(config), Pose(*config.park), arm_mount(config), joints=joints)


def _parts(config: AnyCellConfig, seed: int, run_seed: int | None) -> CellParts:
    clock: Clock = SimClock() if config.simulated else WallClock()
    return CellParts(config, seed, seed if run_seed is None else run_seed, clock)


def build_devices(config: AnyCellConfig, parts: CellParts) -> dict[str, Any]:
    """Each role's device, built by its type's builder; arms behind the guard (and, in a mixed cell, coupled)."""
    built: dict[str, Any] = {}
    for role, row in config.device_types().items():
        entry = getattr(config.devices, role)
        device = row.builder()(role, entry, parts)
        if row.kind == "arm":
            if parts.coupled and not row.simulated:  # a real arm of a mixed cell: the world must see it
                from cell.factory.simulated import couple_arm

                device = couple_arm(device, entry, parts)
            device = guard_arm(device, entry)
        built[role] = device
    return built


def _kind(config: AnyCellConfig) -> str:
    return {"simulated": "sim", "real": "real", "mixed": "mixed"}[config.cell_kind]


def build_airplane_cell(
    config: AirplaneCellConfig,
    seed: int,
    conditions: AirplaneCellConditions | None = None,
    run_seed: int | None = None,
) -> tuple[AirplaneCell, Any | None]:
    """The airplane cell, and the simulated world its simulated devices act on (None in a real cell).

    Fault and noise streams start from ``seed``; each build attempt re-keys them on
    ``(run_seed, trial, attempt)`` (``run_seed`` defaults to ``seed``).
    """
    parts = _parts(config, seed, run_seed)
    if config.has_simulated_device:
        from cell.factory.simulated import airplane_world

        airplane_world(parts, conditions)
    devices = build_devices(config, parts)
    cell = AirplaneCell(
        clock=parts.clock,
        folder=devices["folder"],
        presser=devices["presser"],
        feeder=devices["feeder"],
        holders=devices["holders"],
        cameras=devices["cameras"],
        sheet_origin_mm=config.sheet_origin_mm,
        table_z_mm=config.table_z_mm,
        bin_pose=Pose(*config.bin),
        throw_pose=Pose(*config.throw_pose),
        kind=_kind(config),
        fault_counts=parts.faults.counts if parts.faults is not None else None,
        random_streams=tuple(parts.streams),
        run_seed=parts.run_seed,
    )
    return cell, parts.world


def build_gripper_cell(
    config: GripperCellConfig, seed: int, object_size_cm: float | None = None, run_seed: int | None = None
) -> tuple[GripperCell, Any | None]:
    """The gripper cell (object ``object_size_cm`` on the fixture, else the file's) and its simulated world.

    The world is None in a cell of real devices. Streams as in :func:`build_airplane_cell`.
    """
    parts = _parts(config, seed, run_seed)
    size = float(object_size_cm if object_size_cm is not None else config.object_size_cm)
    if config.has_simulated_device:
        from cell.factory.simulated import gripper_world

        gripper_world(parts, size)
    devices = build_devices(config, parts)
    cell = GripperCell(
        clock=parts.clock,
        left_arm=devices["left_arm"],
        right_arm=devices["right_arm"],
        cutter=devices["cutter"],
        load_cells=devices["load_cells"],
        mat_pose=Pose(*config.mat),
        fixture_pose=Pose(*config.fixture),
        corner_offset_mm=HALF_DIAGONAL_MM,
        bin_pose=Pose(*config.bin),
        object_size_cm=size,
        kind=_kind(config),
        fault_counts=parts.faults.counts if parts.faults is not None else None,
        random_streams=tuple(parts.streams),
        run_seed=parts.run_seed,
    )
    return cell, parts.world


def build_cell(config: AnyCellConfig, seed: int, run_seed: int | None = None) -> AirplaneCell | GripperCell:
    """The cell of a cell file, either task (the simulated world, if any, stays inside its devices)."""
    if isinstance(config, GripperCellConfig):
        return build_gripper_cell(config, seed, run_seed=run_seed)[0]
    return build_airplane_cell(config, seed, run_seed=run_seed)[0]
