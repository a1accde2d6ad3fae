"""The xArm 7 driver: one arm of the cell, through UFACTORY's own SDK (``xarm.wrapper.XArmAPI``).

The SDK is used unmodified. Its calls block on the network (a reply, or up to its 2 s command
timeout), so the driver never calls it from the tick: every command runs in the arm's own worker
thread, which sends the motion with ``wait=False`` and then polls the controller's state, and
resolves the :class:`~cell.devices.handles.CommandHandle` the skill polls. ``halt()`` (a
pre-empted skill, a second Ctrl-C) stops the arm from the caller's thread at once
(``set_state(4)``, the controller's stop), and the worker's job ends at its next poll.

Frames: the skills speak the cell frame (mm, tool yaw in degrees); the arm's
:class:`~cell.devices.safety.ArmMount` turns it into the arm's base frame, tool pointing down.
The SDK is imported only when an ``xarm`` device is built, so a simulated cell needs none of it.

Faults (:mod:`cell.drivers.xarm_codes`): the controller's error codes and the SDK's return codes
become the cell's fault kinds (``collision``, ``self_collision``, ``joint_limit``,
``safety_boundary``, ``emergency_stop``, ``connection_lost``, ``motion_timeout``, ``arm_error``);
a motion still not done ``motion_timeout_margin_s`` after its planned duration is stopped and
fails with ``motion_timeout``. :meth:`XArmArm.home` is the recovery: reconnect if the connection
was lost, clear errors and warnings, enable motion, mode 0, state 0, then move to the park pose.

The throwing swing turns one joint (:class:`~cell.devices.safety.SwingGeometry`) at the swing's
joint speed; the worker reads the joint angles as fast as the controller answers and opens the
gripper as the joint passes the release angle (``wait_motion=False``, so the gripper command does
not wait for the arm to stop). The lag is one joint read plus one gripper command: a few ms,
under 1 deg of swing at 180 deg/s.

Whether a grip holds something comes from the device. The xArm Gripper has no grip sensor, only
its finger position (:data:`GRIPPER_PULSES_PER_MM`): fingers that close on an object stall at
its width, short of the closed target, and the SDK's wait gives up on them and returns 0. So a
close onto an object at least :data:`GRIPPER_FELT_MM` thick reads the position afterwards and
answers True when the fingers stopped at least half the object's thickness short of the target,
False when they closed onto nothing. A thinner object cannot be felt: the SDK counts a finger
within 1 pulse (0.1 mm) of its target as there, and a 0.1 mm sheet is 1 pulse thick, so a close
onto a sheet answers None (the arm cannot tell) and the skill goes on as if held (a later step
finds a miss). The vacuum cup reports what its pressure sensor says (``get_vacuum_gripper() == 1``).
"""

from __future__ import annotations

import contextlib
import io
import socket
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, NoReturn

import numpy as np

from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.interfaces import Pose
from cell.devices.lifecycle import DeviceOpenError
from cell.devices.motion_profile import profile_duration
from cell.devices.safety import TOOL_DOWN_ROLL_DEG, ArmMount
from cell.drivers.xarm_codes import (
    EMERGENCY_STOP_ERRORS,
    controller_state_text,
    fault_of_controller_error,
    fault_of_sdk_code,
)
from cell.drivers.xarm_sdk_import import quiet_sdk_import

COMMAND_PORT = 502
STATE_POLL_S = 0.05  #: how often a waiting worker asks the controller's state (the SDK's own wait: 50 ms)
SWING_POLL_S = 0.002  #: how often the swing reads the joints while waiting for the release angle
READY_TIMEOUT_S = 3.0  #: how long home() waits for the controller to leave the stopped state
VACUUM_SETTLE_S = 0.5  #: the cup's pressure settles this long after switching
GRIPPER_TIMEOUT_S = 5.0
GRIPPER_STROKE_MM = 86.0  #: the xArm Gripper's opening, fully open (UFACTORY's specification)
GRIPPER_PULSES_PER_MM = 850.0 / GRIPPER_STROKE_MM
"""Finger position pulses per mm of opening: 0 (closed) .. 850 (open) over the 86 mm stroke, about
9.9 (the SDK's own figure, in x3/gripper.py ``get_gripper_g2_speed``, is 9.88235)."""
GRIPPER_FELT_MM = 1.0
"""The thinnest object a close can feel: half of it (about 5 pulses) is well clear of the SDK's
1-pulse "reached" tolerance, so fingers stalled on it cannot pass for fingers that closed onto
nothing. A 0.1 mm sheet (1 pulse) is far below it: the gripper cannot tell it from nothing."""
MOVING, IDLE, PAUSED, STOPPED = 1, 2, 3, 4  #: controller states (xarm/x3/base.py)


