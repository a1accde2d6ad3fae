"""Whether a gripper holds something comes from the device: the xArm Gripper's fingers, emulated.

The unmodified SDK closing on an object in the emulated gripper sees the fingers stall at its
width and returns 0; the cell's xArm driver reads the position afterwards and answers True (held),
False (closed onto nothing) or None (a sheet: too thin to feel). ``paperbot emulate xarm`` puts an
object between the fingers (``--gripper-object-mm``) and under the vacuum cup (``--cup-object``).
A skill whose grasp answers None goes on, and says in its feedback that it assumed the hold.
"""

from __future__ import annotations

import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from py_trees.common import Status

from cell.devices.handles import CommandHandle, DeviceFault, HandleState
from cell.devices.interfaces import Pose
from cell.devices.safety import ArmMount
from cell.drivers.xarm_arm import GRIPPER_FELT_MM, GRIPPER_PULSES_PER_MM, XArmArm, XArmSettings
from cell.emulators.xarm.pytest_plugin import next_loopback_address
from cell.sheet.airplane_folds import HOLDER_GRIP_MM
from skills import Fold, LoadPaper, Throw
from skills.design_ports import Side
from tests.emulator_process import REPO, EmulatorProcess, emulator_process
from tests.helpers import CLI, GOOD_DESIGN, WAIT_S, bind, settle, tick_until_done, wait_for, wait_until
from tests.test_skills import build_plane

xarm_wrapper = pytest.importorskip("xarm.wrapper")

SCALE = 5.0  # the fingers move five times faster than on the real gripper
HOLDER_WIDTH_PULSES = round(HOLDER_GRIP_MM * GRIPPER_PULSES_PER_MM)  # 79


@pytest.fixture
def sdk_clients() -> Iterator[list]:
    """SDK clients a test connects; disconnected after it, off the test's time."""
    clients: list = []
    yield clients
    for client in clients:
        threading.Thread(target=client.disconnect, daemon=True).start()


def connect(host: str, clients: list):
    """The unmodified SDK, connected and ready, its gripper enabled (as the driver's open does)."""
    sdk = xarm_wrapper.XArmAPI(host, is_radian=False, do_not_open=True, forbid_uds=True)
    sdk.connect()
    clients.append(sdk)
    sdk.clean_error()
    sdk.motion_enable(True)
    sdk.set_mode(0)
    sdk.set_state(0)
    assert sdk.set_gripper_mode(0) == 0 and sdk.set_gripper_enable(True) == 0
    assert sdk.set_gripper_speed(3000) == 0
    return sdk


# -- the emulated gripper, through the real SDK --------------------------------------------------


def test_the_sdk_closing_on_an_emulated_object_stalls_at_its_width_and_returns_0(xarm_emulator, sdk_clients):
    emulator = xarm_emulator(time_scale=SCALE, object_in_gripper_mm=HOLDER_GRIP_MM)
    sdk = connect(emulator.host, sdk_clients)
    assert sdk.get_gripper_version() == (0, "3.3.0")  # below 3.4.3: the SDK waits on the position
    assert sdk.set_gripper_position(0, wait=True, timeout=10) == 0  # stalled short of 0: done, not a timeout
    assert sdk.get_gripper_position() == (0, HOLDER_WIDTH_PULSES)
    assert not emulator.controller.gripper.moving  # stopped on the object, as a real gripper's fingers
    assert emulator.snapshot().gripper_position == pytest.approx(HOLDER_GRIP_MM * GRIPPER_PULSES_PER_MM)
    assert sdk.set_gripper_position(850, wait=True, timeout=10) == 0  # opening moves away as usual
    assert sdk.get_gripper_position() == (0, 850)
    emulator.object_in_gripper_mm = 0.0  # nothing between the fingers: they close all the way
    assert sdk.set_gripper_position(0, wait=True, timeout=10) == 0
    assert sdk.get_gripper_position() == (0, 0)


def test_an_object_wider_than_the_stroke_is_refused():
    from cell.emulators.xarm.end_effectors import XArmGripper

    with pytest.raises(ValueError, match=r"0\.\.86 mm across, not 90"):
        XArmGripper(object_mm=90.0)


# -- the driver: the answer of a close -------------------------------------------------------------


def gripper_arm(host: str, api_class: Any = None) -> XArmArm:
    """The cell's xArm driver with the gripper on an emulator at ``host``, opened."""
    settings = XArmSettings(host=host, tool="gripper", park=Pose(300.0, 0.0, 300.0), mount=ArmMount())
    arm = XArmArm("folder", settings, api_class=api_class)
    arm.open()
    return arm


