r"""A GRBL drag-knife cutter over serial: the real driver that cuts the kirigami gripper sheets.

Use :class:`GrblCutter` on the real cell: ``open()`` it in setup, then ``cut(lines)`` with the
G-code of a cut pattern (what :func:`cell.sheet.cut_pattern.to_gcode` writes); it returns a
:class:`~cell.devices.handles.CommandHandle` at once and a worker thread streams the job, so a
behaviour only polls. ``cancel()`` on the handle stops the knife. The paper's Cricut has no open
programming interface (cloud-only software, a closed USB protocol), so the unattended cell uses
a GRBL plotter instead; :class:`~cell.drivers.pattern_cutter.PatternCutter` is the cell's cutter
over this driver.

Protocol: GRBL 1.1 at 115200 baud, the simple *send-response* streaming of GRBL's own
``simple_stream.py``: send one line, wait for its ``ok`` (or ``error:N``) before the next. That
is slower than counting bytes against the 128-byte receive buffer, but a reply always names the
line it answers, which is what a fault report needs. An ``ok`` only means the line is in the
planner; the job is done when the machine reports ``Idle`` after the last ``ok``.

Before anything is sent, the job is checked the way GRBL 1.1h's parser would take it
(:mod:`cell.drivers.grbl_gcode`): a line GRBL would refuse fails the handle with
``cut_rejected`` before the knife moves.

Timeouts: a long move keeps GRBL from answering a line until the planner has room, so the
worker polls ``?`` while it waits and counts a status report in a busy state (``Run``,
``Jog``, ``Home``, ``Hold:1``, and ``Idle`` while a ``G4`` dwell runs) as progress;
``cutter_timeout`` is ``reply_timeout_s`` without a reply and without such progress. Faults
(``DeviceFault.kind``): ``cut_rejected``, ``cut_failed`` (``error:N`` or ``ALARM:N``, with
GRBL's meaning of the code, or a reset during the job), ``cutter_locked`` (GRBL is in its alarm
lock: see below), ``cutter_timeout``, ``cutter_disconnected``, ``cutter_closed`` and ``busy``.

Halting (cancel, a failed line, a timeout): feed hold ``!``, wait for the hold to complete
(``Hold:0``: decelerated, position kept; a silent controller gets the whole
``hold_timeout_s``), then soft reset ``\x18``, which empties the planner. A reset while the
machine still moves would make GRBL answer ``ALARM:3`` (abort during cycle) and lock. The knife
stays where it stopped; raising it is the recovery skill's decision.

The alarm lock: in state ``Alarm`` GRBL answers every G-code line with ``error:9``. It boots
that way when homing is enabled (``$22=1``: ``[MSG:'$H'|'$X' to unlock]``), and gets there after
``ALARM:N``. After ``ALARM:1`` (hard limit) or ``ALARM:2`` (soft limit) it answers nothing at
all, not even ``?``, until a soft reset (``[MSG:Reset to continue]``). The driver follows the
lock (:attr:`GrblCutter.locked`, :attr:`GrblCutter.lock_reason`, a log warning), refuses a cut
while it lasts (``cutter_locked``), and :meth:`GrblCutter.recover` is the way out: feed hold if
moving, soft reset, wait for the banner, ``$X`` to unlock (``$H`` to home instead when the
cutter has homing switches), then ``?`` until ``Idle``.

One module over 600 lines on purpose: :class:`GrblCutter` is one state machine. Its reader
thread, job worker and recovery worker share the port, the event queue and the lock state,
and each step of a job or a recovery (send, wait, halt, reset, unlock) reads what the others
changed; split across modules, that one machine would be scattered. What is not the driver is
beside it: the G-code check in :mod:`cell.drivers.grbl_gcode`, GRBL's error and alarm codes in
:mod:`cell.drivers.grbl_codes`.
"""

from __future__ import annotations

import logging
import queue
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import serial

from cell.devices.handles import CommandHandle, DeviceFault, HandleState, failed_handle
from cell.drivers.grbl_codes import (
    ALARM_MEANINGS,
    ALARM_NAMES,
    ERROR_MEANINGS,
    ERROR_NAMES,
    POSITION_LOST_ALARMS,
)
from cell.drivers.grbl_gcode import GcodeError, prepare_gcode_with_dwells
from cell.drivers.serial_lines import LineAssembler, SerialLineDevice

log = logging.getLogger(__name__)

