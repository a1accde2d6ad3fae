"""The device schemas of a cell file: each device type's settings, and the table of built-in types.

Every entry of a cell file's ``devices:`` section is validated by one model here, the one of its
``type`` (``sim_arm``, ``xarm``, ``grbl_cutter``...). :data:`DEVICE_TYPES` holds a row per
built-in type (its kind, its model, its builder); the cells' schemas
(:mod:`cell.config.cells`) and the factory read it.
"""

from __future__ import annotations

import ipaddress
import math
from typing import Annotated, Literal

import serial
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator

from cell.device_types import DeviceType, DeviceTypeTable
from cell.devices import xarm7_kinematics as kinematics
from cell.drivers.ipp_protocol import split_printer_uri

Vec3 = tuple[float, float, float]
Pose4 = tuple[float, float, float, float]

XARM7_JOINT_LIMITS_DEG = kinematics.JOINT_LIMITS_DEG
"""The xArm 7's published joint ranges (UFACTORY specifications), J1..J7 in degrees."""

TOOL_TCP_OFFSET_MM = {"gripper": 172.0, "presser": 61.0}
"""Flange to tool centre point along the flange's z: the xArm Gripper's published 172 mm, and the
vacuum cup of the presser tool (UFACTORY's vacuum gripper, 61 mm)."""

_TCP_HELP = "flange to tool centre point along z in mm (default: 172 for the gripper, 61 for the presser)"


