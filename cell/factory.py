"""Build a cell from its validated cell file: the one module that knows every device type.

A cell file names each device by role and type (:mod:`cell.config`). This module turns each entry
into its device: ``sim_*`` types into the simulated devices of :mod:`cell.sim`, ``xarm`` into the
xArm driver of :mod:`cell.drivers.xarm_arm`, ``ipp_feeder`` into the IPP printer driver of
:mod:`cell.drivers.ipp_feeder`, ``grbl_cutter`` and ``hx711_load_cells`` into the serial drivers
behind :mod:`cell.drivers.pattern_cutter` and :mod:`cell.drivers.fixture_load_cells`, the camera
types into :mod:`cell.sim.cameras` or the frame cameras of :mod:`cell.drivers`; nothing under ``cell/sim`` or ``cell/drivers`` imports it, so
the simulator and the drivers know nothing of cell files.

Every arm, simulated or real, is wrapped in the safety guard
(:class:`~cell.devices.safety.GuardedArm`): its workspace box always, its joint limits when the
arm's mount in the cell is known (every ``xarm``; a ``sim_arm`` with a ``base``).

A cell may mix real and simulated devices. The simulated peripherals act on the task's simulated
world, so a real arm in such a cell is coupled to that world
(:class:`~cell.sim.world_coupling.WorldCoupledArm`), a sheet the printer of an ``ipp_feeder``
feeds appears on the simulated table, and a sheet a ``grbl_cutter`` cuts on the simulated mat. A cell whose devices are all simulated runs
on the simulated clock; any real device puts the whole cell on the wall clock.

Nothing is connected here: :meth:`AirplaneCell.open` connects, when the run starts.
"""

from __future__ import annotations

from cell.config import (
    TOOL_TCP_OFFSET_MM,
    AnyCellConfig,
    CellConfig,
    GrblCutterConfig,
    GripperCellConfig,
    Hx711LoadCellsConfig,
    IppFeederConfig,
    OpenCVCamerasConfig,
    RealSenseCamerasConfig,
    SimArmConfig,
    SimCamerasConfig,
    SimCutterConfig,
    SimFeederConfig,
    SimLoadCellsConfig,
    XArmConfig,
)
from cell.devices.clock import Clock, SimClock, WallClock
from cell.devices.handles import DeviceFault
from cell.devices.interfaces import AirplaneCell, Arm, Cutter, GripperCell, LoadCells, PaperFeeder, Pose
from cell.devices.safety import ArmMount, GuardedArm, SwingGeometry, Workspace
from cell.drivers.fixture_load_cells import FixtureLoadCells
from cell.drivers.grbl_cutter import GrblCutter
from cell.drivers.ipp_feeder import IppFeeder, IppFeederSettings
from cell.drivers.load_cells import LoadCellCalibration, SerialLoadCells
from cell.drivers.opencv_cameras import OpenCVCameras
from cell.drivers.pattern_cutter import KnifeSettings, PatternCutter
from cell.drivers.realsense_cameras import RealSenseCameras
from cell.drivers.xarm_arm import XArmArm, XArmSettings
from cell.sheet.gripper_cuts import HALF_DIAGONAL_MM
from cell.sim.airplane_throw import AirplaneCellConditions
from cell.sim.arm import ArmWorld, SimArm
from cell.sim.cameras import SimCameras
from cell.sim.devices import SimFeeder, SimHolderRack
from cell.sim.faults import FaultInjector
from cell.sim.gripper_devices import SimCutter, SimLoadCells
from cell.sim.gripper_world import GripperWorld
from cell.sim.random_streams import KeyedStream
from cell.sim.world import AirplaneWorld
from cell.sim.world_coupling import WorldCoupledArm
from cell.vision.runway import standard_layout

ArmConfig = SimArmConfig | XArmConfig
FeederConfig = SimFeederConfig | IppFeederConfig


