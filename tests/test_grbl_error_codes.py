"""GRBL 1.1h's ``error:N`` codes: what the emulated firmware answers, and what the driver's check predicts.

Each case is a line, the lines before it (after a soft reset, from machine position 0,0,0), and
the code stock grbl 1.1h answers it with, read off ``gcode.c``/``protocol.c`` (0 is ``ok``).
The emulator is checked line by line over its pty; the driver's :func:`check_gcode_line` must
refuse exactly the lines the firmware refuses, with the same code, so a job GRBL would stop
halfway through is refused before the knife moves.
"""

from __future__ import annotations

import pytest

from cell.drivers.grbl_gcode import GcodeError, GcodeState, check_gcode_line, prepare_gcode
from cell.emulators.grbl import GrblFirmware
from tests.grbl_terminal import GrblTerminal

pytestmark = pytest.mark.device_emulators

# (lines before, the line, the code GRBL answers it with)
CASES: list[tuple[tuple[str, ...], str, int]] = [
    # accepted, as GRBL upper-cases and drops spaces
    ((), "g1 x10 f100", 0),
    ((), "G1X10F100", 0),
    ((), "G1 X 1 0 F1 00", 0),
    ((), "G0 X1 Y2 Z3", 0),
    ((), "G0", 0),
    (("F100",), "G1", 0),
    ((), "G21 G90 G17 G94 G54 G40 G49 G61 G91.1", 0),
    ((), "M3 S100", 0),
    ((), "M1", 0),
    ((), "M8", 0),
    ((), "G4 P0.01", 0),
    ((), "N10 G0 X1", 0),
    ((), "T5", 0),
    ((), "G2 X10 Y0 R5 F100", 0),
    ((), "G2 X10 Y0 I5 F100", 0),
    ((), "G3 X0 Y10 J5 F100", 0),
    ((), "G18 G2 X10 Z0 I5 F100", 0),
    ((), "G10 L2 P1 X0", 0),
    ((), "G10 L20 P0 X0", 0),
    ((), "G92 X0", 0),
    ((), "G92.1", 0),
    ((), "G28", 0),
    ((), "G28.1", 0),
    ((), "G43.1 Z1", 0),
    ((), "G49.1", 0),  # G49's decimals are dropped, not refused (gcode.c)
    ((), "G53 G0 X0", 0),
    ((), "G93 G1 X1 F10", 0),
    ((), "M2", 0),
    # 1 expected command letter, 2 bad number format
    ((), "#5", 1),
    ((), "G1 X1.2.3", 1),
    ((), "%", 1),
    ((), "G1 X", 2),
    ((), "G1 X-", 2),
    ((), "G0 X.", 2),
    ((), "hello", 2),
    ((), "G0 X1E3", 20),  # no exponent: X1, then E, a letter GRBL does not know
    # 4 negative value
    ((), "G1 X1 F-1", 4),
    ((), "S-100", 4),
    ((), "G4 P-1", 4),
    ((), "N-1", 4),
    ((), "T-1", 4),
    # 11 line overflow (79 characters, spaces not counted)
    ((), "G0 X" + "1" * 76, 0),
    ((), "G0 X" + "1" * 77, 11),
    ((), "G0 X1" + " " * 100, 0),
    # 20 unsupported command
    ((), "G5", 20),
    ((), "M6", 20),
    ((), "M7", 20),
    ((), "M56", 20),
    ((), "G1 Q5", 20),
    ((), "A1", 20),
    ((), "G38.1 X1", 20),
    ((), "G43 Z1", 20),
    ((), "G90.1", 20),
    ((), "G91.2", 20),
    ((), "G61.1", 20),
    ((), "G28.2", 20),
    ((), "G64", 20),
    ((), "G10 L3 P1 X0", 20),
    ((), "G10 L2 P1 R1 X0", 20),
    # 21 modal group violation
    ((), "G17 G18", 21),
    ((), "G90 G91", 21),
    ((), "G20 G21", 21),
    ((), "G54 G55", 21),
    ((), "G93 G94", 21),
    ((), "G4 P1 G53", 21),
    ((), "G0 G80", 21),
    ((), "M3 M5", 21),
    ((), "M8 M9", 21),
    ((), "M2 M30", 21),
    # 22 undefined feed rate
    ((), "G1 X1", 22),
    ((), "G1", 22),
    ((), "G1 X1 F0", 22),
    ((), "F0", 0),  # F0 itself is no error: a feed move without a feed rate is
    ((), "G0 X1 F0", 0),  # and G0 needs none
    (("G1 F100",), "G1 X1 F0", 22),
    ((), "G2 X10 R5", 22),
    ((), "G93 G1 X1", 22),
    (("G93 G1 X1 F10",), "G1 X2", 22),  # inverse time: F on every feed move
    (("G93 G1 X1 F10",), "G94 G1 X2", 22),  # back to G94: the feed rate is undefined again
    (("G1 X1 F100",), "X2", 0),  # the feed rate and G1 carry over
    (("G1 X1 F100", "M2"), "X2", 0),  # M2 resets the motion mode to G1, not the feed rate
    # 23 command value not integer
    ((), "G1.5 X1", 23),
    ((), "M3.5", 23),
    ((), "G54.1", 23),
    ((), "G59.1", 23),
    ((), "G4.1 P1", 23),
    ((), "G17.1", 23),
    # 24 axis command conflict
    ((), "G0 G1 X1", 24),
    ((), "G1 G28 X1", 24),
    ((), "G10 G92 X1", 24),
    ((), "G43.1 G0 Z1", 24),
    # 25 word repeated
    ((), "G0 X1 X2", 25),
    ((), "F1 F2", 25),
    # 26 no axis words
    ((), "G2 F100", 26),
    ((), "G10 L2 P1", 26),
    ((), "G92", 26),
    ((), "G38.2 F10", 26),
    # 27 invalid line number, 28 value word missing, 29 unsupported coordinate system
    ((), "N10000001", 27),
    ((), "G4", 28),
    ((), "G10 X1", 28),
    ((), "G10 L2 P7 X0", 29),
    # 30 G53 invalid motion mode, 31 axis words exist
    ((), "G53 G2 X1 R5 F100", 30),
    ((), "G80 X1", 31),
    (("G80",), "X1", 31),
    # 32 no axis words in plane, 33 invalid target, 34 arc radius error, 35 no offsets in plane
    ((), "G2 Z1 R5 F100", 32),
    ((), "G19 G2 X1 R5 F100", 32),
    ((), "G2 X0 Y0 R5 F100", 33),
    ((), "G2 X10 Y0 I4 F100", 33),
    (("G0 X5",), "G2 X10 Y0 I5 F100", 33),  # the start point comes from the job's own move
    ((), "G38.2 X0 F10", 33),
    ((), "G2 X10 Y0 R4 F100", 34),
    (("G91",), "G2 X10 R4.9 F100", 34),  # incremental: the chord is known without a position
    ((), "G2 X10 Y10 F100", 35),
    ((), "G2 X10 K5 F100", 35),
    # 36 unused words, 37 G43 dynamic axis error, 38 max value exceeded
    ((), "L1", 36),
    ((), "P1", 36),
    ((), "G0 X1 I1", 36),
    ((), "G1 X1 F10 R5", 36),
    ((), "G2 X10 Y0 R5 I5 F100", 36),
    ((), "G43.1 X1", 37),
    ((), "G43.1", 37),
    ((), "G43.1 Z1 X1", 37),
    ((), "T256", 38),
]