BUSY_STATES = ("Run", "Jog", "Home", "Hold:1")  #: states in which a slow reply is expected
MOVING_STATES = ("Run", "Jog", "Hold:1")  #: states in which a soft reset would make GRBL answer ALARM:3
UNLOCK_MESSAGE = "[MSG:'$H'|'$X' to unlock]"  #: what GRBL prints after its banner while in alarm lock
RESET_MESSAGE = "[MSG:Reset to continue]"  #: after ALARM:1/2: GRBL answers nothing until a soft reset

_STATUS = re.compile(r"<([A-Za-z]+(?::\d+)?)((?:\|[^|<>]*)*)>")


@dataclass(frozen=True)
class GrblStatus:
    """One GRBL 1.1 status report, e.g. ``<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>``."""

    state: str  #: ``Idle``, ``Run``, ``Hold:0``, ``Hold:1``, ``Jog``, ``Alarm``, ``Door:0``, ``Check``, ``Home``, ``Sleep``
    mpos: tuple[float, ...] | None  #: machine position (mm), if reported
    wpos: tuple[float, ...] | None  #: work position (mm), if reported
    fields: Mapping[str, str] = field(
        default_factory=dict
    )  #: every field as sent (``FS``, ``Bf``, ``WCO``, ``Pn``, ``Ov``...)
    raw: str = ""

    @property
    def idle(self) -> bool:
        """True when the machine stands still with nothing left to do."""
        return self.state == "Idle"

    @property
    def wco(self) -> tuple[float, ...] | None:
        """The work coordinate offset (mm), in the reports that carry it (GRBL sends it every 10-30)."""
        return _floats(self.fields["WCO"], "WCO", self.raw) if "WCO" in self.fields else None

    @property
    def pins(self) -> str:
        """The input pins GRBL reports active (``Pn:``: ``P`` probe, ``XYZ`` limits, ``DRHS`` controls)."""
        return self.fields.get("Pn", "")


