"""Wire format of the xArm controller: command frames on port 502, rich reports on port 30002.

Everything here is bytes in, bytes out, with no state, so the layouts can be tested against the
vendor SDK's own parser. The numbers come from ``xarm-python-sdk`` 1.18.4 (files named at each
block) and UFACTORY's "Data Description of TCP port" page; they are written out rather than
imported so the emulator does not lean on SDK internals at run time.

Command frame (private Modbus-TCP, ``core/wrapper/uxbus_cmd_tcp.py``)::

    request: tid u16 BE | protocol u16 BE | length u16 BE (= len(params) + 1) | register u8 | params
    reply:   tid u16 BE | protocol u16 BE | length u16 BE (= len(data) + 2)   | register u8 | status u8 | data

Floats are fp32 little-endian, 16/32-bit integers big-endian (``core/utils/bytes_data.py``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

# Ports (core/config/x_config.py, XCONF.SocketConf).
COMMAND_PORT = 502
REPORT_RICH_PORT = 30002

# Protocol identifiers (core/wrapper/uxbus_cmd_tcp.py, send_hex_cmd's comment).
PROTOCOL_STANDARD_MODBUS = 0
PROTOCOL_HEARTBEAT = 1  # core/comm/socket_port.py HeartBeatThread: 00 00 00 01 00 02 00 00
PROTOCOL_PRIVATE = 2
PROTOCOL_PRIVATE_HEARTBEAT = 3  # what the SDK switches to on firmware >= 1.8.6 (x3/base.py)

# Reply status bits (core/wrapper/uxbus_cmd_tcp.py, check_private_protocol).
STATUS_INVALID = 0x08  # SDK returns 10 (UxbusState.INVALID)
STATUS_NOT_READY = 0x10  # motion commands then return 9 (STATE_NOT_READY)
STATUS_WARN = 0x20  # SDK returns 2 (WAR_CODE)
STATUS_ERROR = 0x40  # SDK returns 1 (ERR_CODE)

# Feedback frames: register 0xFF on the command socket (core/comm/base.py RxParse,
# x3/base.py _feedback_callback, wrapper/xarm_api.py register_feedback_callback's docstring).
FEEDBACK_REGISTER = 0xFF
FEEDBACK_MOTION_START = 1
FEEDBACK_MOTION_FINISH = 2
FEEDBACK_TRIGGER = 4
FEEDBACK_SUCCESS = 0
FEEDBACK_FAILURE = 1
FEEDBACK_DISCARD = 2

# The rich report (x3/report.py _Report30002DataStructure: 587 bytes; 5 Hz per UFACTORY).
RICH_REPORT_SIZE = 587
RICH_REPORT_PERIOD_S = 0.2


class State(IntEnum):
    """Controller states (x3/base.py wait_move; xarm_ros2 RobotMsg.msg)."""

    READY = 0  # just set to motion state
    MOVING = 1
    SLEEPING = 2  # idle, ready to move
    PAUSED = 3
    STOPPED = 4  # not ready for motion commands
    CONFIG_CHANGED = 5  # mode or configuration changed, needs set_state(0)


class ErrorCode(IntEnum):
    """The controller error codes the emulator raises (core/config/x_code.py ControllerErrorCodeMap)."""

    EMERGENCY_STOP = 1  # "The Emergency Stop Button on the xArm Controller is pushed in to stop"
    END_EFFECTOR_COMM = 19  # "End Effector Communication Error"
    KINEMATICS = 21  # "Kinematic Error"
    JOINT_LIMIT = 23  # "Joints Angle Exceed Limit"
    SPEED_LIMIT = 24  # "Speed Exceeds Limit"
    COLLISION = 31  # "Collision Caused Abnormal Current"
    CONTROL_BOX_485_COMM = 111  # "Control Box External 485 Device Communication Error"


class WarnCode(IntEnum):
    """Controller warning codes (core/config/x_code.py ControllerWarnCodeMap)."""

    PARAMETER_ERROR = 12  # "User instruction parameter error"


class Reg(IntEnum):
    """Command registers (core/config/x_config.py, XCONF.UxbusReg), all of them, for naming frames."""

    GET_VERSION = 1
    GET_ROBOT_SN = 2
    CHECK_VERIFY = 3
    RELOAD_DYNAMICS = 4
    GET_REPORT_TAU_OR_I = 5
    GET_TCP_ROTATION_RADIUS = 6
    GET_ALLOW_APPROX_MOTION = 7
    SYSTEM_CONTROL = 10
    MOTION_EN = 11
    SET_STATE = 12
    GET_STATE = 13
    GET_CMDNUM = 14
    GET_ERROR = 15
    CLEAN_ERR = 16
    CLEAN_WAR = 17
    SET_BRAKE = 18
    SET_MODE = 19
    MOVE_LINE = 21
    MOVE_LINEB = 22
    MOVE_JOINT = 23
    MOVE_JOINTB = 24
    MOVE_HOME = 25
    SLEEP_INSTT = 26
    MOVE_CIRCLE = 27
    MOVE_LINE_TOOL = 28
    MOVE_SERVOJ = 29
    MOVE_SERVO_CART = 30
    SET_TCP_JERK = 31
    SET_TCP_MAXACC = 32
    SET_JOINT_JERK = 33
    SET_JOINT_MAXACC = 34
    SET_TCP_OFFSET = 35
    SET_LOAD_PARAM = 36
    SET_COLLIS_SENS = 37
    SET_TEACH_SENS = 38
    CLEAN_CONF = 39
    SAVE_CONF = 40
    GET_TCP_POSE = 41
    GET_JOINT_POS = 42
    GET_IK = 43
    GET_FK = 44
    IS_JOINT_LIMIT = 45
    IS_TCP_LIMIT = 46
    SET_REDUCED_TRSV = 47
    SET_REDUCED_P2PV = 48
    GET_REDUCED_MODE = 49
    SET_REDUCED_MODE = 50
    SET_GRAVITY_DIR = 51
    SET_LIMIT_XYZ = 52
    GET_REDUCED_STATE = 53
    SET_SERVOT = 54
    GET_JOINT_TAU = 55
    SET_SAFE_LEVEL = 56
    GET_SAFE_LEVEL = 57
    SET_REDUCED_JRANGE = 58
    SET_FENSE_ON = 59
    SET_COLLIS_REB = 60
    SET_TRAJ_RECORD = 61
    SAVE_TRAJ = 62
    LOAD_TRAJ = 63
    PLAY_TRAJ = 64
    GET_TRAJ_RW_STATUS = 65
    SET_ALLOW_APPROX_MOTION = 66
    GET_DH = 67
    SET_DH = 68
    GET_MOVEMENT = 69
    REPORT_TAU_OR_I = 70
    SET_TIMER = 71
    CANCEL_TIMER = 72
    SET_WORLD_OFFSET = 73
    CNTER_RESET = 74
    CNTER_PLUS = 75
    CAL_POSE_OFFSET = 76
    SET_SELF_COLLIS_CHECK = 77
    SET_COLLIS_TOOL = 78
    SET_SIMULATION_ROBOT = 79
    SET_CARTV_CONTINUE = 80
    VC_SET_JOINTV = 81
    VC_SET_CARTV = 82
    MOVE_RELATIVE = 83
    GET_TCP_POSE_AA = 91
    MOVE_LINE_AA = 92
    MOVE_SERVO_CART_AA = 93
    SERVO_W16B = 101
    SERVO_R16B = 102
    SERVO_W32B = 103
    SERVO_R32B = 104
    SERVO_ZERO = 105
    SERVO_DBMSG = 106
    SERVO_ERROR = 107
    CALI_TCP_POSE = 111
    CALI_TCP_ORIENT = 112
    CALI_WRLD_ORIENT = 113
    CALI_WRLD_POSE = 114
    IDEN_FRIC = 115
    TGPIO_MB_TIOUT = 123
    RS485_RTU = 124
    TGPIO_ERR = 125
    TGPIO_W16B = 127
    TGPIO_R16B = 128
    TGPIO_W32B = 129
    TGPIO_R32B = 130
    CGPIO_GET_DIGIT = 131
    CGPIO_GET_ANALOG1 = 132
    CGPIO_GET_ANALOG2 = 133
    CGPIO_SET_DIGIT = 134
    CGPIO_SET_ANALOG1 = 135
    CGPIO_SET_ANALOG2 = 136
    CGPIO_SET_IN_FUN = 137
    CGPIO_SET_OUT_FUN = 138
    CGPIO_GET_STATE = 139
    GET_PWR_VERSION = 140
    GET_HD_TYPES = 141
    DELAYED_CGPIO_SET = 142
    DELAYED_TGPIO_SET = 143
    POSITION_CGPIO_SET = 144
    POSITION_TGPIO_SET = 145
    SET_IO_STOP_RESET = 146
    POSITION_CGPIO_SET_ANALOG = 147
    FTSENSOR_GET_DATA_OLD = 150
    FTSENSOR_GET_DATA = 200
    FTSENSOR_ENABLE = 201
    FTSENSOR_SET_MODE = 202
    FTSENSOR_GET_MODE = 203
    IDEN_LOAD = 204
    FTSENSOR_SET_LOAD_OFFSET = 205
    FTSENSOR_SET_ZERO = 206
    ADMITTANCE_CONFIG = 207
    FORCE_CTRL_PID = 208
    FORCE_CTRL_CONFIG = 209
    ADMITTANCE_CTRL_MKB = 210
    ADMITTANCE_CTRL_CONFIG = 211
    FTSENSOR_GET_CONFIG = 212
    GET_TRAJ_SPEEDING = 230
    GET_MAX_JOINT_VELOCITY = 231
    SET_COMMON_PARAM = 232
    GET_COMMON_PARAM = 233
    GET_COMMON_INFO = 234
    TGPIO_COM_TIOUT = 240
    RS485_AGENT = 241
    FEEDBACK_CHECK = 253
    SET_FEEDBACK_TYPE = 254


# Floats the SDK sends for an axis it leaves unchanged (x3/xarm.py, firmware >= 2.4.101).
def is_unset(value: float) -> bool:
    """True for the SDK's "leave this axis as it is" marker (+inf) and for NaN."""
    return math.isinf(value) or math.isnan(value)


