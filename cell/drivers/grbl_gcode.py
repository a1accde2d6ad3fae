"""The G-code check of a GRBL cut job: each line as GRBL 1.1h's parser would take it.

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

The check runs on the job's own lines alone (no machine is asked), so a job is refused whole
before its first line is sent: :class:`~cell.drivers.grbl_cutter.GrblCutter` checks every job
with :func:`prepare_gcode_with_dwells` before it streams it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

from cell.drivers.grbl_codes import ERROR_NAMES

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

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)")  # GRBL's read_float(): no exponent, one '.'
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


def prepare_gcode_with_dwells(
    lines: Sequence[str], start: GcodeState | None = None
) -> list[tuple[int, str, bool]]:
    """:func:`prepare_gcode` with a third item per line: whether the line dwells (``G4``).

    The driver streams this: GRBL reports ``Idle`` while it dwells, which during a ``G4`` is
    progress, not the end of the line.
    """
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
    return [(number, line) for number, line, _ in prepare_gcode_with_dwells(lines, start)]
