"""The emulated GRBL 1.1h, checked line by line against what the stock firmware answers.

The expected answers are read off grbl 1.1h's source (``protocol.c``, ``system.c``,
``report.c``, ``limits.c``, ``motion_control.c``): these tests keep the emulator that the driver
tests run against honest.
"""

from __future__ import annotations

import contextlib

import pytest
import serial

from cell.drivers.grbl_cutter import parse_status_report
from cell.emulators.grbl import BANNER, GrblFirmware
from tests.grbl_terminal import GrblTerminal
from tests.helpers import ManualClock, wait_until

pytestmark = pytest.mark.device_emulators

UNLOCK = "[MSG:'$H'|'$X' to unlock]"


def firmware_clock() -> ManualClock:
    """A manual clock the firmware reads once per turn of its loop (its thread ``grbl-firmware``)."""
    return ManualClock("grbl-firmware")


@contextlib.contextmanager
def grbl_terminal(**firmware):
    grbl = GrblFirmware(**firmware)
    with GrblTerminal(grbl) as term, grbl:  # the port is open before the firmware boots
        yield grbl, term


def reset(term: GrblTerminal, last: str = UNLOCK) -> list[str]:
    """Soft reset, and what came up to the line starting with ``last`` (the banner's or the lock's)."""
    term.write(b"\x18")
    return term.read_until(last)


def said_after(grbl: GrblFirmware, count: int) -> list[str]:
    return grbl.said_so_far()[count:]


def test_it_boots_with_grbls_banner_and_answers_idle():
    clock = firmware_clock()
    with grbl_terminal(clock=clock) as (grbl, term):
        assert term.read_until("Grbl ") == [BANNER]
        clock.settle()
        assert grbl.said_so_far() == ["", BANNER]  # nothing more: not locked
        assert term.status().startswith("<Idle|MPos:0.000,0.000,0.000|FS:0,0")


def test_with_homing_enabled_it_boots_locked_and_only_unlock_or_homing_frees_it():
    clock = firmware_clock()
    with grbl_terminal(homing=True, homing_s=0.1, clock=clock) as (grbl, term):
        assert term.read_until(UNLOCK) == [BANNER, UNLOCK]
        assert term.status().startswith("<Alarm|")
        assert term.send("G0 X1") == ["error:9"]  # G-code lock
        assert term.send("") == ["ok"]  # an empty line is still answered
        assert term.send("$X") == ["[MSG:Caution: Unlocked]", "ok"]
        assert term.status().startswith("<Idle|")
        assert term.send("$X") == ["ok"]  # no effect when not locked
        assert term.send("G0 X1") == ["ok"]
        term.wait_until_still()
        term.write(b"$H\n")
        wait_until(lambda: grbl.state == "Home")
        said, asked = len(grbl.said_so_far()), len(grbl.realtime_received())
        term.write(b"?")  # GRBL has no time for status reports while it homes...
        wait_until(lambda: grbl.realtime_received()[asked:] == ["?"])
        clock.advance(0.1 - 0.001)
        clock.settle()
        assert grbl.state == "Home" and said_after(grbl, said) == []  # homing_s is not over yet
        clock.advance(0.002)
        report, ok = term.read_until(("ok", "error:"))
        assert report.startswith("<Home|") and ok == "ok"  # ...it sends the one asked for at the end
        assert term.status().startswith("<Idle|MPos:-1.000,-1.000,-1.000")  # homed, pulled off 1 mm
        assert grbl.state == "Idle"


def test_homing_needs_homing_enabled_and_an_idle_or_locked_machine():
    with grbl_terminal(motion_s=0.3, clock=firmware_clock()) as (_, term):  # no time passes: it moves on
        term.read_until("Grbl ")
        assert term.send("$H") == ["error:5"]  # setting disabled
        assert term.send("$Q") == ["error:2"]  # a setting number was expected
        assert term.send("$XY") == ["error:3"]
        assert term.send("G0 X5") == ["ok"]
        assert term.send("$H") == ["error:8"]  # not idle: it is still moving
        assert term.send("$Q") == ["error:8"]  # the idle check comes first


def test_build_info_is_each_emulators_own_and_dollar_i_equals_stores_it_as_the_line_reader_left_it():
    with grbl_terminal() as (grbl, term), grbl_terminal() as (other, _):
        term.read_until("Grbl ")
        number = grbl.port.rsplit("/", 1)[1]
        assert term.send("$I") == [f"[VER:1.1h.20190830:GRBLEMU{number:0>3}]", "[OPT:V,15,128]", "ok"]
        assert other.build_info != grbl.build_info  # two boards, two EEPROMs
        assert term.send("$I=cutter two") == ["ok"]  # upper-cased, spaces dropped
        assert term.reset()[-1] == BANNER  # kept in EEPROM through a reset
        assert term.send("$I") == ["[VER:1.1h.20190830:CUTTERTWO]", "[OPT:V,15,128]", "ok"]
        assert term.send("$IX") == ["error:3"]  # '=' expected
        assert term.send("G0 X5") == ["ok"]
    with grbl_terminal(motion_s=0.3, build_info="", clock=firmware_clock()) as (_, term):
        term.read_until("Grbl ")
        assert term.send("$I") == ["[VER:1.1h.20190830:]", "[OPT:V,15,128]", "ok"]  # a fresh EEPROM
        assert term.send("G0 X5") == ["ok"]
        assert term.send("$I") == ["error:8"]  # [IDLE/ALARM] only