@dataclass(frozen=True)
class XArmSettings:
    """Everything the driver needs of one arm, from its cell file entry."""

    host: str
    tool: str  # "gripper" or "presser"
    park: Pose
    mount: ArmMount
    speed_mm_s: float = 75.0
    acceleration_mm_s2: float = 2000.0
    joint_speed_deg_s: float = 60.0
    joint_acceleration_deg_s2: float = 500.0
    gripper_open: float = 850.0
    gripper_closed: float = 0.0
    gripper_speed_rpm: float = 3000.0
    swing_speed_deg_s: float = 180.0
    swing_acceleration_deg_s2: float = 1145.0
    connect_timeout_s: float = 5.0
    motion_timeout_margin_s: float = 5.0
    extra: dict[str, Any] = field(default_factory=dict)  #: passed to XArmAPI (tests: none needed)


def load_sdk() -> Any:
    """``xarm.wrapper.XArmAPI``, imported quietly (the SDK prints its version on import) with its log on stderr."""
    try:
        with quiet_sdk_import():
            from xarm.core.utils.log import Logger
            from xarm.wrapper import XArmAPI
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise DeviceOpenError(
            "xarm", "-", f"the xArm SDK is not installed ({exc}): pip install xarm-python-sdk"
        ) from None
    # the SDK logs to stdout; keep stdout for our output. The process's own stderr, not whatever
    # sys.stderr is now (a test runner's capture file, closed before the SDK's threads end)
    Logger.stream_handler.setStream(sys.__stderr__)
    return XArmAPI


