"""The safety guard: every arm target, and the path to it, checked against the workspace, the joint limits and a singularity margin before it is sent."""

from __future__ import annotations

import re

import numpy as np
import pytest
from py_trees.common import Status

from cell.config import parse_cell
from cell.devices import xarm7_kinematics as kinematics
from cell.devices.handles import HandleState
from cell.devices.interfaces import Pose
from cell.devices.path_check import LineSpeed, sample_line
from cell.devices.safety import (
    NOMINAL_SEED_DEG,
    ArmMount,
    GuardedArm,
    Home,
    MoveTo,
    Swing,
    Workspace,
    check_motion_script,
)
from cell.factory import build_airplane_cell
from skills import Fold, LoadPaper, Throw
from skills.design_ports import Side
from tests.helpers import GOOD_DESIGN, bind, context_for, tick_until_done

MOUNTED_CELL = {
    "name": "mounted",
    "devices": {
        "folder": {"type": "sim_arm", "tool": "gripper", "park": [200, 250, 300], "base": [150, 100, 0, 0]},
        "presser": {
            "type": "sim_arm",
            "tool": "presser",
            "park": [450, 250, 300],
            "base": [420, -260, 0, 90],
        },
        "feeder": {"type": "sim_feeder"},
        "holders": {"type": "sim_holder_rack"},
        "cameras": {"type": "sim_cameras"},
    },
}


class RecordingArm:
    """An arm that only records what reaches it (to prove that a refused target is never sent)."""

    name = "folder"

    def __init__(self) -> None:
        self.sent: list[tuple] = []

    def move_to(self, pose, speed_mm_s=None):
        self.sent.append(("move_to", pose))
        from cell.devices.handles import done_handle

        return done_handle("move")

    def swing_and_release(self, release_deg):
        self.sent.append(("swing", release_deg))
        from cell.devices.handles import done_handle

        return done_handle("swing", True)

    def home(self):
        self.sent.append(("home",))
        from cell.devices.handles import done_handle

        return done_handle("home")


def guarded(
    mount: ArmMount | None = None, workspace: Workspace | None = None
) -> tuple[GuardedArm, RecordingArm]:
    inner = RecordingArm()
    return GuardedArm(inner, workspace or Workspace(), Pose(200, 250, 300), mount), inner


def test_a_target_outside_the_workspace_is_refused_and_never_sent():
    arm, inner = guarded(workspace=Workspace(x=(-100, 600), y=(-400, 400), z=(0, 600)))
    handle = arm.move_to(Pose(650, 0, 100))
    assert handle.poll() is HandleState.FAILED and handle.fault.kind == "safety"
    assert "x = 650.0 mm is outside the workspace [-100, 600]" in handle.fault.message
    assert inner.sent == []
    assert arm.move_to(Pose(300, 0, 100)).poll() is HandleState.DONE
    assert inner.sent == [("move_to", Pose(300, 0, 100))]


def test_joint_limits_are_checked_through_the_arms_kinematics():
    mount = ArmMount(base=(0, 0, 0, 0), tcp_offset_mm=172.0)
    arm, inner = guarded(mount)
    assert arm.check([MoveTo(Pose(400, 0, 100))]) is None
    far = arm.move_to(Pose(680, 600, 0))  # inside the box, beyond the xArm 7's reach
    assert far.poll() is HandleState.FAILED and far.fault.kind == "safety"
    assert "(680, 600, 0) refused" in far.fault.message
    tight = ArmMount(
        base=(0, 0, 0, 0), tcp_offset_mm=172.0, joint_limits_deg=((-10, 10),) + mount.joint_limits_deg[1:]
    )
    arm2, inner2 = guarded(tight)
    sideways = arm2.move_to(Pose(0, 400, 100))  # needs J1 near 90 deg
    assert sideways.poll() is HandleState.FAILED and sideways.fault.kind == "safety"
    assert inner.sent == [] and inner2.sent == []


