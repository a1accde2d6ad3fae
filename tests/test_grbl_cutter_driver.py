"""The GRBL cutter driver against an emulated GRBL 1.1h on a real pseudo-terminal."""

from __future__ import annotations

import contextlib
import logging

import pytest

from cell.devices.clock import SimClock
from cell.devices.handles import DeviceFault, HandleState
from cell.drivers.grbl_cutter import UNLOCK_MESSAGE, GrblCutter, parse_status_report
from cell.drivers.grbl_gcode import GcodeError, prepare_gcode
from cell.emulators.grbl import GrblFirmware
from tests.helpers import wait_for, wait_until

pytestmark = pytest.mark.device_emulators

# a job shaped like cell.sheet.cut_pattern.to_gcode's: a long lower-case comment first, then moves
JOB = [
    "(PaperBot kirigami gripper: cut_length_mm 30.00, cut_spacing_mm 4.00, rows 5.00, margin_mm 6.00)",
    "G21",
    "G90",
    "G0 Z5.000",
    "(cut 1)",
    "G0 X10.000 Y12.000",
    "G1 Z-0.300 F300",
    "G1 X40.000 Y12.000 F1500",
    "",
    "G0 Z5.000",
    "G0 X0.000 Y0.000 ; home",
    "M2",
]
SENT = ["G21", "G90", "G0 Z5.000", "G0 X10.000 Y12.000", "G1 Z-0.300 F300", "G1 X40.000 Y12.000 F1500"]
SENT += ["G0 Z5.000", "G0 X0.000 Y0.000", "M2"]
PLAIN = ["G21", "G90", "G0 Z5", "G1 Z-0.3 F300", "G1 X20 Y5 F1500", "G1 X20 Y25", "G0 Z5", "M2"]


POLLS_PAST_REPLY_TIMEOUT = 12  # '?' polls, each >= status_interval_s (0.03 s) after the last: > 0.3 s


@contextlib.contextmanager
def grbl_and_cutter(reply_timeout_s: float = 1.0, homing: bool = False, **firmware):
    # a generous reply timeout where the test is not about it: a loaded machine can stall threads
    with GrblFirmware(**firmware) as grbl:
        cutter = GrblCutter(
            grbl.port,
            wake_delay_s=0.05,
            reply_timeout_s=reply_timeout_s,
            status_interval_s=0.03,
            hold_timeout_s=0.5,
            reset_timeout_s=1.0,
            homing=homing,
        )
        cutter.open()
        try:
            yield grbl, cutter
        finally:
            cutter.close()


def wait_until_received(grbl: GrblFirmware, n_lines: int) -> None:
    wait_until(lambda: len(grbl.received()) >= n_lines, f"{n_lines} lines not received")


def wait_for_polls(grbl: GrblFirmware, n: int) -> None:
    """Wait until the driver has asked for ``n`` more status reports (each a status interval after the last)."""
    asked = grbl.realtime_received().count("?")
    wait_until(lambda: grbl.realtime_received().count("?") >= asked + n, f"{n} more polls not seen")


def test_open_wakes_grbl_and_reads_its_status():
    with grbl_and_cutter() as (grbl, cutter):
        assert grbl.empty_lines == 4  # "\r\n\r\n": GRBL ends a line at each of \r and \n
        assert grbl.realtime_received() == ["?"]
        assert cutter.last_status.state == "Idle"
        assert cutter.last_status.mpos == (0.0, 0.0, 0.0)
        assert cutter.work_offset == (0.0, 0.0, 0.0)  # GRBL's first report after a boot carries WCO
        assert not cutter.locked and cutter.lock_reason is None


def test_a_job_streams_exactly_its_lines_in_order_and_ends_idle():
    with grbl_and_cutter(motion_s=0.02) as (grbl, cutter):
        handle = cutter.cut(JOB)
        assert handle.poll() is HandleState.PENDING  # returned at once
        assert wait_for(handle) is HandleState.DONE, handle.fault
        assert grbl.state == "Idle"  # done only once the machine stood still
        assert handle.result == len(SENT)
        assert handle.progress == 1.0
        assert grbl.received() == SENT
        assert "!" not in grbl.realtime_received() and "\x18" not in grbl.realtime_received()
        status = cutter.status()
        assert wait_for(status) is HandleState.DONE, status.fault
        assert status.result.idle and status.result.mpos == (0.0, 0.0, 5.0)


