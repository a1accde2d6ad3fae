r"""A GRBL drag-knife cutter over serial: the real driver that cuts the kirigami gripper sheets.

Use :class:`GrblCutter` on the real cell: ``open()`` it in setup, then ``cut(lines)`` with the
G-code of a cut pattern (what :func:`cell.devices.cut_pattern.to_gcode` writes); it returns a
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

Before anything is sent, :func:`prepare_gcode` checks the whole job the way GRBL 1.1h's parser
(``gcode.c``) would take it after a reset: comments dropped, the 80-byte line buffer, words of
letters GRBL knows (lower case is fine: GRBL upper-cases its input), the G and M codes a stock
build supports (no ``M7``, no ``M56``), one command per modal group, no repeated word, no
negative ``F``/``P``/``S``/``N``/``T``, a feed rate in effect for ``G1``/``G2``/``G3``, arcs with
in-plane axis words and an ``R`` or in-plane ``IJK`` offsets (and, where the job's own absolute
moves tell the start point, an arc GRBL can trace), no unused words. A line GRBL would refuse
fails the handle with ``cut_rejected`` naming the line and the ``error:N`` GRBL would answer,
before the knife moves. The driver refuses a few lines GRBL takes, because a cut job must not
hold them: ``$`` system commands, realtime characters (``?`` ``!`` ``~``, which GRBL acts on at
once), block delete ``/``, ``M0`` (it waits for a cycle start no one sends) and ``G38.x``
probing (a drag knife has no probe).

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
"""

from __future__ import annotations

import logging
import math
import queue
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import serial

from cell.devices.handles import CommandHandle, DeviceFault, HandleState, failed_handle
from cell.drivers.serial_lines import LineAssembler

log = logging.getLogger(__name__)

LINE_BUFFER_BYTES = 80  #: GRBL's line buffer; it holds 79 characters and the terminator
MAX_LINE_CHARS = LINE_BUFFER_BYTES - 1  #: GRBL drops spaces before buffering, so they do not count
WORD_LETTERS = frozenset("FGIJKLMNPRSTXYZ")  #: the G-code word letters GRBL 1.1 parses (3 axes)
SUPPORTED_G = frozenset(
    {0, 1, 2, 3, 4, 10, 17, 18, 19, 20, 21, 28, 28.1, 30, 30.1, 38.2, 38.3, 38.4, 38.5, 40, 43.1, 49, 53}
    | {54, 55, 56, 57, 58, 59, 61, 80, 90, 91, 91.1, 92, 92.1, 93, 94}
)  #: GRBL 1.1's G codes
SUPPORTED_M = frozenset(
    {0, 1, 2, 3, 4, 5, 8, 9, 30}
)  #: stock GRBL 1.1h's M codes (M7 and M56 are compile options)
REALTIME_CHARS = {"?": "status report", "!": "feed hold", "~": "cycle start"}
BUSY_STATES = ("Run", "Jog", "Home", "Hold:1")  #: states in which a slow reply is expected
MOVING_STATES = ("Run", "Jog", "Hold:1")  #: states in which a soft reset would make GRBL answer ALARM:3
UNLOCK_MESSAGE = "[MSG:'$H'|'$X' to unlock]"  #: what GRBL prints after its banner while in alarm lock
RESET_MESSAGE = "[MSG:Reset to continue]"  #: after ALARM:1/2: GRBL answers nothing until a soft reset

ERROR_NAMES: Mapping[int, str] = {
    1: "expected command letter",
    2: "bad number format",
    3: "invalid statement",
    4: "negative value",
    5: "setting disabled",
    6: "value < 3 usec",
    7: "EEPROM read fail",
    8: "not idle",
    9: "G-code lock",
    10: "homing not enabled",
    11: "line overflow",
    12: "step rate > 30kHz",
    13: "check door",
    14: "line length exceeded",
    15: "travel exceeded",
    16: "invalid jog command",
    17: "setting disabled (laser)",
    20: "unsupported command",
    21: "modal group violation",
    22: "undefined feed rate",
    23: "command value not integer",
    24: "axis command conflict",
    25: "word repeated",
    26: "no axis words",
    27: "invalid line number",
    28: "value word missing",
    29: "unsupported coordinate system",
    30: "G53 invalid motion mode",
    31: "axis words exist",
    32: "no axis words in plane",
    33: "invalid target",
    34: "arc radius error",
    35: "no offsets in plane",
    36: "unused words",
    37: "G43 dynamic axis error",
    38: "max value exceeded",
}  #: short names of GRBL 1.1's ``error:N`` codes