def test_the_swing_is_checked_against_its_joint_range_and_the_release_range():
    mount = ArmMount(base=(150, 100, 0, 0), tcp_offset_mm=172.0)
    arm, inner = guarded(mount)
    throw_pose = Pose(0, 0, 450)
    assert arm.check([MoveTo(throw_pose), Swing(45.0)]) is None
    assert "outside the swing [-15, 90]" in arm.check([MoveTo(throw_pose), Swing(120.0)])
    limited = ArmMount(
        base=(150, 100, 0, 0),
        tcp_offset_mm=172.0,
        joint_limits_deg=(mount.joint_limits_deg[0], (-118.0, 0.0), *mount.joint_limits_deg[2:]),
    )
    arm2, _ = guarded(limited)
    refusal = arm2.check([MoveTo(throw_pose), Swing(45.0)])
    assert refusal is not None and "the swing would reach J2" in refusal and "outside [-118, 0]" in refusal
    assert inner.sent == []


def test_home_is_checked_like_any_target():
    arm, inner = guarded(workspace=Workspace(z=(0, 250)))  # the park pose is at z = 300
    handle = arm.home()
    assert handle.poll() is HandleState.FAILED and "z = 300.0 mm" in handle.fault.message
    assert inner.sent == [] and arm.check([Home()]) is not None


def test_a_script_is_refused_at_its_first_bad_step_naming_step_and_arm():
    arm, inner = guarded(workspace=Workspace(z=(0, 500)))
    other, other_inner = guarded()
    steps = [
        ("move up", [(arm, MoveTo(Pose(300, 0, 100)))]),
        ("both arms", [(other, MoveTo(Pose(300, 0, 600))), (arm, MoveTo(Pose(300, 0, 200)))]),
        ("too high", [(arm, MoveTo(Pose(300, 0, 600)))]),
    ]
    assert check_motion_script(steps) == (
        "step 3/3 'too high': folder: target (300, 0, 600) refused: z = 600.0 mm is outside the workspace [0, 500]"
    )
    assert inner.sent == [] and other_inner.sent == []


@pytest.fixture
def mounted(tmp_path):
    config = parse_cell(MOUNTED_CELL, "mounted")
    cell, world = build_airplane_cell(config, seed=0)
    ctx = context_for(cell, tmp_path, trials=1)
    yield ctx, world
    ctx.close()


def test_a_fold_that_would_leave_the_workspace_is_refused_before_its_first_move(mounted):
    ctx, world = mounted
    assert tick_until_done(bind(LoadPaper("load", ctx)), ctx) == Status.SUCCESS
    folder = ctx.cell.folder
    folder.workspace = Workspace(x=(-700, 700), y=(-700, 700), z=(-5, 50))  # the fold lifts the corner to 60
    pose_before, motion_before = folder.arm.pose, folder.arm.motion_seconds
    node = bind(Fold("fold_left_wing", ctx), side=Side.LEFT, design=GOOD_DESIGN)
    assert tick_until_done(node, ctx) == Status.FAILURE
    assert "safety" in node.feedback_message and "step 5/9 'lift the corner over'" in node.feedback_message
    assert folder.arm.pose == pose_before and folder.arm.motion_seconds == motion_before  # nothing moved
    assert not folder.arm.gripper_closed and world.sheet.grasped_corner is None


def test_a_throw_whose_swing_breaks_a_joint_limit_is_refused_before_anything_moves(mounted):
    ctx, _world = mounted
    folder = ctx.cell.folder
    folder.mount = ArmMount(
        base=folder.mount.base,
        tcp_offset_mm=folder.mount.tcp_offset_mm,
        joint_limits_deg=(
            folder.mount.joint_limits_deg[0],
            (-118.0, 10.0),
            *folder.mount.joint_limits_deg[2:],
        ),
    )
    before = folder.arm.motion_seconds
    node = bind(Throw("throw_plane", ctx), design=GOOD_DESIGN)
    assert tick_until_done(node, ctx) == Status.FAILURE
    assert "step 7/7" in node.feedback_message and "the swing would reach J2" in node.feedback_message
    assert folder.arm.motion_seconds == before


def test_mounted_simulated_arms_reach_every_target_of_the_airplane_skills(mounted):
    """The example layout (the real cell file's) passes the whole build and throw."""
    ctx, world = mounted
    from tests.test_skills import build_plane

    build_plane(ctx)
    node = bind(Throw("throw_plane", ctx), design=GOOD_DESIGN)
    assert tick_until_done(node, ctx) == Status.SUCCESS
    assert ctx.cell.folder.refusals == [] and ctx.cell.presser.refusals == []
    q = ctx.cell.folder._last_solution
    assert q is not None and np.all(np.isfinite(q))