def test_progress_follows_the_acknowledged_lines():
    clock = SimClock(1000.0)  # line 4's 0.2 s pass only when the test says
    with grbl_and_cutter(slow_lines={4: 0.2}, clock=clock.now) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        wait_until_received(grbl, 4)
        assert handle.progress == pytest.approx(3 / len(PLAIN))
        clock.advance(0.2 + 0.001)
        assert wait_for(handle) is HandleState.DONE, handle.fault
        assert handle.progress == 1.0


def test_error_n_fails_the_job_naming_the_line_and_the_code():
    with grbl_and_cutter(errors={5: 20}) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.FAILED
        fault = handle.fault
        assert fault.kind == "cut_failed" and fault.device == "cutter"
        assert "line 5 'G1 X20 Y5 F1500'" in fault.message
        assert "error:20" in fault.message and "unsupported" in fault.message
        assert grbl.received() == PLAIN[:5]  # nothing after the failed line
        realtime = grbl.realtime_received()
        assert "!" in realtime and "\x18" in realtime and realtime.index("!") < realtime.index("\x18")


def test_alarm_fails_the_job():
    with grbl_and_cutter(alarms={3: 2}) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.FAILED
        assert handle.fault.kind == "cut_failed"
        assert "ALARM:2" in handle.fault.message and "line 3 'G0 Z5'" in handle.fault.message
        assert "soft limit" in handle.fault.message
        assert grbl.received() == PLAIN[:3]


def test_a_silent_cutter_times_out():
    with grbl_and_cutter(reply_timeout_s=0.3, silent_from_line=3) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.FAILED
        assert handle.fault.kind == "cutter_timeout"
        assert "line 3 'G0 Z5'" in handle.fault.message and "no reply for 0.3 s" in handle.fault.message
        # that it waits the whole hold_timeout_s for a hold it cannot see before the reset is the
        # next test's, told by the emulator's state (no ALARM:3), not by this test's wall clock
        assert grbl.received() == PLAIN[:3]
        realtime = grbl.realtime_received()
        assert "\x18" in realtime and realtime.index("!") < realtime.index("\x18")  # halted anyway


def test_a_timeout_halt_lets_a_silent_moving_machine_stop_before_the_reset():
    # the controller keeps moving but says nothing: a reset before the hold completed would be
    # ALARM:3 (position lost) and a lock; the hold takes 0.1 s here, the driver waits 0.5 s
    with grbl_and_cutter(reply_timeout_s=0.3, silent_from_line=4, motion_s=2.0, hold_s=0.1) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.FAILED and handle.fault.kind == "cutter_timeout"
        wait_until(lambda: grbl.resets == 1)
        assert grbl.alarm_log == []
        assert grbl.state == "Idle"


def test_a_long_move_is_no_timeout_while_grbl_reports_it_is_running():
    clock = SimClock(1000.0)  # line 5 runs (a full planner) until the test lets its 0.7 s pass
    with grbl_and_cutter(reply_timeout_s=0.3, slow_lines={5: 0.7}, clock=clock.now) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        wait_until_received(grbl, 5)
        wait_for_polls(grbl, POLLS_PAST_REPLY_TIMEOUT)  # longer than reply_timeout_s, but in Run
        assert handle.poll() is HandleState.PENDING and grbl.received() == PLAIN[:5]
        clock.advance(0.7 + 0.001)
        assert wait_for(handle) is HandleState.DONE, handle.fault
        assert grbl.received() == PLAIN