def _floats(text: str, key: str, report: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise ValueError(f"bad {key} in status report {report!r}") from exc


def parse_status_report(text: str) -> GrblStatus:
    """Parse a GRBL 1.1 status report; raise ``ValueError`` if ``text`` is not one."""
    match = _STATUS.fullmatch(text.strip())
    if match is None:
        raise ValueError(f"not a GRBL status report: {text!r}")
    fields: dict[str, str] = {}
    for part in match.group(2).split("|")[1:]:
        key, _, value = part.partition(":")
        fields[key] = value
    raw = text.strip()
    if "WCO" in fields:
        _floats(fields["WCO"], "WCO", raw)
    mpos = _floats(fields["MPos"], "MPos", raw) if "MPos" in fields else None
    wpos = _floats(fields["WPos"], "WPos", raw) if "WPos" in fields else None
    return GrblStatus(match.group(1), mpos, wpos, fields, raw)


def _describe_error(code: int) -> str:
    if code not in ERROR_NAMES:
        return "unknown error code"
    return f"{ERROR_NAMES[code]} ({ERROR_MEANINGS[code]})"


def _describe_alarm(code: int) -> str:
    if code not in ALARM_NAMES:
        return "unknown alarm code"
    return f"{ALARM_NAMES[code]} ({ALARM_MEANINGS[code]})"


class GrblCutter(SerialLineDevice):
    """A GRBL drag-knife cutter on one serial port.

    Constructing it touches nothing; :meth:`open` connects (blocking for ``wake_delay_s`` and a
    status reply); :meth:`cut`, :meth:`status` and :meth:`recover` return handles at once. One
    job (or recovery) at a time.
    """

    DISCONNECTED = "cutter_disconnected"

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        name: str = "cutter",
        *,
        wake_delay_s: float = 2.0,
        reply_timeout_s: float = 10.0,
        status_interval_s: float = 0.2,
        hold_timeout_s: float = 5.0,
        read_timeout_s: float = 0.02,
        reset_timeout_s: float = 5.0,
        homing: bool = False,
        homing_timeout_s: float = 120.0,
    ) -> None:
        r"""Describe the cutter on ``port`` (a device path or a pyserial URL).

        ``wake_delay_s``: wait after the wake-up ``\r\n\r\n`` (GRBL boots in about 2 s).
        ``reply_timeout_s``: longest wait for a reply (or a busy status report) before
        ``cutter_timeout``. ``status_interval_s``: ``?`` polling period while waiting (GRBL
        advises at most 5 Hz). ``hold_timeout_s``: longest wait for a feed hold to complete.
        ``reset_timeout_s``: longest wait for GRBL's banner after a soft reset. ``homing``: the
        cutter has homing switches (``$22=1``), so :meth:`recover` homes with ``$H`` rather than
        unlocking with ``$X``. ``homing_timeout_s``: longest wait for ``$H``'s reply (GRBL answers
        no ``?`` while it homes).
        """
        timeouts = (reply_timeout_s, status_interval_s, hold_timeout_s, read_timeout_s, reset_timeout_s)
        timeouts += (homing_timeout_s,)
        if min(timeouts) <= 0 or wake_delay_s < 0:
            raise ValueError("timeouts and intervals must be positive")
        super().__init__(port, baud, name, read_timeout_s)
        self.wake_delay_s = wake_delay_s
        self.reply_timeout_s = reply_timeout_s
        self.status_interval_s = status_interval_s
        self.hold_timeout_s = hold_timeout_s
        self.reset_timeout_s = reset_timeout_s
        self.homing = homing
        self.homing_timeout_s = homing_timeout_s
        self.version: str | None = None  #: the newest banner's ``Grbl 1.1h`` (None until one is seen)
        self.messages: deque[str] = deque(maxlen=50)  #: GRBL's ``[MSG:...]`` and other feedback lines
        self.work_offset: tuple[float, ...] | None = None  #: the newest ``WCO`` GRBL reported (mm)
        self._reader: threading.Thread | None = None
        self._worker: threading.Thread | None = None
        self._job_handle: CommandHandle | None = None
        self._stop = threading.Event()  # the reader ends
        self._closing = threading.Event()  # a running job halts the knife and ends
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()  # one write at a time
        self._send_lock = threading.Lock()  # a job's "not cancelled? send the line" is atomic
        self._events: queue.Queue[tuple[str, object]] = queue.Queue()
        self._listening = False  # a worker (or open) takes the reader's events
        self._status_waiters: list[tuple[CommandHandle, float]] = []
        self._last_status: GrblStatus | None = None
        self._fault: DeviceFault | None = None
        self._lock_reason: str | None = None
        self._needs_reset = False  # after ALARM:1/2 GRBL answers nothing until a soft reset
        self._last_alarm: int | None = None
        self._homing_now = False

    # -- connection ---------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port, wake GRBL, read its banner and check that it answers a status query.

        What GRBL says after the wake-up (its banner, ``[MSG:'$H'|'$X' to unlock]``) is read as
        lines, also when it comes late (a board that reboots on the port opening, DTR), so the
        lock is not missed. A controller that gives no status report gets one soft reset (after ``ALARM:1`` or
        ``ALARM:2`` GRBL answers nothing else) and a second query. A controller in alarm lock
        opens (so :meth:`recover` can unlock it) with :attr:`locked` True and a log warning.
        Raises :class:`DeviceFault`: ``cutter_disconnected`` if the port cannot be opened,
        ``cutter_timeout`` if GRBL sends no status report within ``reply_timeout_s``.
        """
        if self._serial is not None:
            return
        port = self._open_port()
        try:
            port.write(b"\r\n\r\n")
            port.flush()
            time.sleep(self.wake_delay_s)
            woken = port.read(port.in_waiting)
        except (serial.SerialException, OSError) as exc:
            self._close_port(port)
            raise DeviceFault("cutter_disconnected", self.name, f"waking {self.port} failed: {exc}") from exc
        self._serial = port
        self._fault = None
        self.version = None
        self._lock_reason, self._needs_reset, self._last_alarm = None, False, None
        lines = LineAssembler()  # the reader goes on with it: a line split by this read stays whole
        for text in lines.feed(woken):
            self._on_line(text.strip())
        self._stop.clear()
        self._closing.clear()
        self._reader = threading.Thread(
            target=self._read_loop, args=(lines,), name=f"{self.name}-reader", daemon=True
        )
        self._reader.start()
        report = self._status_now()
        if isinstance(report, DeviceFault) and report.kind == "cutter_timeout":
            log.warning("%s: no status report from GRBL at open; sending a soft reset", self.name)
            self._listening = True
            try:
                self._drain()
                self._write(b"\x18")
                self._wait_event(lambda kind, _: kind == "reset", self.reply_timeout_s, threading.Event())
            finally:
                self._listening = False
            report = self._status_now()
        if isinstance(report, DeviceFault):
            self.close()
            raise report
        if self.locked:
            log.warning(
                "%s: GRBL is in alarm lock at open (%s); cuts are refused until recover()",
                self.name,
                self._lock_reason,
            )

    def _status_now(self) -> GrblStatus | DeviceFault:
        handle = self.status(timeout_s=self.reply_timeout_s)
        while handle.poll() is HandleState.PENDING:
            time.sleep(0.005)
        if handle.state is HandleState.DONE:
            return handle.result
        assert handle.fault is not None
        return handle.fault

    def close(self) -> None:
        """Stop the threads and close the port.

        A job still running is halted first (feed hold, soft reset) and fails with
        ``cutter_closed``.
        """
        self._closing.set()
        for thread, stop in ((self._worker, None), (self._reader, self._stop)):
            if stop is not None:
                stop.set()
            if thread is not None and thread is not threading.current_thread():
                thread.join(timeout=2.0 * self.hold_timeout_s + self.reset_timeout_s + 1.0)
        self._worker = self._reader = None
        with self._lock:
            port, self._serial = self._serial, None
            waiters, self._status_waiters = self._status_waiters, []
        for handle, _ in waiters:
            handle.fail(DeviceFault("cutter_closed", self.name, "port closed before the status report"))
        self._close_port(port)

    @property
    def busy(self) -> bool:
        """True while a cut job (or the halt after one) or a recovery is still running."""
        worker = self._worker
        return worker is not None and worker.is_alive()

    @property
    def last_status(self) -> GrblStatus | None:
        """The newest status report received."""
        return self._last_status

    @property
    def locked(self) -> bool:
        """True while GRBL is in its alarm lock: every G-code line would get ``error:9``.

        Cleared by :meth:`recover` (or any status report in another state than ``Alarm``).
        """
        return self._lock_reason is not None or self._needs_reset

    @property
    def lock_reason(self) -> str | None:
        """Why GRBL is locked (the alarm, or the boot lock), None while it is not."""
        if self._needs_reset:
            alarm = f"ALARM:{self._last_alarm}" if self._last_alarm is not None else "a critical alarm"
            return f"after {alarm} GRBL answers nothing until a soft reset"
        return self._lock_reason

    @property
    def last_alarm(self) -> int | None:
        """The code of the newest ``ALARM:N`` GRBL sent since :meth:`open`."""
        return self._last_alarm

    # -- commands -----------------------------------------------------------------------------

    def cut(self, gcode_lines: Sequence[str]) -> CommandHandle:
        """Stream a cut job; the handle is done when the machine is idle after the last line.

        The result is the number of lines sent. Bad G-code fails the handle at once with
        ``cut_rejected`` naming the line; nothing is sent. A locked controller fails it at once
        with ``cutter_locked`` (call :meth:`recover`). Cancelling halts the knife.
        """
        description = f"{self.name} cut {len(gcode_lines)} lines"
        try:
            job = prepare_gcode_with_dwells(gcode_lines)
        except GcodeError as exc:
            return failed_handle(description, DeviceFault("cut_rejected", self.name, str(exc)))
        with self._lock:
            refused = self._refusal()
            if refused is None and self.busy:
                refused = DeviceFault("busy", self.name, "a cut job or a recovery is still running")
            if refused is None and self.locked:
                refused = DeviceFault(
                    "cutter_locked",
                    self.name,
                    f"GRBL is in alarm lock ({self.lock_reason}); G-code gets error:9 until recover()",
                )
            if refused is not None:
                return failed_handle(description, refused)
            cancelled = threading.Event()

            def on_cancel(_: CommandHandle) -> None:
                with self._send_lock:  # no line goes out after the hold
                    cancelled.set()
                    self._write(b"!")  # feed hold now; the worker completes the halt

            handle = CommandHandle(description, cancel_hook=on_cancel)
            self._listening = True
            self._drain()
            self._job_handle = handle
            self._worker = threading.Thread(
                target=self._run_job, args=(handle, job, cancelled), name=f"{self.name}-job", daemon=True
            )
            self._worker.start()
        return handle

    def status(self, timeout_s: float | None = None) -> CommandHandle:
        """Ask for a status report (``?``); the result is a :class:`GrblStatus`.

        Fails with ``cutter_timeout`` if none arrives within ``timeout_s`` (default
        ``reply_timeout_s``), which is what GRBL gives after ``ALARM:1``/``ALARM:2`` until
        :meth:`recover`.
        """
        description = f"{self.name} status"
        with self._lock:
            refused = self._refusal()
            if refused is not None:
                return failed_handle(description, refused)
            handle = CommandHandle(description)
            deadline = time.monotonic() + (self.reply_timeout_s if timeout_s is None else timeout_s)
            self._status_waiters.append((handle, deadline))
        self._write(b"?")
        return handle

    def recover(self) -> CommandHandle:
        """Bring GRBL out of an alarm (or any stuck state) to ``Idle``; the result is its :class:`GrblStatus`.

        A running job is cancelled (halted) first. Then: a feed hold if the machine moves (a
        reset in motion would be ``ALARM:3``), a soft reset, GRBL's banner, ``$X`` to unlock
        (``$H`` to home when ``homing``), and ``?`` until ``Idle``. Fails with ``cutter_locked``
        if GRBL stays locked (``error:N`` or ``ALARM:N`` to the unlock, e.g. a failed homing),
        ``cutter_timeout`` if it sends no banner or no status report. After an alarm that loses
        the position (``ALARM:1``, ``3``, ``6``-``10``) a log warning advises re-homing.
        Cancelling stops the recovery after its current step (a homing cycle is stopped by a
        soft reset, which GRBL answers with ``ALARM:6``).
        """
        description = f"{self.name} recover"
        with self._lock:
            refused = self._refusal()
            if refused is None and self.busy and self._job_handle is None:
                refused = DeviceFault("busy", self.name, "a recovery is already running")
            if refused is not None:
                return failed_handle(description, refused)
            cancelled = threading.Event()

            def on_cancel(_: CommandHandle) -> None:
                cancelled.set()
                if self._homing_now:
                    self._write(b"\x18")

            handle = CommandHandle(description, cancel_hook=on_cancel)
            previous, job = self._worker, self._job_handle
            self._job_handle = None
            self._worker = threading.Thread(
                target=self._run_recovery,
                args=(handle, cancelled, previous, job),
                name=f"{self.name}-recover",
                daemon=True,
            )
            self._worker.start()
        return handle

    def _refusal(self) -> DeviceFault | None:
        if self._serial is None:
            return DeviceFault("cutter_closed", self.name, "the port is not open")
        return self._fault

    # -- port ---------------------------------------------------------------------------------

    def _write(self, data: bytes) -> bool:
        port = self._serial
        if port is None:
            return False
        try:
            with self._write_lock:
                port.write(data)
            return True
        except (serial.SerialException, OSError) as exc:
            self._on_port_failure(exc)
            return False

    def _on_port_failure(self, exc: BaseException) -> None:
        fault = DeviceFault("cutter_disconnected", self.name, f"{self.port} failed: {exc}")
        with self._lock:
            if self._fault is None:
                self._fault = fault
            waiters, self._status_waiters = self._status_waiters, []
        self._events.put(("disconnected", str(exc)))
        for handle, _ in waiters:
            handle.fail(fault)

    def _drain(self) -> None:
        while True:
            try:
                self._events.get_nowait()
            except queue.Empty:
                return

    def _read_loop(self, lines: LineAssembler) -> None:
        try:
            self._read_lines(lines)
        except Exception as exc:  # a driver bug must not leave a command pending forever
            log.exception("%s: reader failed", self.name)
            self._on_port_failure(exc)

    def _read_lines(self, lines: LineAssembler) -> None:
        port = self._serial
        assert port is not None
        while not self._stop.is_set():
            try:
                data = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():
                    self._on_port_failure(exc)
                return
            for line in lines.feed(data) if data else ():
                self._on_line(line.strip())
            self._expire_status_waiters(time.monotonic())

    def _on_line(self, line: str) -> None:
        if not line:
            return
        event: tuple[str, object] | None = None
        if line == "ok":
            event = ("ok", None)
        elif line.startswith("error:"):
            event = ("error", _code(line))
        elif line.startswith("ALARM:"):
            code = _code(line)
            self._last_alarm = code
            self._lock_reason = f"ALARM:{code}, {_describe_alarm(code)}"
            if code in (1, 2):
                self._needs_reset = True
            log.warning("%s: GRBL %s", self.name, self._lock_reason)
            event = ("alarm", code)
        elif line.startswith("<"):
            try:
                report = parse_status_report(line)
            except ValueError:
                log.warning("%s: unreadable status report %r", self.name, line)
                return
            self._on_status(report)
            with self._lock:
                waiters, self._status_waiters = self._status_waiters, []
            for handle, _ in waiters:
                handle.succeed(report)
            event = ("status", report)
        elif line.startswith("Grbl "):
            self.version = line.split(" [")[0]
            self._needs_reset = False  # a reset (or a boot): the lock, if any, is announced next
            self._lock_reason = None
            event = ("reset", line)
        else:
            self._on_message(line)
        if event is not None and self._listening:
            self._events.put(event)

    def _on_status(self, report: GrblStatus) -> None:
        self._last_status = report
        if report.wco is not None:
            self.work_offset = report.wco
        if report.state == "Alarm":
            if self._lock_reason is None:
                self._lock_reason = "GRBL reports state Alarm"
        elif not self._needs_reset:
            self._lock_reason = None

    def _on_message(self, line: str) -> None:
        self.messages.append(line)
        if line == UNLOCK_MESSAGE:
            if self._lock_reason is None or not self._lock_reason.startswith("ALARM:"):
                alarm = self._last_alarm
                after = (
                    f"after ALARM:{alarm}"
                    if alarm is not None
                    else "since boot or an earlier alarm (GRBL boots locked when homing is enabled, $22=1)"
                )
                self._lock_reason = f"alarm lock {after}: GRBL says {line}"
            log.warning("%s: GRBL is in alarm lock: %s", self.name, line)
        elif line == RESET_MESSAGE:
            self._needs_reset = True
            log.warning("%s: GRBL %s (it answers nothing until a soft reset)", self.name, line)
        elif line == "[MSG:Caution: Unlocked]":
            self._lock_reason = None
            log.info("%s: %s", self.name, line)
        else:
            log.info("%s: %s", self.name, line)
        if line.startswith("[MSG:") and self._listening:
            self._events.put(("message", line))

    def _expire_status_waiters(self, now: float) -> None:
        with self._lock:
            late = [w for w in self._status_waiters if w[1] < now]
            self._status_waiters = [w for w in self._status_waiters if w[1] >= now]
        if not late:
            return
        why = "no reply to a status query ('?')"
        if self._needs_reset:
            why += f"; {self.lock_reason}: call recover()"
        for handle, _ in late:
            handle.fail(DeviceFault("cutter_timeout", self.name, why))

    # -- job worker ---------------------------------------------------------------------------

    def _run_job(
        self, handle: CommandHandle, job: list[tuple[int, str, bool]], cancelled: threading.Event
    ) -> None:
        try:
            fault = self._stream(handle, job, cancelled)
        except Exception as exc:  # a driver bug must still resolve the handle
            log.exception("%s: cut job crashed", self.name)
            fault = DeviceFault("cut_failed", self.name, f"driver error: {exc!r}")
        finally:
            self._listening = False
        if fault is not None:
            handle.fail(fault)
        else:
            handle.succeed(len(job))

    def _stream(
        self, handle: CommandHandle, job: list[tuple[int, str, bool]], cancelled: threading.Event
    ) -> DeviceFault | None:
        for i, (number, line, dwell) in enumerate(job, 1):
            with self._send_lock:
                stop = "cancelled" if cancelled.is_set() else "closing" if self._closing.is_set() else None
                if stop is None and not self._write(line.encode("ascii") + b"\n"):
                    return self._fault or DeviceFault(
                        "cutter_closed", self.name, f"port closed at line {number}"
                    )
            if stop == "cancelled":
                self._halt(hold_sent=True)
                return None
            if stop == "closing":
                self._halt(hold_sent=False)
                return DeviceFault("cutter_closed", self.name, f"port closed before line {number}; halted")
            where = f"line {number} {line!r}"
            progress = (*BUSY_STATES, "Idle") if dwell else BUSY_STATES  # GRBL is Idle while it dwells
            outcome = self._await(cancelled, where, lambda kind, _: kind == "ok", progress=progress)
            if outcome == "cancelled":
                self._halt(hold_sent=True)
                return None
            if isinstance(outcome, DeviceFault):
                return outcome
            handle.set_progress(i / len(job))
        number, line, _ = job[-1]
        outcome = self._await(
            cancelled,
            f"the end of the job (after line {number} {line!r})",
            lambda kind, value: isinstance(value, GrblStatus) and value.idle,
            poll_first=True,
        )
        if outcome == "cancelled":
            self._halt(hold_sent=True)
            return None
        return outcome if isinstance(outcome, DeviceFault) else None

    def _await(
        self,
        cancelled: threading.Event,
        where: str,
        done: Callable[[str, object], bool],
        poll_first: bool = False,
        *,
        progress: tuple[str, ...] = BUSY_STATES,
        halt: bool = True,
        fault_kind: str = "cut_failed",
        timeout_s: float | None = None,
    ) -> DeviceFault | str | None:
        """Wait for the event ``done`` accepts; a fault, ``"cancelled"``, or None when it came.

        A status report in one of the ``progress`` states restarts the ``timeout_s`` clock
        (default ``reply_timeout_s``). With ``halt``, a timeout, an error or the port closing halts the knife (feed
        hold, hold complete, soft reset) before the fault is returned, and a status report in
        ``Alarm`` is a fault; without, nothing is sent but ``?``.
        """
        timeout_s = self.reply_timeout_s if timeout_s is None else timeout_s
        started = time.monotonic()
        last_progress = started
        last_poll = -float("inf") if poll_first else started
        while True:
            if cancelled.is_set():
                return "cancelled"
            if self._closing.is_set():
                if halt:
                    self._halt(hold_sent=False)
                return DeviceFault("cutter_closed", self.name, f"port closed waiting for {where}")
            now = time.monotonic()
            if now - last_poll >= self.status_interval_s:
                self._write(b"?")
                last_poll = now
            try:
                kind, value = self._events.get(timeout=0.01)
            except queue.Empty:
                if time.monotonic() - last_progress > timeout_s:
                    if halt:
                        self._halt(hold_sent=False)
                    return DeviceFault(
                        "cutter_timeout", self.name, f"no reply for {timeout_s:g} s waiting for {where}"
                    )
                continue
            if done(kind, value):
                return None
            if isinstance(value, GrblStatus):
                if value.state in progress:
                    last_progress = time.monotonic()
                elif value.state == "Alarm" and halt:
                    return DeviceFault(fault_kind, self.name, f"GRBL in Alarm at {where} ({value.raw})")
            elif kind == "error" and isinstance(value, int):
                if halt:
                    self._halt(hold_sent=False)
                return DeviceFault(
                    fault_kind, self.name, f"GRBL error:{value} at {where}: {_describe_error(value)}"
                )
            elif kind == "alarm" and isinstance(value, int):
                then = " (GRBL answers nothing until a soft reset)" if self._needs_reset else ""
                then += "; GRBL is locked until recover()"
                return DeviceFault(
                    fault_kind, self.name, f"GRBL ALARM:{value} at {where}: {_describe_alarm(value)}{then}"
                )
            elif kind == "reset":
                return DeviceFault(fault_kind, self.name, f"GRBL reset ({value}) at {where}")
            elif kind == "disconnected":
                return self._fault or DeviceFault("cutter_disconnected", self.name, str(value))

    def _halt(self, hold_sent: bool) -> None:
        """Feed hold, wait until the hold is complete, then soft reset and wait for the banner.

        A controller that never reports gets the whole ``hold_timeout_s`` to decelerate: a
        reset while it still moves would be ``ALARM:3`` and a lock.
        """
        if not hold_sent:
            self._write(b"!")
        self._wait_until_still(self.hold_timeout_s)
        self._write(b"\x18")
        self._wait_event(lambda kind, _: kind in ("reset", "disconnected"), self.hold_timeout_s, None)
        self._drain()

    def _wait_until_still(self, timeout_s: float) -> GrblStatus | None:
        """Poll ``?`` until GRBL reports a state in which it does not move; None if it never does."""
        deadline = time.monotonic() + timeout_s
        last_poll = -float("inf")
        while time.monotonic() < deadline:
            if time.monotonic() - last_poll >= self.status_interval_s:
                self._write(b"?")
                last_poll = time.monotonic()
            try:
                kind, value = self._events.get(timeout=0.01)
            except queue.Empty:
                continue
            if kind == "disconnected":
                return None
            if isinstance(value, GrblStatus) and value.state not in MOVING_STATES:
                return value
        return None

    def _wait_event(
        self, accept: Callable[[str, object], bool], timeout_s: float, cancelled: threading.Event | None
    ) -> tuple[str, object] | None:
        """The first event ``accept`` takes within ``timeout_s``, skipping the others; None if none."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cancelled is not None and (cancelled.is_set() or self._closing.is_set()):
                return None
            try:
                event = self._events.get(timeout=0.01)
            except queue.Empty:
                continue
            if accept(*event) or event[0] == "disconnected":
                return event
        return None

    # -- recovery worker ----------------------------------------------------------------------

    def _run_recovery(
        self,
        handle: CommandHandle,
        cancelled: threading.Event,
        previous: threading.Thread | None,
        job: CommandHandle | None,
    ) -> None:
        try:
            if job is not None:
                job.cancel()  # the job halts the knife and ends
            if previous is not None and previous.is_alive():
                previous.join()
            self._listening = True
            self._drain()
            report = self._recover(cancelled)
        except DeviceFault as fault:
            handle.fail(fault)
        except Exception as exc:  # a driver bug must still resolve the handle
            log.exception("%s: recovery crashed", self.name)
            handle.fail(DeviceFault("cutter_locked", self.name, f"driver error: {exc!r}"))
        else:
            if report is not None:
                handle.succeed(report)
        finally:
            self._listening = False
            self._homing_now = False

    def _check_stop(self, cancelled: threading.Event) -> bool:
        """True if the recovery was cancelled; raises ``cutter_closed``/``cutter_disconnected``."""
        if self._fault is not None:
            raise self._fault
        if self._closing.is_set():
            raise DeviceFault("cutter_closed", self.name, "port closed during the recovery")
        return cancelled.is_set()

    def _recover(self, cancelled: threading.Event) -> GrblStatus | None:
        alarm_before = self._last_alarm
        log.warning("%s: recovering GRBL (%s)", self.name, self.lock_reason or "not locked")
        if not self._needs_reset:  # GRBL answers '?': stop a moving machine before the reset
            report = self._query(self.hold_timeout_s, cancelled)
            if report is not None and report.state in MOVING_STATES:
                self._write(b"!")
                self._wait_until_still(self.hold_timeout_s)
        if self._check_stop(cancelled):
            return None
        self._write(b"\x18")
        if self._wait_event(lambda kind, _: kind == "reset", self.reset_timeout_s, cancelled) is None:
            if self._check_stop(cancelled):
                return None
            raise DeviceFault(
                "cutter_timeout", self.name, f"no banner within {self.reset_timeout_s:g} s of a soft reset"
            )
        report = self._query(self.reply_timeout_s, cancelled)
        if self._check_stop(cancelled):
            return None
        if report is None:
            raise DeviceFault("cutter_timeout", self.name, "no status report after the soft reset")
        if report.state == "Alarm":
            command = "$H" if self.homing else "$X"
            self._homing_now = self.homing
            self._write(command.encode("ascii") + b"\n")
            outcome = self._await(
                cancelled,
                f"the reply to {command!r}",
                lambda kind, _: kind == "ok",
                progress=("Home",),
                halt=False,
                fault_kind="cutter_locked",
                timeout_s=self.homing_timeout_s if self.homing else None,
            )
            self._homing_now = False
            if outcome == "cancelled" or self._check_stop(cancelled):
                return None
            if isinstance(outcome, DeviceFault):
                raise outcome
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            report = self._query(max(deadline - time.monotonic(), self.status_interval_s), cancelled)
            if self._check_stop(cancelled):
                return None
            if report is not None and report.idle:
                break
            if report is not None and report.state == "Alarm":
                raise DeviceFault(
                    "cutter_locked", self.name, f"GRBL still in Alarm after the unlock ({report.raw})"
                )
            if time.monotonic() > deadline:
                state = report.raw if report is not None else "no status report"
                raise DeviceFault("cutter_timeout", self.name, f"GRBL not Idle after the recovery ({state})")
            time.sleep(self.status_interval_s)
        self._lock_reason, self._needs_reset = None, False
        if alarm_before in POSITION_LOST_ALARMS and not self.homing:
            log.warning(
                "%s: unlocked after ALARM:%s; the machine position is likely lost, re-homing is advised",
                self.name,
                alarm_before,
            )
        log.info("%s: recovered: %s", self.name, report.raw)
        return report

    def _query(self, timeout_s: float, cancelled: threading.Event) -> GrblStatus | None:
        """Send ``?`` and return the next status report (None if none within ``timeout_s``)."""
        self._write(b"?")
        event = self._wait_event(lambda kind, _: kind == "status", timeout_s, cancelled)
        if event is None or not isinstance(event[1], GrblStatus):
            return None
        return event[1]


def _code(line: str) -> int:
    try:
        return int(line.split(":", 1)[1])
    except ValueError:
        return -1