ERROR_MEANINGS: Mapping[int, str] = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Missing the expected G-code word value or numeric value format is not valid.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle failure. Homing is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "An EEPROM read failed. Auto-restoring affected EEPROM to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE. Ensures smooth operation during a job.",
    9: "G-code commands are locked out during alarm or jog state.",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded. Received command line was not executed.",
    12: "Grbl '$' setting value cause the step rate to exceed the maximum supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit. Line not stored.",
    15: "Jog target exceeds machine travel. Jog command has been ignored.",
    16: "Jog command has no '=' or contains prohibited g-code.",
    17: "Laser mode requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "More than one g-code command that requires axis words found in block.",
    25: "Repeated g-code word found in block.",
    26: "No axis words found in block for g-code command or current modal state which requires them.",
    27: "Line number value is invalid.",
    28: "G-code command is missing a required value word.",
    29: "G59.x work coordinate systems are not supported.",
    30: "G53 only allowed with G0 and G1 motion modes.",
    31: "Axis words found in block when no command or current modal state uses them.",
    32: "G2 and G3 arcs require at least one in-plane axis word.",
    33: "Motion command target is invalid.",
    34: "Arc radius value is invalid.",
    35: "G2 and G3 arcs require at least one in-plane offset word.",
    36: "Unused value words found in block.",
    37: "G43.1 dynamic tool length offset is not assigned to configured tool length axis.",
    38: "Tool number greater than max supported value.",
}  #: GRBL 1.1's ``error:N`` codes (grbl's doc/csv/error_codes_en_US.csv)

ALARM_NAMES: Mapping[int, str] = {
    1: "hard limit",
    2: "soft limit",
    3: "abort during cycle",
    4: "probe fail",
    5: "probe fail",
    6: "homing fail",
    7: "homing fail",
    8: "homing fail",
    9: "homing fail",
    10: "homing fail",
}  #: short names of GRBL 1.1's ``ALARM:N`` codes

ALARM_MEANINGS: Mapping[int, str] = {
    1: "Hard limit has been triggered. Machine position is likely lost due to sudden halt. Re-homing is highly recommended.",
    2: "Soft limit alarm. G-code motion target exceeds machine travel. Machine position retained. Alarm may be safely unlocked.",
    3: "Reset while in motion. Machine position is likely lost due to sudden halt. Re-homing is highly recommended.",
    4: "Probe fail. Probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel for G38.2 and G38.4.",
    6: "Homing fail. The active homing cycle was reset.",
    7: "Homing fail. Safety door was opened during homing cycle.",
    8: "Homing fail. Pull off travel failed to clear limit switch.",
    9: "Homing fail. Could not find limit switch within search distances.",
    10: "Homing fail. Second dual axis limit switch failed to trigger within configured search distance.",
}  #: GRBL 1.1's ``ALARM:N`` codes (grbl's doc/csv/alarm_codes_en_US.csv)

POSITION_LOST_ALARMS = frozenset({1, 3, 6, 7, 8, 9, 10})  #: alarms after which GRBL advises re-homing

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)")  # GRBL's read_float(): no exponent, one '.'
_STATUS = re.compile(r"<([A-Za-z]+(?::\d+)?)((?:\|[^|<>]*)*)>")
_MAX_LINE_NUMBER = 10_000_000  # gcode.c MAX_LINE_NUMBER
_MAX_TOOL_NUMBER = 255  # gcode.c MAX_TOOL_NUMBER
_N_COORDINATE_SYSTEM = 6  # settings.h
_MM_PER_INCH = 25.4
_AXES = "XYZ"
_OFFSET_OF_AXIS = {"X": "I", "Y": "J", "Z": "K"}
_PLANE_AXES = {17: ("X", "Y"), 18: ("Z", "X"), 19: ("Y", "Z")}  # (axis_0, axis_1) of G17/G18/G19