def test_cancel_sends_feed_hold_then_soft_reset():
    with grbl_and_cutter(slow_lines={4: 5.0}, hold_s=0.05) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        wait_until_received(grbl, 4)
        handle.cancel()
        assert handle.poll() is HandleState.CANCELLED
        wait_until(lambda: not cutter.busy)  # the halt is done
        realtime = grbl.realtime_received()
        assert realtime.index("!") < realtime.index("\x18")
        assert grbl.resets == 1
        assert cutter.version == "Grbl 1.1h"  # the banner GRBL answers a soft reset with
        assert grbl.state == "Idle"  # reset after the hold completed: no alarm, position kept
        assert grbl.received() == PLAIN[:4]  # nothing sent after the cancel
        again = cutter.cut(["G0 X1"])
        assert wait_for(again) is HandleState.DONE, again.fault


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ("g1 x10", "error:22"),  # lower case is fine (GRBL upper-cases), but no feed rate is set
        ("hello world", "error:2"),
        ("G1 X10 Y\u00e9", "not printable ASCII"),
        ("G1 X" + "1" * 80, "line buffer"),
        ("G1 X10!", "feed hold"),
        ("G1 X10 ?", "status report"),
        ("G5 X1", "error:20 (unsupported command): G5 is not a G code"),
        ("M6", "error:20 (unsupported command): M6 is not an M code"),
        ("M7", "error:20 (unsupported command): M7 (mist coolant) is compiled out"),
        ("M56", "error:20"),
        ("G1 Q5", "error:20 (unsupported command): 'Q' is not a word"),
        ("G1 X10 F0", "error:22 (undefined feed rate)"),
        ("G1 X10 F-100", "error:4 (negative value)"),
        ("G0 G1 X1", "error:24 (axis command conflict)"),
        ("G17 G18", "error:21 (modal group violation)"),
        ("G2 X10 Y10 F100", "error:35 (no offsets in plane)"),
        ("G2 F100", "error:26 (no axis words)"),
        ("G4", "error:28 (value word missing)"),
        ("G1 X1 F100 I2", "error:36 (unused words)"),
        ("M0", "cycle start"),
        ("$H", "system commands"),
        ("G1 X10 (unclosed", "not closed"),
        ("G1 X1\nG1 Y1", "line break"),
        ("G1 X1.2.3", "error:1 (expected command letter)"),
        ("G1 X", "error:2 (bad number format)"),
    ],
)
def test_invalid_gcode_is_refused_before_anything_is_sent(bad, reason):
    with grbl_and_cutter() as (grbl, cutter):
        handle = cutter.cut(["G21", "G90", bad, "G0 X0"])
        assert handle.state is HandleState.FAILED  # at once, not after a round trip
        assert handle.fault.kind == "cut_rejected"
        assert f"line 3 {bad!r}" in handle.fault.message
        assert reason in handle.fault.message
        status = cutter.status()  # a round trip to GRBL after the refusal: anything sent came first
        assert wait_for(status) is HandleState.DONE, status.fault
        assert grbl.received() == []
        assert not cutter.busy


def test_a_second_job_while_one_runs_is_refused_as_busy():
    clock = SimClock(1000.0)  # the first job's slow line lasts until the test lets it end
    with grbl_and_cutter(slow_lines={2: 0.2}, clock=clock.now) as (grbl, cutter):
        first = cutter.cut(PLAIN)
        second = cutter.cut(PLAIN)
        assert second.state is HandleState.FAILED and second.fault.kind == "busy"
        wait_until_received(grbl, 2)
        clock.advance(0.2 + 0.001)
        assert wait_for(first) is HandleState.DONE, first.fault


def test_an_unplugged_cutter_fails_the_job():
    clock = SimClock(1000.0)  # never advanced: line 3 runs on until the cable is pulled
    with grbl_and_cutter(slow_lines={3: 5.0}, clock=clock.now) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        wait_until_received(grbl, 3)
        grbl.unplug()
        assert wait_for(handle) is HandleState.FAILED
        assert handle.fault.kind == "cutter_disconnected"


def test_open_fails_when_grbl_does_not_answer():
    with GrblFirmware() as grbl:
        grbl.go_silent()
        cutter = GrblCutter(grbl.port, wake_delay_s=0.02, reply_timeout_s=0.2)
        with pytest.raises(DeviceFault) as caught:
            cutter.open()
        assert caught.value.kind == "cutter_timeout"
        assert not cutter.is_open


def test_commands_before_open_fail_at_once():
    cutter = GrblCutter("/dev/null-not-a-port")
    assert cutter.cut(PLAIN).fault.kind == "cutter_closed"
    assert cutter.status().fault.kind == "cutter_closed"
    with pytest.raises(DeviceFault) as caught:
        cutter.open()
    assert caught.value.kind == "cutter_disconnected"


def test_lower_case_g_code_is_sent_as_it_is_and_grbl_takes_it():
    job = ["g21", "g90", "g0 z5", "g1 z-0.3 f300", "g1 x10 y5", "m2"]
    with grbl_and_cutter() as (grbl, cutter):
        handle = cutter.cut(job)
        assert wait_for(handle) is HandleState.DONE, handle.fault
        assert grbl.received() == job
        assert grbl.position == [10.0, 5.0, -0.3]


def test_a_dwell_longer_than_the_reply_timeout_is_progress_not_a_stall():
    clock = SimClock(1000.0)  # the dwell lasts until the test lets its 0.5 s pass
    with grbl_and_cutter(reply_timeout_s=0.2, clock=clock.now) as (grbl, cutter):
        handle = cutter.cut(["G21", "G1 Z-0.3 F300", "G4 P0.5", "G0 Z5"])  # GRBL reports Idle while it dwells
        wait_until_received(grbl, 3)
        wait_for_polls(grbl, POLLS_PAST_REPLY_TIMEOUT)  # longer than reply_timeout_s: no stall
        assert handle.poll() is HandleState.PENDING and grbl.received()[-1] == "G4 P0.5"
        clock.advance(0.5 + 0.001)
        assert wait_for(handle) is HandleState.DONE, handle.fault
        assert grbl.received()[-1] == "G0 Z5"