def _check_joint_limits(limits: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
    """Seven (low, high) ranges, each inside the xArm 7's published range."""
    if len(limits) != 7:
        raise ValueError(f"needs 7 (low, high) ranges, one per joint, got {len(limits)}")
    for k, ((low, high), (min_deg, max_deg)) in enumerate(zip(limits, XARM7_JOINT_LIMITS_DEG, strict=True)):
        if not low < high:
            raise ValueError(f"J{k + 1}: low {low:g} must be below high {high:g}")
        if low < min_deg or high > max_deg:
            raise ValueError(
                f"J{k + 1}: [{low:g}, {high:g}] goes beyond the xArm 7's [{min_deg:g}, {max_deg:g}]"
            )
    return limits


JointLimits = Annotated[tuple[tuple[float, float], ...], AfterValidator(_check_joint_limits)]


class _Strict(BaseModel):
    # a NaN or an infinity is refused as not a finite number (a NaN compared with a bound passes or
    # fails it at random, and pydantic then named the bound: "should be <= 600" for a NaN)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class WorkspaceConfig(_Strict):
    """Box the tool must stay in (cell frame, mm): each axis (low, high), low below high."""

    x: tuple[float, float] = (-700.0, 700.0)
    y: tuple[float, float] = (-700.0, 700.0)
    z: tuple[float, float] = (-5.0, 900.0)

    @field_validator("x", "y", "z")
    @classmethod
    def _low_below_high(cls, bounds: tuple[float, float]) -> tuple[float, float]:
        low, high = bounds
        if not low < high:
            raise ValueError(f"low {low:g} must be below high {high:g} (give [low, high])")
        return bounds


class SimArmConfig(_Strict):
    """A simulated xArm 7 (Cartesian model: the tool goes where it is sent, at ``speed_mm_s``)."""

    type: Literal["sim_arm"]
    tool: Literal["gripper", "presser"]
    park: Vec3
    speed_mm_s: float = Field(75.0, gt=0.0, le=1000.0)
    workspace: WorkspaceConfig = WorkspaceConfig()
    base: Pose4 | None = Field(
        None,
        description="where the arm's base stands in the cell (x, y, z mm, yaw deg); when given, the "
        "safety guard also checks every target against the xArm 7's joint limits",
    )
    joint_limits_deg: JointLimits = XARM7_JOINT_LIMITS_DEG
    tcp_offset_mm: float | None = Field(None, ge=0.0, le=400.0, description=_TCP_HELP)


class GripperToolConfig(_Strict):
    """The xArm Gripper's positions (0 closed .. 850 open) and speed (r/min)."""

    open_position: float = Field(850.0, ge=0.0, le=850.0)
    closed_position: float = Field(0.0, ge=0.0, le=850.0)
    speed_rpm: float = Field(3000.0, ge=1000.0, le=5000.0)


class SwingConfig(_Strict):
    """The throwing swing of an xArm: one joint turns from the wound-up throwing pose.

    At the throwing pose the swing stands at ``-windup_deg``; joint ``joint`` then turns by
    ``direction`` x (``end_deg`` + ``windup_deg``) and the gripper opens as it passes the design's
    release angle. The guard checks the whole turn against the joint's limits before it starts.
    """

    joint: int = Field(2, ge=1, le=7)
    direction: Literal[-1, 1] = 1
    windup_deg: float = Field(15.0, ge=0.0, le=90.0)
    end_deg: float = Field(90.0, ge=0.0, le=180.0)
    speed_deg_s: float = Field(180.0, gt=0.0, le=180.0)
    acceleration_deg_s2: float = Field(1145.0, gt=0.0, le=1145.0)


class XArmConfig(_Strict):
    """A UFACTORY xArm 7 on its controller, driven through the xArm SDK (``xarm-python-sdk``)."""

    type: Literal["xarm"]
    host: str = Field(description="the controller's IPv4 address (or localhost)")
    tool: Literal["gripper", "presser"]
    park: Vec3
    base: Pose4 = Field((0.0, 0.0, 0.0, 0.0), description="the arm's base in the cell: x, y, z mm, yaw deg")
    speed_mm_s: float = Field(75.0, gt=0.0, le=1000.0)
    acceleration_mm_s2: float = Field(2000.0, gt=0.0, le=50000.0)
    joint_speed_deg_s: float = Field(60.0, gt=0.0, le=180.0)
    joint_acceleration_deg_s2: float = Field(500.0, gt=0.0, le=1145.0)
    workspace: WorkspaceConfig = WorkspaceConfig()
    joint_limits_deg: JointLimits = XARM7_JOINT_LIMITS_DEG
    tcp_offset_mm: float | None = Field(None, ge=0.0, le=400.0, description=_TCP_HELP)
    gripper: GripperToolConfig = GripperToolConfig()
    swing: SwingConfig = SwingConfig()
    connect_timeout_s: float = Field(5.0, gt=0.0, le=60.0)
    motion_timeout_margin_s: float = Field(
        5.0, gt=0.0, le=600.0, description="a motion not done this long after its planned duration stalled"
    )

    @field_validator("host")
    @classmethod
    def _dotted_ipv4(cls, host: str) -> str:
        if host == "localhost":
            return host
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(
                f"{host!r} is not a dotted IPv4 address (the xArm SDK connects by IPv4 or localhost)"
            ) from None
        return host


class SimFeederConfig(_Strict):
    """The simulated paper feeder (an inkjet printer printing a blank page)."""

    type: Literal["sim_feeder"]
    feed_s: float = Field(20.0, gt=0.0, le=600.0, description="seconds to feed one sheet")


class IppFeederConfig(_Strict):
    """The real paper feeder: a network printer printing one blank page per sheet, over IPP (RFC 8011)."""

    type: Literal["ipp_feeder"]
    uri: str = Field(
        description="the printer's IPP URI, e.g. ipp://192.168.1.40/ipp/print (port 631 if omitted)"
    )
    timeout_s: float = Field(
        25.0,
        gt=0.0,
        le=3600.0,
        description="a feed not done this long after it began is a feeder_timeout",
    )
    poll_s: float = Field(1.0, gt=0.0, le=60.0, description="how often the job's state is asked")
    document_format: Literal["application/pdf", "image/pwg-raster", "image/urf"] | None = Field(
        None,
        description="the blank page's format (default: PDF if the printer takes it, else PWG raster, else URF)",
    )

    @field_validator("uri")
    @classmethod
    def _printer_uri(cls, uri: str) -> str:
        split_printer_uri(uri)  # the driver's own reading of it: a ValueError names what is wrong
        return uri


class SimHolderRackConfig(_Strict):
    """The simulated rack of sticky holders (the simulated world takes them from it)."""

    type: Literal["sim_holder_rack"]
    count: int = Field(500, ge=0)
    slot: Vec3 = (600.0, 150.0, 40.0)


class HolderRackConfig(_Strict):
    """The real rack of sticky holders: a counted fixture the presser picks from (nothing to drive).

    ``count`` is what the rack holds when the run, or a resume, starts; the run pauses for a
    person when the last one is gone (refill it, set ``count``, ``paperbot resume``).
    """

    type: Literal["holder_rack"]
    count: int = Field(ge=0, description="holders in the rack when the run (or a resume) starts")
    slot: Vec3 = Field(description="where the suction cup picks the next holder (cell frame, mm)")


class SimCamerasConfig(_Strict):
    """The simulated ceiling cameras."""

    type: Literal["sim_cameras"]
    background_s: float = Field(1.5, gt=0.0, le=60.0, description="seconds to take a background")
    locate_s: float = Field(2.0, gt=0.0, le=60.0, description="seconds to find a plane at rest")


class _RunwayCamerasConfig(_Strict):
    """What every real pair of runway cameras is told: the background, the wait, the floor markers."""

    background_frames: int = Field(5, ge=1, le=60, description="frames whose median is the background")
    settle_s: float = Field(2.0, ge=0.0, le=30.0, description="wait after the throw before the landing frame")
    marker_side_m: float = Field(
        0.15, gt=0.02, le=0.5, description="side of the black square of each floor marker"
    )
    marker_y_m: float = Field(
        0.92, gt=0.75, le=2.0, description="distance of the marker rows from the runway's centre line"
    )


class OpenCVCamerasConfig(_RunwayCamerasConfig):
    """Real ceiling cameras read with OpenCV: a V4L2 index or anything cv2.VideoCapture opens, per camera."""

    type: Literal["opencv_cameras"]
    near: int | str = Field(
        description="the camera over x in [-0.4, 4.8] m: a V4L2 index (0), a stream URL or a file"
    )
    far: int | str = Field(description="the camera over x in [4.2, 9.4] m")

    @field_validator("near", "far")
    @classmethod
    def _source(cls, source: int | str) -> int | str:
        if isinstance(source, int) and source < 0:
            raise ValueError(f"a V4L2 device index is 0 or more, got {source}")
        if isinstance(source, str) and not source.strip():
            raise ValueError("a camera source must not be empty")
        return source


class RealSenseCamerasConfig(_RunwayCamerasConfig):
    """The paper's cameras, two Intel RealSense D435i by serial number (the optional extra paperbot[realsense])."""

    type: Literal["realsense_cameras"]
    near: str = Field(min_length=1, description="serial number of the camera over x in [-0.4, 4.8] m")
    far: str = Field(min_length=1, description="serial number of the camera over x in [4.2, 9.4] m")
    width: int = Field(1280, ge=320, le=1920, description="colour frame width (px)")
    height: int = Field(720, ge=240, le=1080, description="colour frame height (px)")
    fps: int = Field(30, ge=6, le=60, description="colour frames a second")


class SimCutterConfig(_Strict):
    """The simulated cutter of the gripper cell."""

    type: Literal["sim_cutter"]


class SimLoadCellsConfig(_Strict):
    """The simulated pair of load cells of the gripper cell."""

    type: Literal["sim_load_cells"]


def _serial_port(port: str) -> str:
    """A device path (``/dev/ttyACM0``) or a pyserial URL (``socket://host:port``, ``rfc2217://...``)."""
    if not port.strip():
        raise ValueError("a serial port must not be empty")
    if "://" in port:
        try:
            serial.serial_for_url(port, do_not_open=True)
        except (ValueError, serial.SerialException) as exc:
            raise ValueError(f"{port!r} is not a serial port pyserial knows: {exc}") from None
    return port


SerialPort = Annotated[
    str,
    AfterValidator(_serial_port),
    Field(
        description="a device path (/dev/ttyACM0, /dev/serial/by-id/...) or a pyserial URL (socket://host:port)"
    ),
]
BaudRate = Annotated[int, Field(ge=300, le=4_000_000, description="serial speed, bits a second")]


class KnifeConfig(_Strict):
    """How the drag knife goes down through the sheet and up for travel: a Z move on the cutter's Z axis."""

    up_z_mm: float = Field(
        3.0, ge=-100.0, le=100.0, description="knife up: clear of the sheet, for every travel"
    )
    down_z_mm: float = Field(
        -0.3, ge=-100.0, le=100.0, description="knife down: through the paper into the mat's adhesive layer"
    )
    plunge_mm_min: float = Field(120.0, gt=0.0, le=10000.0, description="feed of the knife going down")

    @model_validator(mode="after")
    def _up_above_down(self) -> KnifeConfig:
        if not self.up_z_mm > self.down_z_mm:
            raise ValueError(f"up_z_mm {self.up_z_mm:g} must be above down_z_mm {self.down_z_mm:g}")
        return self


class GrblCutterConfig(_Strict):
    """A GRBL drag-knife plotter on a serial port: each design's cut pattern becomes G-code streamed to it."""

    type: Literal["grbl_cutter"]
    port: SerialPort
    baud: BaudRate = 115200
    feed_mm_min: float = Field(600.0, gt=0.0, le=20000.0, description="cutting feed")
    knife: KnifeConfig = KnifeConfig()
    sheet_origin_mm: tuple[float, float] = Field(
        (0.0, 0.0),
        description="where the sheet's lower-left corner lies on the mat, in the cutter's coordinates (mm)",
    )
    homing: bool = Field(
        False,
        description="the cutter has homing switches ($22=1): recovery homes ($H) instead of unlocking ($X)",
    )
    wake_delay_s: float = Field(
        2.0, ge=0.0, le=30.0, description="wait after waking GRBL (it boots in about 2 s)"
    )
    reply_timeout_s: float = Field(
        10.0,
        gt=0.0,
        le=600.0,
        description="longest wait for a reply, or a busy status, before cutter_timeout",
    )


class LoadCellChannelConfig(_Strict):
    """One load cell's calibration: raw HX711 counts per newton (from a known weight), and its zero."""

    counts_per_newton: float = Field(
        description="slope from a known weight; negative if the cell is mounted reversed"
    )
    offset_counts: float = Field(0.0, description="counts at zero force until the first tare")

    @field_validator("counts_per_newton")
    @classmethod
    def _slope(cls, value: float) -> float:
        if not math.isfinite(value) or value == 0.0:
            raise ValueError(f"must be finite and non-zero, got {value:g}")
        return value


class LoadCellCalibrationConfig(_Strict):
    """Both cells' calibrations, by side of the fixture."""

    left: LoadCellChannelConfig
    right: LoadCellChannelConfig


class Hx711LoadCellsConfig(_Strict):
    """The fixture's two load cells: HX711 amplifiers read by a board that prints ``millis,left,right``."""

    type: Literal["hx711_load_cells"]
    port: SerialPort
    baud: BaudRate = 115200
    calibration: LoadCellCalibrationConfig
    tare_s: float = Field(0.5, gt=0.0, le=10.0, description="board time averaged into each tare")
    sample_timeout_s: float = Field(
        0.5, gt=0.0, le=10.0, description="longest gap without a valid line before loadcell_timeout"
    )
    rate_check: Literal["fail", "warn", "off"] = Field(
        "fail", description="what a board sampling far from 80 Hz does: fail the recording, warn, or nothing"
    )
    open_timeout_s: float = Field(
        3.0, gt=0.0, le=60.0, description="longest wait for the first sample at open"
    )


_SIM = "cell.factory.simulated"
_REAL = "cell.factory.real"

DEVICE_TYPES = DeviceTypeTable(
    [
        DeviceType("sim_arm", "arm", SimArmConfig, f"{_SIM}:build_sim_arm", simulated=True),
        DeviceType("xarm", "arm", XArmConfig, f"{_REAL}:build_xarm"),
        DeviceType("sim_feeder", "feeder", SimFeederConfig, f"{_SIM}:build_sim_feeder", simulated=True),
        DeviceType("ipp_feeder", "feeder", IppFeederConfig, f"{_REAL}:build_ipp_feeder"),
        DeviceType(
            "sim_holder_rack",
            "holder_rack",
            SimHolderRackConfig,
            f"{_REAL}:build_holder_rack",
            simulated=True,
        ),
        DeviceType("holder_rack", "holder_rack", HolderRackConfig, f"{_REAL}:build_holder_rack"),
        DeviceType("sim_cameras", "cameras", SimCamerasConfig, f"{_SIM}:build_sim_cameras", simulated=True),
        DeviceType("opencv_cameras", "cameras", OpenCVCamerasConfig, f"{_REAL}:build_opencv_cameras"),
        DeviceType(
            "realsense_cameras", "cameras", RealSenseCamerasConfig, f"{_REAL}:build_realsense_cameras"
        ),
        DeviceType("sim_cutter", "cutter", SimCutterConfig, f"{_SIM}:build_sim_cutter", simulated=True),
        DeviceType("grbl_cutter", "cutter", GrblCutterConfig, f"{_REAL}:build_grbl_cutter"),
        DeviceType(
            "sim_load_cells", "load_cells", SimLoadCellsConfig, f"{_SIM}:build_sim_load_cells", simulated=True
        ),
        DeviceType("hx711_load_cells", "load_cells", Hx711LoadCellsConfig, f"{_REAL}:build_hx711_load_cells"),
    ]
)
"""Every built-in device type a cell file may name: its kind, its entry's model, its builder.

This is the one table to add a row to for a new device type (plug-ins add theirs through entry
points, :mod:`cell.device_types`); the cell files' schemas (:mod:`cell.config.cells`) and the factory read it."""