class GcodeError(ValueError):
    """A line of a cut job that GRBL must not be sent; names the line (1-based) and why.

    ``code`` is the ``error:N`` GRBL would answer the line with, or None where the driver refuses
    a line GRBL would take (a realtime character, a ``$`` command, a probing cycle...).
    """

    def __init__(self, line_number: int, line: object, reason: str, code: int | None = None) -> None:
        """Describe what is wrong with ``line``, the ``line_number``-th of the job."""
        super().__init__(f"line {line_number} {line!r}: {reason}")
        self.line_number = line_number
        self.line = line
        self.reason = reason
        self.code = code


@dataclass
class GcodeState:
    """GRBL's parser modes that decide whether a later line is valid, as a job's own lines tell them.

    The defaults are GRBL's state after a reset or power-up: ``G0 G17 G21 G90 G94``, no feed
    rate (``F0``: a ``G1`` before any ``F`` gets ``error:22``). Positions are the tool's work
    position in mm, None where the job has not said where the tool is (at the start, and after
    anything that moves the work frame or the tool to a stored place): arcs whose start point is
    unknown are checked only for what needs no position.
    """

    motion: str = "G0"  #: G0, G1, G2, G3, G38.2-G38.5 or G80
    plane: int = 17  #: G17, G18 or G19
    inches: bool = False  #: G20 (True) or G21
    incremental: bool = False  #: G91 (True) or G90
    inverse_time: bool = False  #: G93 (True) or G94
    feed: float = 0.0  #: the feed rate GRBL holds (mm/min in G94); 0 means undefined
    position: tuple[float | None, float | None, float | None] = (None, None, None)  #: work X, Y, Z (mm)


class _Refused(Exception):  # noqa: N818 - internal: the checker's way out of a block
    def __init__(self, code: int | None, detail: str) -> None:
        super().__init__(detail)
        self.code = code
        self.detail = detail


@dataclass
class _Block:
    """One block's words after GRBL's parsing step 2 (modal commands and value words)."""

    words: list[tuple[str, float, str]]
    groups: dict[str, str] = field(default_factory=dict)  # modal group -> the word that set it
    motion: str | None = None
    non_modal: str | None = None
    axis_command: str | None = None  # "non_modal", "motion" or "tool_length"
    axis_word: str = ""  # the word that set axis_command
    plane: int | None = None
    inches: bool | None = None
    incremental: bool | None = None
    inverse_time: bool | None = None
    tool_length: str | None = None  # "cancel" (G49) or "dynamic" (G43.1)
    flow: int | None = None  # M0, M1, M2 or M30
    values: dict[str, float] = field(default_factory=dict)


def _strip_comments(text: str, number: int) -> str:
    out: list[str] = []
    depth = 0
    for ch in text:
        if ch == ";" and depth == 0:
            break
        if ch == "(":
            if depth:
                raise GcodeError(number, text, "nested '(' in a comment")
            depth = 1
        elif ch == ")":
            if not depth:
                raise GcodeError(number, text, "')' without '('")
            depth = 0
        elif not depth:
            out.append(ch)
    if depth:
        raise GcodeError(number, text, "comment '(' is not closed")
    return "".join(out).strip()


def _split_words(compact: str) -> list[tuple[str, float, str]]:
    """GRBL's word loop: a letter A-Z, then a number as ``read_float()`` reads it (``error:1``/``error:2``)."""
    words: list[tuple[str, float, str]] = []
    i = 0
    while i < len(compact):
        letter = compact[i]
        if not "A" <= letter <= "Z":
            raise _Refused(1, f"{compact[i:]!r} does not start with a word letter")
        number = _NUMBER.match(compact, i + 1)
        if number is None:
            raise _Refused(2, f"{letter} is not followed by a number")
        words.append((letter, float(number.group(0)), compact[i : number.end()]))
        i = number.end()
    return words


def _code_parts(value: float, word: str, letter: str) -> tuple[int, int]:
    """The integer part and GRBL's 'mantissa' (hundredths) of a G or M number."""
    if not 0 <= value < 256:  # GRBL keeps the number in a uint8
        raise _Refused(20, f"{word} is not a {letter} code GRBL supports")
    integer = math.trunc(value)
    return integer, math.floor(100 * (value - integer) + 0.5)


def _modal(block: _Block, group: str, word: str) -> None:
    if group in block.groups:
        raise _Refused(21, f"{block.groups[group]} and {word} are both in the {group} modal group")
    block.groups[group] = word