@pytest.fixture(scope="module")
def terminal():
    grbl = GrblFirmware()
    with GrblTerminal(grbl) as term, grbl:
        term.read_until("Grbl ")
        yield term


def test_the_emulated_firmware_answers_each_line_with_grbls_code(terminal):
    wrong = []
    for before, line, code in CASES:
        terminal.reset(settle_s=0.0)
        assert terminal.send("G90 G0 X0 Y0 Z0")[-1] == "ok"  # every case starts from 0,0,0
        for earlier in before:
            assert terminal.send(earlier)[-1] == "ok", (before, earlier)
        answer = terminal.send(line)[-1]
        terminal.wait_until_still()  # a reset while moving would be ALARM:3
        if answer != ("ok" if code == 0 else f"error:{code}"):
            wrong.append((line, answer, code))
    assert wrong == []


def test_the_driver_refuses_exactly_the_lines_grbl_refuses_with_the_same_code():
    wrong = []
    for before, line, code in CASES:
        state = GcodeState(position=(0.0, 0.0, 0.0))
        for earlier in before:
            check_gcode_line(earlier, 1, state)
        try:
            check_gcode_line(line, len(before) + 1, state)
            got = 0
        except GcodeError as exc:
            got = exc.code
            assert f"error:{code}" in exc.reason, exc.reason
        if got != code:
            wrong.append((line, got, code))
    assert wrong == []


def test_a_job_is_checked_from_grbls_reset_state_where_the_start_point_is_unknown():
    # from an unknown position an arc's geometry cannot be judged, so only GRBL's other checks apply
    assert prepare_gcode(["G1 F100", "G2 X10 Y0 R4"]) == [(1, "G1 F100"), (2, "G2 X10 Y0 R4")]
    with pytest.raises(GcodeError) as caught:
        prepare_gcode(["G1 F100", "G0 X0 Y0", "G2 X10 Y0 R4"])  # once the job says where it is, it can
    assert caught.value.code == 34 and caught.value.line_number == 3
    with pytest.raises(GcodeError) as caught:
        prepare_gcode(["G21", "G0 X1", "G1 X2"])  # no F before the first feed move
    assert caught.value.code == 22 and "line 3 'G1 X2'" in str(caught.value)


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        ("M0", "cycle start"),  # GRBL would take it and wait for '~' forever
        ("G38.2 Z-5 F10", "probing"),
        ("/G0 X1", "block delete"),
        ("G0 X1)", "')' without '('"),
        ("$X", "system commands"),
        ("G0 X1 !", "feed hold"),
    ],
)
def test_lines_grbl_takes_but_a_cut_job_must_not_hold_are_refused_without_a_grbl_code(line, reason):
    with pytest.raises(GcodeError) as caught:
        check_gcode_line(line)
    assert caught.value.code is None
    assert reason in caught.value.reason