@dataclass(frozen=True)
class Frame:
    """One request frame from a client, split off the byte stream."""

    transaction_id: int
    protocol_id: int
    register: int
    params: bytes


class FrameSplitter:
    """Cuts a TCP byte stream into request frames by their length field (as the SDK's reader does)."""

    def __init__(self) -> None:
        """Start with an empty buffer."""
        self._buffer = b""

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the frames now complete, in order."""
        self._buffer += data
        frames = []
        while len(self._buffer) >= 6:
            length = struct.unpack_from(">H", self._buffer, 4)[0]
            if length < 1:  # no register byte: skip the broken header
                self._buffer = self._buffer[6:]
                continue
            if len(self._buffer) < 6 + length:
                break
            tid, prot = struct.unpack_from(">HH", self._buffer, 0)
            frames.append(Frame(tid, prot, self._buffer[6], bytes(self._buffer[7 : 6 + length])))
            self._buffer = self._buffer[6 + length :]
        return frames


def encode_reply(frame: Frame, status: int, data: bytes = b"") -> bytes:
    """The reply to ``frame``: same transaction and protocol id, the register, status byte and data."""
    return (
        struct.pack(">HHHBB", frame.transaction_id, frame.protocol_id, len(data) + 2, frame.register, status)
        + data
    )


def encode_modbus_exception(frame: Frame, code: int = 1) -> bytes:
    """A standard Modbus-TCP exception reply (protocol 0): function | 0x80 and the exception code."""
    function = frame.params[0] if frame.params else 0
    pdu = bytes([function | 0x80, code])
    return struct.pack(">HHHB", frame.transaction_id, frame.protocol_id, len(pdu) + 1, frame.register) + pdu


def encode_feedback(
    transaction_id: int,
    protocol_id: int,
    status: int,
    feedback_type: int,
    register: int,
    task_id: int,
    code: int,
    time_us: int,
) -> bytes:
    """A feedback frame: the task's transaction id, register 0xFF, type, funcode, task id, code, µs."""
    body = struct.pack(">BBBHBQ", status, feedback_type, register & 0xFF, task_id & 0xFFFF, code, time_us)
    return struct.pack(">HHHB", transaction_id, protocol_id, len(body) + 1, FEEDBACK_REGISTER) + body


