"""Cell configuration: which devices make up a cell, validated before anything moves.

A cell comes from ``--cell sim`` (the built-in simulated airplane cell) or from a YAML file::

    name: lab-sim
    tick_hz: 10
    devices:
      folder:  {type: sim_arm, tool: gripper, park: [200, 250, 300]}
      presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
      feeder:  {type: sim_feeder}
      holders: {type: sim_holder_rack, count: 200, slot: [600, 150, 40]}
      cameras: {type: sim_cameras}
    faults: {misfeed: 0.1, fold_slip: 0.1, holder_miss: 0.1, camera_miss: 0.1, arm_error: 0.1}

Errors name the file, the field and (where YAML knows it) the line:
``lab.yaml:4: devices.folder.tool: Input should be 'gripper' or 'presser'``.
"""

from __future__ import annotations

import difflib
import ipaddress
import math
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import serial
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from cell.device_types import DeviceType, DeviceTypeError, DeviceTypeTable
from cell.devices import xarm7_kinematics as kinematics
from cell.devices.fault_rates import FaultRates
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


class CellConfigError(ValueError):
    """A cell file that cannot be used; the message names the file, line and field."""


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
points, :mod:`cell.device_types`); the cell files' schemas below and the factory read it."""

AIRPLANE_ROLES = {
    "folder": "arm",
    "presser": "arm",
    "feeder": "feeder",
    "holders": "holder_rack",
    "cameras": "cameras",
}
"""The airplane cell's roles and the kind of device each one is."""
GRIPPER_ROLES = {"left_arm": "arm", "right_arm": "arm", "cutter": "cutter", "load_cells": "load_cells"}
"""The gripper cell's roles and the kind of device each one is."""


def _devices_model(name: str, roles: dict[str, str], extra: tuple[DeviceType, ...] = ()) -> type[BaseModel]:
    """The ``devices:`` section's model: each role one of the types of its kind (tagged by ``type``)."""
    fields: dict[str, Any] = {}
    for role, kind in roles.items():
        models = [row.config for row in (*DEVICE_TYPES.builtin(kind), *extra) if row.kind == kind]
        union = models[0] if len(models) == 1 else Union[tuple(models)]  # noqa: UP007 - built at run time
        fields[role] = (Annotated[union, Field(discriminator="type")], ...)
    doc = f"The devices of the {name.removesuffix('Devices').lower()} cell, by role."
    return create_model(name, __base__=_Strict, __doc__=doc, **fields)


AirplaneDevices = _devices_model("AirplaneDevices", AIRPLANE_ROLES)
GripperDevices = _devices_model("GripperDevices", GRIPPER_ROLES)


class _CellBase(_Strict):
    name: str = "sim"
    tick_hz: float = Field(10.0, gt=0.0, le=1000.0)
    bin: Vec3 = (150.0, -350.0, 120.0)
    faults: FaultRates = FaultRates()

    @model_validator(mode="after")
    def _faults_need_a_simulated_device(self) -> _CellBase:
        if self.faults != FaultRates() and self.real_devices:
            raise ValueError(
                f"faults: simulated faults are for simulated devices, and this cell has real ones "
                f"({', '.join(self.real_devices)}); "
                "inject them on the wire with the emulators' --faults (paperbot emulate ... --faults)"
            )
        return self

    def device_types(self) -> dict[str, DeviceType]:
        """Each role's device type row (:data:`DEVICE_TYPES`), in the file's order."""
        devices = self.devices.__dict__.items()  # type: ignore[attr-defined]
        return {role: DEVICE_TYPES[d.type] for role, d in devices}

    @property
    def simulated(self) -> bool:
        """Whether every device is simulated (so the cell runs on a simulated clock)."""
        return all(row.simulated for row in self.device_types().values())

    @property
    def has_simulated_device(self) -> bool:
        """Whether any device is simulated (so the cell builds the task's simulated world)."""
        return any(row.simulated for row in self.device_types().values())

    @property
    def real_devices(self) -> list[str]:
        """The devices that are not simulated, as ``role (type)``, in the file's order."""
        return [f"{role} ({row.name})" for role, row in self.device_types().items() if not row.simulated]

    @property
    def cell_kind(self) -> str:
        """``simulated`` (every device), ``real`` (none simulated) or ``mixed`` (real and simulated devices)."""
        real = len(self.real_devices)
        return "simulated" if real == 0 else "real" if real == len(self.devices.__dict__) else "mixed"  # type: ignore[attr-defined]


