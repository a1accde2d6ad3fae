"""The xArm 7 emulator against the unmodified vendor SDK (xarm-python-sdk), over loopback.

Each test binds its own 127.0.0.N (N in 40..79) so tests never share a controller.

One file on purpose (over 600 lines): it is the emulator's contract with the SDK, read top to
bottom in the order a session meets it (connect, enable, move, tools, faults), one test per rule.
"""

from __future__ import annotations

import itertools
import math
import random
import signal
import struct
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from cell.devices import xarm7_kinematics as kin
from cell.devices.motion_profile import profile_progress
from cell.emulators.xarm import FaultPlan, XArmEmulator
from cell.emulators.xarm import protocol as proto
from cell.emulators.xarm.controller import XArmController, serial_numbers_for
from cell.emulators.xarm.server import TICKER_THREAD
from tests.helpers import WAIT_S, ManualClock, wait_until

xarm_wrapper = pytest.importorskip("xarm.wrapper")

_hosts = itertools.count(40)
SCALE = 5.0  # moves run five times faster than on the real arm


def emulator_clock() -> ManualClock:
    """A manual clock the emulator reads under its lock for every frame it serves, every snapshot
    and once per turn of its ticker (the thread :data:`TICKER_THREAD`): a read through the SDK
    shows the arm as it is at the time the test chose."""
    return ManualClock(TICKER_THREAD)


def next_host() -> str:
    n = next(_hosts)
    assert n < 80, "this file owns 127.0.0.40..79"
    return f"127.0.0.{n}"


_clients: list = []


def connect(emu: XArmEmulator | str, **kwargs):
    """The unmodified SDK, connected as the cell's driver connects it (to an emulator or a host)."""
    host = emu if isinstance(emu, str) else emu.host
    arm = xarm_wrapper.XArmAPI(host, is_radian=False, do_not_open=True, forbid_uds=True, **kwargs)
    arm.connect()
    _clients.append(arm)
    return arm


def disconnect_in_background(arm) -> None:
    # XArmAPI.disconnect() closes the command socket, then the report socket; its report thread
    # can see the report socket gone while the command socket still reads as connected and then
    # sleeps 2 s before reconnecting, so disconnect() waits out its 1 s join. Tests don't wait.
    threading.Thread(target=arm.disconnect, daemon=True).start()


@pytest.fixture(autouse=True)
def _close_sdk_clients():
    yield
    while _clients:
        disconnect_in_background(_clients.pop())


@pytest.fixture
def emu_with():
    """Start an emulator with options (its own address, five times faster than the real arm)."""
    started = []

    def start(**kwargs) -> XArmEmulator:
        kwargs.setdefault("time_scale", SCALE)
        started.append(XArmEmulator(next_host(), **kwargs).start())
        return started[-1]

    yield start
    for emulator in started:
        emulator.stop()


@pytest.fixture
def emu(emu_with):
    return emu_with()


@pytest.fixture
def arm(emu):
    return connect(emu)


def make_ready(arm, clock: ManualClock | None = None) -> None:
    """The standard recovery/start-up sequence, then wait for a report to show the arm clear.

    The SDK's ``wait=True`` checks the error code of the last report, which ``clean_error``
    does not update: moving before the next report (<= 0.2 s) would see the old error. On a
    :class:`ManualClock`, each look first lets a report period pass (the arm stands still).
    """
    arm.clean_error()
    arm.motion_enable(True)
    arm.set_mode(0)
    arm.set_state(0)

    def clear() -> bool:
        if clock is not None:
            clock.advance(proto.RICH_REPORT_PERIOD_S)
        return arm.get_state() == (0, 2) and arm.error_code == 0 and arm.state == 2

    wait_until(clear, f"the controller to clear its errors (state {arm.get_state()})")


def run_until_still(arm, clock: ManualClock, step_s: float = 0.5, steps: int = 40) -> None:
    """Let the manual clock run in steps until the arm reads still (each queued move takes a step or more)."""
    for _ in range(steps):
        clock.advance(step_s)
        if arm.get_state() == (0, 2):
            return
    raise AssertionError(f"still moving after {steps * step_s:g} s: {arm.get_state()}")


def pose_close(got, want, mm=0.1, deg=0.1) -> bool:
    if np.linalg.norm(np.subtract(got[:3], want[:3])) > mm:
        return False
    return all(abs((g - w + 180) % 360 - 180) <= deg for g, w in zip(got[3:], want[3:], strict=True))


def between(start, end, point, margin_mm=5.0) -> bool:
    """``point`` lies strictly inside the straight segment start -> end."""
    a, b, c = (np.asarray(v[:3], float) for v in (start, end, point))
    d = b - a
    s = float(np.dot(c - a, d) / np.dot(d, d))
    off_line = np.linalg.norm(a + s * d - c)
    length = np.linalg.norm(d)
    return off_line < 1.0 and margin_mm / length < s < 1 - margin_mm / length