def fp32(values: Sequence[float]) -> bytes:
    """Little-endian fp32s, as the controller puts floats on the wire."""
    return struct.pack(f"<{len(values)}f", *values)


def read_fp32(data: bytes, count: int, offset: int = 0) -> tuple[float, ...]:
    """``count`` little-endian fp32s from ``data`` at ``offset``."""
    return struct.unpack_from(f"<{count}f", data, offset)


def padded_ascii(text: str, size: int) -> bytes:
    """``text`` as ASCII, NUL-padded (or cut) to ``size`` bytes."""
    raw = text.encode("ascii")[:size]
    return raw + b"\0" * (size - len(raw))


# How to decode each register's parameters for the command log: (floats first, then u8s), or a
# named layout. Counts from core/wrapper/uxbus_cmd.py.
_FLOATS_THEN_BYTES: dict[int, int] = {
    Reg.MOVE_LINEB: 10,
    Reg.MOVE_JOINT: 10,
    Reg.MOVE_JOINTB: 10,
    Reg.MOVE_HOME: 3,
    Reg.SLEEP_INSTT: 1,
    Reg.MOVE_CIRCLE: 16,
    Reg.MOVE_LINE_TOOL: 9,
    Reg.MOVE_SERVOJ: 10,
    Reg.MOVE_SERVO_CART: 9,
    Reg.SET_TCP_JERK: 1,
    Reg.SET_TCP_MAXACC: 1,
    Reg.SET_JOINT_JERK: 1,
    Reg.SET_JOINT_MAXACC: 1,
    Reg.SET_TCP_OFFSET: 6,
    Reg.SET_LOAD_PARAM: 4,
    Reg.GET_IK: 6,
    Reg.GET_FK: 7,
    Reg.IS_JOINT_LIMIT: 7,
    Reg.IS_TCP_LIMIT: 6,
    Reg.SET_REDUCED_TRSV: 1,
    Reg.SET_REDUCED_P2PV: 1,
    Reg.SET_GRAVITY_DIR: 3,
    Reg.SET_REDUCED_JRANGE: 14,
    Reg.SET_WORLD_OFFSET: 6,
    Reg.CAL_POSE_OFFSET: 12,
    Reg.VC_SET_JOINTV: 7,
    Reg.VC_SET_CARTV: 6,
    Reg.MOVE_RELATIVE: 11,
    Reg.MOVE_LINE_AA: 9,
    Reg.MOVE_SERVO_CART_AA: 8,
    Reg.CALI_TCP_POSE: 24,
    Reg.CALI_TCP_ORIENT: 6,
    Reg.CALI_WRLD_ORIENT: 18,
    Reg.CALI_WRLD_POSE: 6,
    Reg.FTSENSOR_SET_LOAD_OFFSET: 10,
    Reg.GET_MAX_JOINT_VELOCITY: 8,
}
_DEVICE_WRITE = {Reg.TGPIO_W16B, Reg.TGPIO_W32B, Reg.SERVO_W16B, Reg.SERVO_W32B}
_DEVICE_READ = {Reg.TGPIO_R16B, Reg.TGPIO_R32B, Reg.SERVO_R16B, Reg.SERVO_R32B, Reg.SERVO_ERROR}