def _axis_command(block: _Block, kind: str, word: str) -> None:
    if block.axis_command is not None:
        raise _Refused(24, f"{block.axis_word} and {word} both use the axis words")
    block.axis_command, block.axis_word = kind, word


def _g_word(block: _Block, value: float, word: str) -> None:
    """One G word, in the order of the checks of ``gc_execute_line()``'s step 2."""
    number, mantissa = _code_parts(value, word, "G")
    unsupported = f"{word} is not a G code GRBL supports"
    if number in (10, 28, 30, 92, 4, 53):
        if number in (10, 28, 30, 92) and mantissa == 0:
            _axis_command(block, "non_modal", word)
        group = "non-modal"
        block.non_modal = f"G{number}"
        if number in (28, 30, 92):
            if mantissa not in (0, 10):
                raise _Refused(20, unsupported)
            block.non_modal += ".1" if mantissa else ""
            mantissa = 0
    elif number in (0, 1, 2, 3, 38, 80):
        if number != 80:
            _axis_command(block, "motion", word)
        group = "motion"
        block.motion = f"G{number}"
        if number == 38:
            if mantissa not in (20, 30, 40, 50):
                raise _Refused(20, unsupported)
            block.motion += f".{mantissa // 10}"
            mantissa = 0
    elif number in (17, 18, 19):
        group, block.plane = "plane", number
    elif number in (90, 91):
        if mantissa == 0:
            group, block.incremental = "distance", number == 91
        else:
            group = "arc distance"
            if mantissa != 10 or number == 90:
                raise _Refused(20, f"{unsupported} (only G91.1 of the arc distance modes)")
            mantissa = 0
    elif number in (93, 94):
        group, block.inverse_time = "feed rate mode", number == 93
    elif number in (20, 21):
        group, block.inches = "units", number == 20
    elif number == 40:
        group = "cutter compensation"
    elif number in (43, 49):
        group = "tool length"
        _axis_command(block, "tool_length", word)
        if number == 49:
            block.tool_length = "cancel"
        elif mantissa == 10:
            block.tool_length = "dynamic"
        else:
            raise _Refused(20, f"{unsupported} (of tool length offsets only G43.1 and G49)")
        mantissa = 0
    elif 54 <= number <= 59:
        group = "coordinate system"
    elif number == 61:
        group = "control mode"
        if mantissa != 0:
            raise _Refused(20, unsupported)
    else:
        raise _Refused(20, unsupported)
    if mantissa > 0:
        raise _Refused(23, f"{word}: G{number} takes no decimals")
    _modal(block, group, word)


def _m_word(block: _Block, value: float, word: str) -> None:
    """One M word, as ``gc_execute_line()`` checks it (stock build: no M7, no M56)."""
    number, mantissa = _code_parts(value, word, "M")
    if mantissa > 0:
        raise _Refused(23, f"{word}: M codes take no decimals")
    if number in (0, 1, 2, 30):
        group, block.flow = "stopping", number
    elif number in (3, 4, 5):
        group = "spindle"
    elif number in (8, 9):
        group = "coolant"
    elif number == 7:
        raise _Refused(20, "M7 (mist coolant) is compiled out of stock GRBL 1.1h (ENABLE_M7)")
    elif number == 56:
        raise _Refused(20, "M56 (parking override) is compiled out of stock GRBL 1.1h")
    else:
        raise _Refused(20, f"{word} is not an M code GRBL supports")
    _modal(block, group, word)


def _value_word(block: _Block, letter: str, value: float, word: str) -> None:
    if letter == "T" and value > _MAX_TOOL_NUMBER:
        raise _Refused(38, f"{word}: tool numbers go up to {_MAX_TOOL_NUMBER}")
    if letter not in "FIJKLNPRSTXYZ":
        raise _Refused(20, f"{letter!r} is not a word GRBL knows (it has the axes X, Y and Z)")
    if letter in block.values:
        raise _Refused(25, f"{letter} is given twice")
    if letter in "FNPTS" and value < 0:
        raise _Refused(4, f"{word}: {letter} cannot be negative")
    block.values[letter] = float(math.trunc(value)) if letter in "LN" else value