def answer(handle: CommandHandle) -> Any:
    """The result of a command that must succeed."""
    assert wait_for(handle, timeout_s=WAIT_S) is HandleState.DONE, handle.fault
    return handle.result


def test_the_driver_feels_a_holder_held_and_a_close_onto_nothing_and_cannot_tell_a_sheet(xarm_emulator):
    emulator = xarm_emulator(time_scale=SCALE, object_in_gripper_mm=HOLDER_GRIP_MM)
    arm = gripper_arm(emulator.host)
    try:
        assert answer(arm.set_gripper(False)) is False
        assert answer(arm.set_gripper(True, object_mm=HOLDER_GRIP_MM)) is True
        assert emulator.snapshot().gripper_position == pytest.approx(HOLDER_GRIP_MM * GRIPPER_PULSES_PER_MM)
        assert answer(arm.set_gripper(False)) is False
        assert answer(arm.set_gripper(True)) is None  # object_mm 0, a sheet: below what the fingers feel
        assert answer(arm.set_gripper(False)) is False
        emulator.object_in_gripper_mm = 0.0
        assert answer(arm.set_gripper(True, object_mm=HOLDER_GRIP_MM)) is False  # closed onto nothing
        assert emulator.snapshot().gripper_position == 0
        assert answer(arm.set_gripper(True)) is None  # nor can it tell that a sheet is missing
        assert answer(arm.set_gripper(True, object_mm=GRIPPER_FELT_MM / 2)) is None
        assert answer(arm.set_gripper(False)) is False
        emulator.object_in_gripper_mm = 2.0  # something, but far thinner than the holder: not it
        assert answer(arm.set_gripper(True, object_mm=HOLDER_GRIP_MM)) is False
    finally:
        arm.close()


class _PositionUnreadable(xarm_wrapper.XArmAPI):
    """The real SDK, except that the gripper's position read fails as on a gripper fault (a bare 102)."""

    def get_gripper_position(self, **kwargs: Any) -> Any:
        return 102


def test_a_position_that_cannot_be_read_after_a_close_is_a_gripper_fault(xarm_emulator):
    emulator = xarm_emulator(time_scale=SCALE, object_in_gripper_mm=HOLDER_GRIP_MM)
    arm = gripper_arm(emulator.host, api_class=_PositionUnreadable)
    try:
        handle = arm.set_gripper(True, object_mm=HOLDER_GRIP_MM)
        assert wait_for(handle, timeout_s=WAIT_S) is HandleState.FAILED
        assert handle.fault.kind == "gripper_error"
        assert "could not read the gripper's position after closing (SDK code 102" in handle.fault.message
        assert answer(arm.set_gripper(True)) is None  # a sheet's close reads no position
    finally:
        arm.close()


# -- paperbot emulate xarm --gripper-object-mm MM --cup-object --------------------------------------


@contextmanager
def emulate_xarm(*args: str) -> Iterator[EmulatorProcess]:
    """``paperbot emulate xarm`` on a loopback address of its own (:attr:`host`), with ``args``."""
    host = next_loopback_address()
    with emulator_process("xarm", "--host", host, "--time-scale", str(SCALE), *args) as emulator:
        emulator.host = host
        yield emulator


def test_emulate_xarm_puts_an_object_between_the_fingers_and_under_the_cup(sdk_clients):
    with emulate_xarm("--gripper-object-mm", "8", "--cup-object") as emulator:
        assert emulator.announcement.startswith("xArm 7 emulator (firmware v2.6.0, SN XI1303EMU")
        assert f" on {emulator.host}: " in emulator.announcement
        assert emulator.announcement.endswith("; gripper object 8 mm; cup object present"), (
            emulator.announcement
        )
        sdk = connect(emulator.host, sdk_clients)
        assert sdk.set_gripper_position(0, wait=True, timeout=10) == 0
        assert sdk.get_gripper_position() == (0, HOLDER_WIDTH_PULSES)
        assert sdk.set_vacuum_gripper(True, wait=False) == 0
        wait_until(lambda: sdk.get_vacuum_gripper() == (0, 1))  # vacuum built on the object
        assert emulator.interrupt() == 0


def test_emulate_xarm_by_default_has_nothing_at_either_tool(sdk_clients):
    with emulate_xarm() as emulator:
        assert emulator.announcement.endswith("; gripper object none; cup object none"), emulator.announcement
        sdk = connect(emulator.host, sdk_clients)
        assert sdk.set_gripper_position(0, wait=True, timeout=10) == 0
        assert sdk.get_gripper_position() == (0, 0)
        assert sdk.set_vacuum_gripper(True, wait=True, timeout=1) == 41  # the cup sucks on air: no vacuum
        assert sdk.get_vacuum_gripper() == (0, 0)  # on, nothing held
        assert emulator.interrupt() == 0