# -- the alarm lock and the recovery ---------------------------------------------------------


@contextlib.contextmanager
def locked_grbl_and_cutter(homing: bool, **firmware):
    """A controller with homing enabled ($22=1): it boots in alarm lock when the port opens."""
    with GrblFirmware(homing=True, reboot_on_open=True, **firmware) as grbl:
        cutter = GrblCutter(
            grbl.port, wake_delay_s=0.1, reply_timeout_s=1.0, status_interval_s=0.03, hold_timeout_s=0.5,
            reset_timeout_s=1.0, homing=homing,
        )  # fmt: skip
        cutter.open()
        try:
            yield grbl, cutter
        finally:
            cutter.close()


@pytest.mark.parametrize(("homing", "unlock"), [(False, "$X"), (True, "$H")])
def test_a_controller_that_boots_locked_is_reported_at_open_and_recover_frees_it(caplog, homing, unlock):
    caplog.set_level(logging.WARNING, logger="cell.drivers.grbl_cutter")
    with locked_grbl_and_cutter(homing) as (grbl, cutter):
        wait_until(lambda: UNLOCK_MESSAGE in cutter.messages)  # the boot text, read after the open
        assert cutter.locked and "alarm" in cutter.lock_reason.lower()
        assert cutter.last_status.state == "Alarm"
        assert any("alarm lock at open" in r.getMessage() for r in caplog.records)
        refused = cutter.cut(PLAIN)
        assert refused.state is HandleState.FAILED and refused.fault.kind == "cutter_locked"
        assert "recover()" in refused.fault.message
        assert grbl.received() == []  # nothing sent: GRBL would have answered error:9
        recovery = cutter.recover()
        assert wait_for(recovery) is HandleState.DONE, recovery.fault
        assert recovery.result.idle and not cutter.locked
        assert grbl.received() == [unlock]
        assert grbl.realtime_received().count("\x18") == 1  # reset, banner, then the unlock
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.DONE, handle.fault
        assert grbl.received() == [unlock, *PLAIN]


def test_a_lock_seen_only_in_the_status_report_is_reported_too():
    with GrblFirmware(start_in_alarm=True) as grbl:
        wait_until(lambda: UNLOCK_MESSAGE in grbl.said_so_far())  # said before the port opens:
        cutter = GrblCutter(grbl.port, wake_delay_s=0.05, reply_timeout_s=1.0, status_interval_s=0.03)
        cutter.open()  # pyserial flushes it, so only the status report tells
        try:
            assert UNLOCK_MESSAGE not in cutter.messages
            assert cutter.locked and cutter.lock_reason == "GRBL reports state Alarm"
            recovery = cutter.recover()
            assert wait_for(recovery) is HandleState.DONE, recovery.fault
            assert grbl.received() == ["$X"] and grbl.state == "Idle"
        finally:
            cutter.close()


def test_after_a_soft_limit_grbl_answers_nothing_until_recover_resets_and_unlocks_it():
    with grbl_and_cutter(alarms={3: 2}) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.FAILED
        assert "ALARM:2" in handle.fault.message and "recover()" in handle.fault.message
        assert cutter.locked and cutter.last_alarm == 2
        status = cutter.status(timeout_s=0.2)
        assert wait_for(status) is HandleState.FAILED  # not even '?' is answered
        assert status.fault.kind == "cutter_timeout" and "recover()" in status.fault.message
        assert cutter.cut(PLAIN).fault.kind == "cutter_locked"
        resets_before = grbl.resets
        recovery = cutter.recover()
        assert wait_for(recovery) is HandleState.DONE, recovery.fault
        assert grbl.resets == resets_before + 1 and grbl.received()[-1] == "$X"
        assert not cutter.locked and grbl.state == "Idle"
        handle = cutter.cut(PLAIN)
        assert wait_for(handle) is HandleState.DONE, handle.fault


