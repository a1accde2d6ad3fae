"""Builders of the real device types: each cell-file entry to its driver in :mod:`cell.drivers`.

Each builder is ``build_<type>(role, entry, parts)`` (:class:`cell.factory.CellParts`), named in
the device-type table (:data:`cell.config.DEVICE_TYPES`). In a cell of real devices nothing here
touches the simulator. In a mixed cell (``parts.coupled``) a real device also tells the task's
simulated world what it did, through the hooks of :mod:`cell.factory.simulated`, imported then.
"""

from __future__ import annotations

from typing import Any

from cell.config import (
    GrblCutterConfig,
    HolderRackConfig,
    Hx711LoadCellsConfig,
    IppFeederConfig,
    OpenCVCamerasConfig,
    RealSenseCamerasConfig,
    SimHolderRackConfig,
    XArmConfig,
)
from cell.devices.holder_rack import HolderRack
from cell.devices.interfaces import Pose
from cell.drivers.fixture_load_cells import FixtureLoadCells
from cell.drivers.grbl_cutter import GrblCutter
from cell.drivers.ipp_feeder import IppFeeder, IppFeederSettings
from cell.drivers.load_cells import LoadCellCalibration, SerialLoadCells
from cell.drivers.opencv_cameras import OpenCVCameras
from cell.drivers.pattern_cutter import KnifeSettings, PatternCutter
from cell.drivers.realsense_cameras import RealSenseCameras
from cell.drivers.xarm_arm import XArmArm, XArmSettings
from cell.factory import CellParts, arm_mount
from cell.vision.runway import standard_layout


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


def build_xarm(role: str, config: XArmConfig, parts: CellParts) -> XArmArm:
    """An xArm through the vendor's SDK (in a mixed cell the factory couples it to the simulated world)."""
    return XArmArm(role, xarm_settings(config))


def build_ipp_feeder(role: str, config: IppFeederConfig, parts: CellParts) -> IppFeeder:
    """An IPP printer feeding one blank page per sheet; in a mixed cell the sheet also lands on the simulated table."""
    hook = None
    if parts.coupled:
        from cell.factory.simulated import sheet_on_simulated_table

        hook = sheet_on_simulated_table(role, parts)
    settings = IppFeederSettings(config.uri, config.timeout_s, config.poll_s, config.document_format)
    return IppFeeder(role, settings, on_sheet_fed=hook)


def build_holder_rack(
    role: str, config: HolderRackConfig | SimHolderRackConfig, parts: CellParts
) -> HolderRack:
    """The counted rack of holders (the same fixture whether the cell file calls it real or simulated)."""
    return HolderRack(role, Pose(*config.slot), config.count)


def build_opencv_cameras(role: str, config: OpenCVCamerasConfig, parts: CellParts) -> OpenCVCameras:
    """Runway cameras read with OpenCV (V4L2 devices, streams or image files)."""
    layout = standard_layout(marker_side_m=config.marker_side_m, marker_y_m=config.marker_y_m)
    return OpenCVCameras(
        role,
        parts.clock,
        {"near": config.near, "far": config.far},
        layout,
        background_frames=config.background_frames,
        settle_s=config.settle_s,
    )


def build_realsense_cameras(role: str, config: RealSenseCamerasConfig, parts: CellParts) -> RealSenseCameras:
    """The paper's RealSense D435i runway cameras, by serial number."""
    layout = standard_layout(marker_side_m=config.marker_side_m, marker_y_m=config.marker_y_m)
    return RealSenseCameras(
        role,
        parts.clock,
        {"near": config.near, "far": config.far},
        layout,
        background_frames=config.background_frames,
        settle_s=config.settle_s,
        width=config.width,
        height=config.height,
        fps=config.fps,
    )


def build_grbl_cutter(role: str, config: GrblCutterConfig, parts: CellParts) -> PatternCutter:
    """A GRBL drag-knife plotter; in a mixed cell its cut sheet also lands on the simulated mat."""
    hooks: dict[str, Any] = {}
    if parts.coupled:
        from cell.factory.simulated import cutter_mat_hooks

        hooks = cutter_mat_hooks(role, parts)
    grbl = GrblCutter(
        config.port,
        config.baud,
        role,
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
    return PatternCutter(role, grbl, knife, **hooks)


def build_hx711_load_cells(role: str, config: Hx711LoadCellsConfig, parts: CellParts) -> FixtureLoadCells:
    """The fixture's two load cells on an HX711 board over a serial port."""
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
        role,
        sample_timeout_s=config.sample_timeout_s,
        open_timeout_s=config.open_timeout_s,
        rate_check=config.rate_check,
    )
    return FixtureLoadCells(role, driver, tare_s=config.tare_s)
