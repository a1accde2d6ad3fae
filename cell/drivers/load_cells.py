r"""The gripper fixture's two load cells, read over USB serial: the real driver for pull tests.

Use :class:`SerialLoadCells` on the real cell: ``open()`` it in setup, then ``tare()`` before
each pull test and ``record(240)`` during it; both return a
:class:`~cell.devices.handles.CommandHandle` at once, and a reader thread resolves them, so a
behaviour only polls. The recorded traces go to :func:`cell.signals.grip_force.grip_force`.

The wire format
---------------
A microcontroller reads two HX711 amplifiers and prints one line per sample::

    millis,left,right\r\n        e.g.  48213,-10234,8391

``millis`` is the board's ``millis()`` when the sample was ready (an unsigned 32-bit count, so it
wraps after 49.7 days; the driver unwraps it), ``left`` and ``right`` are the **raw signed
24-bit HX711 counts**, not grams. Raw counts keep the firmware trivial and keep the calibration
in one place, on the host, where a run can record it: :class:`LoadCellCalibration` holds each
channel's counts per newton (from a known weight) and its zero offset in counts (from
:meth:`SerialLoadCells.tare`); ``force = (counts - offset) / counts_per_newton``.

Parsing is strict, because a wrong number is worse than a missing one: a line is accepted only
if it has exactly three comma-separated integers, the counts fit 24 bits and ``millis`` moves
forward. Anything else (a fragment, a banner, reset garbage, a float, a line whose time goes
back) is rejected, counted in :attr:`SerialLoadCells.stats` with the reason of the last one,
and never turned into a value. Sample times come from ``millis`` (the board's clock), not from
when the bytes reached the host, which USB delivers in bursts.

Faults (``DeviceFault.kind``): ``loadcell_timeout`` (no valid line for ``sample_timeout_s``),
``loadcell_rate`` (the board samples far from ``expected_rate_hz``: an HX711 whose RATE pin is
low runs at 10 Hz, the paper needs 80), ``loadcell_reset`` (the board restarted during a
command), ``loadcell_disconnected`` (the port went away), ``loadcell_closed`` and ``busy``.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import numpy as np
import serial

from cell.devices.handles import CommandHandle, DeviceFault, HandleState, failed_handle
from cell.drivers.serial_lines import LineAssembler, SerialLineDevice
from cell.signals.grip_force import SAMPLE_RATE_HZ

log = logging.getLogger(__name__)

HX711_MIN = -(2**23)  #: smallest signed 24-bit count
HX711_MAX = 2**23 - 1  #: largest signed 24-bit count
MILLIS_WRAP = 2**32  #: Arduino ``millis()`` is an unsigned 32-bit counter

_MILLIS = re.compile(r"\d{1,10}")
_COUNT = re.compile(r"[+-]?\d{1,8}")


@dataclass(frozen=True)
class LoadCellCalibration:
    """Raw HX711 counts to newtons for the two channels: ``(counts - offset) / counts_per_newton``."""

    counts_per_newton_left: float  #: slope from a known weight (negative if the cell is mounted reversed)
    counts_per_newton_right: float
    offset_left: float = 0.0  #: counts at zero force (set by :meth:`SerialLoadCells.tare`)
    offset_right: float = 0.0

    def __post_init__(self) -> None:
        """Refuse a slope that cannot be divided by, or values that are not finite."""
        for field in ("counts_per_newton_left", "counts_per_newton_right"):
            value = getattr(self, field)
            if not math.isfinite(value) or value == 0.0:
                raise ValueError(f"{field} must be finite and non-zero, got {value}")
        for field in ("offset_left", "offset_right"):
            if not math.isfinite(getattr(self, field)):
                raise ValueError(f"{field} must be finite, got {getattr(self, field)}")

    def to_newtons(self, left_counts: np.ndarray, right_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both channels' counts to forces in newtons."""
        left = (np.asarray(left_counts, dtype=float) - self.offset_left) / self.counts_per_newton_left
        right = (np.asarray(right_counts, dtype=float) - self.offset_right) / self.counts_per_newton_right
        return left, right

    def to_counts(self, left_n: np.ndarray, right_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forces in newtons to the integer counts an HX711 would report (rounded, clipped to 24 bits)."""
        left = np.asarray(left_n, dtype=float) * self.counts_per_newton_left + self.offset_left
        right = np.asarray(right_n, dtype=float) * self.counts_per_newton_right + self.offset_right
        clip = (HX711_MIN, HX711_MAX)
        return np.clip(np.rint(left), *clip).astype(np.int64), np.clip(np.rint(right), *clip).astype(np.int64)


class Sample(NamedTuple):
    """One parsed sample line: the board's time and both raw counts."""

    millis: int
    left: int
    right: int


def parse_sample_line(line: str) -> Sample:
    """Parse ``millis,left,right`` strictly; raise ``ValueError`` saying why a line is not a sample.

    Checks the form only; whether ``millis`` moves forward is the driver's to check.
    """
    fields = line.split(",")
    if len(fields) != 3:
        raise ValueError(f"expected 3 comma-separated fields, got {len(fields)} in {line!r}")
    millis_text, left_text, right_text = fields
    if not _MILLIS.fullmatch(millis_text):
        raise ValueError(f"millis {millis_text!r} is not an unsigned integer in {line!r}")
    millis = int(millis_text)
    if millis >= MILLIS_WRAP:
        raise ValueError(f"millis {millis} does not fit 32 bits in {line!r}")
    counts = []
    for side, text in (("left", left_text), ("right", right_text)):
        if not _COUNT.fullmatch(text):
            raise ValueError(f"{side} count {text!r} is not an integer in {line!r}")
        value = int(text)
        if not HX711_MIN <= value <= HX711_MAX:
            raise ValueError(f"{side} count {value} is outside the HX711's 24-bit range in {line!r}")
        counts.append(value)
    return Sample(millis, counts[0], counts[1])


def _robust_mean(counts: list[int]) -> float:
    """The mean of the samples within 5 robust standard deviations of their median.

    An HX711 read now and then comes back garbled (a bit slip gives a spike of thousands of
    counts); one such spike in a 40-sample tare would shift the zero by its 40th part.
    """
    x = np.asarray(counts, dtype=float)
    median = float(np.median(x))
    spread = 1.4826 * float(np.median(np.abs(x - median)))
    return float(np.mean(x[np.abs(x - median) <= max(5.0 * spread, 1.0)]))


class Recording(NamedTuple):
    """A recorded pull test: sample times from the first sample (s) and both forces (N)."""

    t_s: np.ndarray
    left_n: np.ndarray
    right_n: np.ndarray


@dataclass(frozen=True)
class LineStats:
    """What the reader has seen since :meth:`SerialLoadCells.open`."""

    valid: int = 0  #: sample lines accepted
    rejected: int = 0  #: lines refused after the first valid sample (malformed, time going back)
    last_reject: str | None = None  #: why the last one was refused
    skipped_at_open: int = 0  #: banner and garbage lines skipped before the first valid sample
    restarts: int = 0  #: times the board's clock restarted (a reboot mid-stream)


RateCheck = Literal["fail", "warn", "off"]


class _Command:
    """A tare or a record in progress: the raw samples collected so far."""

    def __init__(
        self, kind: str, handle: CommandHandle, started_at: float, target: int, span_ms: float
    ) -> None:
        self.kind = kind
        self.handle = handle
        self.started_at = started_at
        self.target = target  # samples wanted (record), or 0 (tare: until span_ms of board time)
        self.span_ms = span_ms
        self.millis: list[int] = []  # unwrapped board time
        self.left: list[int] = []
        self.right: list[int] = []
        self.rate_checked = False


class SerialLoadCells(SerialLineDevice):
    """The two HX711 load cells of the gripper fixture, on one serial port.

    Constructing it touches nothing; :meth:`open` connects (blocking, up to ``open_timeout_s``,
    as a behaviour's ``setup()`` may); :meth:`tare` and :meth:`record` return handles at once.
    One command at a time: a second one while another is pending fails with ``busy``.
    """

    DISCONNECTED = "loadcell_disconnected"

    def __init__(
        self,
        port: str,
        calibration: LoadCellCalibration,
        baud: int = 115200,
        name: str = "load_cells",
        *,
        sample_timeout_s: float = 0.5,
        open_timeout_s: float = 3.0,
        expected_rate_hz: float = SAMPLE_RATE_HZ,
        rate_tolerance: float = 0.15,
        rate_check: RateCheck = "fail",
        rate_check_samples: int = 9,
        resync_lines: int = 5,
        read_timeout_s: float = 0.02,
    ) -> None:
        """Describe the cells on ``port`` (a device path or a pyserial URL such as ``socket://h:p``).

        ``sample_timeout_s``: longest gap without a valid line before a pending command fails.
        ``rate_check``: what a sample rate outside ``expected_rate_hz * (1 +- rate_tolerance)``
        does, judged from the board's clock once ``rate_check_samples`` samples of a command have
        arrived and again at its end: ``"fail"`` the command, ``"warn"`` in the log, or ``"off"``.
        ``resync_lines``: consecutive well-formed lines whose time runs behind the last accepted
        one after which the driver takes it that the board restarted (and fails a pending
        command with ``loadcell_reset``) instead of rejecting the board forever.
        """
        if sample_timeout_s <= 0 or open_timeout_s <= 0 or read_timeout_s <= 0:
            raise ValueError("timeouts must be positive")
        if expected_rate_hz <= 0 or not 0 < rate_tolerance < 1:
            raise ValueError("expected_rate_hz must be positive and rate_tolerance in (0, 1)")
        if rate_check not in ("fail", "warn", "off"):
            raise ValueError(f"rate_check is 'fail', 'warn' or 'off', got {rate_check!r}")
        if rate_check_samples < 3 or resync_lines < 2:
            raise ValueError("rate_check_samples must be at least 3 and resync_lines at least 2")
        super().__init__(port, baud, name, read_timeout_s)
        self.sample_timeout_s = sample_timeout_s
        self.open_timeout_s = open_timeout_s
        self.expected_rate_hz = expected_rate_hz
        self.rate_tolerance = rate_tolerance
        self.rate_check = rate_check
        self.rate_check_samples = rate_check_samples
        self.resync_lines = resync_lines
        self._calibration = calibration
        self._lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self._synced = threading.Event()
        self._lines = LineAssembler()
        self._command: _Command | None = None
        self._stats = LineStats()
        self._first_line_dropped = False
        self._last_line_seen: str | None = None
        self._last_raw: int | None = None  # last accepted millis as sent (32-bit)
        self._time_ms = 0  # last accepted millis, unwrapped
        self._last_valid_at = 0.0  # host monotonic time of the last valid line
        self._behind: list[int] = []  # raw millis of consecutive lines running behind
        self._fault: DeviceFault | None = None  # the port failed; every command fails with it
        self._measured_rate_hz: float | None = None
        self._last_start_ms: int | None = None

    # -- connection ---------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port, flush what the board sent while resetting and wait for its first sample.

        Raises :class:`DeviceFault` (``loadcell_timeout``) if no valid sample line arrives within
        ``open_timeout_s``, or (``loadcell_disconnected``) if the port cannot be opened.
        """
        if self._serial is not None:
            return
        port = self._open_port()
        port.reset_input_buffer()  # opening resets many boards (DTR): drop what came before
        with self._lock:
            self._serial = port
            self._lines = LineAssembler()
            self._stats = LineStats()
            self._first_line_dropped = False  # after the flush, the first line may be a tail
            self._last_line_seen = None
            self._last_raw = None
            self._behind = []
            self._fault = None
            self._synced.clear()
            self._stop.clear()
        self._reader = threading.Thread(target=self._read_loop, name=f"{self.name}-reader", daemon=True)
        self._reader.start()
        if not self._synced.wait(self.open_timeout_s):
            last = self._last_line_seen
            self.close()
            seen = f"; last line seen {last!r}" if last is not None else "; nothing received"
            raise DeviceFault(
                "loadcell_timeout",
                self.name,
                f"no valid sample line within {self.open_timeout_s:g} s of opening {self.port}{seen}",
            )
        if self._fault is not None:
            fault = self._fault
            self.close()
            raise fault

    def close(self) -> None:
        """Stop the reader and close the port; a pending command fails with ``loadcell_closed``."""
        self._stop.set()
        reader, self._reader = self._reader, None
        if reader is not None and reader is not threading.current_thread():
            reader.join(timeout=2.0)
        with self._lock:
            port, self._serial = self._serial, None
            command, self._command = self._command, None
        if command is not None:
            command.handle.fail(
                DeviceFault("loadcell_closed", self.name, f"port closed during {command.kind}")
            )
        self._close_port(port)

    # -- commands -----------------------------------------------------------------------------

    def tare(self, duration_s: float = 0.5) -> CommandHandle:
        """Average ``duration_s`` of board time into both channels' zero offsets.

        Samples more than 5 robust standard deviations from the median (HX711 glitches) are
        left out of the average. The handle's result is the new offsets ``(left, right)`` in counts; the calibration is
        updated when it completes. Tare with nothing on the fixture.
        """
        if not duration_s > 0:
            raise ValueError(f"tare duration must be positive, got {duration_s}")
        return self._start("tare", f"{self.name} tare {duration_s:g} s", 0, 1000.0 * duration_s)

    def record(self, n_samples: int = 240) -> CommandHandle:
        """Record the next ``n_samples`` samples; the result is a :class:`Recording` ``(t_s, left_n, right_n)``."""
        if n_samples < 1:
            raise ValueError(f"n_samples must be positive, got {n_samples}")
        return self._start("record", f"{self.name} record {n_samples} samples", n_samples, 0.0)

    def _start(self, kind: str, description: str, target: int, span_ms: float) -> CommandHandle:
        with self._lock:
            if self._serial is None:
                return failed_handle(
                    description, DeviceFault("loadcell_closed", self.name, "the port is not open")
                )
            if self._fault is not None:
                return failed_handle(description, self._fault)
            if self._command is not None and self._command.handle.state is HandleState.PENDING:
                busy = f"{self._command.kind} still running"
                return failed_handle(description, DeviceFault("busy", self.name, busy))
            handle = CommandHandle(description, cancel_hook=self._on_cancel)
            self._command = _Command(kind, handle, time.monotonic(), target, span_ms)
        return handle

    def _on_cancel(self, handle: CommandHandle) -> None:
        with self._lock:
            if self._command is not None and self._command.handle is handle:
                self._command = None

    # -- state --------------------------------------------------------------------------------

    @property
    def calibration(self) -> LoadCellCalibration:
        """The calibration in use (offsets as of the last tare)."""
        with self._lock:
            return self._calibration

    @calibration.setter
    def calibration(self, value: LoadCellCalibration) -> None:
        with self._lock:
            self._calibration = value

    @property
    def stats(self) -> LineStats:
        """Counts of accepted, rejected and skipped lines, and the last reject's reason."""
        with self._lock:
            return self._stats

    @property
    def measured_rate_hz(self) -> float | None:
        """The sample rate the board's clock showed over the last completed command."""
        with self._lock:
            return self._measured_rate_hz

    @property
    def last_recording_start_ms(self) -> int | None:
        """The board time (unwrapped ``millis``) of the first sample of the last recording."""
        with self._lock:
            return self._last_start_ms

    @property
    def busy(self) -> bool:
        """True while a tare or a recording is pending."""
        with self._lock:
            return self._command is not None and self._command.handle.state is HandleState.PENDING

    # -- reader thread ------------------------------------------------------------------------

    def _read_loop(self) -> None:
        try:
            self._read_lines()
        except Exception as exc:  # a driver bug must not leave a command pending forever
            log.exception("%s: reader failed", self.name)
            self._on_port_failure(exc)

    def _read_lines(self) -> None:
        port = self._serial
        assert port is not None
        while not self._stop.is_set():
            try:
                data = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():  # closing the port under a read is no fault
                    self._on_port_failure(exc)
                return
            now = time.monotonic()
            done: list[tuple[CommandHandle, object, DeviceFault | None]] = []
            with self._lock:
                if data:
                    overflows = self._lines.overflows
                    for line in self._lines.feed(data):
                        self._on_line(line, now, done)
                    if self._lines.overflows > overflows and self._synced.is_set():
                        self._reject(f"line longer than {self._lines.max_line_bytes} bytes dropped")
                self._check_timeout(now, done)
            for handle, result, fault in done:  # resolve outside the lock
                if fault is not None:
                    handle.fail(fault)
                else:
                    handle.succeed(result)

    def _on_port_failure(self, exc: BaseException) -> None:
        fault = DeviceFault("loadcell_disconnected", self.name, f"reading {self.port} failed: {exc}")
        with self._lock:
            self._fault = fault
            command, self._command = self._command, None
        self._synced.set()  # wake an open() waiting for its first sample
        if command is not None:
            command.handle.fail(fault)

    def _reject(self, reason: str) -> None:
        self._stats = replace(self._stats, rejected=self._stats.rejected + 1, last_reject=reason)

    def _on_line(self, line: str, now: float, done: list) -> None:
        self._last_line_seen = line
        if not self._first_line_dropped:  # the flush may have cut this line: never trust it
            self._first_line_dropped = True
            self._stats = replace(self._stats, skipped_at_open=self._stats.skipped_at_open + 1)
            return
        try:
            sample = parse_sample_line(line)
        except ValueError as exc:
            if self._synced.is_set():
                self._reject(str(exc))
            else:
                self._stats = replace(self._stats, skipped_at_open=self._stats.skipped_at_open + 1)
            return
        if self._last_raw is None:  # the first valid sample after opening
            self._last_raw, self._time_ms = sample.millis, sample.millis
            self._accept(sample, now, done)
            self._synced.set()
            return
        step = (sample.millis - self._last_raw) % MILLIS_WRAP
        if 0 < step < MILLIS_WRAP // 2:
            self._behind.clear()
            self._last_raw = sample.millis
            self._time_ms += step
            self._accept(sample, now, done)
            return
        self._reject(f"millis {sample.millis} does not advance past {self._last_raw} in {line!r}")
        if self._behind and not 0 < (sample.millis - self._behind[-1]) % MILLIS_WRAP < MILLIS_WRAP // 2:
            self._behind.clear()
        self._behind.append(sample.millis)
        if len(self._behind) >= self.resync_lines:  # a steady clock running behind: the board restarted
            restart = f"the board restarted: millis went back from {self._last_raw} to {self._behind[0]}"
            self._stats = replace(self._stats, restarts=self._stats.restarts + 1)
            log.warning("%s: %s", self.name, restart)
            self._last_raw = self._behind[-1]
            self._time_ms += 1  # the new time base continues after the old one
            self._behind.clear()
            if self._command is not None:
                command, self._command = self._command, None
                fault = DeviceFault("loadcell_reset", self.name, f"{restart} during {command.kind}")
                done.append((command.handle, None, fault))

    def _accept(self, sample: Sample, now: float, done: list) -> None:
        self._stats = replace(self._stats, valid=self._stats.valid + 1)
        self._last_valid_at = now
        command = self._command
        if command is None or command.handle.state is not HandleState.PENDING:
            return
        if command.kind == "tare" and command.millis and self._time_ms - command.millis[0] >= command.span_ms:
            self._finish(command, done)  # this sample is past the tare window
            return
        command.millis.append(self._time_ms)
        command.left.append(sample.left)
        command.right.append(sample.right)
        n = len(command.millis)
        if not command.rate_checked and n >= self.rate_check_samples:
            command.rate_checked = True
            if self._rate_fault(command, done):
                return
        if command.kind == "record" and n >= command.target:
            self._finish(command, done)

    def _rate_fault(self, command: _Command, done: list) -> bool:
        """Check the board's sample rate over ``command``'s samples; True if that failed it."""
        n = len(command.millis)
        if self.rate_check == "off" or n < 3:
            return False
        span_s = (command.millis[-1] - command.millis[0]) / 1000.0
        rate = (n - 1) / span_s
        if abs(rate / self.expected_rate_hz - 1.0) <= self.rate_tolerance:
            return False
        message = (
            f"samples arrive at {rate:.1f} Hz by the board's clock, expected {self.expected_rate_hz:g} Hz "
            f"(+-{self.rate_tolerance:.0%}); an HX711 with its RATE pin low runs at 10 Hz"
        )
        if self.rate_check == "warn":
            log.warning("%s: %s", self.name, message)
            return False
        self._command = None
        done.append((command.handle, None, DeviceFault("loadcell_rate", self.name, message)))
        return True

    def _finish(self, command: _Command, done: list) -> None:
        n = len(command.millis)
        if n >= 2:
            self._measured_rate_hz = (n - 1) / ((command.millis[-1] - command.millis[0]) / 1000.0)
        if self._rate_fault(command, done):
            return
        self._command = None
        if command.kind == "tare":
            offsets = (_robust_mean(command.left), _robust_mean(command.right))
            self._calibration = replace(self._calibration, offset_left=offsets[0], offset_right=offsets[1])
            done.append((command.handle, offsets, None))
            return
        millis = np.asarray(command.millis, dtype=np.int64)
        left, right = self._calibration.to_newtons(np.asarray(command.left), np.asarray(command.right))
        self._last_start_ms = int(millis[0])
        done.append((command.handle, Recording((millis - millis[0]) / 1000.0, left, right), None))

    def _check_timeout(self, now: float, done: list) -> None:
        command = self._command
        if command is None or command.handle.state is not HandleState.PENDING:
            return
        gap = now - max(command.started_at, self._last_valid_at)
        if gap <= self.sample_timeout_s:
            return
        self._command = None
        stats = self._stats
        why = f"; {stats.rejected} lines rejected, last: {stats.last_reject}" if stats.rejected else ""
        message = (
            f"no valid sample line for {gap:.2f} s during {command.kind} "
            f"({len(command.millis)} samples so far){why}"
        )
        done.append((command.handle, None, DeviceFault("loadcell_timeout", self.name, message)))