def _check_block(compact: str, state: GcodeState) -> tuple[GcodeState, bool]:
    """GRBL's error checks of one block (``gc_execute_line()`` steps 2 and 3), in its order.

    ``compact`` is the line upper-cased without spaces or comments. Returns the state after the
    block and whether the block dwells (``G4``); raises :class:`_Refused`.
    """
    block = _Block(_split_words(compact))
    for letter, value, word in block.words:
        if letter == "G":
            _g_word(block, value, word)
        elif letter == "M":
            _m_word(block, value, word)
        else:
            _value_word(block, letter, value, word)
    values = block.values
    axis_words = [a for a in _AXES if a in values]
    axis_command = block.axis_command
    if axis_words and axis_command is None:
        axis_command = "motion"  # axis words alone move in the modal motion mode
    if values.get("N", 0.0) > _MAX_LINE_NUMBER:
        raise _Refused(27, f"line numbers go up to {_MAX_LINE_NUMBER}")
    motion = block.motion or state.motion
    plane = block.plane or state.plane
    inches = state.inches if block.inches is None else block.inches
    incremental = state.incremental if block.incremental is None else block.incremental
    inverse_time = state.inverse_time if block.inverse_time is None else block.inverse_time
    scale = _MM_PER_INCH if inches else 1.0
    if inverse_time:
        if axis_command == "motion" and motion not in ("G0", "G80") and "F" not in values:
            raise _Refused(22, f"in inverse time mode (G93) every {motion} needs its own F")
        feed = values.get("F", 0.0)
    elif not state.inverse_time:
        feed = values["F"] * scale if "F" in values else state.feed
    else:  # leaving G93 for G94: the feed rate is undefined unless this block sets it
        feed = values.get("F", 0.0)
    used: set[str] = set()
    if block.non_modal == "G4":
        if "P" not in values:
            raise _Refused(28, "G4 needs P, the dwell in seconds")
        used.add("P")
    axis_0, axis_1 = _PLANE_AXES[plane]
    if axis_command == "tool_length" and block.tool_length == "dynamic" and axis_words != ["Z"]:
        raise _Refused(37, "G43.1 takes a Z word and no other axis word")
    if block.non_modal == "G10":
        if not axis_words:
            raise _Refused(26, "G10 needs axis words")
        if "P" not in values and "L" not in values:
            raise _Refused(28, "G10 needs L and P")
        if math.trunc(values.get("P", 0.0)) > _N_COORDINATE_SYSTEM:
            raise _Refused(29, "G10 P goes up to 6 (G54-G59)")
        if values.get("L", 0.0) != 20 and (values.get("L", 0.0) != 2 or "R" in values):
            raise _Refused(20, "G10 takes L2 (without R) or L20")
        used |= {"L", "P"}
    elif block.non_modal == "G92":
        if not axis_words:
            raise _Refused(26, "G92 needs axis words")
    else:
        if block.non_modal in ("G28", "G30") and not axis_words:
            axis_command = None
        if block.non_modal == "G53" and motion not in ("G0", "G1"):
            raise _Refused(30, f"G53 moves only in G0 or G1, not {motion}")
    if motion == "G80":
        if axis_words:
            raise _Refused(31, "axis words while the motion mode is G80 (cancelled)")
    elif axis_command == "motion" and motion != "G0":
        if feed == 0:
            raise _Refused(22, f"{motion} needs a feed rate: an F above 0 on this line or an earlier one")
        moves = _deltas(block, state, axis_words, scale, incremental)
        if motion in ("G2", "G3"):
            used |= _check_arc(block, moves, axis_words, (axis_0, axis_1), scale, motion)
        elif motion.startswith("G38"):
            if not axis_words:
                raise _Refused(26, f"{motion} needs axis words")
            if all(d == 0 for d in moves):
                raise _Refused(33, f"{motion}: the target is the current position")
    used |= {"N", "F", "S", "T"}
    if axis_command is not None:
        used |= set(_AXES)
    unused = sorted(set(values) - used)
    if unused:
        raise _Refused(36, f"{', '.join(unused)} not used by any command in the block")
    if block.flow == 0:
        raise _Refused(None, "M0 pauses the job until a cycle start '~', which a cut job never sends")
    if block.motion is not None and block.motion.startswith("G38"):
        raise _Refused(None, f"{block.motion} is a probing cycle; the cutter has no probe")
    return _state_after(block, state, motion, plane, inches, incremental, inverse_time, feed, scale), (
        block.non_modal == "G4"
    )


