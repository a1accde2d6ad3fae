r"""An emulated GRBL 1.1h cutter on a pty, answering as the stock firmware does.

One module on purpose (over 600 lines): it is one firmware state machine, the line reader, the
G-code parser, the planner's timing and the alarms all reading and changing the same state, each
part kept in the order of the grbl source file it ports so that the two read side by side.

Use :class:`GrblFirmware` wherever a test or a dry run needs the drag-knife cutter (``paperbot
emulate grbl`` serves one: :mod:`cell.emulators.grbl.serve`). It is a port of the parts
of grbl 1.1h (gnea/grbl: ``protocol.c``, ``gcode.c``, ``system.c``, ``report.c``,
``motion_control.c``, ``limits.c``) that a host sees over the serial line:

- input as ``protocol_main_loop()`` reads it: ``\r`` and ``\n`` each end a line, spaces and
  control characters, ``/``, ``(...)`` and ``;`` comments dropped, lower case upper-cased, more
  than 79 characters ``error:11``, an empty line ``ok``; ``?`` ``!`` ``~`` and ``\x18`` act at
  once wherever they arrive, bytes above 0x7F are dropped (the override commands are not played);
- the G-code parser's error checks, in ``gc_execute_line()``'s order, with its ``error:N``
  codes (stock build: no ``M7``, no ``M56``), and its modal state (``$G``), work offsets
  (``G10``, ``G92``, ``G54``-``G59``, ``G43.1``) and machine position in whole steps;
- motion in time: a motion line keeps the machine in ``Run`` for ``motion_s``; ``G4`` waits for
  the motion to end and then dwells in ``Idle``; ``M2``/``M30`` answer ``[MSG:Pgm End]`` and
  ``ok`` only after the motion ends; ``M0`` waits in ``Hold:0`` for ``~``; a feed hold
  decelerates (``Hold:1``) for ``hold_s``, then ``Hold:0``, and lines wait while it holds;
- status reports as ``report_realtime_status()`` builds them (``$10=1``):
  ``<State|MPos:x,y,z|FS:rate,speed|Pn:...|WCO:x,y,z|Ov:100,100,100|A:...>``, ``Pn`` only
  while a pin is active (:attr:`GrblFirmware.pins`), ``WCO`` in the first report after a reset,
  then every 10th (30th while busy) and in the next one after the offset changed, ``Ov`` in the
  report after a ``WCO`` one and then every 10th (20th busy);
- the alarm lock: with homing enabled (``homing=True``, ``$22=1``) it boots in ``Alarm`` and
  says ``[MSG:'$H'|'$X' to unlock]``; G-code then gets ``error:9``; ``$X`` unlocks, ``$H``
  homes (``Home`` for ``homing_s``, no status reports meanwhile). A soft limit (``soft_limits``
  with machine travel ``[-max_travel, 0]``, or a scripted ``ALARM:2``) and a hard limit
  (scripted ``ALARM:1``) give ``ALARM:N`` and ``[MSG:Reset to continue]``, then nothing at all,
  not even to ``?``, until ``\x18``. A soft reset while the machine moves is ``ALARM:3``
  (``ALARM:6`` while homing) and locks; a line whose execution a reset cuts short still gets
  its ``ok`` before the banner, as in the firmware.

- its identity: ``$I`` answers ``[VER:1.1h.20190830:INFO]`` and the stock build's
  ``[OPT:V,15,128]``, where INFO is the build info string kept in EEPROM, which ``$I=INFO``
  stores (upper-cased, without spaces, as the line reader leaves it). An emulator's INFO is its
  own by default, ``GRBLEMU`` and its pty's number (``GRBLEMU005`` on ``/dev/pts/5``), so two
  cutters emulated at once tell themselves apart as two boards with their own EEPROM would.

Misbehaviour on request, by line number (1-based, counting the non-empty lines received):
``error:N`` or ``ALARM:N`` on a chosen line, a slow reply (a full planner), silence, the cable
pulled as a line arrives. What arrived is logged in order: :attr:`GrblFirmware.lines` (non-empty
lines) and :attr:`GrblFirmware.realtime` (the realtime bytes), and both together in
:attr:`GrblFirmware.log`; what it said is in :attr:`GrblFirmware.said`. The ``$`` commands played
are ``$``, ``$$``, ``$#``, ``$G``, ``$I``, ``$X`` and ``$H``. Not played: jogging (``$J=``), check
mode (``$C``), sleep, ``$N``, ``$RST=`` and settings writes (all answered ``error:3``), the safety
door, the override commands, the 128-byte receive buffer, a probe that ever touches (``G38.x``
fails as without a probe), arcs as segments (only the end point is checked against soft limits).
:class:`~cell.emulators.grbl.terminal.GrblTerminal` is the host end for reading its answers.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Generator, Iterator, Mapping

from cell.emulators.pty_device import PtyDevice

BANNER = "Grbl 1.1h ['$' for help]"
VERSION_BUILD = "1.1h.20190830"  # grbl.h GRBL_VERSION "." GRBL_VERSION_BUILD, as $I reports it
BUILD_OPTIONS = "V,15,128"  # report.c's [OPT:]: VARIABLE_SPINDLE; BLOCK_BUFFER_SIZE-1; RX_BUFFER_SIZE
REALTIME = {0x3F: "?", 0x21: "!", 0x7E: "~", 0x18: "\x18"}
LINE_BUFFER_SIZE = 80  # protocol.h: 79 characters and the terminating zero
STEPS_PER_MM = 250.0  # defaults.h DEFAULT_X/Y/Z_STEPS_PER_MM
MAX_RATE_MM_MIN = 500.0  # DEFAULT_X/Y/Z_MAX_RATE
SPINDLE_RPM_MAX = 1000.0  # DEFAULT_SPINDLE_RPM_MAX
HOMING_PULLOFF_MM = 1.0  # DEFAULT_HOMING_PULLOFF
MM_PER_INCH = 25.4
N_COORDINATE_SYSTEM = 6
G28_INDEX, G30_INDEX = 6, 7  # coordinate data slots after G54-G59
MAX_LINE_NUMBER = 10000000
MAX_TOOL_NUMBER = 255
WCO_REFRESH_BUSY, WCO_REFRESH_IDLE = 30, 10  # config.h REPORT_WCO_REFRESH_*_COUNT
OVR_REFRESH_BUSY, OVR_REFRESH_IDLE = 20, 10  # config.h REPORT_OVR_REFRESH_*_COUNT
BUSY_REPORT_STATES = ("Home", "Run", "Hold", "Jog", "Door")  # report.c's slow refresh of WCO and Ov
PIN_ORDER = "PXYZDRHS"  # the order report.c writes the Pn letters in

# modal groups (gcode.h), as bit numbers of command_words
G0, G1, G2, G3, G4, G5, G6, G7, G8, G12, G13, M4, M7, M8 = range(14)
# value words (gcode.h), as bit numbers of value_words
WORD_BITS = {letter: i for i, letter in enumerate("FIJKLNPRSTXYZ")}
# motion modes and non-modal commands, as gcode.h numbers them
SEEK, LINEAR, CW_ARC, CCW_ARC, MOTION_NONE = 0, 1, 2, 3, 80
PROBE_TOWARD, PROBE_TOWARD_NO_ERROR, PROBE_AWAY, PROBE_AWAY_NO_ERROR = 140, 141, 142, 143
DWELL, SET_COORDINATE_DATA, GO_HOME_0, SET_HOME_0, GO_HOME_1, SET_HOME_1 = 4, 10, 28, 38, 30, 40
ABSOLUTE_OVERRIDE, SET_COORDINATE_OFFSET, RESET_COORDINATE_OFFSET = 53, 92, 102
AXIS_NONE, AXIS_NON_MODAL, AXIS_MOTION, AXIS_TOOL_LENGTH = 0, 1, 2, 3
FLOW_RUNNING, FLOW_OPTIONAL_STOP, FLOW_PAUSED = 0, 1, 3
COOLANT_FLOOD = 1


def _bit(n: int) -> int:
    return 1 << n


@dataclasses.dataclass
class _Modal:
    motion: int = SEEK
    feed_rate: int = 0  # 0 G94, 1 G93
    units: int = 0  # 0 G21, 1 G20
    distance: int = 0  # 0 G90, 1 G91
    plane_select: int = 0  # 0 G17, 1 G18, 2 G19
    tool_length: int = 0  # 0 G49, 1 G43.1
    coord_select: int = 0  # 0 G54 ... 5 G59
    program_flow: int = FLOW_RUNNING
    coolant: int = 0
    spindle: int = 0  # 0 M5, 1 M3, 2 M4


@dataclasses.dataclass
class _Parser:
    """gcode.c's parser_state_t: modes, values, and the position as the parser plans it."""

    modal: _Modal = dataclasses.field(default_factory=_Modal)
    spindle_speed: float = 0.0
    feed_rate: float = 0.0
    tool: int = 0
    position: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])  # machine mm
    coord_system: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    coord_offset: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])  # G92
    tool_length_offset: float = 0.0