class CellConfig(_CellBase):
    """A whole airplane cell file (``task: airplane``, the default)."""

    task: Literal["airplane"] = "airplane"
    sheet_origin_mm: tuple[float, float] = (300.0, -108.0)
    table_z_mm: float = 0.0
    throw_pose: Vec3 = (0.0, 0.0, 450.0)
    devices: AirplaneDevices


class GripperCellConfig(_CellBase):
    """A whole gripper cell file (``task: gripper``)."""

    task: Literal["gripper"]
    mat: Vec3 = (450.0, -300.0, 0.0)
    fixture: Vec3 = (450.0, 0.0, 0.0)
    object_size_cm: float = Field(5.0, gt=0.0, le=20.0)
    devices: GripperDevices


AnyCellConfig = CellConfig | GripperCellConfig


_CELL_CLASSES: dict[str, type[_CellBase]] = {
    get_args(model.model_fields["task"].annotation)[0]: model for model in get_args(AnyCellConfig)
}
"""Each cell model by the task its ``task`` field admits (the other facts of a task: :mod:`cell.tasks`)."""


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (plain YAML keeps the last, silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        """Build the mapping; a repeated key is an error at its line."""
        seen: dict[object, int] = {}
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=deep)  # type: ignore[no-untyped-call]
            try:
                repeated = key in seen
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, f"a key must be a plain value, not {type(key).__name__}", key_node.start_mark
                ) from None
            if repeated:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} given twice (first on line {seen[key]})", key_node.start_mark
                )
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _line_of(node: yaml.Node | None, path: tuple) -> int | None:
    """Line (1-based) of the YAML node at ``path``, or of its deepest existing parent."""
    line = node.start_mark.line + 1 if node is not None else None
    for part in path:
        if isinstance(node, yaml.MappingNode):
            match = next((v for k, v in node.value if k.value == str(part)), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            match = node.value[part]
        else:
            match = None
        if match is None:
            break
        node = match
        line = node.start_mark.line + 1
    return line


def _model_in(annotation: Any, data: object) -> Any:
    """The model an annotation holds for ``data``: a union's member whose ``type`` is ``data``'s, else its only model."""
    args = get_args(annotation)
    if args and get_origin(annotation) is Annotated:
        return _model_in(args[0], data)
    if get_origin(annotation) in (Union, UnionType):
        models = [m for m in args if isinstance(m, type) and issubclass(m, BaseModel)]
        tag = data.get("type") if isinstance(data, dict) else None
        tagged = [
            m
            for m in models
            if "type" in m.model_fields and tag in get_args(m.model_fields["type"].annotation)
        ]
        return tagged[0] if tagged else models[0] if len(models) == 1 else None
    return annotation


def _fields_at(model: type[BaseModel], path: tuple, data: object) -> list[str]:
    """The field names of the mapping at ``path`` in the cell (``data`` picks a device's type); [] if not a model."""
    node: Any = model
    for part in path:
        if not (isinstance(node, type) and issubclass(node, BaseModel)) or str(part) not in node.model_fields:
            return []
        data = data.get(str(part)) if isinstance(data, dict) else None
        node = _model_in(node.model_fields[str(part)].annotation, data)
    return list(node.model_fields) if isinstance(node, type) and issubclass(node, BaseModel) else []


def _unknown_field(model: type[BaseModel], path: tuple, data: object) -> str:
    """``unknown field 'misfed' (did you mean 'misfeed'?)``, with the known names where there are few."""
    known = [name for name in _fields_at(model, path[:-1], data) if name != "type"]
    name = str(path[-1])
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"did you mean {close[0]!r}?" if close else ""
    if known and (not close or path[:1] == ("faults",)):
        hint += ("; " if hint else "") + "known: " + ", ".join(known)
    return f"unknown field {name!r}" + (f" ({hint})" if hint else "")


def _length_problems(items: list[dict[str, Any]]) -> dict[tuple, str]:
    """A list of numbers too short, one message per field (pydantic says it once per missing number)."""
    missing: dict[tuple, list[int]] = {}
    for item in items:
        loc = item["loc"]
        if item["type"] == "missing" and loc and isinstance(loc[-1], int):
            missing.setdefault(tuple(loc[:-1]), []).append(loc[-1])
    return {
        field: f"needs {max(indexes) + 1} numbers, got {min(indexes)}" for field, indexes in missing.items()
    }


def _explain(
    error: ValidationError,
    source: str,
    root: yaml.Node | None,
    tags: frozenset[str],
    model: type[BaseModel],
    data: object,
) -> CellConfigError:
    lines = []
    items = error.errors()
    short = _length_problems(items)
    said: set[tuple] = set()
    for item in items:
        path = tuple(p for p in item["loc"] if p not in tags)  # drop the union's tag
        message = item["msg"]
        loc = tuple(item["loc"])
        if loc[:-1] in short and item["type"] == "missing":  # one line for the list, at its own line
            if loc[:-1] in said:
                continue
            said.add(loc[:-1])
            path, message = path[:-1], short[loc[:-1]]
        if item["type"] == "value_error" and not path:  # a whole-cell check names its field first
            head, colon, rest = message.removeprefix("Value error, ").partition(": ")
            if colon and head.isidentifier():
                path, message = (head,), rest
        field = ".".join(str(p) for p in path) or "(top level)"
        line = _line_of(root, path)
        where = f"{source}:{line}" if line else source
        if item["type"] == "union_tag_invalid":
            ctx = item.get("ctx", {})
            known = str(ctx.get("expected_tags", ""))
            message = f"unknown device type {ctx.get('tag')!r}" + (f" (known: {known})" if known else "")
        elif item["type"] == "extra_forbidden":
            message = _unknown_field(model, path, data)
        lines.append(f"{where}: {field}: {message}")
    return CellConfigError("\n".join(lines))


def parse_cell(data: object, source: str = "<cell>", root: yaml.Node | None = None) -> AnyCellConfig:
    """Validate a parsed cell mapping (its ``task`` picks the schema); errors name ``source`` and the field."""
    if not isinstance(data, dict):
        raise CellConfigError(f"{source}: a cell file must be a mapping with a 'devices' section")
    task = data.get("task", "airplane")
    if not isinstance(task, str) or task not in _CELL_CLASSES:
        line = _line_of(root, ("task",))
        where = f"{source}:{line}" if line else source
        raise CellConfigError(
            f"{where}: task: unknown task {task!r}; expected one of {', '.join(_CELL_CLASSES)}"
        )
    model, plugins = _with_plugins(_CELL_CLASSES[task], data, source, root)
    tags = frozenset(row.name for row in (*DEVICE_TYPES.builtin(), *plugins))
    try:
        return model.model_validate(data)  # type: ignore[return-value]
    except ValidationError as exc:
        raise _explain(exc, source, root, tags, model, data) from None


_PLUGIN_MODELS: dict[tuple[str, tuple[str, ...]], type[_CellBase]] = {}


def _with_plugins(
    model: type[_CellBase], data: dict, source: str, root: yaml.Node | None
) -> tuple[type[_CellBase], tuple[DeviceType, ...]]:
    """The cell model whose roles also take the plug-in types ``data`` names (loaded now), and those types.

    Without plug-in types this is ``model`` itself; with them, a subclass of it (so ``isinstance``
    holds) whose ``devices`` unions include them. A plug-in that cannot be used is a CellConfigError
    at the entry naming it.
    """
    devices = data.get("devices")
    plugins: list[DeviceType] = []
    for role, entry in devices.items() if isinstance(devices, dict) else ():
        name = entry.get("type") if isinstance(entry, dict) else None
        if not isinstance(name, str) or any(row.name == name for row in DEVICE_TYPES.builtin()):
            continue
        try:
            row = DEVICE_TYPES.get(name)
        except DeviceTypeError as exc:
            line = _line_of(root, ("devices", role, "type"))
            raise CellConfigError(
                f"{source}:{line}: devices.{role}.type: {exc}" if line else f"{source}: {exc}"
            ) from None
        if row is not None and row not in plugins:
            plugins.append(row)
    if not plugins:
        return model, ()
    key = (model.__name__, tuple(row.name for row in plugins))
    if key not in _PLUGIN_MODELS:
        roles = (
            AIRPLANE_ROLES if model.model_fields["devices"].annotation is AirplaneDevices else GRIPPER_ROLES
        )
        devices_model = _devices_model(
            model.model_fields["devices"].annotation.__name__, roles, tuple(plugins)
        )  # type: ignore[union-attr]
        _PLUGIN_MODELS[key] = create_model(model.__name__, __base__=model, devices=(devices_model, ...))
    return _PLUGIN_MODELS[key], tuple(plugins)


def cell_config_from_record(data: dict) -> AnyCellConfig:
    """A cell configuration from its ``model_dump`` (as run.json stores it)."""
    return parse_cell(data, "run.json cell")


def load_cell_file(path: str | Path) -> AnyCellConfig:
    """A cell YAML file, validated; its ``task`` picks the schema.

    ``--cell sim``, the built-in simulated cell of a task, is :func:`cell.tasks.load_cell_config`'s.
    """
    path = Path(path)
    if not path.is_file():
        raise CellConfigError(f"{path}: no such cell file (use --cell sim for the simulated cell)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CellConfigError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise CellConfigError(f"{path}: cannot be read: {exc.strerror}") from None
    try:
        root = yaml.compose(text, Loader=_UniqueKeyLoader)
        _refuse_alias_bomb(root, path)
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise CellConfigError(f"{where}: not valid YAML: {getattr(exc, 'problem', exc)}") from None
    return parse_cell(data, str(path), root)


MAX_EXPANDED_NODES = 10_000
"""The most values a cell file may hold once its YAML aliases are expanded (a real one holds a
few hundred): past it, aliases of aliases (an alias bomb) would have validation walk millions."""


def _values(node: yaml.Node) -> list[yaml.Node]:
    """A mapping's values or a sequence's items (nothing for a scalar)."""
    if isinstance(node, yaml.MappingNode):
        return [value for _key, value in node.value]
    return list(node.value) if isinstance(node, yaml.SequenceNode) else []


def _refuse_alias_bomb(root: yaml.Node | None, path: Path) -> None:
    """One line at the first value whose aliases expand past :data:`MAX_EXPANDED_NODES` values."""
    sizes: dict[int, int] = {}

    def size(node: yaml.Node) -> int:  # an alias is the same node object again: each is sized once
        if id(node) not in sizes:
            keys = [key for key, _value in node.value] if isinstance(node, yaml.MappingNode) else []
            sizes[id(node)] = 1 + sum(size(child) for child in keys + _values(node))
        return sizes[id(node)]

    if root is None or size(root) <= MAX_EXPANDED_NODES:
        return
    node = root
    while True:  # down to the first value over the limit whose own parts are each under it
        over = next((child for child in _values(node) if size(child) > MAX_EXPANDED_NODES), None)
        if over is None:
            break
        node = over
    raise CellConfigError(
        f"{path}:{node.start_mark.line + 1}: YAML aliases expand this value to {size(node):,} values "
        f"(a cell file holds at most {MAX_EXPANDED_NODES:,}): an alias bomb, not a cell"
    )
