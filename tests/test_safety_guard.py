"""The safety guard: every arm target checked against the workspace and the joint limits before it is sent."""

from __future__ import annotations

import numpy as np
import pytest
from py_trees.common import Status

from cell.config import parse_cell
from cell.devices.handles import HandleState
from cell.devices.interfaces import Pose
from cell.devices.safety import ArmMount, GuardedArm, Home, MoveTo, Swing, Workspace, check_motion_script
from cell.factory import build_airplane_cell
from skills import Fold, LoadPaper, Throw
from skills.design_ports import Side
from tests.conftest import GOOD_DESIGN, bind, context_for, tick_until_done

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
    ctx.thinker.shutdown(wait=True)
    ctx.store.close()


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