class XArmArm:
    """One xArm 7 with its tool, implementing the cell's :class:`~cell.devices.interfaces.Arm`."""

    def __init__(
        self, name: str, settings: XArmSettings, api_class: Callable[..., Any] | None = None
    ) -> None:
        """Nothing is connected until :meth:`open` (a tree can be built offline)."""
        self.name = name
        self.settings = settings
        self.tool = settings.tool
        self.park = settings.park
        self.address = f"xarm at {settings.host}"
        self._api_class = api_class
        self._api: Any = None
        self._worker: ThreadPoolExecutor | None = None
        self._current: threading.Event | None = None  # the running job's cancel flag
        self._lock = threading.Lock()
        self.version = ""
        self.serial_number = ""
        self.connect_banner = ""

    # -- lifecycle --------------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, clear errors and warnings, enable motion, mode 0, state 0, set the TCP and the tool."""
        self._connect()
        self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"xarm-{self.name}")
        try:
            self._ready_for_motion(opening=True)
            api, s = self._api, self.settings
            api.set_tcp_offset([0.0, 0.0, s.mount.tcp_offset_mm, 0.0, 0.0, 0.0], wait=False)
            if s.tool == "gripper":
                for call, args in (
                    (api.set_gripper_mode, (0,)),
                    (api.set_gripper_enable, (True,)),
                    (api.set_gripper_speed, (s.gripper_speed_rpm,)),
                ):
                    code = call(*args)
                    if code != 0:
                        raise DeviceOpenError(
                            self.name, self.address, f"the xArm Gripper did not answer (SDK code {code})"
                        )
            else:
                code, _ = api.get_vacuum_gripper()
                if code != 0:
                    raise DeviceOpenError(
                        self.name, self.address, f"the vacuum cup did not answer (SDK code {code})"
                    )
        except DeviceFault as fault:
            self.close()
            raise DeviceOpenError(self.name, self.address, fault.message) from None
        except DeviceOpenError:
            self.close()
            raise

    def _connect(self) -> None:
        host, timeout = self.settings.host, self.settings.connect_timeout_s
        try:  # ask the OS first: its answer ("connection refused", a timeout) is the clearest one-liner
            socket.create_connection((host, COMMAND_PORT), timeout=timeout).close()
        except OSError as exc:
            answer = exc.strerror or type(exc).__name__
            raise DeviceOpenError(self.name, f"{self.address}:{COMMAND_PORT}", answer.lower()) from None
        api_class = self._api_class or load_sdk()
        api = api_class(host, is_radian=False, do_not_open=True, forbid_uds=True, **self.settings.extra)
        banner = io.StringIO()
        try:
            with contextlib.redirect_stdout(banner):  # the SDK prints its connection banner
                api.connect()
        except Exception as exc:  # noqa: BLE001 - the SDK raises bare Exception with its reason
            raise DeviceOpenError(self.name, self.address, f"the SDK could not connect: {exc}") from None
        deadline = time.monotonic() + timeout
        while not getattr(api, "reported", True) and time.monotonic() < deadline:
            time.sleep(0.02)  # the first report carries state, errors and pose
        self._api = api
        self.connect_banner = banner.getvalue().strip()  #: what the SDK printed on connecting
        number = getattr(api, "version_number", None)  # (major, minor, revision) parsed by the SDK
        self.version = ".".join(str(n) for n in number) if number else str(getattr(api, "version", ""))
        self.serial_number = str(getattr(api, "sn", "") or "")

    def close(self) -> None:
        """Stop the worker and disconnect; safe to call twice."""
        if self._current is not None:
            self._current.set()
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None
        if self._api is not None:
            with contextlib.suppress(Exception):
                self._api.disconnect()
            self._api = None

    def describe(self) -> dict[str, Any]:
        """What the controller says of itself, for ``paperbot cell check --connect``."""
        api = self._require_api()
        code, (error, warn) = api.get_err_warn_code()
        state_code, state = api.get_state()
        return {
            "version": self.version,
            "serial_number": self.serial_number,
            "state": controller_state_text(state) if state_code in (0, 1, 2) else None,
            "error_code": error,
            "warn_code": warn,
            "error": fault_of_controller_error(error)[1] if error else "",
            "joints_deg": [round(a, 2) for a in api.angles[:7]],
        }

    # -- readings -----------------------------------------------------------------------------

    def joints_deg(self) -> list[float] | None:
        """The joint angles of the latest controller report (the safety guard's seed)."""
        if self._api is None or not self._api.connected:
            return None
        return [float(a) for a in self._api.angles[:7]]

    @property
    def pose(self) -> Pose:
        """The tool's cell-frame pose of the latest report."""
        api = self._require_api()
        x, y, z, _roll, _pitch, yaw = (float(v) for v in api.position[:6])
        return self.settings.mount.to_cell((x, y, z), yaw)

    @property
    def error_code(self) -> int:
        """The controller's error code of the latest report (0 when healthy or not connected)."""
        return int(self._api.error_code) if self._api is not None else 0

    # -- commands -----------------------------------------------------------------------------

    def move_to(self, pose: Pose, speed_mm_s: float | None = None) -> CommandHandle:
        """Linear move of the tool to ``pose`` (cell frame), tool down."""
        speed = speed_mm_s or self.settings.speed_mm_s
        description = f"{self.name} move to ({pose.x:.0f}, {pose.y:.0f}, {pose.z:.0f})"
        return self._submit(
            description, lambda handle, cancel: self._move(pose, speed, handle, cancel), moves=True
        )

    def home(self) -> CommandHandle:
        """Recover and park: reconnect if needed, clear errors, enable, then a joint move to the park pose.

        The park pose is reached by a joint move to its configuration (solved from the nominal
        elbow-up seed): from wherever a fault left the arm, or from the power-on pose, a straight
        line to it may cross a singularity or a joint's range end; a joint move does not.
        """
        if self._current is not None:
            self._current.set()  # whatever was running gives way to the recovery

        def job(handle: CommandHandle, cancel: threading.Event) -> None:
            if self._api is None or not self._api.connected:
                self._drop_connection()
                try:
                    self._connect()
                except DeviceOpenError as exc:
                    raise DeviceFault(
                        "connection_lost", self.name, f"reconnecting failed: {exc.answer}"
                    ) from None
            self._ready_for_motion()
            self._move_joints(self.settings.mount.park_joints(self.park), handle, cancel)

        return self._submit(f"{self.name} home", job, moves=True)

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        """Close the xArm Gripper onto an object ``object_mm`` thick across the fingers, or open it.

        The answer of a close comes from the fingers' position (the gripper has no other sensor):
        once the SDK reports the close done, an object of at least :data:`GRIPPER_FELT_MM` is
        held (True) when the fingers stopped at least half its thickness short of the closed
        target, and missed (False) when they got nearer. A thinner object (0: a sheet of paper)
        is below what the position can show, so the answer is None: the arm cannot tell. Opening
        answers False. A close the SDK reports failed, or a position that cannot be read, is a
        ``gripper_error`` fault (``connection_lost`` when the link is gone).
        """
        description = f"{self.name} gripper {'close' if closed else 'open'}"
        if closed and object_mm >= GRIPPER_FELT_MM:
            description += f" on {object_mm:g} mm"
        if self.tool != "gripper":
            return failed_handle(description, DeviceFault("config", self.name, "this arm has no gripper"))
        target = self.settings.gripper_closed if closed else self.settings.gripper_open

        def job(handle: CommandHandle, cancel: threading.Event) -> bool | None:
            api = self._require_api()
            code = api.set_gripper_position(target, wait=True, timeout=GRIPPER_TIMEOUT_S)
            if code != 0:
                self._raise_gripper_fault(f"gripper did not reach {target:g}", code)
            if not closed:
                return False
            if object_mm < GRIPPER_FELT_MM:
                return None  # a sheet: within the SDK's 1-pulse tolerance of nothing at all
            return self._stopped_short(target, object_mm)

        return self._submit(description, job)

    def set_suction(self, on: bool) -> CommandHandle:
        """Switch the vacuum cup; the result is the cup's own sensor: True when it holds something."""
        description = f"{self.name} suction {'on' if on else 'off'}"
        if self.tool != "presser":
            return failed_handle(description, DeviceFault("config", self.name, "this arm has no suction cup"))

        def job(handle: CommandHandle, cancel: threading.Event) -> bool:
            api = self._require_api()
            code = api.set_vacuum_gripper(on, wait=False)
            if code != 0:
                self._raise_for(code)
            cancel.wait(VACUUM_SETTLE_S)
            code, state = api.get_vacuum_gripper()
            if code != 0:
                self._raise_for(code)
            return bool(on and state == 1)

        return self._submit(description, job)

    def swing_and_release(self, release_deg: float) -> CommandHandle:
        """The throwing swing about one joint; the gripper opens as the joint passes ``release_deg``."""
        description = f"{self.name} throw, release at {release_deg:.1f} deg"
        return self._submit(description, lambda h, c: self._swing(release_deg, h, c), moves=True)

    def halt(self) -> None:
        """Stop the arm now (the controller's stop, state 4) and end the running job."""
        if self._current is not None:
            self._current.set()
        if self._api is not None and self._api.connected:
            with contextlib.suppress(Exception):
                self._api.set_state(STOPPED)

    def _drop_connection(self) -> None:
        """Drop a dead connection (before reconnecting); the worker keeps running."""
        if self._api is not None:
            with contextlib.suppress(Exception):
                self._api.disconnect()
            self._api = None

    # -- the worker's jobs --------------------------------------------------------------------------

    def _submit(
        self, description: str, job: Callable[[CommandHandle, threading.Event], Any], moves: bool = False
    ) -> CommandHandle:
        if self._worker is None:
            return failed_handle(
                description, DeviceFault("not_open", self.name, "the arm is not connected (open it first)")
            )
        cancel = threading.Event()

        def cancelled(_handle: CommandHandle) -> None:
            cancel.set()
            if moves:
                self.halt()

        handle = CommandHandle(description, cancel_hook=cancelled)

        def run() -> None:
            if cancel.is_set():
                return
            self._current = cancel
            try:
                result = job(handle, cancel)
                if not cancel.is_set():
                    handle.succeed(result)
            except DeviceFault as fault:
                handle.fail(fault)
            except Exception as exc:  # noqa: BLE001 - an SDK exception fails the command, never the worker
                handle.fail(DeviceFault("arm_error", self.name, f"{type(exc).__name__}: {exc}"))
            finally:
                if self._current is cancel:
                    self._current = None

        self._worker.submit(run)
        return handle

    def _require_api(self) -> Any:
        if self._api is None:
            raise DeviceFault("connection_lost", self.name, "not connected to the controller")
        return self._api

    def _raise_for(self, code: int) -> None:
        api = self._api
        if api is None or not api.connected or code == -1:
            raise DeviceFault(
                "connection_lost", self.name, f"lost the connection to the controller at {self.settings.host}"
            )
        error = int(api.error_code)
        if code == 1:  # the report may lag (5 Hz): ask the controller which error it has
            with contextlib.suppress(Exception):
                read, (error, _warn) = api.get_err_warn_code()
                error = int(error) if read == 0 else int(api.error_code)
        kind, message = fault_of_sdk_code(code, error)
        raise DeviceFault(kind, self.name, message)

    def _stopped_short(self, target: float, object_mm: float) -> bool:
        """Whether the fingers stopped at least half of ``object_mm`` short of ``target`` (read now)."""
        answer = self._require_api().get_gripper_position()
        # the SDK returns a bare code, not (code, position), when the gripper reports a fault
        code, position = answer if isinstance(answer, tuple) else (answer, None)
        if code != 0 or position is None:
            self._raise_gripper_fault("could not read the gripper's position after closing", code)
        return float(position) - target >= 0.5 * object_mm * GRIPPER_PULSES_PER_MM

    def _raise_gripper_fault(self, what: str, code: int) -> NoReturn:
        """A ``gripper_error`` fault naming the SDK code and the gripper's own error (``connection_lost`` at -1)."""
        _, gripper_error = self._require_api().get_gripper_err_code()
        message = f"{what} (SDK code {code}, gripper error {gripper_error})"
        raise DeviceFault("gripper_error" if code != -1 else "connection_lost", self.name, message)

    def _ready_for_motion(self, opening: bool = False) -> None:
        """Clear errors and warnings, enable motion, mode 0, state 0; a fault if the controller stays stopped."""
        api = self._require_api()
        for step in (
            api.clean_warn,
            api.clean_error,
            lambda: api.motion_enable(True),
            lambda: api.set_mode(0),
        ):
            code = step()
            if code not in (0, 1, 2):
                self._raise_for(code)
        code = api.set_state(0)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            state_code, state = api.get_state()
            error = int(api.error_code)
            if state_code in (0, 1, 2) and state not in (STOPPED, 5) and not error:
                return
            if time.monotonic() > deadline:
                if error in EMERGENCY_STOP_ERRORS:
                    raise DeviceFault(
                        "emergency_stop",
                        self.name,
                        f"{fault_of_controller_error(error)[1]} (the emergency stop is still pressed)",
                    )
                if error:
                    kind, message = fault_of_controller_error(error)
                    raise DeviceFault(kind, self.name, f"{message} (did not clear)")
                raise DeviceFault(
                    "arm_error", self.name, f"the controller stays in state {controller_state_text(state)}"
                )
            time.sleep(STATE_POLL_S)
            api.set_state(0)

    def _planned_s(self, pose: Pose, speed: float) -> float:
        position, _ = self.settings.mount.to_base(pose)
        here = np.asarray(self._require_api().position[:3], dtype=float)
        return profile_duration(
            float(np.linalg.norm(position - here)), speed, self.settings.acceleration_mm_s2
        )

    def _move(self, pose: Pose, speed: float, handle: CommandHandle, cancel: threading.Event) -> None:
        api = self._require_api()
        position, rpy = self.settings.mount.to_base(pose)
        planned = self._planned_s(pose, speed)
        code = api.set_position(
            float(position[0]),
            float(position[1]),
            float(position[2]),
            TOOL_DOWN_ROLL_DEG,
            0.0,
            float(rpy[2]),
            speed=speed,
            mvacc=self.settings.acceleration_mm_s2,
            wait=False,
        )
        if code != 0:
            self._raise_for(code)
        self._wait_motion(planned, handle, cancel)

    def _joints_now(self) -> np.ndarray:
        """The joint angles read from the controller now (the report may be 200 ms old)."""
        code, angles = self._require_api().get_servo_angle()
        if code != 0:
            self._raise_for(code)
        return np.asarray(angles[:7], dtype=float)

    def _send_joint_move(self, start: np.ndarray, target: np.ndarray, speed: float, acc: float) -> float:
        """Send a joint move (``wait=False``); returns its planned duration."""
        code = self._require_api().set_servo_angle(
            angle=[float(a) for a in target], speed=speed, mvacc=acc, wait=False
        )
        if code != 0:
            self._raise_for(code)
        return profile_duration(float(np.max(np.abs(target - start))), speed, acc)

    def _move_joints(self, joints_deg: np.ndarray, handle: CommandHandle, cancel: threading.Event) -> None:
        s = self.settings
        planned = self._send_joint_move(
            self._joints_now(), joints_deg, s.joint_speed_deg_s, s.joint_acceleration_deg_s2
        )
        self._wait_motion(planned, handle, cancel)

    def _wait_motion(
        self,
        planned_s: float,
        handle: CommandHandle,
        cancel: threading.Event,
        on_poll: Callable[[], None] | None = None,
    ) -> None:
        """Poll until the controller is idle again (the SDK's rule: two idle polls once motion was seen, ten otherwise)."""
        api = self._require_api()
        started = time.monotonic()
        deadline = started + planned_s + self.settings.motion_timeout_margin_s
        seen_moving, idle_polls, next_state_poll = False, 0, started
        while not cancel.is_set():
            now = time.monotonic()
            if on_poll is not None:
                on_poll()
            if now >= next_state_poll:
                next_state_poll = now + STATE_POLL_S
                if not api.connected:
                    self._raise_for(-1)
                code, state = api.get_state()
                if code not in (0, 1, 2):
                    self._raise_for(code)
                error = int(api.error_code)
                if error:
                    kind, message = fault_of_controller_error(error)
                    raise DeviceFault(kind, self.name, f"stopped with {message}")
                if state in (STOPPED, 5):
                    raise DeviceFault(
                        "arm_error", self.name, f"the controller stopped the motion (state {state})"
                    )
                if state == MOVING:
                    seen_moving, idle_polls = True, 0
                elif state not in (0, PAUSED):
                    idle_polls += 1
                    if idle_polls >= (2 if seen_moving else 10):
                        return
                handle.set_progress((now - started) / planned_s if planned_s > 0 else 0.5)
                if now > deadline:
                    self.halt()
                    raise DeviceFault(
                        "motion_timeout",
                        self.name,
                        f"motion not done {now - started:.1f} s after it started (planned {planned_s:.1f} s): stopped",
                    )
            time.sleep(SWING_POLL_S if on_poll is not None else STATE_POLL_S / 2)

    def _swing(self, release_deg: float, handle: CommandHandle, cancel: threading.Event) -> bool:
        api = self._require_api()
        if self.tool != "gripper":
            raise DeviceFault("config", self.name, "only the arm with the gripper can throw")
        swing = self.settings.mount.swing
        start = self._joints_now()
        index = swing.joint - 1
        target = start.copy()
        target[index] += swing.joint_travel_deg(swing.end_deg)
        release_at = start[index] + swing.joint_travel_deg(release_deg)
        s = self.settings
        planned = self._send_joint_move(start, target, s.swing_speed_deg_s, s.swing_acceleration_deg_s2)
        released: list[float] = []

        def watch_release() -> None:
            if released:
                return
            code, now_angles = api.get_servo_angle()
            if code == 0 and swing.direction * (float(now_angles[index]) - release_at) >= 0.0:
                released.append(float(now_angles[index]))
                api.set_gripper_position(self.settings.gripper_open, wait=False, wait_motion=False)

        self._wait_motion(planned, handle, cancel, on_poll=watch_release)
        if not released and not cancel.is_set():  # the swing ended before the angle (end_deg release)
            api.set_gripper_position(self.settings.gripper_open, wait=False, wait_motion=False)
            released.append(float(target[index]))
        return bool(released)