def _deltas(
    block: _Block, state: GcodeState, axis_words: list[str], scale: float, incremental: bool
) -> list[float | None]:
    """The move of each axis in mm (None where the start or the frame is unknown)."""
    moves: list[float | None] = []
    frame_changes = "coordinate system" in block.groups or block.non_modal == "G53"
    for i, axis in enumerate(_AXES):
        if axis not in axis_words:
            moves.append(0.0)
        elif incremental and block.non_modal != "G53":
            moves.append(block.values[axis] * scale)
        else:
            start = state.position[i]
            moves.append(None if start is None or frame_changes else block.values[axis] * scale - start)
    return moves


def _check_arc(
    block: _Block,
    moves: list[float | None],
    axis_words: list[str],
    plane: tuple[str, str],
    scale: float,
    motion: str,
) -> set[str]:
    """GRBL's G2/G3 checks (radius or offset format); returns the words the arc uses."""
    values = block.values
    if not axis_words:
        raise _Refused(26, f"{motion} needs axis words")
    if plane[0] not in values and plane[1] not in values:
        raise _Refused(32, f"{motion} needs an axis word in its plane ({plane[0]} or {plane[1]})")
    x, y = moves[_AXES.index(plane[0])], moves[_AXES.index(plane[1])]
    if "R" in values:
        if all(d == 0 for d in moves):
            raise _Refused(33, f"{motion}: the arc ends where it starts")
        radius = values["R"] * scale
        if x is not None and y is not None and 4.0 * radius * radius - x * x - y * y < 0:
            raise _Refused(34, f"{motion}: R{values['R']:g} is shorter than half the chord")
        return {"R"}
    offsets = (_OFFSET_OF_AXIS[plane[0]], _OFFSET_OF_AXIS[plane[1]])
    if offsets[0] not in values and offsets[1] not in values:
        raise _Refused(35, f"{motion} needs R or an offset in its plane ({offsets[0]} or {offsets[1]})")
    if x is not None and y is not None:
        i, j = values.get(offsets[0], 0.0) * scale, values.get(offsets[1], 0.0) * scale
        radius = math.hypot(i, j)
        delta_r = abs(math.hypot(x - i, y - j) - radius)
        if delta_r > 0.005 and (delta_r > 0.5 or delta_r > 0.001 * radius):
            raise _Refused(33, f"{motion}: the end point is {delta_r:.3f} mm off the arc's circle")
    return {"I", "J", "K"}


def _state_after(
    block: _Block,
    state: GcodeState,
    motion: str,
    plane: int,
    inches: bool,
    incremental: bool,
    inverse_time: bool,
    feed: float,
    scale: float,
) -> GcodeState:
    position = list(state.position)
    frame_moves = ("G10", "G28", "G30", "G92", "G92.1")
    if (
        block.non_modal in frame_moves
        or "coordinate system" in block.groups
        or block.axis_command == "tool_length"
    ):
        position = [None, None, None]
    elif motion != "G80" and (block.axis_command == "motion" or block.axis_command is None):
        for i, axis in enumerate(_AXES):
            if axis not in block.values:
                continue
            if block.non_modal == "G53" or motion.startswith("G38"):
                position[i] = None
            elif incremental:
                start = position[i]
                position[i] = None if start is None else start + block.values[axis] * scale
            else:
                position[i] = block.values[axis] * scale
    if block.flow in (2, 30):  # program end: GRBL's reset of some modes, and G54 reloaded
        motion, plane, incremental, inverse_time = "G1", 17, False, False
        position = [None, None, None]
    return GcodeState(
        motion, plane, inches, incremental, inverse_time, feed, (position[0], position[1], position[2])
    )


