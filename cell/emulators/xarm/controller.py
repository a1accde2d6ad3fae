"""The emulated xArm 7 controller: its state machine, motion queue, registers and faults.

One module on purpose, over 600 lines: every request handler reads and changes the same
controller state (state, mode, error and warning codes, motors, the motion queue, the timers),
and the order of those changes within one request is what the SDK sees; handlers kept apart from
that state would scatter one state machine. What is not the state machine is already beside it:
frames and registers in :mod:`cell.emulators.xarm.protocol`, motion planning in
:mod:`cell.emulators.xarm.motion`, the gripper and tool IO in
:mod:`cell.emulators.xarm.end_effectors`, fault plans in :mod:`cell.emulators.xarm.faults`. The
register tables left here (which getters are answered with zeros, how long each reply is) are
read only by :meth:`XArmController.handle`.

No sockets here: :class:`XArmController` takes decoded request frames and the current time and
returns reply bytes; the server (:mod:`cell.emulators.xarm.server`) owns the connections and
calls it under one lock. Behaviour follows what the unmodified SDK (1.18.4) expects:

- states (x3/base.py ``wait_move``; xarm_ros2 RobotMsg.msg): 4 until the motors are enabled and
  ``set_state(0)``; 2 (sleeping, ready) when idle; 1 while a move runs; 3 paused; 5 after a mode
  change until ``set_state(0)``;
- every reply's status byte carries 0x40 while a controller error is set, 0x20 for a warning and
  0x10 while the arm cannot take motion commands (core/wrapper/uxbus_cmd_tcp.py); motion frames
  received then are dropped, so the SDK's call returns 1 (error) or 9 (not ready);
- moves are queued (``cmdnum``) and run one after another; a target that cannot be reached is
  refused with controller error 21 (kinematics), 23 (joint limit) or 24 (speed limit near a
  singularity) before the arm moves;
- a controller error stops the arm where it is and clears the queue; while the arm brakes (a
  fixed 0.3 s protective stop) the state still reads 1, then 4, so the SDK's ``wait=True`` sees
  the error in a report first and returns 1, as on the real controller;
- the emergency stop button (error 1) cuts motor and tool power at once: state 4, motors and
  gripper disabled, vacuum off; ``clean_error`` clears it only once the button is released;
- on firmware >= 2.0.102 the SDK asks for feedback frames (register 0xFF) around ``wait=True``
  calls; the controller sends "motion finished" (or "discarded" for a move too short to plan) for
  tasks that complete, and nothing for tasks aborted by a stop or an error.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import random
import struct
import zlib
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cell.devices import xarm7_kinematics as kin
from cell.devices.xarm7_kinematics import rotation_vector
from cell.emulators.xarm import protocol as p
from cell.emulators.xarm.end_effectors import (
    CONTROL_BOX_HOST_ID,
    GRIPPER_BAUD_INDEX,
    GRIPPER_SLAVE_ID,
    TOOL_HOST_ID,
    ToolIO,
    XArmGripper,
)
from cell.emulators.xarm.faults import DEFAULT_AT_FRACTION, FaultPlan, check_kind
from cell.emulators.xarm.motion import (
    PlanningError,
    Trajectory,
    plan_joint,
    plan_line,
    rotation_from_vector,
)
from cell.emulators.xarm.protocol import ErrorCode, Reg, State, WarnCode

log = logging.getLogger("cell.emulators.xarm")

#: What the emulated controller says it is. Firmware 2.6.0 makes the SDK use the current protocol:
#: protocol id 3, 10-float MOVE_LINE with inf for untouched axes, feedback frames for wait=True.
FIRMWARE_VERSION = (2, 6, 0)
ARM_TYPE = 7  # XCONF.Robot.Type.XARM7_X4: the joint ranges of JOINT_LIMITS_DEG
ROBOT_SN = "XI1303EMU001"  # digits 2..6 (1303): the pre-1305 joint ranges; short enough for the NUL
CONTROL_BOX_SN = "AC1303EMU001"
FIRMWARE = "v{}.{}.{}".format(*FIRMWARE_VERSION)

STOP_SETTLE_S = 0.3  # protective stop after a controller error: state reads 1 while braking
MAX_TCP_SPEED = 1000.0  # mm/s
MAX_JOINT_SPEED = math.pi  # rad/s (180 deg/s)
ALL_MOTORS = 0x7F

_LINE_REGISTERS = {Reg.MOVE_LINE, Reg.MOVE_LINEB, Reg.MOVE_LINE_TOOL, Reg.MOVE_LINE_AA}
_JOINT_REGISTERS = {Reg.MOVE_JOINT, Reg.MOVE_JOINTB, Reg.MOVE_HOME}
MOTION_REGISTERS = frozenset(_LINE_REGISTERS | _JOINT_REGISTERS | {Reg.MOVE_RELATIVE})


def serial_numbers_for(host: str) -> tuple[str, str]:
    """The robot's and the control box's serial numbers of the emulator serving on ``host``.

    Each emulator reports its own, as two real arms do: ``XI1303EMU`` and ``AC1303EMU`` with the
    address's last octet in three digits (127.0.0.21: ``XI1303EMU021``), so a cell's arms on
    127.0.0.21 and 127.0.0.22 tell themselves apart in ``cell check --connect``. The form is
    :data:`ROBOT_SN`'s: digits 2..6 keep the SDK on the pre-1305 joint ranges, and both numbers
    with the NUL between them fit the 40-byte reply. A host name, not an IPv4 address, gets
    three digits of its CRC-32.
    """
    try:
        number = int(ipaddress.IPv4Address(host).packed[-1])
    except ValueError:
        number = zlib.crc32(host.encode()) % 1000
    return f"{ROBOT_SN[:-3]}{number:03d}", f"{CONTROL_BOX_SN[:-3]}{number:03d}"


# Getters the emulator does not model: answered with zeros of the length the SDK parses, since an
# empty reply would make the SDK index past the end (core/wrapper/uxbus_cmd.py).
_ZERO_REPLIES = {
    Reg.CHECK_VERIFY: 1,
    Reg.GET_REPORT_TAU_OR_I: 1,
    Reg.GET_TCP_ROTATION_RADIUS: 4,
    Reg.GET_ALLOW_APPROX_MOTION: 1,
    Reg.GET_REDUCED_MODE: 1,
    Reg.GET_REDUCED_STATE: 79,
    Reg.GET_JOINT_TAU: 28,
    Reg.GET_SAFE_LEVEL: 1,
    Reg.GET_TRAJ_RW_STATUS: 1,
    Reg.GET_DH: 112,
    Reg.SERVO_R16B: 4,
    Reg.SERVO_R32B: 4,
    Reg.SERVO_ERROR: 4,
    Reg.SERVO_DBMSG: 16,
    Reg.CGPIO_GET_ANALOG1: 2,
    Reg.CGPIO_GET_ANALOG2: 2,
    Reg.GET_PWR_VERSION: 6,
    Reg.GET_HD_TYPES: 2,
    Reg.FTSENSOR_GET_DATA: 24,
    Reg.FTSENSOR_GET_DATA_OLD: 24,
    Reg.FTSENSOR_GET_MODE: 1,
    Reg.FTSENSOR_GET_CONFIG: 280,
    Reg.GET_TRAJ_SPEEDING: 13,
    Reg.GET_MAX_JOINT_VELOCITY: 4,
    Reg.CAL_POSE_OFFSET: 24,
    Reg.GET_COMMON_PARAM: 28,
    Reg.GET_COMMON_INFO: 30,
}


class _InvalidRequestError(Exception):
    """A request the controller answers with the "invalid" status bit (0x08)."""


# Reply lengths of the getters the emulator models; an "invalid" answer still carries that many
# (zero) bytes, since the SDK decodes them whatever the status says.
_REPLY_SIZES = {
    **_ZERO_REPLIES,
    Reg.GET_VERSION: 40,
    Reg.GET_ROBOT_SN: 40,
    Reg.GET_STATE: 1,
    Reg.GET_CMDNUM: 2,
    Reg.GET_ERROR: 2,
    Reg.GET_TCP_POSE: 24,
    Reg.GET_TCP_POSE_AA: 24,
    Reg.GET_JOINT_POS: 28,
    Reg.GET_IK: 28,
    Reg.GET_FK: 24,
    Reg.IS_JOINT_LIMIT: 1,
    Reg.IS_TCP_LIMIT: 1,
    Reg.TGPIO_R16B: 4,
    Reg.TGPIO_R32B: 4,
    Reg.TGPIO_ERR: 2,
    Reg.GET_MOVEMENT: 1,
    Reg.CGPIO_GET_DIGIT: 2,
    Reg.CGPIO_GET_STATE: 50,
}


@dataclass(frozen=True)
class ControllerSnapshot:
    """The emulated controller at one instant, in the SDK's user units (mm, degrees)."""

    joints_deg: tuple[float, ...]
    pose: tuple[float, ...]  # TCP x, y, z (mm), roll, pitch, yaw (deg) in the base frame
    state: int
    mode: int
    error_code: int
    warn_code: int
    motion_enabled: bool
    moving: bool
    gripper_position: float
    gripper_enabled: bool
    vacuum_on: bool
    tcp_offset: tuple[float, ...]  # x, y, z (mm), roll, pitch, yaw (deg)
    connected_clients: int
    emergency_stop_pressed: bool
    cmd_num: int