# ---------------------------------------------------------------------------- connect and reports


def test_sdk_connects_and_reads_identity_state_and_pose(emu, arm):
    assert arm.connected
    assert arm.version_number == (2, 6, 0)
    code, version = arm.get_version()
    own = f"XI1303EMU{int(emu.host.rsplit('.', 1)[1]):03d}"  # this emulator's own, from its address
    assert code == 0 and version.startswith(f"7,7,{own},AC1303EMU") and version.endswith("v2.6.0")
    assert arm.get_robot_sn() == (0, own)
    assert arm.control_box_sn == own.replace("XI", "AC")
    assert arm.axis == 7 and arm.device_type == 7
    assert arm.get_state() == (0, 4)  # powered, motors not enabled yet
    assert arm.get_err_warn_code() == (0, [0, 0])
    wait_until(lambda: pose_close(arm.position, [206, 0, 120.5, 180, 0, 0]))  # from the reports
    assert arm.angles == pytest.approx([0.0] * 7, abs=1e-6)
    code, position = arm.get_position()
    assert code == 0 and pose_close(position, [206, 0, 120.5, 180, 0, 0])
    assert arm.get_servo_angle() == (0, pytest.approx([0.0] * 7, abs=1e-6))
    assert arm.core.get_protocol_identifier() == 3  # the SDK's switch for firmware >= 1.8.6
    assert emu.snapshot().connected_clients == 1