class _Wait:
    """What a line being executed waits for before it goes on (a point where GRBL loops)."""

    def ready(self, firmware: GrblFirmware) -> bool:
        """True once the wait is over (always, once a reset aborts the line)."""
        return firmware._abort


class _Sync(_Wait):
    """protocol_buffer_synchronize(): until no motion is left in the planner."""

    def ready(self, firmware: GrblFirmware) -> bool:
        return firmware._abort or (firmware._motion_left <= 0 and firmware.state not in ("Run", "Hold:1"))


class _Timer(_Wait):
    """A delay that only counts down while the machine is in one of ``states`` (a dwell, a full planner)."""

    def __init__(self, seconds: float, states: tuple[str, ...]) -> None:
        self.left = seconds
        self.states = states

    def ready(self, firmware: GrblFirmware) -> bool:
        return firmware._abort or self.left <= 0


class _Until(_Wait):
    """Until ``state`` is reached (the end of a feed hold)."""

    def __init__(self, state: str) -> None:
        self.state = state

    def ready(self, firmware: GrblFirmware) -> bool:
        return firmware._abort or firmware.state == self.state


class _CycleStart(_Wait):
    """M0's program pause: until ``~``."""

    def ready(self, firmware: GrblFirmware) -> bool:
        return firmware._abort or firmware.state == "Idle"


Execution = Generator[_Wait, None, int]