def test_a_real_soft_limit_on_a_homed_machine_is_recovered_by_homing_again():
    # machine space [-travel, 0] (GRBL's convention); work zero at machine -89,-89,-9
    firmware = {
        "soft_limits": True,
        "max_travel_mm": (100.0, 100.0, 20.0),
        "work_offset": (-89.0, -89.0, -9.0),
    }
    with locked_grbl_and_cutter(homing=True, **firmware) as (grbl, cutter):
        assert wait_for(cutter.recover()) is HandleState.DONE  # $H: homed to machine -1,-1,-1
        assert wait_for(cutter.cut(PLAIN)) is HandleState.DONE  # X20 Y25 Z-0.3: inside
        handle = cutter.cut(["G21", "G90", "G0 X120"])  # machine X +31: beyond travel
        assert wait_for(handle) is HandleState.FAILED
        assert "ALARM:2" in handle.fault.message and "soft limit" in handle.fault.message
        recovery = cutter.recover()
        assert wait_for(recovery) is HandleState.DONE, recovery.fault
        assert grbl.received()[-1] == "$H" and recovery.result.mpos == (-1.0, -1.0, -1.0)


def test_a_controller_still_in_its_alarm_2_lock_is_reset_at_open():
    with GrblFirmware(alarms={3: 2}) as grbl:
        options = {
            "wake_delay_s": 0.05,
            "reply_timeout_s": 0.3,
            "status_interval_s": 0.03,
            "hold_timeout_s": 0.5,
        }
        first = GrblCutter(grbl.port, **options)
        first.open()
        assert wait_for(first.cut(PLAIN)) is HandleState.FAILED
        first.close()  # the cell process ends with GRBL locked and silent
        second = GrblCutter(grbl.port, **options)
        second.open()  # no status report: one soft reset, then GRBL answers (in Alarm)
        try:
            assert second.locked and grbl.resets == 1
            assert wait_for(second.recover()) is HandleState.DONE
            assert wait_for(second.cut(PLAIN)) is HandleState.DONE
        finally:
            second.close()


def test_recover_cancels_a_running_job_first():
    with grbl_and_cutter(slow_lines={4: 5.0}, hold_s=0.05) as (grbl, cutter):
        handle = cutter.cut(PLAIN)
        wait_until_received(grbl, 4)
        recovery = cutter.recover()
        assert wait_for(recovery) is HandleState.DONE, recovery.fault
        assert handle.state is HandleState.CANCELLED
        assert grbl.alarm_log == []  # the job's halt waited for the hold: no ALARM:3
        assert grbl.received() == PLAIN[:4] and grbl.state == "Idle"
        again = cutter.recover()  # nothing to unlock: reset and check only
        assert wait_for(again) is HandleState.DONE and grbl.received() == PLAIN[:4]


def test_a_failed_homing_leaves_the_recovery_failed_and_the_cutter_locked():
    with locked_grbl_and_cutter(homing=True, homing_fails=9) as (grbl, cutter):
        recovery = cutter.recover()
        assert wait_for(recovery) is HandleState.FAILED
        assert recovery.fault.kind == "cutter_locked" and "ALARM:9" in recovery.fault.message
        assert cutter.locked


# -- parsing, without a port -----------------------------------------------------------------


def test_prepare_gcode_drops_comments_and_keeps_line_numbers():
    job = prepare_gcode(JOB)
    assert [line for _, line in job] == SENT
    assert job[0] == (2, "G21") and job[-1] == (12, "M2")
    with pytest.raises(GcodeError) as caught:
        prepare_gcode(["(only a comment)", ""])
    assert "no G-code" in str(caught.value)
    with pytest.raises(GcodeError):
        prepare_gcode("G1 X1")  # a string is not a list of lines


def test_status_reports_are_parsed():
    report = parse_status_report("<Hold:0|MPos:1.000,-2.500,0.300|Bf:15,128|FS:0,0|WCO:0.000,0.000,0.000>")
    assert report.state == "Hold:0" and not report.idle
    assert report.wco == (0.0, 0.0, 0.0) and report.pins == ""
    alarm = parse_status_report("<Alarm|MPos:0.000,0.000,0.000|FS:0,0|Pn:XZ|WCO:1.000,2.000,-3.500>")
    assert alarm.pins == "XZ" and alarm.wco == (1.0, 2.0, -3.5)
    assert report.mpos == (1.0, -2.5, 0.3) and report.wpos is None
    assert report.fields["Bf"] == "15,128"
    assert parse_status_report("<Idle|WPos:0.000,0.000,0.000|FS:0,0>").wpos == (0.0, 0.0, 0.0)
    for bad in ("ok", "<Idle|MPos:1,x,3>", "Idle|MPos:0,0,0", "<Idle|MPos:0,0,0|WCO:1,,2>"):
        with pytest.raises(ValueError):
            parse_status_report(bad)
