"""The HX711 load-cell driver against an emulated board on a real pseudo-terminal."""

from __future__ import annotations

import contextlib
import logging
import re

import numpy as np
import pytest

import cell.drivers.load_cells as load_cells_module
from cell.devices.handles import DeviceFault, HandleState
from cell.drivers.load_cells import (
    LoadCellCalibration,
    SerialLoadCells,
    parse_sample_line,
)
from cell.drivers.serial_lines import LineAssembler
from cell.emulators.hx711 import HX711Firmware
from cell.signals.grip_force import grip_force
from tests.helpers import WAIT_S, ManualClock, wait_for, wait_until

pytestmark = pytest.mark.device_emulators

# the board's true calibration: the right cell is mounted reversed, both sit off zero
BOARD = LoadCellCalibration(21000.0, -19500.0, offset_left=123456.0, offset_right=-65432.0)
# what the driver knows before taring: the slopes (from a known weight), no offsets
SLOPES = LoadCellCalibration(21000.0, -19500.0)
QUANTUM_N = 0.5 / 19500.0  # half a count of the coarser channel


def pull_profile(n: int = 240, rate_hz: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    """A pull test: both sides rise to a peak and fall back, the left a little stronger and earlier."""
    t = np.arange(n) / rate_hz
    left = 3.0 * np.exp(-(((t - 1.4) / 0.45) ** 2))
    right = 2.6 * np.exp(-(((t - 1.6) / 0.5) ** 2))
    return left, right


@contextlib.contextmanager
def board_and_cells(board_kwargs: dict | None = None, **cells_kwargs):
    board = HX711Firmware(BOARD, **({"speedup": 8.0} | (board_kwargs or {})))
    # the suite's ceiling where the test is not about the timeout: a wait ends as soon as the
    # samples come, and a loaded machine can stall the board's thread for seconds
    cells_kwargs = {"sample_timeout_s": WAIT_S, "open_timeout_s": WAIT_S} | cells_kwargs
    with board:
        cells = SerialLoadCells(board.port, SLOPES, **cells_kwargs)
        cells.open()
        try:
            yield board, cells
        finally:
            cells.close()


def test_the_board_prints_one_sample_per_slot_of_its_clock_and_none_while_it_stands_still():
    clock = ManualClock("hx711-firmware")
    with HX711Firmware(BOARD, clock=clock) as board:
        wait_until(lambda: len(board.sent) >= 1, "the first sample")
        clock.settle()
        clock.settle()  # however long the wall clock runs, the board's clock has not moved
        assert len(board.sent) == 1
        clock.advance(1.0 + 0.5 / 80.0)  # 80 more slots of an 80 Hz board, and half of one
        wait_until(lambda: len(board.sent) >= 81, "80 more samples")
        clock.settle()
        assert len(board.sent) == 81  # every slot printed (no burst limit on a test's clock), no more
        assert [s.millis for s in (board.sent[0], board.sent[-1])] == [board.boot_ms, board.boot_ms + 1000]


def sent_for(board: HX711Firmware, cells: SerialLoadCells, n: int):
    return board.sent_from(cells.last_recording_start_ms, n)


def test_tare_then_record_reproduces_the_profile_and_its_grip_force():
    left, right = pull_profile()
    with board_and_cells() as (board, cells):
        tare = cells.tare(0.5)
        assert wait_for(tare) is HandleState.DONE, tare.fault
        assert tare.result == (BOARD.offset_left, BOARD.offset_right)
        assert cells.calibration.offset_left == BOARD.offset_left

        board.play(left, right)
        record = cells.record(240)
        assert wait_for(record) is HandleState.DONE, record.fault
        t_s, left_n, right_n = record.result

    assert t_s.shape == left_n.shape == right_n.shape == (240,)
    sent = sent_for(board, cells, 240)
    assert [s.index for s in sent] == list(range(sent[0].index, sent[0].index + 240))  # none missed
    assert -1 <= sent[0].profile_index <= 5  # it began as the profile did (a sample in flight may be idle)
    np.testing.assert_array_equal(t_s, [(s.millis - sent[0].millis) / 1000.0 for s in sent])
    true_left = np.array([s.left_n for s in sent])
    true_right = np.array([s.right_n for s in sent])
    assert np.max(np.abs(left_n - true_left)) <= QUANTUM_N
    assert np.max(np.abs(right_n - true_right)) <= QUANTUM_N
    assert cells.measured_rate_hz == pytest.approx(80.0, rel=0.01)

    measured = grip_force(left_n, right_n)
    assert measured.force_n == pytest.approx(grip_force(true_left, true_right).force_n, abs=QUANTUM_N)
    # the recording started at most a few samples into the profile: the peak is the profile's
    assert measured.force_n == pytest.approx(grip_force(left, right).force_n, abs=1e-3)
    assert measured.left_n == pytest.approx(grip_force(left, right).left_n, abs=1e-3)
    assert cells.stats.rejected == 0


def test_tare_averages_out_noise():
    with board_and_cells({"noise_counts": 300.0, "idle_n": (0.0, 0.0)}) as (_, cells):
        tare = cells.tare(0.5)  # 40 samples at 80 Hz
        assert wait_for(tare) is HandleState.DONE, tare.fault
        left, right = tare.result
        assert abs(left - BOARD.offset_left) < 4 * 300.0 / np.sqrt(40)
        assert abs(right - BOARD.offset_right) < 4 * 300.0 / np.sqrt(40)
        record = cells.record(40)
        assert wait_for(record) is HandleState.DONE, record.fault
        assert np.abs(record.result.left_n).max() < 5 * 300.0 / 21000.0


def test_a_glitch_during_tare_does_not_shift_the_zero():
    with board_and_cells({"noise_counts": 30.0}) as (board, cells):
        tare = cells.tare(0.5)
        board.wait_samples(10)
        spike = int(BOARD.offset_left) + 400_000  # a 19 N glitch, as a well-formed sample line
        board.inject(lambda last: f"{last + 1},{spike},{int(BOARD.offset_right)}\r\n".encode())
        assert wait_for(tare) is HandleState.DONE, tare.fault
        assert abs(tare.result[0] - BOARD.offset_left) < 4 * 30.0 / np.sqrt(35)
        assert cells.stats.rejected == 0  # it was a valid line: kept out of the average, not rejected


def test_boot_banner_and_reset_garbage_are_skipped_at_open():
    # the board boots only after the driver has opened (and flushed) the port, as a DTR reset does
    with board_and_cells({"boot_delay_s": 0.1}) as (board, cells):
        assert board.garbage and len(board.banner) == 3
        stats = cells.stats
        # garbage + first banner line (the first line after a flush is never trusted), two more
        assert stats.skipped_at_open == 3
        assert stats.rejected == 0
        record = cells.record(20)
        assert wait_for(record) is HandleState.DONE, record.fault
        assert np.allclose(record.result.left_n, BOARD.offset_left / BOARD.counts_per_newton_left)  # untared


def test_open_fails_with_a_timeout_when_the_board_prints_no_samples():
    board = HX711Firmware(BOARD, speedup=8.0)
    board.silence()
    with board:
        cells = SerialLoadCells(board.port, SLOPES, open_timeout_s=0.3)
        with pytest.raises(DeviceFault) as caught:
            cells.open()
        assert caught.value.kind == "loadcell_timeout"
        assert not cells.is_open


class CountingAssembler(LineAssembler):
    """Counts reads that ended inside a line (the fragment had to wait for the next read)."""

    fragments = 0

    def feed(self, data: bytes) -> list[str]:
        lines = super().feed(data)
        if self.pending:
            CountingAssembler.fragments += 1
        return lines


def test_lines_split_across_writes_are_reassembled(monkeypatch):
    monkeypatch.setattr(load_cells_module, "LineAssembler", CountingAssembler)
    CountingAssembler.fragments = 0
    left, right = pull_profile(120)
    with board_and_cells({"split_lines": True, "speedup": 4.0}) as (board, cells):
        assert wait_for(cells.tare(0.25)) is HandleState.DONE
        board.play(left, right)
        record = cells.record(120)
        assert wait_for(record) is HandleState.DONE, record.fault
        sent = sent_for(board, cells, 120)
        assert np.max(np.abs(record.result.left_n - [s.left_n for s in sent])) <= QUANTUM_N
        assert np.max(np.abs(record.result.right_n - [s.right_n for s in sent])) <= QUANTUM_N
        assert cells.stats.rejected == 0
    assert CountingAssembler.fragments > 50  # the halves really arrived in separate reads


def test_malformed_lines_are_rejected_counted_and_never_parsed():
    bad = [
        b"4711,12\r\n",  # a field missing
        b"abc,1,2\r\n",  # not a number
        lambda last: f"{last - 40},5,5\r\n".encode(),  # time going back
        b"4711.5,1,2\r\n",  # a float
        b"\xff\xfe,1,2\r\n",  # reset garbage
        b"99999999,1,2,3\r\n",  # a field too many
        b"5000000000,1,2\r\n",  # millis beyond 32 bits
        lambda last: f"{last + 1},9999999,2\r\n".encode(),  # beyond the HX711's 24 bits
    ]
    with board_and_cells() as (board, cells):
        record = cells.record(60)
        board.wait_samples(10)
        for line in bad:
            board.inject(line)
        assert wait_for(record) is HandleState.DONE, record.fault
        stats = cells.stats
    assert stats.rejected == len(bad)
    assert "24-bit" in stats.last_reject
    t_s, left_n, right_n = record.result
    assert len(t_s) == 60 and np.all(np.diff(t_s) > 0)
    sent = {s.millis: s for s in board.sent}
    start = cells.last_recording_start_ms
    for t, left in zip(t_s, left_n, strict=True):  # every value is one the board sent as a sample
        s = sent[start + round(t * 1000)]
        assert left == pytest.approx((s.left_counts - SLOPES.offset_left) / SLOPES.counts_per_newton_left)


def test_silence_fails_the_recording_with_a_loadcell_timeout():
    with board_and_cells(sample_timeout_s=0.2) as (board, cells):
        record = cells.record(240)
        board.wait_samples(20)
        board.silence()
        assert wait_for(record) is HandleState.FAILED
        assert record.fault.kind == "loadcell_timeout"
        assert record.fault.device == "load_cells"
        assert "record" in record.fault.message
        # how long it went without a sample, as the driver measured it: at least its timeout
        gap = re.search(r"no valid sample line for ([0-9.]+) s", record.fault.message)
        assert gap is not None and float(gap.group(1)) >= 0.2, record.fault.message
        board.resume()
        cells.sample_timeout_s = WAIT_S  # (a loaded machine may stall the threads for seconds)
        again = cells.record(10)  # the driver recovers when the board talks again
        assert wait_for(again) is HandleState.DONE, again.fault


def test_cancel_stops_the_recording():
    with board_and_cells({"speedup": 1.0}) as (board, cells):
        record = cells.record(240)  # 3 s at 80 Hz
        board.wait_samples(5)
        record.cancel()
        assert record.poll() is HandleState.CANCELLED
        assert not cells.busy
        short = cells.record(4)  # the samples after the cancel reach the driver...
        assert wait_for(short) is HandleState.DONE, short.fault
        assert record.state is HandleState.CANCELLED and record.result is None  # ...not the cancelled one


def test_a_second_command_while_one_runs_is_refused_as_busy():
    with board_and_cells() as (_, cells):
        record = cells.record(240)
        second = cells.tare()
        assert second.state is HandleState.FAILED and second.fault.kind == "busy"
        record.cancel()


def test_real_time_80_hz_board_passes_the_rate_check():
    with board_and_cells({"speedup": 1.0}) as (_, cells):
        record = cells.record(40)
        assert wait_for(record) is HandleState.DONE, record.fault
        assert cells.measured_rate_hz == pytest.approx(80.0, rel=0.02)
        assert record.result.t_s[-1] == pytest.approx(39 / 80.0, abs=0.002)


def test_a_10_hz_board_is_detected():
    with board_and_cells({"rate_hz": 10.0, "speedup": 8.0}) as (_, cells):
        record = cells.record(240)
        assert wait_for(record) is HandleState.FAILED
        assert record.fault.kind == "loadcell_rate"
        assert "10.0 Hz" in record.fault.message and "RATE" in record.fault.message
        tare = cells.tare(0.5)
        assert wait_for(tare) is HandleState.FAILED
        assert tare.fault.kind == "loadcell_rate"


def test_a_10_hz_board_only_warns_when_asked_to(caplog):
    with (
        caplog.at_level(logging.WARNING, logger="cell.drivers.load_cells"),
        board_and_cells({"rate_hz": 10.0, "speedup": 8.0}, rate_check="warn") as (
            _,
            cells,
        ),
    ):
        record = cells.record(12)
        assert wait_for(record) is HandleState.DONE, record.fault
        assert cells.measured_rate_hz == pytest.approx(10.0, rel=0.01)
    assert any("10.0 Hz" in r.getMessage() for r in caplog.records)


def test_millis_wrapping_past_32_bits_keeps_time_running():
    with board_and_cells({"boot_ms": 2**32 - 400}) as (_, cells):
        record = cells.record(80)
        assert wait_for(record) is HandleState.DONE, record.fault
        t_s = record.result.t_s
        assert np.all(np.diff(t_s) > 0)
        assert t_s[-1] == pytest.approx(79 / 80.0, abs=0.002)
        assert cells.stats.rejected == 0


def test_a_board_reboot_fails_the_recording_and_the_driver_resyncs():
    with board_and_cells() as (board, cells):
        record = cells.record(240)
        board.wait_samples(20)
        board.reboot()
        assert wait_for(record) is HandleState.FAILED
        assert record.fault.kind == "loadcell_reset"
        assert cells.stats.restarts == 1
        again = cells.record(20)
        assert wait_for(again) is HandleState.DONE, again.fault
        assert np.all(np.diff(again.result.t_s) > 0)


def test_an_unplugged_board_fails_the_recording():
    with board_and_cells() as (board, cells):
        record = cells.record(240)
        board.wait_samples(10)
        board.unplug()
        assert wait_for(record) is HandleState.FAILED
        assert record.fault.kind == "loadcell_disconnected"
        later = cells.tare()
        assert later.state is HandleState.FAILED and later.fault.kind == "loadcell_disconnected"


def test_commands_before_open_fail_at_once():
    cells = SerialLoadCells("/dev/null-not-a-port", SLOPES)
    handle = cells.record()
    assert handle.state is HandleState.FAILED and handle.fault.kind == "loadcell_closed"
    with pytest.raises(DeviceFault) as caught:
        cells.open()
    assert caught.value.kind == "loadcell_disconnected"


# -- the line format and the calibration, without a port -------------------------------------


def test_parse_sample_line_is_strict():
    assert parse_sample_line("48213,-10234,+8391") == (48213, -10234, 8391)
    for bad in (
        "48213,-10234",
        "48213,-10234,8391,1",
        "48213,1.5,2",
        " 1,2,3",
        "1,2,3 ",
        "-1,2,3",
        "1,,3",
        "1,0x10,2",
    ):
        with pytest.raises(ValueError):
            parse_sample_line(bad)
    with pytest.raises(ValueError, match="24-bit"):
        parse_sample_line("1,8388608,0")


def test_line_assembler_never_returns_a_fragment():
    lines = LineAssembler(max_line_bytes=16)
    assert lines.feed(b"1012,12") == []
    assert lines.pending == b"1012,12"
    assert lines.feed(b"34,5678\r\n1025,1") == ["1012,1234,5678"]
    assert lines.feed(b"\xff\r\n") == ["1025,1\ufffd"]
    assert lines.feed(b"x" * 40 + b"\r\n7,8,9\n") == ["7,8,9"]  # the over-long line is dropped whole
    assert lines.overflows == 1


def test_calibration_round_trip_and_checks():
    counts = BOARD.to_counts(np.array([0.0, 1.0, -2.5]), np.array([0.5, 0.0, 3.0]))
    left, right = BOARD.to_newtons(*counts)
    np.testing.assert_allclose(left, [0.0, 1.0, -2.5], atol=QUANTUM_N)
    np.testing.assert_allclose(right, [0.5, 0.0, 3.0], atol=QUANTUM_N)
    with pytest.raises(ValueError):
        LoadCellCalibration(0.0, 1.0)
    with pytest.raises(ValueError):
        LoadCellCalibration(1.0, float("nan"))
