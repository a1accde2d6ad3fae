"""The emulated xArm's network side: the command port, the rich report port, their threads.

:class:`XArmEmulator` binds ``(host, 502)`` for commands and ``(host, 30002)`` for the rich
report stream, as the real controller does; the SDK (``XArmAPI(host, forbid_uds=True)``) needs
nothing else (it opens 30001/30003 only for other report types, and 503 only on request). Any
127.x.y.z address is loopback on Linux, so tests give each emulator its own address.

Threads: one accepting per listening port, one reading per command connection, and one ticker
that advances the controller every 10 ms, sends feedback frames and broadcasts a report every
200 ms (5 Hz, the real rich port's rate). Every touch of the controller happens under one lock,
and sends happen under it too, so a reply always leaves before the frames that follow it.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import select
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType

from cell.emulators.foreground import serve_until_signalled
from cell.emulators.xarm import protocol as p
from cell.emulators.xarm.controller import FIRMWARE, ControllerSnapshot, XArmController, serial_numbers_for
from cell.emulators.xarm.faults import DEFAULT_AT_FRACTION, FaultPlan

log = logging.getLogger("cell.emulators.xarm")

TICK_S = 0.01
SEND_TIMEOUT_S = 2.0
TICKER_THREAD = "xarm-ticker"  #: the thread that ticks the controller and sends the reports


@dataclass(frozen=True)
class ReceivedCommand:
    """One request frame as the emulator received it: when, which register, decoded parameters."""

    time_s: float  # seconds since the emulator started
    register: int
    name: str  # the SDK's register name (XCONF.UxbusReg), e.g. "MOVE_LINE"
    params: tuple  # see cell.emulators.xarm.protocol.decode_params


@dataclass
class _Connection:
    id: int
    kind: str  # "command" or "report"
    sock: socket.socket
    peer: str
    open: bool = True


class XArmEmulator:
    """An xArm 7 controller on loopback that the unmodified vendor SDK connects to."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        faults: FaultPlan | str | None = None,
        time_scale: float = 1.0,
        seed: int = 0,
        *,
        estop_hold_s: float | None = 2.0,
        initial_joints_deg: Sequence[float] | None = None,
        command_port: int = p.COMMAND_PORT,
        report_port: int = p.REPORT_RICH_PORT,
        keep_commands: int | None = None,
        object_in_gripper_mm: float = 0.0,
        object_at_cup: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Configure (nothing is bound until :meth:`start`).

        ``faults``: a :class:`FaultPlan` or its spec string. ``time_scale``: moves (and the
        gripper and vacuum) run this many times faster than on the real arm. ``seed``: the
        stream probabilistic faults draw from. ``estop_hold_s``: how long an ``estop`` fault of
        the plan keeps the button pressed before the operator releases it (None: until
        :meth:`release_emergency_stop`). ``initial_joints_deg``: where the arm is at power-on
        (default: all joints 0, the xArm 7's zero pose, tool down at (206, 0, 120.5) mm).
        ``keep_commands``: keep only the latest this many frames in :attr:`commands` (None: all;
        the SDK polls the state at 20 Hz while it waits, so a long-running server bounds it).
        The controller reports serial numbers of its own, from ``host``'s last octet
        (:func:`~cell.emulators.xarm.controller.serial_numbers_for`: 127.0.0.21 is ``XI1303EMU021``).
        ``object_in_gripper_mm`` and ``object_at_cup``: what the tools find at start
        (:attr:`object_in_gripper_mm`, :attr:`object_at_cup`). ``clock``: the controller's time
        base, monotonic seconds, read under the lock by every frame served, every tick of the
        ticker (once a turn, in the thread :data:`TICKER_THREAD`) and every snapshot; moves, the
        tools, timers, the report schedule and :attr:`ReceivedCommand.time_s` all run on it, so a
        test that passes a clock of its own decides when a move ends and when a report is due.
        """
        self.host = host
        self.ports = (command_port, report_port)
        plan = FaultPlan.parse(faults) if isinstance(faults, str) or faults is None else faults
        self.controller = XArmController(
            plan, time_scale, seed, estop_hold_s, initial_joints_deg, serial_numbers=serial_numbers_for(host)
        )
        self.controller.gripper.object_mm = object_in_gripper_mm
        self.controller.tool.object_at_cup = bool(object_at_cup)
        self._lock = threading.RLock()
        self._commands: deque[ReceivedCommand] = deque(maxlen=keep_commands)
        self._connections: dict[int, _Connection] = {}
        self._ids = itertools.count(1)
        self._listeners: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._silent = threading.Event()  # go_silent(): the link carries nothing either way
        self._clock = clock
        self._t0 = clock()
        self._started = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> XArmEmulator:
        """Bind the command and report ports (SO_REUSEADDR) and start serving; returns self."""
        if self._started:
            return self
        self._stop.clear()
        try:
            for port, kind in zip(self.ports, ("command", "report"), strict=True):
                listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._listeners.append(listener)
                listener.bind((self.host, port))
                listener.listen(8)
                listener.settimeout(0.1)
                self._spawn(self._accept_loop, listener, kind, name=f"xarm-accept-{port}")
        except OSError:
            self.stop()
            raise
        self._t0 = self._clock()
        self._spawn(self._ticker_loop, name=TICKER_THREAD)
        self._started = True
        log.debug("xarm: emulator listening on %s:%d (reports on %d)", self.host, *self.ports)
        return self

    def stop(self) -> None:
        """Close every socket and join the threads (within about a second)."""
        self._stop.set()
        for listener in self._listeners:
            with contextlib.suppress(OSError):
                listener.close()
        self._listeners.clear()
        with self._lock:
            for conn in list(self._connections.values()):
                self._close(conn, "emulator stopped")
        deadline = time.monotonic() + 1.0
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(max(0.0, deadline - time.monotonic()))
        self._threads = [t for t in self._threads if t.is_alive()]
        if self._started:
            log.debug("xarm: emulator on %s stopped", self.host)
        self._started = False

    def __enter__(self) -> XArmEmulator:
        """Start; the emulator stops when the block ends."""
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Stop."""
        self.stop()

    def _spawn(self, target: Callable[..., None], *args: object, name: str) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    # ------------------------------------------------------------------ what tests and the CLI use

    @property
    def commands(self) -> list[ReceivedCommand]:
        """Every command frame received so far, in order (a copy)."""
        with self._lock:
            return list(self._commands)

    def commands_named(self, name: str) -> list[ReceivedCommand]:
        """The received commands whose register is called ``name`` (e.g. ``"MOVE_LINE"``)."""
        with self._lock:
            return [c for c in self._commands if c.name == name]

    @property
    def report_clients(self) -> int:
        """How many clients the rich report stream goes to now (the SDK opens one per connection)."""
        with self._lock:
            return sum(1 for c in self._connections.values() if c.kind == "report" and c.open)

    def snapshot(self) -> ControllerSnapshot:
        """The controller's state now (joints, pose, state, errors, end effectors, clients)."""
        with self._lock:
            clients = sum(1 for c in self._connections.values() if c.kind == "command" and c.open)
            return self.controller.snapshot(self._clock(), clients)

    def arm_fault(self, kind: str, at_fraction: float = DEFAULT_AT_FRACTION) -> None:
        """The next motion command gets fault ``kind`` (collision, stall, drop, estop) part-way."""
        with self._lock:
            self.controller.arm_fault(kind, at_fraction)

    def go_silent(self) -> None:
        """The link stops carrying anything, both ways, with the sockets left open.

        A controller behind a failed switch, or with its cable pulled where no reset reaches the
        client: frames sent to it are lost unread and it sends nothing, replies and reports alike,
        while the arm finishes the motion it was making. :meth:`answer_again` ends it.
        """
        self._silent.set()

    def answer_again(self) -> None:
        """The link carries frames again (those lost meanwhile stay lost)."""
        self._silent.clear()

    def drop_connection(self) -> None:
        """Close the client sockets now; the emulator keeps listening, so a later connect works."""
        with self._lock:
            self._drop_all("connection dropped")

    def press_emergency_stop(self) -> None:
        """Push the emergency stop button (error 1, state 4, motor and tool power off) until released."""
        with self._lock:
            self.controller.press_emergency_stop(self._clock())

    def release_emergency_stop(self) -> None:
        """Release the button; then clean_error, motion_enable(True) and set_state(0) recover."""
        with self._lock:
            self.controller.release_emergency_stop(self._clock())

    @property
    def object_at_cup(self) -> bool:
        """Whether an object is under the vacuum cup (the cup then senses vacuum once the pump runs)."""
        return self.controller.tool.object_at_cup

    @object_at_cup.setter
    def object_at_cup(self, present: bool) -> None:
        with self._lock:
            self.controller.tool.object_at_cup = bool(present)

    @property
    def object_in_gripper_mm(self) -> float:
        """How thick an object is between the gripper's fingers, mm across them (0: nothing).

        Closing fingers stop at its width and stay there, stalled (the position then reads the
        width in pulses), as a real xArm Gripper's do on what it grasped; opening moves as usual.
        """
        return self.controller.gripper.object_mm

    @object_in_gripper_mm.setter
    def object_in_gripper_mm(self, width_mm: float) -> None:
        with self._lock:
            self.controller.gripper.object_mm = width_mm

    # ------------------------------------------------------------------ sockets

    def _accept_loop(self, listener: socket.socket, kind: str) -> None:
        while not self._stop.is_set():
            try:
                sock, addr = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(SEND_TIMEOUT_S)
            conn = _Connection(next(self._ids), kind, sock, f"{addr[0]}:{addr[1]}")
            with self._lock:
                if self._stop.is_set():
                    sock.close()
                    return
                self._connections[conn.id] = conn
                if kind == "command":
                    self.controller.connect_client(conn.id)
            log.info("xarm: %s client %s connected", kind, conn.peer)
            if kind == "command":
                self._spawn(self._client_loop, conn, name=f"xarm-client-{conn.id}")

    def _client_loop(self, conn: _Connection) -> None:
        splitter = p.FrameSplitter()
        while conn.open and not self._stop.is_set():
            try:
                readable, _, _ = select.select([conn.sock], [], [], 0.1)
                if not readable:
                    continue
                data = conn.sock.recv(65536)
            except (OSError, ValueError):
                data = b""
            if not data:
                with self._lock:
                    self._close(conn, "disconnected")
                return
            if self._silent.is_set():
                continue  # lost on the way: never read, never answered
            for frame in splitter.feed(data):
                with self._lock:
                    if not conn.open:
                        return
                    self._serve_frame(conn, frame)

    def _serve_frame(self, conn: _Connection, frame: p.Frame) -> None:
        now = self._clock()
        if frame.protocol_id != p.PROTOCOL_HEARTBEAT:
            if frame.protocol_id == p.PROTOCOL_STANDARD_MODBUS:
                name, params = "STANDARD_MODBUS", tuple(frame.params)
            else:
                name, params = p.register_name(frame.register), p.decode_params(frame.register, frame.params)
            self._commands.append(ReceivedCommand(now - self._t0, frame.register, name, params))
        reply = self.controller.handle(conn.id, frame, now)
        if reply is not None:
            self._send(conn, reply)
        self._flush()

    def _ticker_loop(self) -> None:
        next_report = self._clock()
        while not self._stop.wait(TICK_S):
            with self._lock:
                now = self._clock()  # read under the lock: a client's frame may have ticked meanwhile
                try:
                    self.controller.tick(now)
                    if now >= next_report:
                        next_report = max(next_report + p.RICH_REPORT_PERIOD_S, now - p.RICH_REPORT_PERIOD_S)
                        reporters = (
                            [c for c in self._connections.values() if c.kind == "report" and c.open]
                            if not self._silent.is_set()
                            else []
                        )
                        if reporters:
                            packet = self.controller.rich_report(now)
                            for conn in reporters:
                                self._send(conn, packet)
                    self._flush()
                except Exception:  # keep ticking: a dead ticker would freeze the arm and its reports
                    log.exception("xarm: emulator tick failed")

    def _flush(self) -> None:
        """Send pending feedback frames and carry out the controller's requests (lock held)."""
        for client_id, frame in self.controller.take_outbox():
            conn = self._connections.get(client_id)
            if conn is not None and conn.open and not self._silent.is_set():
                self._send(conn, frame)
        for action in self.controller.take_actions():
            if action == "drop":
                self._drop_all("fault: connection dropped")

    def _send(self, conn: _Connection, data: bytes) -> None:
        try:
            conn.sock.sendall(data)
        except OSError as exc:
            self._close(conn, f"send failed ({exc})")

    def _drop_all(self, why: str) -> None:
        for conn in list(self._connections.values()):
            self._close(conn, why)

    def _close(self, conn: _Connection, why: str) -> None:
        """Close one client connection (lock held)."""
        if not conn.open:
            return
        conn.open = False
        with contextlib.suppress(OSError):
            conn.sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            conn.sock.close()
        self._connections.pop(conn.id, None)
        if conn.kind == "command":
            self.controller.disconnect_client(conn.id)
        log.info("xarm: %s client %s closed: %s", conn.kind, conn.peer, why)


def describe_objects(gripper_object_mm: float, cup_object: bool) -> str:
    """What the emulator's start line says is at its tools, e.g. ``gripper object 8 mm; cup object none``."""
    gripper = f"gripper object {gripper_object_mm:g} mm" if gripper_object_mm > 0 else "gripper object none"
    return f"{gripper}; cup object {'present' if cup_object else 'none'}"


def serve(
    host: str,
    faults: str | None = None,
    time_scale: float = 1.0,
    gripper_object_mm: float = 0.0,
    cup_object: bool = False,
) -> None:
    """Run an emulator on ``host`` until SIGINT/SIGTERM, printing a line per connection and per fault.

    ``gripper_object_mm``: an object that thick between the gripper's fingers (0: nothing), so a
    close onto it stalls there and the driver feels it held; ``cup_object``: an object under the
    vacuum cup, so that suction senses vacuum (without it the cup sucks on air).
    """
    plan = FaultPlan.parse(faults)
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S"))
    old_level = log.level
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        with XArmEmulator(
            host,
            plan,
            time_scale,
            keep_commands=10_000,
            object_in_gripper_mm=gripper_object_mm,
            object_at_cup=cup_object,
        ) as emulator:
            serve_until_signalled(
                f"xArm 7 emulator (firmware {FIRMWARE}, SN {emulator.controller.robot_sn}) on {host}: "
                f"commands :{p.COMMAND_PORT}, "
                f"reports :{p.REPORT_RICH_PORT}; faults {plan.describe()}; time scale {time_scale:g}; "
                f"{describe_objects(gripper_object_mm, cup_object)}"
            )
    finally:
        log.removeHandler(handler)
        log.setLevel(old_level)