def test_a_cable_pulled_as_a_line_arrives_leaves_that_line_unanswered_and_the_port_dead():
    with grbl_terminal(unplug_from_line=2) as (grbl, term):
        term.read_until("Grbl ")
        assert term.send("G0 X1") == ["ok"]
        term.write(b"G0 X2\n")
        # the host's read fails: pyserial says "disconnected", or EIO if the pty closed mid-ioctl
        with pytest.raises((serial.SerialException, OSError), match="disconnected|Input/output error"):
            term.read_until("ok")
        assert grbl.received() == ["G0 X1", "G0 X2"]  # ...with the line received, never answered
        assert grbl.said_so_far()[-1] == "ok"  # nothing after the first line's ok went out


def test_a_failed_homing_cycle_alarms_and_resets():
    with grbl_terminal(homing=True, homing_fails=9) as (_, term):
        term.read_until(UNLOCK)
        assert term.send("$H") == ["ALARM:9", "ok"]
        assert term.read_until(UNLOCK) == [BANNER, UNLOCK]


def test_after_a_soft_limit_it_answers_nothing_until_a_soft_reset():
    offset = (-100.0, -100.0, -50.0)  # work zero inside the machine space [-travel, 0]
    clock = firmware_clock()
    with grbl_terminal(
        homing=True, soft_limits=True, max_travel_mm=(150.0, 150.0, 60.0), work_offset=offset, clock=clock
    ) as (grbl, term):
        term.read_until(UNLOCK)
        assert term.send("$X")[-1] == "ok"
        assert term.send("G0 X10") == ["ok"]  # machine X -90
        term.wait_until_still()
        term.write(b"G0 X150\n")  # machine X +50: beyond travel
        assert term.read_until(("ok", "error:", "[MSG:Reset")) == ["ALARM:2", "[MSG:Reset to continue]"]
        said = len(grbl.said_so_far())
        term.write(b"?")
        term.write(b"G0 X1\n")
        wait_until(lambda: grbl.received()[-1] == "G0 X1")  # both arrived, '?' first
        clock.settle()
        assert said_after(grbl, said) == []  # not even a status report
        assert reset(term) == ["ok", BANNER, UNLOCK]  # the blocked line returns, then the reset
        report = parse_status_report(term.status())
        assert report.state == "Alarm" and report.mpos == (-90.0, 0.0, 0.0)  # position retained
        assert grbl.alarm_log == [2]


def test_a_hard_limit_locks_after_the_line_was_planned():
    clock = firmware_clock()
    with grbl_terminal(alarms={2: 1}, clock=clock) as (grbl, term):
        term.read_until("Grbl ")
        assert term.send("G0 X1") == ["ok"]
        term.write(b"G0 X2\n")
        assert term.read_until("[MSG:Reset") == ["ok", "ALARM:1", "[MSG:Reset to continue]"]
        said, asked = len(grbl.said_so_far()), len(grbl.realtime_received())
        term.write(b"?")
        wait_until(lambda: grbl.realtime_received()[asked:] == ["?"])
        clock.settle()
        assert said_after(grbl, said) == []
        assert reset(term) == [BANNER, UNLOCK]


def test_a_reset_while_moving_is_alarm_3_and_a_reset_after_a_hold_is_not():
    clock = firmware_clock()
    with grbl_terminal(motion_s=0.5, hold_s=0.05, clock=clock) as (grbl, term):
        term.read_until("Grbl ")
        assert term.send("G0 X10") == ["ok"]
        assert term.status().startswith("<Run|")  # the clock stands still: the move goes on
        assert reset(term) == ["ALARM:3", BANNER, UNLOCK]  # position lost
        assert term.send("$X")[-1] == "ok"
        assert term.send("G0 X20") == ["ok"]
        term.write(b"!")
        assert term.status().startswith("<Hold:1|")  # decelerating
        clock.advance(0.05 - 0.001)
        clock.settle()
        assert term.status().startswith("<Hold:1|")  # for all of hold_s...
        clock.advance(0.002)
        clock.settle()
        assert term.status().startswith("<Hold:0|")  # ...then the hold is complete: position kept
        assert reset(term, "Grbl ") == [BANNER]
        clock.settle()
        assert grbl.said_so_far()[-1] == BANNER  # no alarm, no lock
        assert term.status().startswith("<Idle|")
        assert grbl.alarm_log == [3]


def test_a_line_cut_short_by_a_reset_still_gets_its_ok_before_the_banner():
    clock = firmware_clock()
    with grbl_terminal(slow_lines={1: 5.0}, clock=clock) as (grbl, term):
        term.read_until("Grbl ")
        said = len(grbl.said_so_far())
        term.write(b"G0 X10\n")  # a full planner: no ok yet, the machine runs
        wait_until(lambda: grbl.received() == ["G0 X10"])
        clock.settle()
        assert said_after(grbl, said) == [] and grbl.state == "Run"
        assert reset(term) == ["ALARM:3", "ok", BANNER, UNLOCK]