@dataclass
class _Task:
    """A queued command: a move, or an IO write / feedback check synchronised with the moves."""

    kind: str  # "motion", "io", "check"
    register: int
    params: bytes
    transaction_id: int
    protocol_id: int
    client_id: int
    feedback_type: int
    task_id: int
    fault: str | None = None
    fault_fraction: float = DEFAULT_AT_FRACTION
    action: Callable[[], None] | None = None


@dataclass
class _Active:
    task: _Task
    trajectory: Trajectory
    elapsed_s: float = 0.0  # arm time into the move
    stalled: bool = False
    fault_at_s: float | None = None


@dataclass
class _Timer:
    due: float
    action: Callable[[float], None]
    label: str = ""


@dataclass
class _Config:
    tcp_offset: list[float] = field(default_factory=lambda: [0.0] * 6)  # mm, rad
    tcp_load: list[float] = field(default_factory=lambda: [0.0] * 4)  # kg, mm
    collision_sensitivity: int = 3
    teach_sensitivity: int = 3
    tcp_jerk: float = 10000.0
    tcp_maxacc: float = 50000.0
    joint_jerk: float = 20.0
    joint_maxacc: float = 20.0
    gravity: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0])


def _pose_matrix(xyz: Sequence[float], rpy_rad: Sequence[float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = kin.rpy_to_matrix(np.degrees(rpy_rad))
    t[:3, 3] = xyz
    return t


class XArmController:
    """State, motion and registers of one emulated xArm 7 controller (not thread-safe: lock it)."""

    def __init__(
        self,
        faults: FaultPlan | None = None,
        time_scale: float = 1.0,
        seed: int = 0,
        estop_hold_s: float | None = 2.0,
        initial_joints_deg: Sequence[float] | None = None,
        *,
        serial_numbers: tuple[str, str] = (ROBOT_SN, CONTROL_BOX_SN),
    ) -> None:
        """A powered controller with its motors off (state 4), at ``initial_joints_deg`` (default all 0).

        ``serial_numbers``: the robot's and the control box's, as ``get_version`` and
        ``get_robot_sn`` report them (:func:`serial_numbers_for` gives an emulator its own).
        """
        if time_scale <= 0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        self.time_scale = float(time_scale)
        self.faults = faults or FaultPlan()
        self._rng = random.Random(seed)
        self.estop_hold_s = estop_hold_s
        self.robot_sn, self.control_box_sn = serial_numbers
        self.limits_deg = kin.JOINT_LIMITS_DEG
        q0 = np.zeros(7) if initial_joints_deg is None else np.asarray(initial_joints_deg, dtype=float)
        problems = kin.joint_limit_violations(q0)
        if len(q0) != 7 or problems:
            raise ValueError(f"initial joints {list(q0)} invalid: {problems}")
        self.joints = np.radians(q0)
        self.state = int(State.STOPPED)
        self.mode = 0
        self.error_code = 0
        self.warn_code = 0
        self.motor_bits = 0
        self.estop_pressed = False
        self.is_simulation = False
        self.config = _Config()
        self.gripper = XArmGripper(time_scale)
        self.tool = ToolIO(time_scale)
        self.cgpio_outputs = 0
        self._queue: deque[_Task] = deque()
        self._active: _Active | None = None
        self._settle_until: float | None = None
        self._timers: list[_Timer] = []
        self._feedback_types: dict[int, int] = {}
        self._outbox: list[tuple[int, bytes]] = []
        self._actions: list[str] = []
        self._armed_fault: tuple[str, float] | None = None
        self._motion_frames = 0
        self._task_ids = 0
        self._last_tick: float | None = None
        self._handlers: dict[int, Callable[[int, p.Frame, float], bytes]] = self._build_handlers()

    def version_string(self) -> str:
        """What ``get_version`` answers: axes, arm type, both serial numbers, firmware."""
        return f"7,{ARM_TYPE},{self.robot_sn},{self.control_box_sn},{FIRMWARE}"

    # ----------------------------------------------------------------- pose and readiness

    def tcp_matrix(self, joints_rad: np.ndarray | None = None) -> np.ndarray:
        """4x4 TCP pose (mm) in the base frame for ``joints_rad`` (default: the current joints)."""
        q = self.joints if joints_rad is None else joints_rad
        xyz, rpy = kin.forward(np.degrees(q))
        flange = np.eye(4)
        flange[:3, :3] = kin.rpy_to_matrix(rpy)
        flange[:3, 3] = xyz
        return flange @ self._offset_matrix()

    def _offset_matrix(self) -> np.ndarray:
        off = self.config.tcp_offset
        return _pose_matrix(off[:3], off[3:])

    def tcp_pose(self, joints_rad: np.ndarray | None = None) -> list[float]:
        """TCP pose as the controller reports it: x, y, z (mm), roll, pitch, yaw (rad)."""
        t = self.tcp_matrix(joints_rad)
        return [*t[:3, 3].tolist(), *np.radians(kin.matrix_to_rpy(t[:3, :3])).tolist()]

    @property
    def motors_enabled(self) -> bool:
        """All seven joint motors powered and enabled."""
        return self.motor_bits & ALL_MOTORS == ALL_MOTORS and not self.estop_pressed

    @property
    def motion_frames(self) -> int:
        """How many motion command frames the controller has received, refused ones included.

        This is what a fault plan's ``KIND@N`` counts (:mod:`cell.emulators.xarm.faults`); a frame
        sent with the SDK's ``only_check`` (a planning query that moves nothing) is not counted.
        """
        return self._motion_frames

    def ready_for_motion(self) -> bool:
        """Whether a motion command would be accepted now (the inverse of status bit 0x10)."""
        return (
            self.error_code == 0
            and self.motors_enabled
            and self.state in (State.READY, State.MOVING, State.SLEEPING, State.PAUSED)
        )

    def status(self) -> int:
        """The status byte every reply carries."""
        s = 0
        if self.error_code:
            s |= p.STATUS_ERROR
        if self.warn_code:
            s |= p.STATUS_WARN
        if not self.ready_for_motion():
            s |= p.STATUS_NOT_READY
        return s

    @property
    def cmd_num(self) -> int:
        """Commands cached in the controller: the running move and those queued behind it."""
        return len(self._queue) + (1 if self._active is not None else 0)

    # ----------------------------------------------------------------- clients and outputs

    def connect_client(self, client_id: int) -> None:
        """A client opened a command connection (its feedback type starts at 0)."""
        self._feedback_types[client_id] = 0

    def disconnect_client(self, client_id: int) -> None:
        """A client's command connection closed; queued moves keep running."""
        self._feedback_types.pop(client_id, None)

    def take_outbox(self) -> list[tuple[int, bytes]]:
        """Feedback frames produced since the last call, as (client id, frame)."""
        out, self._outbox = self._outbox, []
        return out

    def take_actions(self) -> list[str]:
        """Things the server must do (``"drop"``: close the client connections) since the last call."""
        out, self._actions = self._actions, []
        return out

    def _feedback(self, task: _Task, kind: int, code: int, now: float) -> None:
        if task.feedback_type & kind and task.client_id in self._feedback_types:
            frame = p.encode_feedback(
                task.transaction_id,
                task.protocol_id,
                self.status(),
                kind,
                task.register,
                task.task_id,
                code,
                int(now * 1e6),
            )
            self._outbox.append((task.client_id, frame))

    # ----------------------------------------------------------------- time

    def tick(self, now: float) -> None:
        """Advance everything (moves, gripper, timers, protective stop) to ``now`` (monotonic s).

        A ``now`` earlier than the last tick's (a clock read before its caller waited for the lock)
        advances nothing and leaves the controller's clock where it was: time is counted once, so a
        move never runs ahead of the wall clock however the callers' reads interleave.
        """
        if self._last_tick is not None and now < self._last_tick:
            now = self._last_tick
        dt = 0.0 if self._last_tick is None else now - self._last_tick
        self._last_tick = now
        self.gripper.tick(now)
        self.tool.tick(now)
        for timer in [t for t in self._timers if t.due <= now]:
            self._timers.remove(timer)
            timer.action(now)
        if self._settle_until is not None and now >= self._settle_until:
            self._settle_until = None
            self.state = int(State.STOPPED)
        active = self._active
        if active is not None and self.state == State.MOVING and not active.stalled:
            active.elapsed_s += dt * self.time_scale
            if active.fault_at_s is not None and active.elapsed_s >= active.fault_at_s:
                active.elapsed_s = active.fault_at_s
                self.joints = active.trajectory.joints_at(active.elapsed_s)
                self._strike(active, now)
            if self._active is active and not active.stalled:
                self.joints = active.trajectory.joints_at(active.elapsed_s)
                if active.elapsed_s >= active.trajectory.duration_s:
                    self._finish_active(now)

    def _finish_active(self, now: float) -> None:
        active = self._active
        assert active is not None
        self.joints = active.trajectory.target.copy()
        self._active = None
        self._feedback(active.task, p.FEEDBACK_MOTION_FINISH, p.FEEDBACK_SUCCESS, now)
        self._start_next(now)

    def _start_next(self, now: float) -> None:
        """Start queued tasks while the arm may move; leave the state 2 when the queue runs dry."""
        while self._active is None and self._queue and self.ready_for_motion() and self.state != State.PAUSED:
            task = self._queue.popleft()
            if task.kind != "motion":
                if task.action is not None:
                    task.action()
                self._feedback(task, p.FEEDBACK_MOTION_FINISH, p.FEEDBACK_SUCCESS, now)
                continue
            try:
                trajectory = self._plan(task)
            except PlanningError as exc:
                log.info(
                    "xarm: %s refused: %s (controller error %d)",
                    p.register_name(task.register),
                    exc,
                    exc.code,
                )
                self._raise_error(int(exc.code), now)
                return
            except ValueError as exc:
                log.info("xarm: %s has bad parameters: %s", p.register_name(task.register), exc)
                self.warn_code = int(WarnCode.PARAMETER_ERROR)
                continue
            if trajectory is None:  # too close to plan: discarded, the arm does not move
                if task.fault:
                    log.info("xarm: fault %s not applied: the move was too short to run", task.fault)
                self._feedback(task, p.FEEDBACK_MOTION_FINISH, p.FEEDBACK_DISCARD, now)
                continue
            fault_at = trajectory.duration_s * task.fault_fraction if task.fault else None
            self._active = _Active(task, trajectory, fault_at_s=fault_at)
            self.state = int(State.MOVING)
            self._feedback(task, p.FEEDBACK_MOTION_START, p.FEEDBACK_SUCCESS, now)
        if self._active is None and not self._queue and self.state in (State.READY, State.MOVING):
            if self._settle_until is None:
                self.state = int(State.SLEEPING)

    def _abort_motion(self) -> None:
        """Stop where the arm is and drop every queued task (no feedback for them)."""
        self._active = None
        self._queue.clear()

    def _raise_error(self, code: int, now: float) -> None:
        """Set a controller error: stop where the arm is, brake (state 1 for STOP_SETTLE_S), then state 4."""
        self.error_code = code
        was_moving = self.state == State.MOVING
        self._abort_motion()
        if was_moving:
            self._settle_until = now + STOP_SETTLE_S
        else:
            self.state = int(State.STOPPED)

    # ----------------------------------------------------------------- faults and the E-stop

    def arm_fault(self, kind: str, at_fraction: float = DEFAULT_AT_FRACTION) -> None:
        """The next motion command accepted gets ``kind`` when ``at_fraction`` of its duration has run."""
        check_kind(kind)
        if not 0.0 <= at_fraction < 1.0:
            raise ValueError(f"at_fraction must be within [0, 1), got {at_fraction}")
        self._armed_fault = (kind, float(at_fraction))

    def _strike(self, active: _Active, now: float) -> None:
        kind = active.task.fault
        active.fault_at_s = None
        log.info(
            "xarm: fault %s strikes %s (task %d) at %.0f%% of its %.2f s",
            kind,
            p.register_name(active.task.register),
            active.task.task_id,
            100 * active.task.fault_fraction,
            active.trajectory.duration_s,
        )
        if kind == "collision":
            self._raise_error(int(ErrorCode.COLLISION), now)
        elif kind == "stall":
            active.stalled = True
        elif kind == "drop":
            self._actions.append("drop")
        elif kind == "estop":
            self._press_estop(now, self.estop_hold_s)

    def press_emergency_stop(self, now: float, hold_s: float | None = None) -> None:
        """Push the E-stop button: error 1, motor and tool power cut, state 4; released after ``hold_s`` if given."""
        self.tick(now)
        self._press_estop(now, hold_s)

    def _press_estop(self, now: float, hold_s: float | None) -> None:
        self.estop_pressed = True
        self.error_code = int(ErrorCode.EMERGENCY_STOP)
        self._settle_until = None
        self._abort_motion()
        self.motor_bits = 0
        self.state = int(State.STOPPED)
        self.gripper.power_off()
        self.tool.power_off()
        self._timers = [t for t in self._timers if t.label != "estop-release"]
        if hold_s is not None:
            self._timers.append(_Timer(now + hold_s, self.release_emergency_stop, "estop-release"))
        log.info("xarm: emergency stop pressed")

    def release_emergency_stop(self, now: float) -> None:
        """Release the E-stop button; the error stays until clean_error, then enable and set_state(0)."""
        self._timers = [t for t in self._timers if t.label != "estop-release"]
        if self.estop_pressed:
            self.estop_pressed = False
            log.info("xarm: emergency stop released")

    # ----------------------------------------------------------------- requests

    def handle(self, client_id: int, frame: p.Frame, now: float) -> bytes | None:
        """Answer one request frame (None: nothing is sent back, as for a heartbeat)."""
        self.tick(now)
        if frame.protocol_id == p.PROTOCOL_HEARTBEAT:
            return None
        if frame.protocol_id == p.PROTOCOL_STANDARD_MODBUS:
            return p.encode_modbus_exception(frame, 1)  # standard Modbus registers are not modelled
        handler = self._handlers.get(frame.register)
        extra = 0
        data = b""
        if handler is not None:
            try:
                data = handler(client_id, frame, now)
            except (_InvalidRequestError, struct.error, IndexError, ValueError) as exc:
                log.info("xarm: %s refused as invalid: %s", p.register_name(frame.register), exc)
                data, extra = bytes(_REPLY_SIZES.get(frame.register, 0)), p.STATUS_INVALID
            except Exception:  # an emulator bug must not kill the connection: say so, answer "invalid"
                log.exception(
                    "xarm: emulator failed on %s %s", p.register_name(frame.register), frame.params.hex()
                )
                data, extra = bytes(_REPLY_SIZES.get(frame.register, 0)), p.STATUS_INVALID
        elif frame.register in _ZERO_REPLIES:
            data = bytes(_ZERO_REPLIES[frame.register])
        return p.encode_reply(frame, self.status() | extra, data)

    def _build_handlers(self) -> dict[int, Callable[[int, p.Frame, float], bytes]]:
        h: dict[int, Callable[[int, p.Frame, float], bytes]] = {
            Reg.GET_VERSION: lambda c, f, t: p.padded_ascii(self.version_string(), 40),
            Reg.GET_ROBOT_SN: lambda c, f, t: p.padded_ascii(self.robot_sn + "\0" + self.control_box_sn, 40),
            Reg.MOTION_EN: self._on_motion_enable,
            Reg.SET_STATE: self._on_set_state,
            Reg.GET_STATE: lambda c, f, t: bytes([self.state]),
            Reg.GET_CMDNUM: lambda c, f, t: struct.pack(">H", self.cmd_num),
            Reg.GET_ERROR: lambda c, f, t: bytes([self.error_code, self.warn_code]),
            Reg.CLEAN_ERR: self._on_clean_error,
            Reg.CLEAN_WAR: self._on_clean_warn,
            Reg.SET_MODE: self._on_set_mode,
            Reg.GET_TCP_POSE: lambda c, f, t: p.fp32(self.tcp_pose()),
            Reg.GET_TCP_POSE_AA: self._on_get_pose_aa,
            Reg.GET_JOINT_POS: self._on_get_joints,
            Reg.GET_IK: self._on_get_ik,
            Reg.GET_FK: self._on_get_fk,
            Reg.IS_JOINT_LIMIT: self._on_is_joint_limit,
            Reg.IS_TCP_LIMIT: self._on_is_tcp_limit,
            Reg.SET_TCP_OFFSET: self._on_set_tcp_offset,
            Reg.SET_LOAD_PARAM: self._on_set_load,
            Reg.SET_TCP_JERK: self._setter("tcp_jerk"),
            Reg.SET_TCP_MAXACC: self._setter("tcp_maxacc"),
            Reg.SET_JOINT_JERK: self._setter("joint_jerk"),
            Reg.SET_JOINT_MAXACC: self._setter("joint_maxacc"),
            Reg.SET_COLLIS_SENS: self._sensitivity("collision_sensitivity"),
            Reg.SET_TEACH_SENS: self._sensitivity("teach_sensitivity"),
            Reg.SET_GRAVITY_DIR: self._on_set_gravity,
            Reg.CLEAN_CONF: self._on_clean_conf,
            Reg.SET_SIMULATION_ROBOT: self._on_set_simulation,
            Reg.GET_MOVEMENT: lambda c, f, t: bytes([int(self._active is not None)]),
            Reg.SET_FEEDBACK_TYPE: self._on_set_feedback_type,
            Reg.FEEDBACK_CHECK: self._on_feedback_check,
            Reg.RS485_RTU: self._on_rs485,
            Reg.TGPIO_ERR: lambda c, f, t: bytes([self.gripper.error_code, 0]),
            Reg.TGPIO_W16B: self._on_device_write,
            Reg.TGPIO_W32B: self._on_device_write,
            Reg.TGPIO_R16B: self._on_device_read,
            Reg.TGPIO_R32B: self._on_device_read,
            Reg.DELAYED_TGPIO_SET: self._on_delayed_tgpio,
            Reg.CGPIO_GET_DIGIT: lambda c, f, t: struct.pack(">H", 0xFFFF),
            Reg.CGPIO_SET_DIGIT: self._on_cgpio_set,
            Reg.CGPIO_GET_STATE: self._on_cgpio_state,
        }
        for reg in MOTION_REGISTERS:
            h[reg] = self._on_motion
        return h

    # -- state and mode

    def _on_motion_enable(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        axis, on = frame.params[0], bool(frame.params[1])
        bits = ALL_MOTORS if axis == 8 else (1 << (axis - 1)) if 1 <= axis <= 7 else None
        if bits is None:
            raise _InvalidRequestError(frame.params.hex())
        if on:
            if not self.estop_pressed:  # no motor power while the button is in
                self.motor_bits |= bits
        else:
            self.motor_bits &= ~bits
            self._abort_motion()
            self._settle_until = None
            self.state = int(State.STOPPED)
        return b""

    def _on_set_state(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        target = frame.params[0]
        if target == State.READY:
            if self.error_code == 0 and self.motors_enabled:
                if self.state == State.PAUSED:
                    self.state = int(State.MOVING if self._active is not None else State.SLEEPING)
                elif self.state in (State.STOPPED, State.CONFIG_CHANGED):
                    self.state = int(State.SLEEPING)
                self._start_next(now)
        elif target == State.PAUSED:
            if self.state in (State.READY, State.MOVING, State.SLEEPING):
                self.state = int(State.PAUSED)
        elif target in (State.STOPPED, 6):  # 6: decelerate and stop
            self._abort_motion()
            if self._settle_until is None:
                self.state = int(State.STOPPED)
        else:
            raise _InvalidRequestError(frame.params.hex())
        return b""

    def _on_clean_error(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        if self.estop_pressed:
            return b""  # the error comes straight back while the button is in
        if self.error_code:
            self.error_code = 0
            if self._settle_until is not None:
                self._settle_until = None
                self.state = int(State.STOPPED)
        return b""

    def _on_clean_warn(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        self.warn_code = 0
        return b""

    def _on_set_mode(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        mode = frame.params[0]
        if not 0 <= mode <= 7:
            raise _InvalidRequestError(frame.params.hex())
        self.mode = mode
        self._abort_motion()
        if self.state != State.STOPPED and self._settle_until is None:
            self.state = int(State.CONFIG_CHANGED)
        return b""

    # -- poses and kinematics

    def _on_get_joints(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        groups = (frame.params[0] & 0x0F) if frame.params else 1
        data = p.fp32(self.joints.tolist())
        if groups >= 2:
            data += p.fp32(self._joint_velocities().tolist())
        if groups >= 3:
            data += p.fp32([0.0] * 7)
        return data

    def _on_get_pose_aa(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        t = self.tcp_matrix()
        return p.fp32([*t[:3, 3].tolist(), *rotation_vector(t[:3, :3]).tolist()])

    def _solve_tcp(self, pose: Sequence[float], seed_rad: np.ndarray, limited: bool = True) -> np.ndarray:
        """Joints (rad) putting the TCP at ``pose`` (mm, rad rpy); raises kin.Unreachable."""
        flange = _pose_matrix(pose[:3], pose[3:6]) @ np.linalg.inv(self._offset_matrix())
        limits = self.limits_deg if limited else tuple((-720.0, 720.0) for _ in range(7))
        q = kin.inverse(flange[:3, 3], kin.matrix_to_rpy(flange[:3, :3]), np.degrees(seed_rad), 0.0, limits)
        return np.radians(q)

    def _on_get_ik(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        pose = list(p.read_fp32(frame.params, 6))
        limited = frame.params[24] != 0 if len(frame.params) > 24 else True
        seed = np.array(p.read_fp32(frame.params, 7, 25)) if len(frame.params) >= 53 else self.joints
        try:
            return p.fp32(self._solve_tcp(pose, seed, limited).tolist())
        except kin.Unreachable as exc:
            raise _InvalidRequestError(str(exc)) from None

    def _on_get_fk(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        return p.fp32(self.tcp_pose(np.array(p.read_fp32(frame.params, 7))))

    def _on_is_joint_limit(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        q = np.degrees(p.read_fp32(frame.params, 7))
        return bytes([int(bool(kin.joint_limit_violations(q, self.limits_deg)))])

    def _on_is_tcp_limit(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        pose = [
            c if p.is_unset(v) else v
            for v, c in zip(p.read_fp32(frame.params, 6), self.tcp_pose(), strict=True)
        ]
        try:
            self._solve_tcp(pose, self.joints)
        except kin.Unreachable:
            return bytes([1])
        return bytes([0])

    # -- configuration

    def _on_set_tcp_offset(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        values = list(p.read_fp32(frame.params, 6))
        if not all(math.isfinite(v) for v in values):
            self.warn_code = int(WarnCode.PARAMETER_ERROR)
            return b""
        self.config.tcp_offset = values
        return b""

    def _on_set_load(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        self.config.tcp_load = list(p.read_fp32(frame.params, 4))
        task = self._new_task("io", client_id, frame)
        self._feedback(task, p.FEEDBACK_TRIGGER, p.FEEDBACK_SUCCESS, now)
        return b""

    def _setter(self, name: str) -> Callable[[int, p.Frame, float], bytes]:
        def handler(client_id: int, frame: p.Frame, now: float) -> bytes:
            value = p.read_fp32(frame.params, 1)[0]
            if not (math.isfinite(value) and value > 0):
                self.warn_code = int(WarnCode.PARAMETER_ERROR)
            else:
                setattr(self.config, name, value)
            return b""

        return handler

    def _sensitivity(self, name: str) -> Callable[[int, p.Frame, float], bytes]:
        def handler(client_id: int, frame: p.Frame, now: float) -> bytes:
            value = frame.params[0]
            if 0 <= value <= 5:
                setattr(self.config, name, value)
            else:
                self.warn_code = int(WarnCode.PARAMETER_ERROR)
            return b""

        return handler

    def _on_set_gravity(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        self.config.gravity = list(p.read_fp32(frame.params, 3))
        return b""

    def _on_clean_conf(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        self.config = _Config()
        return b""

    def _on_set_simulation(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        self.is_simulation = bool(frame.params[0])
        return b""

    def _on_set_feedback_type(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        self._feedback_types[client_id] = frame.params[0] if frame.params else 0
        return b""

    def _new_task(
        self, kind: str, client_id: int, frame: p.Frame, action: Callable[[], None] | None = None
    ) -> _Task:
        self._task_ids = (self._task_ids + 1) & 0xFFFF
        return _Task(
            kind,
            frame.register,
            frame.params,
            frame.transaction_id,
            frame.protocol_id,
            client_id,
            self._feedback_types.get(client_id, 0),
            self._task_ids,
            action=action,
        )

    def _on_feedback_check(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        """Finish-feedback once every task queued before it has run (x3/xarm.py wait_all_task_finish)."""
        self._enqueue(self._new_task("check", client_id, frame), now)
        return b""

    def _enqueue(self, task: _Task, now: float) -> None:
        """Queue a task behind the moves; run it at once if nothing is ahead of it."""
        if task.kind != "motion" and self._active is None and not self._queue:
            if task.action is not None:
                task.action()
            self._feedback(task, p.FEEDBACK_MOTION_FINISH, p.FEEDBACK_SUCCESS, now)
            return
        self._queue.append(task)
        self._start_next(now)

    # -- motion

    def _on_motion(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        params = frame.params
        floats, tail = self._split_motion_params(frame.register, params)
        only_check = self._only_check_type(frame.register, floats, tail)
        reply = bytes(3) if tail else b""
        if only_check > 0:
            task = self._new_task("motion", client_id, frame)
            code = 0
            if self.ready_for_motion():
                try:
                    self._plan(task)
                except PlanningError as exc:
                    code = int(exc.code)
                except ValueError:
                    code = int(WarnCode.PARAMETER_ERROR)
            return bytes([0, 0, code])
        self._motion_frames += 1
        planned = self.faults.fault_for(self._motion_frames, self._rng) if self.faults else None
        fault, fraction = (planned, DEFAULT_AT_FRACTION) if planned else (None, DEFAULT_AT_FRACTION)
        if not self.ready_for_motion():
            if fault:
                log.info(
                    "xarm: fault %s for motion command %d not applied: command refused",
                    fault,
                    self._motion_frames,
                )
            return reply
        if self.mode != 0:
            raise _InvalidRequestError("position moves need mode 0")
        if self._armed_fault is not None:
            (fault, fraction), self._armed_fault = self._armed_fault, None
        task = self._new_task("motion", client_id, frame)
        task.fault, task.fault_fraction = fault, fraction
        if fault:
            log.debug(
                "xarm: motion command %d (%s) will get fault %s",
                self._motion_frames,
                p.register_name(frame.register),
                fault,
            )
        self._queue.append(task)
        self._start_next(now)
        return reply

    @staticmethod
    def _split_motion_params(register: int, params: bytes) -> tuple[tuple[float, ...], bytes]:
        if register == Reg.MOVE_LINE:
            n = 10 if len(params) >= 40 else 9
        elif register == Reg.MOVE_HOME:
            n = 3
        elif register in (Reg.MOVE_LINE_TOOL, Reg.MOVE_LINE_AA):
            n = 9
        elif register == Reg.MOVE_RELATIVE:
            n = 11
        else:
            n = 10
        if len(params) < 4 * n:
            raise ValueError(f"{len(params)} parameter bytes, {p.register_name(register)} needs {4 * n}")
        return p.read_fp32(params, n), params[4 * n :]

    @staticmethod
    def _only_check_type(register: int, floats: tuple[float, ...], tail: bytes) -> int:
        if register == Reg.MOVE_LINE and len(floats) == 10:
            return tail[2] if len(tail) > 2 else 0  # coord, is_axis_angle, only_check_type
        if register in (Reg.MOVE_LINE_AA, Reg.MOVE_RELATIVE):
            return tail[2] if len(tail) > 2 else 0  # two flag bytes first
        return tail[0] if tail else 0

    def _plan(self, task: _Task) -> Trajectory | None:
        """Resolve the task's target against where the arm is now and plan the move."""
        floats, tail = self._split_motion_params(task.register, task.params)
        start = self.joints.copy()
        reg = task.register
        if reg in _JOINT_REGISTERS or (reg == Reg.MOVE_RELATIVE and tail and tail[0]):
            if reg == Reg.MOVE_HOME:
                target, speed, acc = np.zeros(7), floats[0], floats[1]
            elif reg == Reg.MOVE_RELATIVE:
                target = start + np.array([0.0 if p.is_unset(v) else v for v in floats[:7]])
                speed, acc = floats[7], floats[8]
            else:
                target = np.array([c if p.is_unset(v) else v for v, c in zip(floats[:7], start, strict=True)])
                speed, acc = floats[7], floats[8]
            speed, acc = self._check_speed(speed, acc, MAX_JOINT_SPEED, self.config.joint_maxacc)
            return plan_joint(start, target, speed, acc, self.limits_deg)
        current = self.tcp_matrix(start)
        if reg == Reg.MOVE_RELATIVE:
            pose = self.tcp_pose(start)
            delta = [0.0 if p.is_unset(v) else v for v in floats[:6]]
            if tail[1:2] == b"\x01":  # axis-angle increment
                target = current.copy()
                target[:3, 3] += delta[:3]
                target[:3, :3] = rotation_from_vector(delta[3:6]) @ current[:3, :3]
            else:
                target = _pose_matrix(
                    [a + b for a, b in zip(pose[:3], delta[:3], strict=True)],
                    [a + b for a, b in zip(pose[3:], delta[3:6], strict=True)],
                )
            speed, acc = floats[7], floats[8]
        else:
            tool_frame = reg == Reg.MOVE_LINE_TOOL or (
                reg == Reg.MOVE_LINE and len(floats) == 10 and tail[:1] == b"\x01"
            )
            axis_angle = reg == Reg.MOVE_LINE_AA or (
                reg == Reg.MOVE_LINE and len(floats) == 10 and tail[1:2] == b"\x01"
            )
            speed, acc = floats[6], floats[7]
            target = self._line_target(current, floats[:6], tool_frame, axis_angle)
        speed, acc = self._check_speed(speed, acc, MAX_TCP_SPEED, self.config.tcp_maxacc)
        return plan_line(start, current, target, self._offset_matrix(), speed, acc, self.limits_deg)

    def _line_target(
        self, current: np.ndarray, values: Sequence[float], tool_frame: bool, axis_angle: bool
    ) -> np.ndarray:
        if tool_frame:  # the pose is an offset in the TCP's own frame
            delta = [0.0 if p.is_unset(v) else v for v in values]
            step = np.eye(4)
            step[:3, :3] = (
                rotation_from_vector(delta[3:]) if axis_angle else kin.rpy_to_matrix(np.degrees(delta[3:]))
            )
            step[:3, 3] = delta[:3]
            return current @ step
        xyz = [c if p.is_unset(v) else v for v, c in zip(values[:3], current[:3, 3], strict=True)]
        target = np.eye(4)
        target[:3, 3] = xyz
        if axis_angle:
            now_aa = rotation_vector(current[:3, :3])
            aa = [c if p.is_unset(v) else v for v, c in zip(values[3:], now_aa, strict=True)]
            target[:3, :3] = rotation_from_vector(aa)
        else:
            now_rpy = np.radians(kin.matrix_to_rpy(current[:3, :3]))
            rpy = [c if p.is_unset(v) else v for v, c in zip(values[3:], now_rpy, strict=True)]
            target[:3, :3] = kin.rpy_to_matrix(np.degrees(rpy))
        return target

    @staticmethod
    def _check_speed(speed: float, acc: float, max_speed: float, max_acc: float) -> tuple[float, float]:
        if not (math.isfinite(speed) and math.isfinite(acc)) or speed <= 0 or acc <= 0:
            raise ValueError(f"speed {speed} and acceleration {acc} must be positive")
        return min(speed, max_speed), min(acc, max_acc)

    def _joint_velocities(self) -> np.ndarray:
        """Joint speeds (rad/s of wall time) of the running move."""
        active = self._active
        if active is None or active.stalled or self.state != State.MOVING:
            return np.zeros(7)
        h = 1e-3
        traj = active.trajectory
        t = active.elapsed_s
        return (traj.joints_at(t + h) - traj.joints_at(t - h)) / (2 * h) * self.time_scale

    # -- end effectors and IO

    def _on_rs485(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        host, rtu = frame.params[0], frame.params[1:]
        response = None
        if host == TOOL_HOST_ID and not self.estop_pressed and self.tool.baud_index == GRIPPER_BAUD_INDEX:
            response = self.gripper.handle_rtu(rtu)
        if response is None:
            # Nobody answered on the bus: the controller flags the end-effector (or box RS485) link.
            if self.error_code == 0:
                code = (
                    ErrorCode.CONTROL_BOX_485_COMM
                    if host == CONTROL_BOX_HOST_ID
                    else ErrorCode.END_EFFECTOR_COMM
                )
                log.info(
                    "xarm: no answer from RS485 slave %s on host %d: controller error %d",
                    rtu[:1].hex(),
                    host,
                    code,
                )
                self._raise_error(int(code), now)
            return bytes([host])
        return bytes([host]) + response

    def _device_value(self, frame: p.Frame) -> tuple[int, int, int, bytes]:
        bus, address = frame.params[0], struct.unpack_from(">H", frame.params, 1)[0]
        value = round(p.read_fp32(frame.params, 1, 3)[0]) if len(frame.params) >= 7 else 0
        return bus, address, value, frame.params[7:]

    def _on_device_write(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        bus, address, value, extra = self._device_value(frame)
        if bus == GRIPPER_SLAVE_ID:  # the gripper's old (non-Modbus) register protocol
            if frame.register == Reg.TGPIO_W32B:
                self.gripper.set_target(value)
            else:
                self.gripper.write(address, value)
        elif bus == TOOL_HOST_ID:
            if self.estop_pressed:
                return b""

            def write() -> None:
                self.tool.write(address, value, now if self._last_tick is None else self._last_tick)

            if extra[:1] == b"\x01" and (self._active is not None or self._queue):
                self._enqueue(self._new_task("io", client_id, frame, write), now)  # in step with the moves
            else:
                write()
        return b""

    def _on_device_read(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        bus, address, _, _ = self._device_value(frame)
        if bus == GRIPPER_SLAVE_ID:
            value = round(self.gripper.position) if address == 0x0702 else (self.gripper.read(address) or 0)
        elif bus == TOOL_HOST_ID:
            value = self.tool.read(address, now)
        else:
            value = 0
        return struct.pack(">i", value)

    def _on_delayed_tgpio(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        index, on, delay = frame.params[0], bool(frame.params[1]), p.read_fp32(frame.params, 1, 2)[0]

        def fire(at: float) -> None:
            if not self.estop_pressed:
                self.tool.set_output(index, on)
                self.tool.tick(at)

        self._timers.append(_Timer(now + max(0.0, delay) / self.time_scale, fire, "tgpio"))
        return b""

    def _on_cgpio_set(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        word = struct.unpack_from(">H", frame.params, 0)[0]
        mask, bits = word >> 8, word & 0xFF
        self.cgpio_outputs = (self.cgpio_outputs & ~mask) | (bits & mask)
        return b""

    def _on_cgpio_state(self, client_id: int, frame: p.Frame, now: float) -> bytes:
        words = struct.pack(">8H", 0xFFFF, 0xFFFF, self.cgpio_outputs, 0, 0, 0, 0, 0)
        return bytes([0, 0]) + words + bytes(32)

    # ----------------------------------------------------------------- observation

    def rich_report(self, now: float) -> bytes:
        """The rich report packet for ``now``."""
        self.tick(now)
        t = self.tcp_matrix()
        pose = [*t[:3, 3].tolist(), *np.radians(kin.matrix_to_rpy(t[:3, :3])).tolist()]
        speeds = self._joint_velocities()
        tcp_speed = 0.0
        if self._active is not None and np.any(speeds):
            dt = 1e-3
            ahead = self.tcp_matrix(self.joints + speeds * dt)
            tcp_speed = float(np.linalg.norm(ahead[:3, 3] - t[:3, 3]) / dt)
        motors = self.motor_bits if not self.estop_pressed else 0
        report = p.RichReport(
            state=self.state,
            mode=self.mode,
            cmd_num=self.cmd_num,
            joints_rad=self.joints.tolist(),
            pose=pose,
            error_code=self.error_code,
            warn_code=self.warn_code,
            brake_bits=motors,  # a set bit is a released brake
            enable_bits=motors,
            tcp_offset=self.config.tcp_offset,
            tcp_load=self.config.tcp_load,
            collision_sensitivity=self.config.collision_sensitivity,
            teach_sensitivity=self.config.teach_sensitivity,
            firmware=FIRMWARE,
            arm_type=ARM_TYPE,
            gravity_direction=self.config.gravity,
            tcp_motion_limits=(self.config.tcp_jerk, 1.0, 50000.0, 0.1, MAX_TCP_SPEED),
            joint_motion_limits=(self.config.joint_jerk, 0.01, 20.0, 0.0001, MAX_JOINT_SPEED),
            tcp_speed=tcp_speed,
            joint_speeds=speeds.tolist(),
            is_simulation=self.is_simulation,
            axis_angle=rotation_vector(t[:3, :3]).tolist(),
            reduced_joint_limits_rad=np.radians(np.asarray(self.limits_deg)).ravel().tolist(),
        )
        return p.encode_rich_report(report)

    def snapshot(self, now: float, connected_clients: int = 0) -> ControllerSnapshot:
        """The controller's state now, in degrees and millimetres."""
        self.tick(now)
        pose = self.tcp_pose()
        off = self.config.tcp_offset
        return ControllerSnapshot(
            joints_deg=tuple(np.degrees(self.joints).tolist()),
            pose=(*pose[:3], *np.degrees(pose[3:]).tolist()),
            state=self.state,
            mode=self.mode,
            error_code=self.error_code,
            warn_code=self.warn_code,
            motion_enabled=self.motors_enabled,
            moving=self._active is not None,
            gripper_position=self.gripper.position,
            gripper_enabled=self.gripper.enabled,
            vacuum_on=self.tool.vacuum_on,
            tcp_offset=(*off[:3], *np.degrees(off[3:]).tolist()),
            connected_clients=connected_clients,
            emergency_stop_pressed=self.estop_pressed,
            cmd_num=self.cmd_num,
        )