def _workspace(config: ArmConfig) -> Workspace:
    ws = config.workspace
    return Workspace(ws.x, ws.y, ws.z)


def _tcp_offset(config: ArmConfig) -> float:
    return config.tcp_offset_mm if config.tcp_offset_mm is not None else TOOL_TCP_OFFSET_MM[config.tool]


def arm_mount(config: ArmConfig) -> ArmMount | None:
    """The arm's mount in the cell, for the joint-limit check; None for a simulated arm without ``base``."""
    if config.base is None:
        return None
    swing = config.swing if isinstance(config, XArmConfig) else None
    return ArmMount(
        base=tuple(config.base),  # type: ignore[arg-type]
        tcp_offset_mm=_tcp_offset(config),
        joint_limits_deg=tuple(tuple(r) for r in config.joint_limits_deg),  # type: ignore[misc]
        swing=SwingGeometry(swing.joint, swing.direction, swing.windup_deg, swing.end_deg)
        if swing is not None
        else SwingGeometry(),
    )


def xarm_settings(config: XArmConfig) -> XArmSettings:
    """The driver's settings from a cell file's ``xarm`` entry."""
    mount = arm_mount(config)
    assert mount is not None
    return XArmSettings(
        host=config.host,
        tool=config.tool,
        park=Pose(*config.park),
        mount=mount,
        speed_mm_s=config.speed_mm_s,
        acceleration_mm_s2=config.acceleration_mm_s2,
        joint_speed_deg_s=config.joint_speed_deg_s,
        joint_acceleration_deg_s2=config.joint_acceleration_deg_s2,
        gripper_open=config.gripper.open_position,
        gripper_closed=config.gripper.closed_position,
        gripper_speed_rpm=config.gripper.speed_rpm,
        swing_speed_deg_s=config.swing.speed_deg_s,
        swing_acceleration_deg_s2=config.swing.acceleration_deg_s2,
        connect_timeout_s=config.connect_timeout_s,
        motion_timeout_margin_s=config.motion_timeout_margin_s,
    )


def build_arm(
    name: str, config: ArmConfig, clock: Clock, world: ArmWorld | None, faults: FaultInjector
) -> GuardedArm:
    """One arm as its cell file describes it, behind the safety guard."""
    park = Pose(*config.park)
    mount = arm_mount(config)
    if isinstance(config, SimArmConfig):
        assert world is not None, "a simulated arm acts on a simulated world"
        sim = SimArm(
            name,
            config.tool,
            clock,
            world,
            faults,
            park=park,
            workspace=_workspace(config),
            speed_mm_s=config.speed_mm_s,
        )
        return GuardedArm(sim, _workspace(config), park, mount)
    driver = XArmArm(name, xarm_settings(config))
    device: Arm = WorldCoupledArm(driver, world, clock, config.tool, park) if world is not None else driver
    return GuardedArm(device, _workspace(config), park, mount, joints=driver.joints_deg)


def build_feeder(
    name: str, config: FeederConfig, clock: Clock, world: AirplaneWorld, faults: FaultInjector
) -> PaperFeeder:
    """The paper feeder: simulated, or an IPP printer whose fed sheet also lands in the simulated world."""
    if not isinstance(config, IppFeederConfig):
        return SimFeeder(name, clock, world, faults, feed_s=config.feed_s)

    def sheet_on_table() -> None:  # the folding happens in the simulated world: the sheet appears there
        if not world.deliver_sheet():
            raise DeviceFault("table_occupied", name, "the printer fed a sheet but the table was not clear")

    settings = IppFeederSettings(config.uri, config.timeout_s, config.poll_s, config.document_format)
    return IppFeeder(name, settings, on_sheet_fed=sheet_on_table)


def _clock(config: AnyCellConfig) -> Clock:
    return SimClock() if config.simulated else WallClock()


def _kind(config: AnyCellConfig) -> str:
    types = [d.type for d in config.devices.__dict__.values()]
    simulated = sum(t.startswith("sim_") for t in types)
    return "sim" if simulated == len(types) else "real" if simulated == 0 else "mixed"