def _check_line(text: str, number: int, state: GcodeState) -> tuple[str, bool]:
    """The line as it will be sent and whether it dwells; updates ``state``; raises :class:`GcodeError`."""
    if not isinstance(text, str):
        raise GcodeError(number, text, f"not a string but {type(text).__name__}")
    for ch in text:
        if ch in "\r\n":
            raise GcodeError(number, text, "contains a line break; pass one line per item")
        if not (" " <= ch <= "~") and ch != "\t":
            raise GcodeError(number, text, f"character {ch!r} (U+{ord(ch):04X}) is not printable ASCII")
    line = _strip_comments(text, number)
    if not line:
        return "", False
    for ch, what in REALTIME_CHARS.items():
        if ch in line:
            raise GcodeError(number, text, f"{ch!r} is GRBL's realtime {what} command and would act at once")
    if line.startswith("$"):
        raise GcodeError(number, text, "'$' system commands are not part of a cut job")
    if "/" in line:
        raise GcodeError(number, text, "'/' (block delete) is ignored by GRBL: the line would run anyway")
    compact = re.sub(r"\s+", "", line).upper()
    try:
        if len(compact) > MAX_LINE_CHARS:
            raise _Refused(11, f"{len(compact)} characters; GRBL's line buffer holds {MAX_LINE_CHARS}")
        after, dwell = _check_block(compact, state)
    except _Refused as refused:
        if refused.code is None:
            raise GcodeError(number, text, refused.detail) from None
        code = refused.code
        reason = f"GRBL would answer error:{code} ({ERROR_NAMES[code]}): {refused.detail}"
        raise GcodeError(number, text, reason, code) from None
    for name in GcodeState.__dataclass_fields__:
        setattr(state, name, getattr(after, name))
    return line, dwell


def check_gcode_line(text: str, number: int = 1, state: GcodeState | None = None) -> str:
    """The line as it will be sent (comments and outer spaces dropped; ``""`` if nothing is left).

    ``state`` is GRBL's parser state before the line (GRBL's reset state if None) and is updated
    when the line passes. Raises :class:`GcodeError` if GRBL would refuse the line (its
    ``code`` is the ``error:N`` GRBL would answer) or act on part of it at once.
    """
    return _check_line(text, number, GcodeState() if state is None else state)[0]


def _prepare(lines: Sequence[str], start: GcodeState | None = None) -> list[tuple[int, str, bool]]:
    if isinstance(lines, str):
        raise GcodeError(1, lines[:40], "pass a list of lines, not one string")
    state = GcodeState() if start is None else start
    job: list[tuple[int, str, bool]] = []
    for number, text in enumerate(lines, 1):
        sent, dwell = _check_line(text, number, state)
        if sent:
            job.append((number, sent, dwell))
    if not job:
        raise GcodeError(len(lines), "", "the job has no G-code to send")
    return job


def prepare_gcode(lines: Sequence[str], start: GcodeState | None = None) -> list[tuple[int, str]]:
    """Check a whole job; return ``(line number, line to send)`` for each line with G-code in it.

    The job is checked from ``start`` (GRBL's reset state if None), line after line, the way
    GRBL's parser would take it. Comment-only and blank lines are dropped (GRBL would only
    answer ``ok``). Raises :class:`GcodeError` for the first bad line, or if no line has G-code.
    """
    return [(number, line) for number, line, _ in _prepare(lines, start)]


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


class GrblCutter:
    """A GRBL drag-knife cutter on one serial port.

    Constructing it touches nothing; :meth:`open` connects (blocking for ``wake_delay_s`` and a
    status reply); :meth:`cut`, :meth:`status` and :meth:`recover` return handles at once. One
    job (or recovery) at a time.
    """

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
        self.port = port
        self.baud = baud
        self.name = name
        self.wake_delay_s = wake_delay_s
        self.reply_timeout_s = reply_timeout_s
        self.status_interval_s = status_interval_s
        self.hold_timeout_s = hold_timeout_s
        self.read_timeout_s = read_timeout_s
        self.reset_timeout_s = reset_timeout_s
        self.homing = homing
        self.homing_timeout_s = homing_timeout_s
        self.version: str | None = None  #: the newest banner's ``Grbl 1.1h`` (None until one is seen)
        self.messages: deque[str] = deque(maxlen=50)  #: GRBL's ``[MSG:...]`` and other feedback lines
        self.work_offset: tuple[float, ...] | None = None  #: the newest ``WCO`` GRBL reported (mm)
        self._serial: serial.SerialBase | None = None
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
        try:
            port = serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceFault("cutter_disconnected", self.name, f"cannot open {self.port}: {exc}") from exc
        try:
            port.write(b"\r\n\r\n")
            port.flush()
            time.sleep(self.wake_delay_s)
            woken = port.read(port.in_waiting)
        except (serial.SerialException, OSError) as exc:
            port.close()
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
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def __enter__(self) -> GrblCutter:
        """Open on entering a ``with`` block."""
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close on leaving it."""
        self.close()

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close`."""
        return self._serial is not None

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
            job = _prepare(gcode_lines)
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