# -- paths, not only targets -------------------------------------------------------------------------

BASE_MOUNT = ArmMount(base=(150, 100, 0, 0), tcp_offset_mm=0.0)
WIDE = Workspace(x=(-700, 900), y=(-700, 700), z=(-5, 700))


def test_a_line_is_sampled_on_the_controllers_grid():
    start = BASE_MOUNT.solve(Pose(450, 100, 200), NOMINAL_SEED_DEG)
    position, rpy = BASE_MOUNT.to_base(Pose(550, 100, 200))
    samples = sample_line(start, position, rpy, 0.0, LineSpeed(100, 2000))
    assert samples is not None and samples.unreachable is None
    steps = np.linalg.norm(np.diff(samples.positions_mm, axis=0), axis=1)
    assert (
        len(steps) in (20, 21) and np.all(steps <= 5.0) and np.all(steps > 4.7)
    )  # 100 mm at most 5 mm apart
    tool, _ = kinematics.forward(samples.end_joints, 0.0)
    assert np.allclose(tool, position, atol=0.1)  # the last sample is the target
    turned = sample_line(start, *BASE_MOUNT.to_base(Pose(450, 100, 200, yaw=30)), 0.0, LineSpeed())
    assert turned is not None and len(turned.fractions) - 1 in (10, 11)  # 30 deg of turn in 3 deg steps


def test_a_line_between_two_reachable_targets_that_crosses_a_joint_limit_is_refused():
    above, beyond = Pose(30, 410, 166), Pose(153, -179, 213)
    arm, inner = guarded(BASE_MOUNT, WIDE)
    first = BASE_MOUNT.solve(above, arm._seed())
    BASE_MOUNT.solve(beyond, first)  # each target on its own is inside every joint range
    refusal = arm.first_refusal([MoveTo(above), MoveTo(beyond)])
    assert refusal is not None and refusal[0] == 1
    assert re.fullmatch(
        r"line point \d+% of the way \(.+\): J4 = -1\d\.\d deg is within 0\.5 deg of its range \[-11, 225\]",
        refusal[1],
    ), refusal[1]
    assert arm.move_to(above).state is HandleState.DONE
    handle = arm.move_to(beyond)
    assert handle.state is HandleState.FAILED and handle.fault.kind == "safety"
    assert inner.sent == [("move_to", above)]  # the refused line never reached the arm


def test_a_line_near_a_singularity_is_refused_at_speed_and_passed_slowly():
    script = [MoveTo(Pose(373, -51, 464)), MoveTo(Pose(303, -232, 94))]
    fast = GuardedArm(RecordingArm(), WIDE, Pose(200, 250, 300), BASE_MOUNT, speed=LineSpeed(150, 2000))
    refusal = fast.first_refusal(script)
    assert refusal is not None and refusal[0] == 1
    assert "J5 would need" in refusal[1] and "at 150 mm/s, over the 144 deg/s margin" in refusal[1]
    slow = GuardedArm(RecordingArm(), WIDE, Pose(200, 250, 300), BASE_MOUNT, speed=LineSpeed(20, 2000))
    assert slow.first_refusal(script) is None
    assert (
        fast.first_refusal([script[0], MoveTo(script[1].pose, speed_mm_s=20)]) is None
    )  # the move's own speed


def test_homing_is_checked_along_its_joint_path():
    arm, _inner = guarded(BASE_MOUNT, WIDE)
    assert arm.first_refusal([MoveTo(Pose(500, -200, 100)), Home()]) is None
    low = Workspace(x=(-700, 900), y=(-700, 700), z=(-5, 320))  # park at z 300; the way there rises above 320
    arm, _inner = guarded(BASE_MOUNT, low)
    refusal = arm.first_refusal([MoveTo(Pose(500, -200, 100)), Home()])
    assert refusal is not None and refusal[0] == 1 and refusal[1].startswith("the joint move "), refusal