def build_airplane_cell(
    config: CellConfig,
    seed: int,
    conditions: AirplaneCellConditions | None = None,
    run_seed: int | None = None,
) -> tuple[AirplaneCell, AirplaneWorld]:
    """The airplane cell and the simulated world its simulated devices act on.

    Fault and noise streams start from ``seed``; each build attempt re-keys them on
    ``(run_seed, trial, attempt)`` (``run_seed`` defaults to ``seed``).
    """
    clock = _clock(config)
    faults = FaultInjector(config.faults, seed)
    devices = config.devices
    rack = SimHolderRack("holders", Pose(*devices.holders.slot), devices.holders.count)
    bin_pose = Pose(*config.bin)
    world = AirplaneWorld(
        config.sheet_origin_mm,
        config.table_z_mm,
        conditions or AirplaneCellConditions(),
        seed,
        faults=faults,
        rack_pose=rack.slot_pose(),
        bin_pose=bin_pose,
        on_holder_taken=rack.take_one,
    )
    cameras = build_cameras("cameras", devices.cameras, clock, world, faults, seed, run_seed)
    cell = AirplaneCell(
        clock=clock,
        folder=build_arm("folder", devices.folder, clock, world, faults),
        presser=build_arm("presser", devices.presser, clock, world, faults),
        feeder=build_feeder("feeder", devices.feeder, clock, world, faults),
        holders=rack,
        cameras=cameras,
        sheet_origin_mm=config.sheet_origin_mm,
        table_z_mm=config.table_z_mm,
        bin_pose=bin_pose,
        throw_pose=Pose(*config.throw_pose),
        kind=_kind(config),
        fault_counts=faults.counts,
        random_streams=(faults.stream, world.stream, *_streams(cameras)),
        run_seed=seed if run_seed is None else run_seed,
    )
    return cell, world


def build_cameras(
    name: str,
    config: SimCamerasConfig | OpenCVCamerasConfig | RealSenseCamerasConfig,
    clock: Clock,
    world: AirplaneWorld,
    faults: FaultInjector,
    seed: int,
    run_seed: int | None,
) -> SimCameras | OpenCVCameras | RealSenseCameras:
    """The runway cameras: simulated (rendered frames), or real ones (OpenCV, RealSense); one pipeline."""
    if isinstance(config, OpenCVCamerasConfig | RealSenseCamerasConfig):
        layout = standard_layout(marker_side_m=config.marker_side_m, marker_y_m=config.marker_y_m)
        common = {"background_frames": config.background_frames, "settle_s": config.settle_s}
        sources = {"near": config.near, "far": config.far}
        if isinstance(config, RealSenseCamerasConfig):
            size = {"width": config.width, "height": config.height, "fps": config.fps}
            return RealSenseCameras(name, clock, sources, layout, **common, **size)
        return OpenCVCameras(name, clock, sources, layout, **common)
    return SimCameras(
        name,
        clock,
        world,
        faults,
        seed,
        background_s=config.background_s,
        locate_s=config.locate_s,
        rig_seed=seed if run_seed is None else run_seed,
    )


def _streams(device: object) -> tuple[KeyedStream, ...]:
    """A simulated device's keyed random stream (re-keyed per attempt); a real device has none."""
    stream = getattr(device, "stream", None)
    return (stream,) if isinstance(stream, KeyedStream) else ()