class GrblFirmware(PtyDevice):
    """GRBL 1.1h on a pty; start it, point a driver at :attr:`port`, read what it received and said."""

    def __init__(
        self,
        *,
        errors: Mapping[int, int] | None = None,
        alarms: Mapping[int, int] | None = None,
        slow_lines: Mapping[int, float] | None = None,
        silent_from_line: int | None = None,
        motion_s: float = 0.0,
        hold_s: float = 0.02,
        start_in_alarm: bool = False,
        homing: bool = False,
        homing_s: float = 0.05,
        homing_fails: int | None = None,
        soft_limits: bool = False,
        hard_limits: bool = False,
        max_travel_mm: tuple[float, float, float] = (200.0, 200.0, 200.0),
        work_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
        reboot_on_open: bool = False,
        unplug_from_line: int | None = None,
        build_info: str | None = None,
        name: str = "grbl",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Configure the machine and the misbehaviour.

        ``errors``: line number -> ``error:N`` answered instead of executing the line.
        ``alarms``: line number -> ``ALARM:N``: 2 is a soft limit on that line (no ``ok``),
        1 a hard limit tripped by its move (``ok``, then the alarm), 4 and 5 a failed probe
        (the alarm, then ``ok``); after 1 and 2 GRBL answers nothing until a soft reset, after
        any of them G-code gets ``error:9``. ``slow_lines``: line number -> seconds before its
        ``ok`` (``Run`` meanwhile, as with a full planner). ``silent_from_line``: from that
        line on, say nothing at all. ``motion_s``: how long each motion keeps the machine in
        ``Run``. ``hold_s``: deceleration time of a feed hold. ``start_in_alarm``: boot locked
        (as with ``FORCE_INITIALIZATION_ALARM``). ``homing``: ``$22=1``: boot locked, ``$H``
        homes in ``homing_s`` to machine position ``-1`` (the pull-off) on each axis, or fails
        with ``ALARM:homing_fails`` (8 or 9). ``soft_limits`` (``$20=1``, needs homing) and
        ``hard_limits`` (``$21=1``) with ``max_travel_mm`` (``$130``-``$132``): GRBL's machine
        space is ``[-max_travel, 0]``. ``work_offset``: the G54 offset stored in EEPROM.
        ``reboot_on_open``: boot (print the banner) only when the host first writes, and lose what
        it wrote, as an Arduino that the host's opening of the port resets (DTR) does; otherwise
        it boots at :meth:`start`, and a host opening the port later misses the banner (pyserial
        flushes what arrived before it opened). ``unplug_from_line``: the cable is pulled as that
        line arrives (it gets no answer; the host's reads and writes fail from then on).
        ``build_info``: what ``$I`` reports as stored in EEPROM (default ``GRBLEMU`` and the pty's
        number, this emulator's own). ``clock``: the firmware's time base, monotonic seconds, read
        once per turn of its main loop; every duration above (motion, holds, dwells, slow lines,
        homing) runs on it, so a test that passes a clock of its own decides when they end.
        """
        super().__init__(name)
        for code in (alarms or {}).values():
            if code not in (1, 2, 4, 5):
                raise ValueError(f"ALARM:{code} does not come from a line (script 1, 2, 4 or 5)")
        if homing_fails not in (None, 8, 9):
            raise ValueError("homing_fails is ALARM:8 (pull-off) or ALARM:9 (switch not found)")
        if soft_limits and not homing:
            raise ValueError("GRBL refuses soft limits without homing ($20=1 needs $22=1: error:10)")
        self.errors = dict(errors or {})
        self.alarms = dict(alarms or {})
        self.slow_lines = dict(slow_lines or {})
        self.silent_from_line = silent_from_line
        self.motion_s = motion_s
        self.hold_s = hold_s
        self.homing_s = homing_s
        self.homing_fails = homing_fails
        self.reboot_on_open = reboot_on_open
        self.unplug_from_line = unplug_from_line
        self.build_info = default_build_info(self.port) if build_info is None else build_info
        self._clock = clock
        self.settings: dict[int, float] = {
            0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0,
            20: int(soft_limits), 21: int(hard_limits), 22: int(homing), 23: 0, 24: 25.0, 25: 500.0,
            26: 250, 27: HOMING_PULLOFF_MM, 30: SPINDLE_RPM_MAX, 31: 0.0, 32: 0,
            100: STEPS_PER_MM, 101: STEPS_PER_MM, 102: STEPS_PER_MM,
            110: MAX_RATE_MM_MIN, 111: MAX_RATE_MM_MIN, 112: MAX_RATE_MM_MIN,
            120: 10.0, 121: 10.0, 122: 10.0,
            130: max_travel_mm[0], 131: max_travel_mm[1], 132: max_travel_mm[2],
        }  # fmt: skip
        self.lines: list[str] = []  #: non-empty lines received, in order
        self.realtime: list[str] = []  #: realtime commands received, in order
        self.log: list[tuple[str, str]] = []  #: ("line", text) and ("realtime", char), in arrival order
        self.said: list[str] = []  #: every line sent to the host, in order
        self.alarm_log: list[int] = []  #: every ALARM:N raised (also while silent)
        self.empty_lines = 0  #: empty lines received (the host's wake-up)
        self.resets = 0
        self.pins = ""  #: active input pins, reported as Pn: (P probe, XYZ limits, D R H S controls)
        self.state = "Alarm" if (start_in_alarm or homing) else "Idle"
        self.position = [0.0, 0.0, 0.0]  #: machine position (mm, whole steps)
        self._coord_data = [[0.0, 0.0, 0.0] for _ in range(N_COORDINATE_SYSTEM + 2)]  # EEPROM
        self._coord_data[0] = list(work_offset)
        self._gc = _Parser()
        self._silent = False
        self._lock = threading.Lock()
        self._partial = bytearray()  # the line being received
        self._rx: deque[tuple[str, int | None]] = deque()  # complete lines not yet read by GRBL
        self._executing: Execution | None = None  # the line GRBL is busy with
        self._wait: _Wait | None = None
        self._number: int | None = None  # the number of the line being executed
        self._motion_left = 0.0  # seconds of queued motion
        self._rate = 0.0
        self._hold_done_at: float | None = None
        self._soft_limit = False
        self._probe_position = [0.0, 0.0, 0.0]
        self._critical = False  # after ALARM:1/2: nothing but a reset
        self._abort = False
        self._reset_requested = False
        self._status_pending = False  # a '?' GRBL will answer when it can (after homing)
        self._trip_hard_limit = False
        self._wco_counter = 0
        self._ovr_counter = 0
        self._now = self._last_tick = clock()  # the time of the main loop's current turn

    # -- scripting ----------------------------------------------------------------------------

    def go_silent(self) -> None:
        """Answer nothing from now on (a hung controller)."""
        with self._lock:
            self._silent = True

    def received(self) -> list[str]:
        """A copy of the non-empty lines received so far."""
        with self._lock:
            return list(self.lines)

    def realtime_received(self) -> list[str]:
        """A copy of the realtime commands received so far."""
        with self._lock:
            return list(self.realtime)

    def said_so_far(self) -> list[str]:
        """A copy of the lines sent to the host so far."""
        with self._lock:
            return list(self.said)

    @property
    def feed(self) -> float:
        """The parser's feed rate (mm/min)."""
        return self._gc.feed_rate

    @property
    def work_coordinate_offset(self) -> list[float]:
        """WCO as GRBL reports it: coordinate system + G92 offset (+ tool length offset on Z)."""
        gc = self._gc
        wco = [gc.coord_system[i] + gc.coord_offset[i] for i in range(3)]
        wco[2] += gc.tool_length_offset
        return wco

    # -- main loop ----------------------------------------------------------------------------

    def _run(self) -> None:
        while self.reboot_on_open and not self._stopping.is_set():
            if self.read(0.003):  # the host opened the port: the board resets, its bytes are lost
                break
        with self._lock:
            self._init()
        while not self._stopping.is_set():
            data = self.read(0.003)
            with self._lock:
                now = self._now = self._clock()
                if data:
                    self._receive(data)
                self._tick(now)
                self._process()
                if self._reset_requested:
                    self._reset_requested = False
                    self._init()

    def _say(self, text: str) -> None:
        if not self._silent:
            self.said.append(text)
            self.write(text.encode("ascii") + b"\r\n")

    def _init(self) -> None:
        """main()'s loop after power-up or a reset: clear everything, banner, then the lock check."""
        self._rx.clear()
        self._partial.clear()
        self._executing = self._wait = None
        self._motion_left = 0.0
        self._hold_done_at = None
        self._soft_limit = self._critical = self._abort = self._status_pending = False
        self._wco_counter = self._ovr_counter = 0
        gc = _Parser()
        gc.coord_system = list(self._coord_data[0])
        gc.position = list(self.position)
        self._gc = gc
        self._say("")
        self._say(BANNER)
        if self.settings[21] and any(axis in self.pins for axis in "XYZ"):  # CHECK_LIMITS_AT_INIT
            self.state = "Alarm"
            self._say("[MSG:Check Limits]")
        if self.state in ("Alarm", "Sleep"):
            self._say("[MSG:'$H'|'$X' to unlock]")
            self.state = "Alarm"
        else:
            self.state = "Idle"

    def _receive(self, data: bytes) -> None:
        """The serial receive interrupt: realtime bytes act now, the rest waits in the buffer."""
        for byte in data:
            if byte in REALTIME:
                self._realtime(REALTIME[byte])
            elif byte > 0x7F:
                continue  # extended realtime commands (overrides): not played
            elif byte in (0x0A, 0x0D):
                raw = self._partial.decode("ascii", errors="replace")
                self._partial.clear()
                number = None
                if raw.strip():
                    self.lines.append(raw.strip())
                    self.log.append(("line", raw.strip()))
                    number = len(self.lines)
                    if self.silent_from_line is not None and number >= self.silent_from_line:
                        self._silent = True
                    if self.unplug_from_line is not None and number >= self.unplug_from_line:
                        self.unplug()  # nothing more goes out; the loop ends with the thread
                        return
                else:
                    self.empty_lines += 1
                self._rx.append((raw, number))
            else:
                self._partial.append(byte)

    def _tick(self, now: float) -> None:
        """Time goes by: holds complete, motion ends, timers of a waiting line count down."""
        elapsed, self._last_tick = now - self._last_tick, now
        if self.state == "Hold:1" and self._hold_done_at is not None and now >= self._hold_done_at:
            self._hold_done_at = None
            if self._soft_limit:  # the cycle stop of a soft-limit hold ends in Idle
                self.state, self._motion_left = "Idle", 0.0
            else:
                self.state = "Hold:0"
        if isinstance(self._wait, _Timer) and self.state in self._wait.states:
            self._wait.left -= elapsed
        if self.state == "Run":
            self._motion_left -= elapsed
            if self._motion_left <= 0:
                self._motion_left = 0.0
                if not (isinstance(self._wait, _Timer) and "Run" in self._wait.states):
                    self.state = "Idle"

    def _process(self) -> None:
        """The main loop: go on with the line being executed, then read the next lines."""
        while not (self._critical or self._reset_requested):
            if self._executing is not None:
                if not self._wait_ready():
                    return
                self._resume()
                continue
            if self.state.startswith("Hold") or not self._rx:
                return  # a hold suspends the main loop; lines wait in the buffer
            raw, number = self._rx.popleft()
            self._start_line(raw, number)

    def _wait_ready(self) -> bool:
        return self._wait is None or self._wait.ready(self)

    def _resume(self) -> None:
        assert self._executing is not None
        try:
            self._wait = self._executing.send(None)
        except StopIteration as done:
            self._executing = self._wait = None
            self._report(done.value)
            if self._trip_hard_limit:  # the move was planned; its limit switch trips while it runs
                self._trip_hard_limit = False
                self._motion_left = 0.0
                self._alarm(1, critical=True)

    def _report(self, status: int) -> None:
        self._say("ok" if status == 0 else f"error:{status}")

    # -- realtime commands --------------------------------------------------------------------

    def _realtime(self, command: str) -> None:
        self.realtime.append(command)
        self.log.append(("realtime", command))
        if command == "\x18":
            self._soft_reset()
        elif self._critical:
            return  # blocked until a reset; the flags are cleared by it
        elif command == "?":
            if self.state == "Home":
                self._status_pending = True  # limits_go_home() has no time for reports
            else:
                self._say(self._status_report())
        elif command == "!":
            self._feed_hold()
        elif command == "~" and self.state == "Hold:0":
            self.state = "Run" if self._motion_left > 0 else "Idle"

    def _feed_hold(self) -> None:
        if self.state == "Run":
            self.state = "Hold:1"
            self._hold_done_at = self._now + self.hold_s
        elif self.state == "Idle":
            self.state = "Hold:0"  # nothing moves: the hold is complete at once

    def _soft_reset(self) -> None:
        """mc_reset() and the abort that follows: an alarm if moving, the line's ok, the banner."""
        self.resets += 1
        if not self._critical:
            if self.state == "Home":
                self._alarm(6)
            elif self.state in ("Run", "Hold:1"):
                self._alarm(3)  # steps killed mid-motion: position lost
        self._critical = False
        self._status_pending = False
        self._abort = True
        while self._executing is not None:  # the line returns up its call chain, then reports
            self._resume()
        self._init()

    def _alarm(self, code: int, critical: bool = False) -> None:
        self.alarm_log.append(code)
        self.state = "Alarm"
        self._say(f"ALARM:{code}")
        if critical:
            self._say("[MSG:Reset to continue]")
            self._critical = True

    def _status_report(self) -> str:
        """report_realtime_status() with $10=1 (machine position, no buffer state)."""
        gc = self._gc
        fields = [self.state, "MPos:" + _axes(self.position)]
        moving = self.state in ("Run", "Hold:1")
        speed = gc.spindle_speed if gc.modal.spindle else 0.0
        fields.append(f"FS:{_rate(self._rate if moving else 0.0)},{_rate(min(speed, SPINDLE_RPM_MAX))}")
        pins = "".join(p for p in PIN_ORDER if p in self.pins)
        if pins:
            fields.append(f"Pn:{pins}")
        busy = self.state.split(":")[0] in BUSY_REPORT_STATES
        if self._wco_counter > 0:
            self._wco_counter -= 1
        else:
            self._wco_counter = (WCO_REFRESH_BUSY if busy else WCO_REFRESH_IDLE) - 1
            if self._ovr_counter == 0:
                self._ovr_counter = 1  # overrides in the next report
            fields.append("WCO:" + _axes(self.work_coordinate_offset))
        if self._ovr_counter > 0:
            self._ovr_counter -= 1
        else:
            self._ovr_counter = (OVR_REFRESH_BUSY if busy else OVR_REFRESH_IDLE) - 1
            fields.append("Ov:100,100,100")
            accessories = {1: "S", 2: "C"}.get(gc.modal.spindle, "")
            accessories += "F" if gc.modal.coolant & COOLANT_FLOOD else ""
            if accessories:
                fields.append(f"A:{accessories}")
        return "<" + "|".join(fields) + ">"

    def _flag_wco_change(self) -> None:
        self._wco_counter = 0

    # -- lines --------------------------------------------------------------------------------

    def _start_line(self, raw: str, number: int | None) -> None:
        """protocol_main_loop()'s filtering of one line, then its dispatch."""
        line, overflow, comment = [], False, ""
        for ch in raw:
            if comment:
                if ch == ")" and comment == "(":
                    comment = ""
                continue
            if overflow:
                continue
            if ch <= " " or ch == "/":
                continue
            if ch in "(;":
                comment = ch
            elif len(line) >= LINE_BUFFER_SIZE - 1:
                overflow = True
            else:
                line.append(ch.upper() if "a" <= ch <= "z" else ch)
        text = "".join(line)
        self._number = number
        if number is not None and number in self.errors:
            self._say(f"error:{self.errors[number]}")
            return
        if overflow:
            self._report(11)
        elif not text:
            self._report(0)
        elif text.startswith("$"):
            self._begin(self._system_line(text))
        elif self.state in ("Alarm", "Jog"):
            self._report(9)
        else:
            self._begin(self._scripted(self._gc_execute_line(text), number))

    def _begin(self, execution: Execution) -> None:
        self._executing, self._wait = execution, None
        self._resume()

    def _scripted(self, execution: Execution, number: int | None) -> Execution:
        """The line's scripted alarm and slow reply around its real execution."""
        code = self.alarms.get(number) if number is not None else None
        if code == 2:
            self._alarm(2, critical=True)  # as a soft limit: no ok until the reset
            yield _Wait()
            return 0
        status = yield from execution
        slow = self.slow_lines.get(number) if number is not None else None
        if slow is not None and status == 0:  # a full planner: the line waits for room, the machine runs
            self._queue_motion(slow)
            yield _Timer(slow, ("Run",))
        if code == 1 and status == 0 and not self._abort:
            self._trip_hard_limit = True
        elif code in (4, 5) and status == 0 and not self._abort:
            self._alarm(code)
        return status

    # -- '$' system commands (system.c) -------------------------------------------------------

    def _system_line(self, line: str) -> Execution:
        command = line[1:2]
        if command == "":
            self._say("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
            return 0
        if command in "$GCX":
            if len(line) > 2:
                return 3
            if command == "$":
                if self.state in ("Run", "Hold:0", "Hold:1"):
                    return 8
                for key, value in self.settings.items():
                    text = f"{value:.3f}" if isinstance(value, float) else str(value)
                    self._say(f"${key}={text}")
            elif command == "G":
                self._say(self._gcode_modes())
            elif command == "X":
                if self.state == "Alarm":
                    self._say("[MSG:Caution: Unlocked]")
                    self.state = "Idle"
            else:
                return 3  # check mode: not played
            return 0
        if self.state not in ("Idle", "Alarm"):
            return 8
        if command == "#":
            if len(line) > 2:
                return 3
            for index, name in enumerate(("54", "55", "56", "57", "58", "59", "28", "30")):
                self._say(f"[G{name}:{_axes(self._coord_data[index])}]")
            self._say(f"[G92:{_axes(self._gc.coord_offset)}]")
            self._say(f"[TLO:{_coord(self._gc.tool_length_offset)}]")
            self._say(f"[PRB:{_axes(self._probe_position)}:0]")
            return 0
        if command == "I":
            if len(line) == 2:
                self._say(f"[VER:{VERSION_BUILD}:{self.build_info}]")
                self._say(f"[OPT:{BUILD_OPTIONS}]")
            elif line[2] != "=":
                return 3
            else:
                self.build_info = line[3:]  # settings_store_build_info(): the line as the reader left it
            return 0
        if command in "SNRJ":
            return 3  # $SLP, $N, $RST=, $J=: not played
        if command != "H":  # a setting ($n=value): not played beyond its syntax
            return 2 if _read_float(line, 1)[0] is None else 3
        if not self.settings[22]:
            return 5
        if len(line) > 2:
            return 3  # HOMING_SINGLE_AXIS_COMMANDS is off in the stock build
        self.state = "Home"
        yield _Timer(self.homing_s, ("Home",))
        if self._abort:
            return 0  # the reset reported ALARM:6
        if self._status_pending:
            self._status_pending = False
            self._say(self._status_report())
        if self.homing_fails is not None:
            self._alarm(self.homing_fails)
            self._reset_requested = True  # limits_go_home() fails with mc_reset()
            return 0
        self.position = [-self.settings[27]] * 3
        self._gc.position = list(self.position)
        self.state = "Idle"
        return 0

    def _gcode_modes(self) -> str:
        gc, modal = self._gc, self._gc.modal
        motion = {SEEK: "G0", LINEAR: "G1", CW_ARC: "G2", CCW_ARC: "G3", MOTION_NONE: "G80"}
        motion |= {PROBE_TOWARD: "G38.2", PROBE_TOWARD_NO_ERROR: "G38.3"}
        motion |= {PROBE_AWAY: "G38.4", PROBE_AWAY_NO_ERROR: "G38.5"}
        words = [motion[modal.motion], f"G{54 + modal.coord_select}", f"G{17 + modal.plane_select}"]
        words += [f"G{21 - modal.units}", f"G{90 + modal.distance}", f"G{94 - modal.feed_rate}"]
        words.append(("M5", "M3", "M4")[modal.spindle])
        words.append("M8" if modal.coolant & COOLANT_FLOOD else "M9")
        words += [f"T{gc.tool}", f"F{_rate(gc.feed_rate)}", f"S{_rate(gc.spindle_speed)}"]
        return "[GC:" + " ".join(words) + "]"

    # -- the G-code parser (gcode.c gc_execute_line) -------------------------------------------

    def _gc_execute_line(self, line: str) -> Execution:
        gc = self._gc
        block = dataclasses.replace(gc.modal)
        xyz, ijk = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        f = p = r = s = 0.0
        n = t = l_word = 0
        non_modal = 0
        axis_command = AXIS_NONE
        axis_words = ijk_words = command_words = value_words = 0
        # STEP 2: import the words, checking modal groups, repeats and negative values
        i = 0
        while i < len(line):
            letter = line[i]
            if not "A" <= letter <= "Z":
                return 1
            value, i = _read_float(line, i + 1)
            if value is None:
                return 2
            if letter in "GM" and not 0 <= value < 256:
                return 20  # the C code keeps the number in a uint8_t
            int_value = math.trunc(value)
            mantissa = math.floor(100 * (value - int_value) + 0.5)
            if letter == "G":
                if int_value in (10, 28, 30, 92, 4, 53):
                    if int_value in (10, 28, 30, 92) and mantissa == 0:
                        if axis_command:
                            return 24
                        axis_command = AXIS_NON_MODAL
                    word_bit, non_modal = G0, int_value
                    if int_value in (28, 30, 92):
                        if mantissa not in (0, 10):
                            return 20
                        non_modal += mantissa
                        mantissa = 0
                elif int_value in (0, 1, 2, 3, 38, 80):
                    if int_value != 80:
                        if axis_command:
                            return 24
                        axis_command = AXIS_MOTION
                    word_bit, block.motion = G1, int_value
                    if int_value == 38:
                        if mantissa not in (20, 30, 40, 50):
                            return 20
                        block.motion += mantissa // 10 + 100
                        mantissa = 0
                elif int_value in (17, 18, 19):
                    word_bit, block.plane_select = G2, int_value - 17
                elif int_value in (90, 91):
                    if mantissa == 0:
                        word_bit, block.distance = G3, int_value - 90
                    else:
                        word_bit = G4
                        if mantissa != 10 or int_value == 90:
                            return 20
                        mantissa = 0
                elif int_value in (93, 94):
                    word_bit, block.feed_rate = G5, 94 - int_value
                elif int_value in (20, 21):
                    word_bit, block.units = G6, 21 - int_value
                elif int_value == 40:
                    word_bit = G7
                elif int_value in (43, 49):
                    word_bit = G8
                    if axis_command:
                        return 24
                    axis_command = AXIS_TOOL_LENGTH
                    if int_value == 49:
                        block.tool_length = 0
                    elif mantissa == 10:
                        block.tool_length = 1
                    else:
                        return 20
                    mantissa = 0
                elif 54 <= int_value <= 59:
                    word_bit, block.coord_select = G12, int_value - 54
                elif int_value == 61:
                    word_bit = G13
                    if mantissa != 0:
                        return 20
                else:
                    return 20
                if mantissa > 0:
                    return 23
                if command_words & _bit(word_bit):
                    return 21
                command_words |= _bit(word_bit)
            elif letter == "M":
                if mantissa > 0:
                    return 23
                if int_value in (0, 1, 2, 30):
                    word_bit = M4
                    if int_value == 0:
                        block.program_flow = FLOW_PAUSED
                    elif int_value != 1:
                        block.program_flow = int_value
                elif int_value in (3, 4, 5):
                    word_bit, block.spindle = M7, {3: 1, 4: 2, 5: 0}[int_value]
                elif int_value in (8, 9):
                    word_bit = M8
                    block.coolant = block.coolant | COOLANT_FLOOD if int_value == 8 else 0
                else:
                    return 20  # M7 and M56 are compile options, off in the stock build
                if command_words & _bit(word_bit):
                    return 21
                command_words |= _bit(word_bit)
            else:
                if letter == "T" and value > MAX_TOOL_NUMBER:
                    return 38
                if letter not in WORD_BITS:
                    return 20
                word_bit = WORD_BITS[letter]
                if letter in "XYZ":
                    xyz["XYZ".index(letter)] = value
                    axis_words |= _bit("XYZ".index(letter))
                elif letter in "IJK":
                    ijk["IJK".index(letter)] = value
                    ijk_words |= _bit("IJK".index(letter))
                elif letter == "F":
                    f = value
                elif letter == "L":
                    l_word = int_value
                elif letter == "N":
                    n = math.trunc(value)
                elif letter == "P":
                    p = value
                elif letter == "R":
                    r = value
                elif letter == "S":
                    s = value
                else:
                    t = int_value
                if value_words & _bit(word_bit):
                    return 25
                if letter in "FNPTS" and value < 0:
                    return 4
                value_words |= _bit(word_bit)
        # STEP 3: error-check the block, converting values as it goes
        if axis_words and not axis_command:
            axis_command = AXIS_MOTION
        if value_words & _bit(WORD_BITS["N"]) and n > MAX_LINE_NUMBER:
            return 27
        if block.feed_rate == 1:  # G93
            if axis_command == AXIS_MOTION and block.motion not in (MOTION_NONE, SEEK):
                if not value_words & _bit(WORD_BITS["F"]):
                    return 22
        elif gc.modal.feed_rate == 0:
            if value_words & _bit(WORD_BITS["F"]):
                if block.units == 1:
                    f *= MM_PER_INCH
            else:
                f = gc.feed_rate
        if not value_words & _bit(WORD_BITS["S"]):
            s = gc.spindle_speed
        if non_modal == DWELL:
            if not value_words & _bit(WORD_BITS["P"]):
                return 28
            value_words &= ~_bit(WORD_BITS["P"])
        axis_0, axis_1 = ((0, 1), (2, 0), (1, 2))[block.plane_select]
        if block.units == 1:
            xyz = [v * MM_PER_INCH if axis_words & _bit(k) else v for k, v in enumerate(xyz)]
        if axis_command == AXIS_TOOL_LENGTH and block.tool_length == 1 and axis_words ^ _bit(2):
            return 37
        block_coord_system = list(gc.coord_system)
        if command_words & _bit(G12) and gc.modal.coord_select != block.coord_select:
            block_coord_system = list(self._coord_data[block.coord_select])
        coord_select = 0
        if non_modal == SET_COORDINATE_DATA:
            if not axis_words:
                return 26
            if not value_words & (_bit(WORD_BITS["P"]) | _bit(WORD_BITS["L"])):
                return 28
            coord_select = math.trunc(p)
            if coord_select > N_COORDINATE_SYSTEM:
                return 29
            if l_word != 20 and (l_word != 2 or value_words & _bit(WORD_BITS["R"])):
                return 20
            value_words &= ~(_bit(WORD_BITS["L"]) | _bit(WORD_BITS["P"]))
            coord_select = coord_select - 1 if coord_select > 0 else block.coord_select
            ijk = list(self._coord_data[coord_select])
            for k in range(3):
                if axis_words & _bit(k):
                    if l_word == 20:
                        ijk[k] = gc.position[k] - gc.coord_offset[k] - xyz[k]
                        if k == 2:
                            ijk[k] -= gc.tool_length_offset
                    else:
                        ijk[k] = xyz[k]
        elif non_modal == SET_COORDINATE_OFFSET:
            if not axis_words:
                return 26
            for k in range(3):
                if axis_words & _bit(k):
                    xyz[k] = gc.position[k] - block_coord_system[k] - xyz[k]
                    if k == 2:
                        xyz[k] -= gc.tool_length_offset
                else:
                    xyz[k] = gc.coord_offset[k]
        else:
            if axis_command != AXIS_TOOL_LENGTH and axis_words:
                for k in range(3):
                    if not axis_words & _bit(k):
                        xyz[k] = gc.position[k]
                    elif non_modal != ABSOLUTE_OVERRIDE:
                        if block.distance == 0:
                            xyz[k] += block_coord_system[k] + gc.coord_offset[k]
                            if k == 2:
                                xyz[k] += gc.tool_length_offset
                        else:
                            xyz[k] += gc.position[k]
            if non_modal in (GO_HOME_0, GO_HOME_1):
                ijk = list(self._coord_data[G28_INDEX if non_modal == GO_HOME_0 else G30_INDEX])
                if axis_words:
                    for k in range(3):
                        if not axis_words & _bit(k):
                            ijk[k] = gc.position[k]
                else:
                    axis_command = AXIS_NONE
            elif non_modal == ABSOLUTE_OVERRIDE and block.motion not in (SEEK, LINEAR):
                return 30
        if block.motion == MOTION_NONE:
            if axis_words:
                return 31
        elif axis_command == AXIS_MOTION:
            if block.motion == SEEK:
                if not axis_words:
                    axis_command = AXIS_NONE
            else:
                if f == 0.0:
                    return 22
                if block.motion == LINEAR:
                    if not axis_words:
                        axis_command = AXIS_NONE
                elif block.motion in (CW_ARC, CCW_ARC):
                    if not axis_words:
                        return 26
                    if not axis_words & (_bit(axis_0) | _bit(axis_1)):
                        return 32
                    x = xyz[axis_0] - gc.position[axis_0]
                    y = xyz[axis_1] - gc.position[axis_1]
                    if value_words & _bit(WORD_BITS["R"]):
                        value_words &= ~_bit(WORD_BITS["R"])
                        if xyz == gc.position:
                            return 33
                        if block.units == 1:
                            r *= MM_PER_INCH
                        h_x2_div_d = 4.0 * r * r - x * x - y * y
                        if h_x2_div_d < 0:
                            return 34
                        h_x2_div_d = -math.sqrt(h_x2_div_d) / math.hypot(x, y)
                        if block.motion == CCW_ARC:
                            h_x2_div_d = -h_x2_div_d
                        if r < 0:
                            h_x2_div_d, r = -h_x2_div_d, -r
                        ijk[axis_0] = 0.5 * (x - y * h_x2_div_d)
                        ijk[axis_1] = 0.5 * (y + x * h_x2_div_d)
                    else:
                        if not ijk_words & (_bit(axis_0) | _bit(axis_1)):
                            return 35
                        value_words &= ~(_bit(WORD_BITS["I"]) | _bit(WORD_BITS["J"]) | _bit(WORD_BITS["K"]))
                        if block.units == 1:
                            ijk = [v * MM_PER_INCH if ijk_words & _bit(k) else v for k, v in enumerate(ijk)]
                        x -= ijk[axis_0]
                        y -= ijk[axis_1]
                        target_r = math.hypot(x, y)
                        r = math.hypot(ijk[axis_0], ijk[axis_1])
                        delta_r = abs(target_r - r)
                        if delta_r > 0.005 and (delta_r > 0.5 or delta_r > 0.001 * r):
                            return 33
                else:  # G38.x probing
                    if not axis_words:
                        return 26
                    if xyz == gc.position:
                        return 33
        value_words &= ~(
            _bit(WORD_BITS["N"]) | _bit(WORD_BITS["F"]) | _bit(WORD_BITS["S"]) | _bit(WORD_BITS["T"])
        )
        if axis_command:
            value_words &= ~(_bit(WORD_BITS["X"]) | _bit(WORD_BITS["Y"]) | _bit(WORD_BITS["Z"]))
        if value_words:
            return 36
        # STEP 4: execute, in GRBL's order of execution
        gc.modal.feed_rate = block.feed_rate
        gc.feed_rate = f
        if gc.spindle_speed != s:
            if gc.modal.spindle:
                yield _Sync()  # spindle_sync()
            gc.spindle_speed = s
        gc.tool = t
        if gc.modal.spindle != block.spindle:
            yield _Sync()
            gc.modal.spindle = block.spindle
        if gc.modal.coolant != block.coolant:
            yield _Sync()
            gc.modal.coolant = block.coolant
        if non_modal == DWELL:
            yield _Sync()  # mc_dwell(): the motion ends first, then GRBL waits in Idle
            yield _Timer(p, ("Idle",))
        gc.modal.plane_select = block.plane_select
        gc.modal.units = block.units
        if axis_command == AXIS_TOOL_LENGTH:
            gc.modal.tool_length = block.tool_length
            offset = 0.0 if block.tool_length == 0 else xyz[2]
            if gc.tool_length_offset != offset:
                gc.tool_length_offset = offset
                self._flag_wco_change()
        if gc.modal.coord_select != block.coord_select:
            gc.modal.coord_select = block.coord_select
            gc.coord_system = block_coord_system
            self._flag_wco_change()
        gc.modal.distance = block.distance
        if non_modal == SET_COORDINATE_DATA:
            self._coord_data[coord_select] = list(ijk)
            if gc.modal.coord_select == coord_select:
                gc.coord_system = list(ijk)
                self._flag_wco_change()
        elif non_modal in (GO_HOME_0, GO_HOME_1):
            if axis_command:
                yield from self._mc_line(xyz, rapid=True)
            yield from self._mc_line(ijk, rapid=True)
            gc.position = list(ijk)
        elif non_modal in (SET_HOME_0, SET_HOME_1):
            self._coord_data[G28_INDEX if non_modal == SET_HOME_0 else G30_INDEX] = list(gc.position)
        elif non_modal == SET_COORDINATE_OFFSET:
            gc.coord_offset = list(xyz)
            self._flag_wco_change()
        elif non_modal == RESET_COORDINATE_OFFSET:
            gc.coord_offset = [0.0, 0.0, 0.0]
            self._flag_wco_change()
        gc.modal.motion = block.motion
        if gc.modal.motion != MOTION_NONE and axis_command == AXIS_MOTION:
            if gc.modal.motion in (SEEK, LINEAR, CW_ARC, CCW_ARC):  # an arc goes to its end point
                yield from self._mc_line(xyz, rapid=gc.modal.motion == SEEK)
                gc.position = list(xyz)
            else:
                reached = yield from self._mc_probe(xyz, gc.modal.motion)
                gc.position = list(xyz) if reached else list(self.position)
        gc.modal.program_flow = block.program_flow
        if gc.modal.program_flow:
            yield _Sync()  # protocol_buffer_synchronize()
            if gc.modal.program_flow == FLOW_PAUSED:
                if not self._abort:
                    self.state = "Hold:0"  # a feed hold with nothing to decelerate
                    yield _CycleStart()
            else:
                modal = gc.modal
                modal.motion, modal.plane_select, modal.distance, modal.feed_rate = LINEAR, 0, 0, 0
                modal.coord_select, modal.spindle, modal.coolant = 0, 0, 0
                gc.coord_system = list(self._coord_data[0])
                self._flag_wco_change()
                self._say("[MSG:Pgm End]")
            gc.modal.program_flow = FLOW_RUNNING
        return 0

    def _mc_line(self, target: list[float], rapid: bool) -> Iterator[_Wait]:
        """mc_line(): the soft-limit check, then the motion into the planner."""
        if self.settings[20] and self._beyond_travel(target):
            self._soft_limit = True
            if self.state == "Run":  # a controlled stop first, so the position is kept
                self._feed_hold()
                yield _Until("Idle")
            if self._abort:
                return
            self._alarm(2, critical=True)
            yield _Wait()  # the critical event loop: until the reset
            return
        if self._abort:
            return
        steps = [_lround(v * STEPS_PER_MM) / STEPS_PER_MM for v in target]
        if steps != self.position:  # a zero-length move is an empty block: nothing runs
            self._rate = MAX_RATE_MM_MIN if rapid else min(self._gc.feed_rate, MAX_RATE_MM_MIN)
            self._queue_motion(self.motion_s)
            self.position = steps

    def _queue_motion(self, seconds: float) -> None:
        self._motion_left += seconds
        if self.state == "Idle":
            self.state = "Run"  # auto cycle start

    def _mc_probe(self, target: list[float], mode: int) -> Generator[_Wait, None, bool]:
        """mc_probe_cycle() without a probe that ever touches: ALARM:4/5 as GRBL gives them."""
        away = mode in (PROBE_AWAY, PROBE_AWAY_NO_ERROR)
        if ("P" in self.pins) != away:
            self._alarm(4)
            return False
        yield from self._mc_line(target, rapid=False)
        yield _Sync()
        if self._abort:
            return False
        if mode in (PROBE_TOWARD, PROBE_AWAY):
            self._alarm(5)
        else:  # G38.3/G38.5 record where the probing stopped
            self._probe_position = list(self.position)
        self._say(f"[PRB:{_axes(self._probe_position)}:0]")
        return True

    def _beyond_travel(self, target: list[float]) -> bool:
        travel = (self.settings[130], self.settings[131], self.settings[132])
        return any(v > 0 or v < -limit for v, limit in zip(target, travel, strict=True))


def default_build_info(port: str) -> str:
    """An emulator's own build info string: ``GRBLEMU`` and the number of its pty (``/dev/pts/5``: ``GRBLEMU005``).

    Two emulators alive at once never share a pty, so their ``$I`` lines differ, as two boards'
    EEPROMs would; the string is what ``$I=`` could have stored (upper case, no spaces).
    """
    tail = "".join(ch for ch in os.path.basename(port) if ch.isalnum()).upper()
    return f"GRBLEMU{tail:0>3}"


def _read_float(line: str, i: int) -> tuple[float | None, int]:
    """nuts_bolts.c read_float(): a sign, digits and one '.', no exponent; None if no digit."""
    start = i
    if i < len(line) and line[i] in "+-":
        i += 1
    digits, dot = 0, False
    while i < len(line):
        if "0" <= line[i] <= "9":
            digits += 1
        elif line[i] == "." and not dot:
            dot = True
        else:
            break
        i += 1
    if not digits:
        return None, i
    return float(line[start:i]), i


def _axes(values: list[float]) -> str:
    return ",".join(_coord(v) for v in values)


def _coord(value: float) -> str:
    """printFloat_CoordValue(): 3 decimals, the sign of a negative value kept as GRBL writes it."""
    text = f"{abs(value):.3f}"
    return "-" + text if value < 0 else text


def _rate(value: float) -> str:
    """printFloat_RateValue(): no decimals."""
    return f"{abs(value):.0f}"


def _lround(value: float) -> int:
    """C's lround(): halves away from zero (Python's round() goes to even)."""
    return int(math.copysign(math.floor(abs(value) + 0.5), value))