def test_emulate_xarm_help_describes_the_objects_and_refuses_one_wider_than_the_stroke():
    shown = subprocess.run([*CLI, "emulate", "xarm", "--help"], capture_output=True, text=True, cwd=REPO)
    assert shown.returncode == 0
    help_text = " ".join(shown.stdout.split())
    assert "--gripper-object-mm MM" in help_text and "default 0: nothing" in help_text
    assert "--cup-object" in help_text and "an object under the vacuum cup" in help_text
    refused = subprocess.run(
        [*CLI, "emulate", "xarm", "--host", next_loopback_address(), "--gripper-object-mm", "100"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=WAIT_S,
    )
    assert refused.returncode == 2 and refused.stdout == ""
    assert refused.stderr.splitlines() == [
        "paperbot: an object between the fingers is 0..86 mm across, not 100"
    ]


# -- a skill whose grasp the arm cannot feel -------------------------------------------------------


class UnfeltGripper:
    """The simulated folder, except that a close answers None: an arm with no sensor for what it grasps.

    The simulated world still grasps what is under the fingers; only the answer is withheld.
    """

    def __init__(self, arm: Any) -> None:
        self.arm = arm
        self.name = arm.name
        self.closes: list[float] = []  #: object_mm of each close

    def __getattr__(self, attribute: str) -> Any:
        return getattr(self.arm, attribute)

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        inner = self.arm.set_gripper(closed, object_mm)
        if closed:
            self.closes.append(object_mm)

        def poll(handle: CommandHandle) -> None:
            state = inner.poll()
            if state is HandleState.DONE:
                handle.succeed(None if closed else inner.result)
            elif state is not HandleState.PENDING:
                handle.fail(inner.fault or DeviceFault("cancelled", self.name, "cancelled"))

        return CommandHandle(inner.description, poll_hook=poll, cancel_hook=lambda _h: inner.cancel())


def tick_collecting(node, ctx, max_ticks: int = 5000, period: float = 0.1) -> tuple[Status, list[str]]:
    """Tick ``node`` on the simulated clock until it leaves RUNNING; its status and every feedback message."""
    messages: list[str] = []
    for _ in range(max_ticks):
        node.tick_once()
        messages.append(node.feedback_message)
        if node.status != Status.RUNNING:
            settle(ctx)
            return node.status, messages
        ctx.cell.clock.advance(period)
    raise AssertionError(f"{node.name} still RUNNING after {max_ticks} ticks: {node.feedback_message}")


def test_a_fold_whose_grasp_cannot_be_felt_goes_on_and_says_it_assumed_the_hold(sim):
    ctx, _world = sim
    assert tick_until_done(bind(LoadPaper("load", ctx)), ctx) == Status.SUCCESS
    folder = UnfeltGripper(ctx.cell.folder)
    ctx.cell.folder = folder
    status, messages = tick_collecting(
        bind(Fold("fold_left", ctx), side=Side("left"), design=GOOD_DESIGN), ctx
    )
    assert status == Status.SUCCESS, messages[-1]
    assert folder.closes == [0.0]  # a sheet's corner: object_mm 0
    suffix = " [close gripper on the corner: assumed held: no sensor]"
    closing = max(i for i, m in enumerate(messages) if "4/9 close gripper on the corner (" in m)
    assert not any(suffix in m for m in messages[: closing + 1])  # nothing assumed before the check
    later = messages[closing + 1 :]
    assert later and all(m.endswith(suffix) for m in later), later
    assert any(m.startswith("folding left wing: 5/9 lift the corner over (") for m in later), later
    assert messages[-1] == "folding left wing: done" + suffix


def test_the_throw_closes_onto_the_holders_width(sim):
    ctx, world = sim
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    build_plane(ctx)
    folder = UnfeltGripper(ctx.cell.folder)
    ctx.cell.folder = folder
    status, messages = tick_collecting(bind(Throw("throw", ctx), design=GOOD_DESIGN), ctx)
    assert status == Status.SUCCESS, messages[-1]
    assert folder.closes == [HOLDER_GRIP_MM]
    assert messages[-1] == "throwing: done [grasp the holder: assumed held: no sensor]"
    assert len(world.flights) == 1


def test_a_close_onto_nothing_still_fails_the_grasp(sim):
    ctx, _world = sim  # no sheet on the table: the simulated gripper closes onto nothing (False)
    status, messages = tick_collecting(
        bind(Fold("fold_left", ctx), side=Side("left"), design=GOOD_DESIGN), ctx
    )
    assert status == Status.FAILURE
    assert ctx.last_fault.kind == "fold_slip"
    assert not any("assumed held" in m for m in messages)