def build_cutter(
    name: str,
    config: SimCutterConfig | GrblCutterConfig,
    clock: Clock,
    world: GripperWorld,
    faults: FaultInjector,
) -> Cutter:
    """The gripper cell's cutter: simulated, or a GRBL plotter whose cut sheet also lands on the simulated mat."""
    if not isinstance(config, GrblCutterConfig):
        return SimCutter(name, clock, world, faults)

    def mat_clear() -> None:  # the arms pick the sheet in the simulated world: it must be free there
        if not world.mat_is_clear():
            raise DeviceFault("mat_occupied", name, "a sheet is still on the mat: take it off first")

    def sheet_on_mat(design: dict[str, float]) -> None:
        world.sheet_cut(design, torn=False)

    grbl = GrblCutter(
        config.port,
        config.baud,
        name,
        wake_delay_s=config.wake_delay_s,
        reply_timeout_s=config.reply_timeout_s,
        homing=config.homing,
    )
    knife = KnifeSettings(
        feed_mm_min=config.feed_mm_min,
        plunge_mm_min=config.knife.plunge_mm_min,
        up_z_mm=config.knife.up_z_mm,
        down_z_mm=config.knife.down_z_mm,
        sheet_origin_mm=tuple(config.sheet_origin_mm),  # type: ignore[arg-type]
    )
    return PatternCutter(name, grbl, knife, check_mat=mat_clear, on_sheet_cut=sheet_on_mat)


def build_load_cells(
    name: str,
    config: SimLoadCellsConfig | Hx711LoadCellsConfig,
    clock: Clock,
    world: GripperWorld,
    faults: FaultInjector,
) -> LoadCells:
    """The fixture's load cells: simulated (reading the simulated pull), or an HX711 board on a serial port."""
    if not isinstance(config, Hx711LoadCellsConfig):
        return SimLoadCells(name, clock, world, faults)
    left, right = config.calibration.left, config.calibration.right
    calibration = LoadCellCalibration(
        counts_per_newton_left=left.counts_per_newton,
        counts_per_newton_right=right.counts_per_newton,
        offset_left=left.offset_counts,
        offset_right=right.offset_counts,
    )
    driver = SerialLoadCells(
        config.port,
        calibration,
        config.baud,
        name,
        sample_timeout_s=config.sample_timeout_s,
        open_timeout_s=config.open_timeout_s,
        rate_check=config.rate_check,
    )
    return FixtureLoadCells(name, driver, tare_s=config.tare_s)


def build_gripper_cell(
    config: GripperCellConfig, seed: int, object_size_cm: float | None = None, run_seed: int | None = None
) -> tuple[GripperCell, GripperWorld]:
    """The gripper cell (object ``object_size_cm`` on the fixture, else the file's) and its simulated world.

    Streams as in :func:`build_airplane_cell`.
    """
    clock = _clock(config)
    faults = FaultInjector(config.faults, seed)
    size = float(object_size_cm if object_size_cm is not None else config.object_size_cm)
    mat, fixture, bin_pose = Pose(*config.mat), Pose(*config.fixture), Pose(*config.bin)
    world = GripperWorld(mat, fixture, HALF_DIAGONAL_MM, bin_pose, size, faults, seed)
    devices = config.devices
    cell = GripperCell(
        clock=clock,
        left_arm=build_arm("left_arm", devices.left_arm, clock, world, faults),
        right_arm=build_arm("right_arm", devices.right_arm, clock, world, faults),
        cutter=build_cutter("cutter", devices.cutter, clock, world, faults),
        load_cells=build_load_cells("load_cells", devices.load_cells, clock, world, faults),
        mat_pose=mat,
        fixture_pose=fixture,
        corner_offset_mm=HALF_DIAGONAL_MM,
        bin_pose=bin_pose,
        object_size_cm=size,
        kind=_kind(config),
        fault_counts=faults.counts,
        random_streams=(faults.stream, world.stream),
        run_seed=seed if run_seed is None else run_seed,
    )
    return cell, world


def build_cell(config: AnyCellConfig, seed: int, run_seed: int | None = None) -> AirplaneCell | GripperCell:
    """The cell of a cell file, either task (the simulated world stays inside its devices)."""
    if isinstance(config, GripperCellConfig):
        return build_gripper_cell(config, seed, run_seed=run_seed)[0]
    return build_airplane_cell(config, seed, run_seed=run_seed)[0]