def _floats_then_bytes(params: bytes, count: int) -> tuple:
    count = min(count, len(params) // 4)
    return read_fp32(params, count) + tuple(params[4 * count :])


def decode_params(register: int, params: bytes) -> tuple:
    """A request's parameters as values, for the command log.

    Floats in wire units (mm, rad, s) where the SDK sends floats, device address accesses as
    (bus id, address[, value][, extra bytes]), anything else as its raw bytes.
    """
    if register == Reg.MOVE_LINE:
        # 10 floats (+ coord, is_axis_angle, only_check_type[, motion_type]) on firmware >= 1.11.100,
        # else 9 floats (+ only_check_type[, motion_type]).
        return _floats_then_bytes(params, 10 if len(params) >= 40 else 9)
    if register in _FLOATS_THEN_BYTES:
        return _floats_then_bytes(params, _FLOATS_THEN_BYTES[register])
    if register in _DEVICE_WRITE and len(params) >= 7:
        return (params[0], struct.unpack_from(">H", params, 1)[0], read_fp32(params, 1, 3)[0], *params[7:])
    if register in _DEVICE_READ and len(params) >= 3:
        return (params[0], struct.unpack_from(">H", params, 1)[0], *params[3:])
    if register in (Reg.DELAYED_TGPIO_SET, Reg.DELAYED_CGPIO_SET) and len(params) >= 6:
        return (params[0], params[1], read_fp32(params, 1, 2)[0])
    return tuple(params)


def register_name(register: int) -> str:
    """The SDK's name for a register (``XCONF.UxbusReg``), or ``REG_<n>`` for one it does not name."""
    try:
        return Reg(register).name
    except ValueError:
        return f"REG_{register}"


@dataclass(frozen=True)
class RichReport:
    """The values one rich report packet carries (the ones the SDK reads; see :func:`encode_rich_report`).

    Angles are radians and lengths millimetres, as on the wire.
    """

    state: int
    mode: int
    cmd_num: int
    joints_rad: Sequence[float]
    pose: Sequence[float]
    error_code: int
    warn_code: int
    brake_bits: int
    enable_bits: int
    tcp_offset: Sequence[float]
    tcp_load: Sequence[float]
    collision_sensitivity: int
    teach_sensitivity: int
    firmware: str
    arm_type: int = 7
    axis: int = 7
    torques: Sequence[float] = (0.0,) * 7
    gravity_direction: Sequence[float] = (0.0, 0.0, -1.0)
    tcp_motion_limits: Sequence[float] = (
        10000.0,
        1.0,
        50000.0,
        0.1,
        1000.0,
    )  # jerk, acc min/max, speed min/max
    joint_motion_limits: Sequence[float] = (20.0, 0.01, 20.0, 0.0001, math.pi)  # rad/s^3, rad/s^2, rad/s
    rotation_limits: Sequence[float] = (2.3, 2.7)  # rot jerk, max rot acc
    temperatures: Sequence[int] = (38, 40, 39, 37, 36, 35, 34)
    tcp_speed: float = 0.0
    joint_speeds: Sequence[float] = (0.0,) * 7
    counter: int = 0
    world_offset: Sequence[float] = (0.0,) * 6
    is_simulation: bool = False
    self_collision_check: bool = True
    collision_tool_type: int = 0
    voltages_v: Sequence[float] = (48.0,) * 7
    currents_a: Sequence[float] = (0.0,) * 7
    axis_angle: Sequence[float] = (0.0, 0.0, 0.0)
    reduced_joint_limits_rad: Sequence[float] = (0.0,) * 14


def encode_rich_report(report: RichReport) -> bytes:
    """The 587-byte rich report packet of port 30002.

    Layout of x3/report.py ``_Report30002DataStructure`` as x3/base.py ``__handle_report_rich``
    reads it: u32 BE size, ``state | mode << 4``, cmdnum, joints, pose, torques, brake/enable
    bits, error, warning, TCP offset and load, sensitivities, gravity, arm type and axes, ...
    """
    buf = bytearray(RICH_REPORT_SIZE)
    struct.pack_into(">I", buf, 0, RICH_REPORT_SIZE)
    buf[4] = (report.state & 0x0F) | ((report.mode & 0x0F) << 4)
    struct.pack_into(">H", buf, 5, min(report.cmd_num, 0xFFFF))
    struct.pack_into("<7f", buf, 7, *report.joints_rad)
    struct.pack_into("<6f", buf, 35, *report.pose)
    struct.pack_into("<7f", buf, 59, *report.torques)
    buf[87:91] = bytes([report.brake_bits, report.enable_bits, report.error_code, report.warn_code])
    struct.pack_into("<6f", buf, 91, *report.tcp_offset)
    struct.pack_into("<4f", buf, 115, *report.tcp_load)
    buf[131:133] = bytes([report.collision_sensitivity, report.teach_sensitivity])
    struct.pack_into("<3f", buf, 133, *report.gravity_direction)
    buf[145:151] = bytes([report.arm_type, report.axis, 0xAA, 0x55, 0, 0])  # master/slave id fixed
    buf[151:181] = padded_ascii(report.firmware, 30)
    struct.pack_into("<5f", buf, 181, *report.tcp_motion_limits)
    struct.pack_into("<5f", buf, 201, *report.joint_motion_limits)
    struct.pack_into("<2f", buf, 221, *report.rotation_limits)
    # 229..245: servo status/error code pairs and the tool board's, all zero (no servo fault).
    struct.pack_into(">7b", buf, 245, *report.temperatures)
    struct.pack_into("<f", buf, 252, report.tcp_speed)
    struct.pack_into("<7f", buf, 256, *report.joint_speeds)
    struct.pack_into(">I", buf, 284, report.counter)
    struct.pack_into("<6f", buf, 288, *report.world_offset)
    # 312, 313: io reset-on-stop flags, off.
    buf[314:317] = bytes(
        [int(report.is_simulation), int(report.self_collision_check), report.collision_tool_type]
    )
    struct.pack_into(">7H", buf, 341, *(round(v * 100) for v in report.voltages_v))
    struct.pack_into("<7f", buf, 355, *report.currents_a)
    # 383..433: control box GPIO; inputs read high (not triggered), outputs off.
    struct.pack_into(">HH", buf, 385, 0xFFFF, 0xFFFF)
    # 433..482: force-torque sensor (none) and identification progress.
    struct.pack_into("<3f", buf, 482, *report.axis_angle)
    # 494: config bits (reduced mode, fence, report current, approx motion, continuous): all off.
    struct.pack_into(">6h", buf, 496, 9999, -9999, 9999, -9999, 9999, -9999)  # reduced TCP boundary
    struct.pack_into("<f", buf, 508, 250.0)  # reduced TCP speed, mm/s
    struct.pack_into("<f", buf, 512, math.pi / 2)  # reduced joint speed, rad/s
    struct.pack_into("<14f", buf, 516, *report.reduced_joint_limits_rad)
    return bytes(buf)