def test_report_stream_runs_at_five_hz_and_parses_in_the_sdk(emu_with):
    clock = emulator_clock()
    emu = emu_with(clock=clock)
    clock.settle()  # the ticker's first turn, with its report to nobody, is over: the next is due at +0.2 s
    arm = connect(emu)
    reports = []
    arm.register_report_callback(reports.append, report_cartesian=True)
    wait_until(lambda: emu.report_clients == 1)
    for tenth in range(1, 11):  # one second of the emulator's time, in tenths
        clock.advance(0.1)
        clock.settle()
        if tenth % 2 == 0:  # a report every 0.2 s: 5 Hz
            wait_until(lambda n=tenth // 2: len(reports) >= n, f"report {tenth // 2} at tenth {tenth}")
        assert len(reports) == tenth // 2, (tenth, len(reports))
    assert arm.mode == 0 and arm.state == 4 and arm.error_code == 0 and arm.warn_code == 0
    assert arm.temperatures and all(20 < t < 60 for t in arm.temperatures)
    assert arm.voltages == pytest.approx([48.0] * 7)
    assert arm.collision_sensitivity == 3 and arm.teach_sensitivity == 3
    assert arm.gravity_direction == pytest.approx([0, 0, -1])
    # the raw packet, parsed by the SDK's own structure
    rich = proto.encode_rich_report(
        proto.RichReport(
            state=1,
            mode=0,
            cmd_num=2,
            joints_rad=[0.1] * 7,
            pose=[300, 10, 200, math.pi, 0, 0.5],
            error_code=31,
            warn_code=12,
            brake_bits=0x7F,
            enable_bits=0x7F,
            tcp_offset=[0, 0, 50, 0, 0, 0],
            tcp_load=[0.5, 0, 0, 20],
            collision_sensitivity=3,
            teach_sensitivity=2,
            firmware="v2.6.0",
        )
    )
    from xarm.x3.report import ReportDataStructure

    parsed = ReportDataStructure.create(30002)
    parsed.update(rich)
    assert len(rich) == parsed.data_size == 587
    assert (parsed.state, parsed.mode, parsed.cmd_num, parsed.error_code, parsed.warn_code) == (
        1,
        0,
        2,
        31,
        12,
    )
    assert parsed.actual_joint_angle == pytest.approx([0.1] * 7)
    assert parsed.actual_tcp_pose == pytest.approx([300, 10, 200, math.pi, 0, 0.5], rel=1e-6)
    assert parsed.tcp_offset == pytest.approx([0, 0, 50, 0, 0, 0])
    assert (parsed.robot_type, parsed.robot_axis, parsed.master_id, parsed.slave_id) == (7, 7, 0xAA, 0x55)
    assert parsed.version in ("v2.6.0", b"v2.6.0")


def test_reports_alone_carry_an_emergency_stop_to_the_sdk(emu, arm):
    make_ready(arm)
    emu.press_emergency_stop()
    wait_until(lambda: arm.error_code == 1 and arm.state == 4)  # no SDK request needed
    snap = emu.snapshot()
    assert snap.emergency_stop_pressed and not snap.motion_enabled and snap.state == 4
    assert arm.set_position(300, 0, 200, 180, 0, 0, speed=100, wait=False) == 1  # refused: error set
    assert arm.clean_error() == 1 and arm.get_err_warn_code() == (0, [1, 0])  # comes back while pressed
    emu.release_emergency_stop()
    make_ready(arm)
    assert arm.set_position(300, 0, 200, 180, 0, 0, speed=200, mvacc=2000, wait=True) == 0


# ---------------------------------------------------------------------------- motion


def test_set_position_wait_arrives_where_asked(emu, arm):
    make_ready(arm)
    target = [350.0, 60.0, 250.0, 180.0, 0.0, 30.0]
    assert arm.set_position(*target, speed=200, mvacc=2000, wait=True) == 0
    code, position = arm.get_position()
    assert code == 0 and pose_close(position, target)
    code, joints = arm.get_servo_angle()
    snap = emu.snapshot()
    assert joints == pytest.approx(snap.joints_deg, abs=1e-3)
    fk_position, fk_rpy = kin.forward(joints)
    assert pose_close([*fk_position, *fk_rpy], target)  # the joints belong to the pose
    assert snap.state == 2 and not snap.moving and arm.get_state() == (0, 2)


def test_motion_takes_its_time_scaled_and_reads_are_live(emu_with):
    """A move lasts its planned time (scaled) and the pose read meanwhile follows the arm.

    The emulator runs on a clock the test moves, so every read is at a time the test chose and
    every check holds on a machine of any speed: on the way the arm is where its speed profile
    puts it, a millisecond before its (scaled) time is up it still moves, one after it has arrived.
    """
    clock = emulator_clock()
    emu = emu_with(clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    start = [300.0, -100.0, 200.0, 180.0, 0.0, 0.0]
    end = [300.0, 100.0, 200.0, 180.0, 0.0, 0.0]
    with clock.running():
        assert arm.set_position(*start, speed=300, mvacc=3000, wait=True) == 0
    # 200 mm at 100 mm/s with 1000 mm/s^2: 2 s + 0.1 s on the real arm
    expected = (200 / 100 + 100 / 1000) / SCALE
    assert arm.set_position(*end, speed=100, mvacc=1000, wait=False) == 0
    began = clock()  # the clock stands still: the move began now
    assert emu.snapshot().moving
    ys = []
    for fraction in (0.05, 0.25, 0.5, 0.75, 0.95):
        clock.advance_to(began + fraction * expected)
        _, state = arm.get_state()
        _, pose = arm.get_position()
        planned_y = start[1] + 200.0 * profile_progress(fraction * expected * SCALE, 200.0, 100.0, 1000.0)
        assert state == 1 and pose[1] == pytest.approx(planned_y, abs=1.0), (fraction, pose)  # live
        assert abs(pose[0] - 300.0) < 1.0 and abs(pose[2] - 200.0) < 1.0  # on the straight line
        ys.append(pose[1])
    assert ys == sorted(ys)  # the reads follow the arm forward
    clock.advance_to(began + expected - 0.001)
    assert arm.get_state() == (0, 1)  # not done before its time is up...
    clock.advance_to(began + expected + 0.001)
    assert arm.get_state() == (0, 2)  # ...and done once it is: the scaled duration, not the real one
    assert pose_close(arm.get_position()[1], end)


def test_a_stale_clock_read_counts_no_time_twice():
    """A tick whose clock was read before another tick (its caller waited for the lock) adds nothing.

    Before, the controller took such a ``now`` as its clock and counted the time since it again on
    the next tick, so under contention a move ran ahead of the wall clock and a read reported the
    arm nearer its target than it could be.
    """
    controller = XArmController(time_scale=1.0)

    def send(register: int, params: bytes, now: float) -> None:
        reply = controller.handle(1, proto.Frame(1, proto.PROTOCOL_PRIVATE, register, params), now)
        assert reply is not None and not reply[7] & (proto.STATUS_ERROR | proto.STATUS_WARN), reply

    send(proto.Reg.MOTION_EN, bytes([8, 1]), 0.0)
    send(proto.Reg.SET_STATE, bytes([0]), 0.0)
    # joint 1 through 1 rad at 0.5 rad/s with 10 rad/s^2: 2.05 s
    send(proto.Reg.MOVE_JOINT, proto.fp32([1.0, 0, 0, 0, 0, 0, 0, 0.5, 10.0, 0.0]), 0.0)
    assert controller.state == proto.State.MOVING
    controller.tick(0.2)
    controller.tick(0.1)  # read at 0.1 s, applied after the tick at 0.2 s
    controller.tick(0.3)
    assert controller.joints[0] == pytest.approx(profile_progress(0.3, 1.0, 0.5, 10.0), abs=1e-9)
    assert controller.joints[0] < profile_progress(0.35, 1.0, 0.5, 10.0)


def test_a_move_read_by_many_clients_never_ends_before_its_time(emu, arm):
    """Three more SDK clients reading the pose as fast as they can do not make a move run ahead.

    Before the fix the ticker read the clock before waiting for the lock the readers held and the
    time it waited was counted twice: a 0.42 s move ended 13 to 59 ms before it could have.
    """
    make_ready(arm)
    start = [300.0, -100.0, 200.0, 180.0, 0.0, 0.0]
    end = [300.0, 100.0, 200.0, 180.0, 0.0, 0.0]
    expected = (200 / 100 + 100 / 1000) / SCALE
    readers = [connect(emu) for _ in range(3)]
    stop = threading.Event()

    def read(reader) -> None:
        while not stop.is_set():
            reader.get_position()
            reader.get_servo_angle()

    threads = [threading.Thread(target=read, args=(r,), daemon=True) for r in readers]
    for thread in threads:
        thread.start()
    early = []
    try:
        for _ in range(4):
            assert arm.set_position(*start, speed=300, mvacc=3000, wait=True) == 0
            assert arm.set_position(*end, speed=100, mvacc=1000, wait=False) == 0
            began = emu.commands_named("MOVE_LINE")[-1].time_s  # when the move began, by the emulator's clock
            wait_until(lambda: arm.get_state() == (0, 2))
            ended = emu.commands_named("GET_STATE")[-1].time_s  # the poll that read it done (only arm polls)
            early.append(began + expected - ended)
    finally:
        stop.set()
        for thread in threads:
            thread.join(WAIT_S)
    # the emulator's own records, not this test's clock: no poll read the move done before its time
    assert max(early) <= 1e-9, f"moves ended up to {1000 * max(early):.1f} ms before they could have"


def test_set_servo_angle_wait_and_no_wait(emu_with):
    clock = emulator_clock()
    emu = emu_with(clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    target = [10.0, 20.0, -5.0, 70.0, 0.0, 45.0, 15.0]
    with clock.running():
        assert arm.set_servo_angle(angle=target, speed=60, mvacc=600, wait=True) == 0
        assert arm.get_servo_angle()[1] == pytest.approx(target, abs=1e-3)
        wait_until(lambda: arm.angles == pytest.approx(target, abs=1e-3))  # the reports follow
    position, rpy = kin.forward(target)
    assert pose_close(arm.get_position()[1], [*position, *rpy])
    # largest joint travel 40 deg at 40 deg/s, 400 deg/s^2: 1.1 s on the real arm, 0.22 s scaled
    expected = (40 / 40 + 40 / 400) / SCALE
    assert arm.set_servo_angle(angle=[10, 20, -5, 30, 0, 45, 15], speed=40, mvacc=400, wait=False) == 0
    began = clock()  # returned at once: the clock stands still and the arm has not moved yet
    assert arm.get_state() == (0, 1) and arm.get_servo_angle()[1] == pytest.approx(target, abs=1e-3)
    clock.advance_to(began + expected - 0.001)
    assert arm.get_state() == (0, 1)
    clock.advance_to(began + expected + 0.001)
    assert arm.get_state() == (0, 2)  # the scaled time, not the real arm's 1.1 s
    assert arm.get_servo_angle()[1][3] == pytest.approx(30.0, abs=1e-3)


def test_moves_queue_up_and_io_waits_its_turn(emu_with):
    clock = emulator_clock()  # no time passes between the commands: nothing has run yet
    emu = emu_with(clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    first, second = [300.0, -60.0, 220.0, 180.0, 0.0, 0.0], [300.0, 60.0, 220.0, 180.0, 0.0, 0.0]
    assert arm.set_position(*first, speed=300, mvacc=3000, wait=False) == 0
    assert arm.set_position(*second, speed=300, mvacc=3000, wait=False) == 0
    assert arm.set_vacuum_gripper(True, wait=False) == 0  # sync: runs after the queued moves
    assert arm.get_cmdnum() == (0, 4)  # two moves, two tool-output writes
    assert not emu.snapshot().vacuum_on
    clock.advance(0.01)  # the first move is under way, the second waits, and so does the pump
    assert arm.get_cmdnum() == (0, 4) and not emu.snapshot().vacuum_on
    run_until_still(arm, clock)
    assert arm.get_cmdnum() == (0, 0) and emu.snapshot().vacuum_on
    assert pose_close(arm.get_position()[1], second)


def test_bad_parameter_raises_a_warning_until_clean_warn(emu, arm):
    make_ready(arm)
    assert arm.set_tcp_maxacc(-5) == 2  # WAR_CODE: the controller flags the parameter
    assert arm.get_err_warn_code() == (0, [0, 12])
    wait_until(lambda: arm.warn_code == 12)
    assert arm.clean_warn() == 0 and arm.get_err_warn_code() == (0, [0, 0])


def test_tcp_offset_moves_the_reported_tcp_and_the_targets(emu, arm):
    make_ready(arm)
    assert arm.set_tcp_offset([0, 0, 50, 0, 0, 0]) == 0
    assert emu.snapshot().tcp_offset == pytest.approx((0, 0, 50, 0, 0, 0))
    assert pose_close(arm.get_position()[1], [206, 0, 70.5, 180, 0, 0])  # tool down: TCP 50 mm lower
    assert arm.set_position(320, 0, 150, 180, 0, 0, speed=200, wait=True) == 0
    flange, _ = kin.forward(emu.snapshot().joints_deg)
    assert flange == pytest.approx([320, 0, 200], abs=0.1)


def test_unreachable_target_is_refused_and_the_arm_stays(emu, arm):
    make_ready(arm)
    before = emu.snapshot().joints_deg
    assert arm.set_position(1500, 0, 200, 180, 0, 0, speed=200, wait=True) == 1  # ERR_CODE
    assert arm.get_err_warn_code() == (0, [21, 0])  # kinematic error
    assert arm.get_state() == (0, 4)
    assert emu.snapshot().joints_deg == before
    wait_until(lambda: arm.error_code == 21)
    make_ready(arm)
    assert arm.set_position(300, 0, 200, 180, 0, 0, speed=200, wait=True) == 0


def test_joint_limits_client_side_and_controller_side(emu):
    checked = connect(emu)
    make_ready(checked)
    # the SDK's own range check stops it before anything is sent: -8, no MOVE_JOINT frame
    assert checked.set_servo_angle(angle=[0, 0, 0, -30, 0, 0, 0], speed=30, wait=True) == -8
    assert emu.commands_named("MOVE_JOINT") == []
    checked.disconnect()
    unchecked = connect(emu, check_joint_limit=False)
    make_ready(unchecked)
    assert unchecked.set_servo_angle(angle=[0, 0, 0, -30, 0, 0, 0], speed=30, wait=True) == 1
    assert unchecked.get_err_warn_code() == (0, [23, 0])  # joints angle exceed limit
    assert emu.snapshot().joints_deg == pytest.approx((0.0,) * 7)
    assert len(emu.commands_named("MOVE_JOINT")) == 1


def test_stop_now_with_set_state_4_and_emergency_stop(emu_with):
    clock = emulator_clock()
    emu = emu_with(clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    start, end = [300.0, -100.0, 250.0, 180.0, 0.0, 0.0], [300.0, 100.0, 250.0, 180.0, 0.0, 0.0]
    with clock.running():
        assert arm.set_position(*start, speed=300, wait=True) == 0
    assert arm.set_position(*end, speed=100, mvacc=1000, wait=False) == 0  # 0.42 s scaled
    clock.advance(0.15)
    assert arm.set_state(4) == 0
    _, stopped = arm.get_position()
    clock.advance(1.0)  # long past the time the move would have taken
    assert arm.get_state() == (0, 4) and arm.get_position()[1] == stopped and between(start, end, stopped)
    assert arm.set_position(*end, speed=100, wait=False) == 9  # not ready until set_state(0)
    assert arm.set_state(0) == 0
    assert arm.set_position(*start, speed=100, mvacc=1000, wait=False) == 0
    clock.advance(0.05)  # about 20 mm of the 70 back
    arm.emergency_stop()  # the SDK's software stop: set_state(4) until the state reads 4
    assert arm.get_state() == (0, 4) and arm.get_err_warn_code() == (0, [0, 0])
    _, halted = arm.get_position()
    clock.advance(1.0)
    assert arm.get_position()[1] == halted and between(stopped, start, halted)  # stopped on the way back
    make_ready(arm, clock)


# ---------------------------------------------------------------------------- faults


def test_collision_fault_from_the_plan(emu_with):
    clock = emulator_clock()
    emu = emu_with(faults="collision@2", clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    start, end = [300.0, -100.0, 200.0, 180.0, 0.0, 0.0], [300.0, 100.0, 200.0, 180.0, 0.0, 0.0]
    with clock.running():
        assert arm.set_position(*start, speed=300, wait=True) == 0  # motion command 1: fine
    sent = len(emu.commands)
    answer: dict[str, int] = {}
    waiting = threading.Thread(  # motion command 2: collision half way, the SDK says HAS_ERROR
        target=lambda: answer.setdefault("code", arm.set_position(*end, speed=50, mvacc=500, wait=True))
    )
    waiting.start()

    def in_its_wait() -> bool:  # the SDK polls the state after the move's reply: it waits for the move
        names = [c.name for c in emu.commands[sent:]]
        return "MOVE_LINE" in names and "GET_STATE" in names[names.index("MOVE_LINE") :]

    # the clock stands still until then, so the collision comes while the SDK waits, however late
    # a loaded machine runs its thread
    wait_until(in_its_wait, "the SDK waiting for the move")
    with clock.running():
        waiting.join(WAIT_S)
        assert answer == {"code": 1}
        assert arm.error_code == 31
        wait_until(lambda: arm.get_state() == (0, 4))
    _, stopped = arm.get_position()
    assert between(start, end, stopped)  # stopped where it was, about half way
    assert abs(stopped[1]) < 20
    assert arm.set_position(*end, speed=200, wait=False) == 1  # refused until recovery
    assert arm.get_position()[1] == stopped
    make_ready(arm, clock)
    with clock.running():
        assert arm.set_position(*end, speed=200, mvacc=2000, wait=True) == 0
    assert pose_close(arm.get_position()[1], end)


def test_stall_fault_never_completes(emu_with):
    clock = emulator_clock()
    emu = emu_with(clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    emu.arm_fault("stall", at_fraction=0.3)
    target = [300.0, 150.0, 250.0, 180.0, 0.0, 0.0]  # about 0.24 s away, scaled
    with clock.running():  # the SDK gives up at its timeout
        assert arm.set_position(*target, speed=200, mvacc=2000, wait=True, timeout=0.4) == 100
    clock.advance(10.0)  # forty times the move's planned time
    _, first = arm.get_position()
    clock.advance(10.0)
    assert arm.get_state() == (0, 1) and arm.get_position()[1] == first and emu.snapshot().moving
    assert not pose_close(first, target)  # stuck on the way: the stalled move never ends
    assert arm.get_cmdnum() == (0, 1)
    assert arm.set_state(4) == 0 and arm.get_state() == (0, 4) and not emu.snapshot().moving
    make_ready(arm, clock)
    with clock.running():
        assert arm.set_position(300, 0, 250, 180, 0, 0, speed=200, wait=True) == 0


def test_drop_fault_disconnects_the_sdk_and_the_emulator_listens_on(emu):
    arm = connect(emu)
    make_ready(arm)
    emu.arm_fault("drop", at_fraction=0.2)
    target = [300.0, 100.0, 250.0, 180.0, 0.0, 0.0]
    assert arm.set_position(*target, speed=200, mvacc=2000, wait=False) == 0
    wait_until(lambda: not arm.connected)  # the SDK sees its sockets closed
    assert arm.get_state()[0] == -1  # APIState.NOT_CONNECTED
    assert emu.snapshot().connected_clients == 0
    again = connect(emu)  # still listening
    assert again.connected
    wait_until(lambda: again.get_state() == (0, 2))  # the controller finished the move meanwhile
    assert pose_close(again.get_position()[1], target)


def test_estop_fault_reaches_the_sdk_as_an_emergency_stop(emu_with):
    emu = emu_with(estop_hold_s=None)
    arm = connect(emu)
    make_ready(arm)
    emu.arm_fault("estop")
    # slow, so the stop comes after the SDK's frame that follows the move's reply (as for a collision)
    code = arm.set_position(300, 100, 250, 180, 0, 0, speed=40, mvacc=400, wait=True)
    assert code in (-9, 1)  # EMERGENCY_STOP if the SDK polls state 4 first, HAS_ERROR if a report came first
    wait_until(lambda: arm.error_code == 1 and arm.state == 4)  # the SDK learns it from its reports
    assert emu.snapshot().emergency_stop_pressed
    assert arm.motion_enable(True) == 0 and arm.set_state(0) == 0
    assert arm.get_state() == (0, 4) and not emu.snapshot().motion_enabled  # no motor power while pressed
    emu.release_emergency_stop()
    make_ready(arm)
    assert arm.set_position(300, 0, 250, 180, 0, 0, speed=200, wait=True) == 0


def test_planned_estop_is_released_by_the_operator_after_the_hold(emu_with):
    emu = emu_with(faults="estop@1", estop_hold_s=0.2)
    arm = connect(emu)
    make_ready(arm)
    arm.set_position(300, 100, 250, 180, 0, 0, speed=200, mvacc=2000, wait=True)
    wait_until(lambda: arm.error_code == 1)
    wait_until(lambda: not emu.snapshot().emergency_stop_pressed)
    assert arm.get_err_warn_code() == (0, [1, 0])  # released, not yet cleared
    make_ready(arm)
    assert arm.error_code == 0 and emu.snapshot().error_code == 0


# ---------------------------------------------------------------------------- end effectors


def test_gripper_round_trip_over_rs485(emu_with):
    clock = emulator_clock()
    emu = emu_with(clock=clock)
    arm = connect(emu)
    make_ready(arm, clock)
    assert arm.set_gripper_enable(True) == 0
    assert arm.set_gripper_mode(0) == 0
    assert arm.set_gripper_speed(3000) == 0
    assert arm.get_gripper_position() == (0, 850)
    assert arm.get_gripper_err_code() == (0, 0)
    with clock.running():  # the SDK polls the fingers until they arrive
        assert arm.set_gripper_position(200, wait=True) == 0
    assert arm.get_gripper_position() == (0, 200)
    assert arm.set_gripper_position(600, wait=False) == 0
    assert arm.get_gripper_position() == (0, 200)  # returned at once: no time has passed
    clock.advance(0.04)  # 3000 r/min is 1000 pulses/s on the real gripper, 5000 scaled: half way
    _, moving = arm.get_gripper_position()
    assert 200 < moving < 600
    clock.advance(0.05)
    assert arm.get_gripper_position() == (0, 600)
    assert arm.clean_gripper_error() == 0
    snap = emu.snapshot()
    assert snap.gripper_enabled and snap.gripper_position == 600
    frames = [c.params for c in emu.commands_named("RS485_RTU")]
    assert (9, 8, 0x10, 0x07, 0x00, 0, 2, 4, 0, 0, 600 >> 8, 600 & 0xFF) in frames  # target 600 to slave 8


def test_vacuum_cup_round_trip(emu, arm):
    make_ready(arm)
    assert arm.get_vacuum_gripper() == (0, -1)  # off
    assert arm.set_vacuum_gripper(True, wait=False) == 0
    assert emu.snapshot().vacuum_on
    wait_until(lambda: arm.get_vacuum_gripper() == (0, 1))  # holding
    assert arm.set_vacuum_gripper(True, wait=True) == 0
    emu.object_at_cup = False
    wait_until(lambda: arm.get_vacuum_gripper() == (0, 0))  # on, nothing held
    assert arm.set_vacuum_gripper(False, wait=False) == 0
    assert arm.get_vacuum_gripper() == (0, -1) and not emu.snapshot().vacuum_on


def test_kinematics_registers_answer_like_the_controller(emu, arm):
    code, joints = arm.get_inverse_kinematics([300, 0, 200, 180, 0, 0])
    assert code == 0 and pose_close(
        [*kin.forward(joints)[0], *kin.forward(joints)[1]], [300, 0, 200, 180, 0, 0]
    )
    code, pose = arm.get_forward_kinematics([0, 20, 0, 60, 0, 40, 0])
    position, rpy = kin.forward([0, 20, 0, 60, 0, 40, 0])
    assert code == 0 and pose_close(pose, [*position, *rpy])
    code, _ = arm.get_inverse_kinematics([1500, 0, 200, 180, 0, 0])
    assert code == 10  # invalid: no solution


# ---------------------------------------------------------------------------- the command log


def test_commands_records_every_frame_decoded(emu, arm):
    make_ready(arm)
    assert arm.set_tcp_maxacc(5000) == 0 and arm.set_tcp_jerk(20000) == 0
    assert arm.set_position(310, 20, 220, 180, 0, 45, speed=150, mvacc=1500, wait=True) == 0
    assert arm.set_self_collision_detection(True) == 0  # not modelled: acknowledged and logged
    line = emu.commands_named("MOVE_LINE")[-1]
    assert line.register == 21
    assert line.params[:6] == pytest.approx([310, 20, 220, math.pi, 0, math.radians(45)], rel=1e-6)
    assert line.params[6:8] == pytest.approx([150, 1500])
    assert line.params[10:13] == (0, 0, 0)  # base coordinates, rpy, not a check-only move
    assert emu.commands_named("SET_TCP_MAXACC")[-1].params == pytest.approx((5000.0,))
    assert emu.commands_named("SET_SELF_COLLIS_CHECK")[-1].params == (1,)
    names = [c.name for c in emu.commands]
    assert names[0] == "GET_VERSION"
    assert names.index("SET_FEEDBACK_TYPE") < names.index("MOVE_LINE")  # the SDK's wait=True feedback
    times = [c.time_s for c in emu.commands]
    assert times == sorted(times) and times[0] >= 0


def test_two_emulators_report_serial_numbers_of_their_own(emu_with):
    first, second = emu_with(), emu_with()
    numbers = {connect(first).get_robot_sn()[1], connect(second).get_robot_sn()[1]}
    assert numbers == {serial_numbers_for(first.host)[0], serial_numbers_for(second.host)[0]}
    assert len(numbers) == 2


def test_serial_numbers_come_from_the_address_in_the_form_the_sdk_reads():
    assert serial_numbers_for("127.0.0.21") == ("XI1303EMU021", "AC1303EMU021")
    assert serial_numbers_for("127.0.1.7") == ("XI1303EMU007", "AC1303EMU007")
    robot, box = serial_numbers_for("localhost")  # not an address: three digits of a checksum
    assert robot[:9] == "XI1303EMU" and robot[9:].isdigit() and len(robot) == 12
    assert box == "AC" + robot[2:]


def test_stop_ends_every_thread_and_connection_with_clients_connected():
    # how fast stop() is (it joins for at most a second) is a figure for a benchmark, not a test
    before = set(threading.enumerate())
    emulator = XArmEmulator(next_host(), time_scale=SCALE).start()
    sdk = connect(emulator)
    ours = {t for t in threading.enumerate() if t.name.startswith("xarm-")} - before
    assert {t.name for t in ours} >= {TICKER_THREAD, "xarm-accept-502", "xarm-accept-30002"}
    assert any(t.name.startswith("xarm-client-") for t in ours)
    emulator.stop()
    wait_until(lambda: not any(t.is_alive() for t in ours), "every emulator thread to end")
    wait_until(lambda: not sdk.connected)
    assert emulator.report_clients == 0 and emulator.snapshot().connected_clients == 0


def test_serve_runs_until_sigint_and_prints_connections_and_faults():
    host = next_host()
    code = f"from cell.emulators.xarm import serve; serve({host!r}, 'collision@1', {SCALE})"
    proc = subprocess.Popen(
        [sys.executable, "-u", "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    try:
        banner = proc.stdout.readline()
        sn = serial_numbers_for(host)[0]
        assert f"xArm 7 emulator (firmware v2.6.0, SN {sn}) on {host}" in banner and "collision@1" in banner
        arm = connect(host)  # the emulator runs in the child process
        make_ready(arm)
        # The collision comes half way through the move (0.8 s scaled). With wait=True the SDK
        # restores the feedback type right after the move's reply and reads "ready" from that
        # frame's status byte: a collision after that frame returns 1 (error), one that a loaded
        # machine let come before it 9 (not ready), as it would on the real arm. Both are the
        # SDK seeing the fault; which one comes first is pinned, on the emulator's own clock, by
        # test_collision_fault_from_the_plan. This test is about serve's process and its output.
        assert arm.set_position(300, 100, 200, 180, 0, 0, speed=40, mvacc=400, wait=True) in (1, 9)
        wait_until(lambda: arm.error_code == 31, "the collision's error code in the SDK's reports")
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert "command client 127.0.0.1" in out and "report client 127.0.0.1" in out
    assert "fault collision strikes MOVE_LINE" in out


# ---------------------------------------------------------------------------- fault plans


def test_fault_plan_parses_good_specs():
    plan = FaultPlan.parse("collision@3, stall@5,drop=0.25,estop=0")
    assert plan.at_command == ((3, "collision"), (5, "stall"))
    assert plan.probabilities == (("drop", 0.25), ("estop", 0.0))
    assert plan.describe() == "collision@3,stall@5,drop=0.25,estop=0"
    assert not FaultPlan.parse("") and not FaultPlan.parse(None) and not FaultPlan.parse("estop=0")
    rng = random.Random(0)
    assert [plan.fault_for(n, rng) for n in (3, 5)] == ["collision", "stall"]


@pytest.mark.parametrize(
    "spec, bad",
    [
        ("bogus@1", "bogus@1"),
        ("collision@0", "collision@0"),
        ("collision@x", "collision@x"),
        ("stall=1.5", "stall=1.5"),
        ("stall=often", "stall=often"),
        ("collision", "collision"),
        ("collision@3,stall@3", "stall@3"),
    ],
)
def test_fault_plan_rejects_bad_items_by_name(spec, bad):
    with pytest.raises(ValueError, match=f"'{bad}'"):
        FaultPlan.parse(spec)


def test_probabilistic_faults_follow_the_seed():
    plan = FaultPlan.parse("collision=0.3,stall=0.2")
    draws = [[plan.fault_for(n, rng) for n in range(1, 200)] for rng in (random.Random(5), random.Random(5))]
    assert draws[0] == draws[1]
    assert 0.3 < sum(d == "collision" for d in draws[0]) / 199 < 0.5
    assert {d for d in draws[0]} == {None, "collision", "stall"}
    always = FaultPlan.parse("drop=1")
    assert all(always.fault_for(n, random.Random(1)) == "drop" for n in range(1, 5))


def test_bad_fault_kind_and_fraction_for_arm_fault(emu):
    with pytest.raises(ValueError, match="unknown fault kind 'melt'"):
        emu.arm_fault("melt")
    with pytest.raises(ValueError, match="at_fraction"):
        emu.arm_fault("stall", at_fraction=1.5)


def test_frames_split_and_replies_echo_the_header():
    splitter = proto.FrameSplitter()
    raw = struct.pack(">HHHB", 7, 3, 1, 13) + struct.pack(">HHHB", 8, 3, 2, 19) + b"\x00"
    frames = splitter.feed(raw[:5]) + splitter.feed(raw[5:])
    assert [(f.transaction_id, f.register, f.params) for f in frames] == [(7, 13, b""), (8, 19, b"\x00")]
    reply = proto.encode_reply(frames[0], proto.STATUS_ERROR, b"\x04")
    assert reply == struct.pack(">HHHBBB", 7, 3, 3, 13, 0x40, 4)