def test_m2_answers_only_after_the_motion_ends():
    clock = firmware_clock()
    with grbl_terminal(motion_s=0.25, clock=clock) as (grbl, term):
        term.read_until("Grbl ")
        assert term.send("G1 X10 F100") == ["ok"]  # in the planner
        said = len(grbl.said_so_far())
        term.write(b"M2\n")
        wait_until(lambda: grbl.received()[-1] == "M2")
        clock.advance(0.25 - 0.001)
        clock.settle()
        assert said_after(grbl, said) == [] and grbl.state == "Run"  # the motion is not over
        clock.advance(0.002)
        assert term.read_until(("ok", "error:")) == ["[MSG:Pgm End]", "ok"]
        assert term.status().startswith("<Idle|")
        assert term.send("$G") == ["[GC:G1 G54 G17 G21 G90 G94 M5 M9 T0 F100 S0]", "ok"]  # M2 resets modes


def test_a_dwell_waits_for_the_motion_then_stays_idle():
    clock = firmware_clock()
    with grbl_terminal(motion_s=0.1, clock=clock) as (grbl, term):
        term.read_until("Grbl ")
        assert term.send("G0 X5") == ["ok"]
        said = len(grbl.said_so_far())
        term.write(b"G4 P0.2\n")
        wait_until(lambda: grbl.received()[-1] == "G4 P0.2")
        clock.advance(0.1 - 0.001)
        clock.settle()
        assert term.status().startswith("<Run|")  # the motion goes on; the dwell has not begun
        clock.advance(0.002)
        clock.settle()
        assert term.status().startswith("<Idle|")  # the move is done, the dwell goes on
        clock.advance(0.2 - 0.003)  # 0.299 s after G4 came: a dwell begun then would be over
        clock.settle()
        assert term.status().startswith("<Idle|") and "ok" not in said_after(grbl, said)
        clock.advance(0.005)
        assert term.read_until(("ok", "error:")) == ["ok"]


def test_lines_wait_while_a_feed_hold_lasts():
    clock = firmware_clock()
    with grbl_terminal(clock=clock) as (grbl, term):
        term.read_until("Grbl ")
        term.write(b"!")
        assert term.status().startswith("<Hold:0|")  # a hold on a still machine is complete at once
        said = len(grbl.said_so_far())
        term.write(b"G0 X1\n")
        wait_until(lambda: grbl.received() == ["G0 X1"])
        clock.advance(1.0)  # however long it holds
        clock.settle()
        assert said_after(grbl, said) == [] and grbl.position == [0.0, 0.0, 0.0]
        term.write(b"~")
        assert term.read_until(("ok", "error:")) == ["ok"]


def test_status_reports_carry_wco_every_tenth_time_and_when_it_changes_and_pn_while_a_pin_is_active():
    with grbl_terminal(work_offset=(1.0, 2.0, 3.0)) as (grbl, term):
        term.read_until("Grbl ")
        reports = [term.status() for _ in range(12)]
        with_wco = [i for i, r in enumerate(reports) if "|WCO:" in r]
        with_ov = [i for i, r in enumerate(reports) if "|Ov:" in r]
        assert with_wco == [0, 10] and with_ov == [1, 11]
        assert reports[0] == "<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:1.000,2.000,3.000>"
        assert reports[1] == "<Idle|MPos:0.000,0.000,0.000|FS:0,0|Ov:100,100,100>"
        assert term.send("G92 X0") == ["ok"]  # X0 here: the offset now cancels X
        assert term.status().endswith("|WCO:0.000,2.000,3.000>")
        assert "|WCO:" not in term.status()
        grbl.pins = "ZX"
        assert parse_status_report(term.status()).pins == "XZ"  # in GRBL's order
        grbl.pins = ""
        assert "Pn:" not in term.status()
        assert term.send("M3 S500") == ["ok"]
        assert term.send("M8") == ["ok"]
        reports = [term.status() for _ in range(10)]
        assert any(r.endswith("|Ov:100,100,100|A:SF>") for r in reports)
        assert all("|FS:0,500" in r for r in reports)  # spindle at 500, nothing moving


def test_input_is_read_as_grbl_reads_it():
    with grbl_terminal() as (grbl, term):
        term.read_until("Grbl ")
        assert term.send("g0 x1 (a comment) y2 ; another") == ["ok"]
        assert parse_status_report(term.status()).mpos == (1.0, 2.0, 0.0)
        term.write(b"G0 X\xff3\r")  # bytes above 0x7F never reach the line; \r ends it too
        assert term.read_until(("ok", "error:")) == ["ok"]
        assert parse_status_report(term.status()).mpos == (3.0, 2.0, 0.0)
        term.write(b"G0 X4.0011\n")  # positions are whole steps (250 per mm)
        assert term.read_until("ok") == ["ok"]
        assert parse_status_report(term.status()).mpos == (4.0, 2.0, 0.0)
        assert grbl.received()[-1] == "G0 X4.0011"
