"""Safety before motion: every arm target is checked against its limits before it is sent.

:class:`GuardedArm` wraps any :class:`~cell.devices.interfaces.Arm`, simulated or real, and checks
each target before the command reaches the arm: the tool must stay inside the arm's workspace box
(cell frame), and, for an arm whose mount in the cell is known (:class:`ArmMount`), the joint
configuration that reaches the target must lie inside the joint limits (xArm 7 kinematics,
:mod:`cell.devices.xarm7_kinematics`). A refused target fails its command with a ``safety``
fault and nothing is sent.

Skills check a whole motion script when it starts (:meth:`GuardedArm.check`), before its first
move, so a design that would take an arm out of bounds half-way through a fold is refused
before the fold begins. The check chains the joint solutions from one target to the next, as
the arm would travel them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cell.devices import xarm7_kinematics as kinematics
from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.interfaces import Arm, Pose

TOOL_DOWN_ROLL_DEG = 180.0
"""Every target of the cell's skills has the tool pointing straight down (roll 180, pitch 0)."""

NOMINAL_SEED_DEG = np.array([0.0, -20.0, 0.0, 60.0, 0.0, 80.0, 0.0])
"""A tool-down, elbow-up configuration of the xArm 7 to solve from when nothing better is known
(and the configuration family the park pose is always solved in, so homing is repeatable)."""


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box (cell frame, mm) that an arm's tool must stay inside."""

    x: tuple[float, float] = (-700.0, 700.0)
    y: tuple[float, float] = (-700.0, 700.0)
    z: tuple[float, float] = (-5.0, 900.0)

    def refuses(self, pose: Pose) -> str | None:
        """None if ``pose`` is inside; else which axis is out and by how much."""
        for axis in ("x", "y", "z"):
            low, high = getattr(self, axis)
            value = getattr(pose, axis)
            if not low <= value <= high:
                return f"{axis} = {value:.1f} mm is outside the workspace [{low:g}, {high:g}]"
        return None


@dataclass(frozen=True)
class MoveTo:
    """A linear move of the tool to ``pose`` (cell frame)."""

    pose: Pose
    speed_mm_s: float | None = None


@dataclass(frozen=True)
class Swing:
    """The throwing swing, releasing at ``release_deg``."""

    release_deg: float


@dataclass(frozen=True)
class Home:
    """Back to the park pose."""


Motion = MoveTo | Swing | Home


@dataclass(frozen=True)
class SwingGeometry:
    """How an arm's throwing swing turns one joint (see :class:`cell.config.SwingConfig`)."""

    joint: int = 2
    direction: int = 1
    windup_deg: float = 15.0
    end_deg: float = 90.0

    def joint_travel_deg(self, swing_deg: float) -> float:
        """How far the swing joint has turned from the wound-up pose when the swing is at ``swing_deg``."""
        return self.direction * (swing_deg + self.windup_deg)


@dataclass(frozen=True)
class ArmMount:
    """Where an arm stands in the cell and what its joints may do (for the joint-limit check)."""

    base: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x, y, z mm, yaw deg
    tcp_offset_mm: float = 0.0
    joint_limits_deg: tuple[tuple[float, float], ...] = kinematics.JOINT_LIMITS_DEG
    swing: SwingGeometry = field(default_factory=SwingGeometry)

    def to_base(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """A cell-frame tool pose as (position mm, roll/pitch/yaw deg) in the arm's base frame."""
        bx, by, bz, byaw = self.base
        c, s = math.cos(math.radians(byaw)), math.sin(math.radians(byaw))
        dx, dy = pose.x - bx, pose.y - by
        position = np.array([c * dx + s * dy, -s * dx + c * dy, pose.z - bz])
        yaw = (pose.yaw - byaw + 180.0) % 360.0 - 180.0
        return position, np.array([TOOL_DOWN_ROLL_DEG, 0.0, yaw])

    def to_cell(self, position_mm: Sequence[float], yaw_deg: float) -> Pose:
        """A base-frame tool position and yaw as a cell-frame pose."""
        bx, by, bz, byaw = self.base
        c, s = math.cos(math.radians(byaw)), math.sin(math.radians(byaw))
        x, y, z = (float(v) for v in position_mm[:3])
        return Pose(bx + c * x - s * y, by + s * x + c * y, bz + z, (yaw_deg + byaw + 180.0) % 360.0 - 180.0)

    def solve(self, pose: Pose, seed_deg: np.ndarray) -> np.ndarray:
        """Joint angles reaching ``pose`` from ``seed_deg``; raises Unreachable naming the limit."""
        position, rpy = self.to_base(pose)
        return kinematics.inverse(position, rpy, seed_deg, self.tcp_offset_mm, self.joint_limits_deg)

    def park_joints(self, park: Pose) -> np.ndarray:
        """The joint configuration of the park pose, always solved from :data:`NOMINAL_SEED_DEG`."""
        return self.solve(park, NOMINAL_SEED_DEG)

    def tool_position(self, joints_deg: np.ndarray) -> Pose:
        """The tool's cell-frame pose for a joint configuration."""
        position, rpy = kinematics.forward(joints_deg, self.tcp_offset_mm)
        return self.to_cell(position, float(rpy[2]))


def _at(pose: Pose) -> str:
    return f"({pose.x:.0f}, {pose.y:.0f}, {pose.z:.0f})"


class GuardedArm:
    """An arm whose every target is checked before it is sent (the :class:`Arm` protocol, and :meth:`check`).

    ``joints`` reads the arm's present joint angles (a real arm's controller report), the seed of
    the first joint solution; without it the guard keeps its own from the last target it passed.
    """

    def __init__(
        self,
        arm: Arm,
        workspace: Workspace,
        park: Pose,
        mount: ArmMount | None = None,
        joints: Callable[[], Sequence[float] | None] | None = None,
    ) -> None:
        """Guard ``arm``; with ``mount`` the joint limits are checked too."""
        self.arm = arm
        self.name = arm.name
        self.workspace = workspace
        self.park = park
        self.mount = mount
        self._joints = joints
        self._last_solution: np.ndarray | None = None
        self.refusals: list[str] = []  #: every refused target, for the record

    def __getattr__(self, attribute: str) -> Any:
        """Everything else (``pose``, ``tool``, ``open``, ``describe``...) is the arm's own."""
        return getattr(self.arm, attribute)

    # -- checking -----------------------------------------------------------------------------

    def _seed(self) -> np.ndarray:
        reading = self._joints() if self._joints is not None else None
        if reading is not None:
            return np.asarray(reading, dtype=float)
        if self._last_solution is not None:
            return self._last_solution
        assert self.mount is not None
        return self.mount.park_joints(self.park)  # raises if the park pose itself is out

    def check(self, motions: Sequence[Motion]) -> str | None:
        """None if every motion, travelled in order from where the arm is, stays in bounds; else why not."""
        refusal, _ = self._walk(motions)
        return refusal[1] if refusal else None

    def first_refusal(self, motions: Sequence[Motion]) -> tuple[int, str] | None:
        """The index of the first motion refused and why, or None when all pass."""
        return self._walk(motions)[0]

    def _walk(self, motions: Sequence[Motion]) -> tuple[tuple[int, str] | None, np.ndarray | None]:
        """Check ``motions`` in order, chaining joint solutions; (first refusal or None, last joints)."""
        joints: np.ndarray | None = None
        for index, motion in enumerate(motions):
            pose = (
                motion.pose if isinstance(motion, MoveTo) else self.park if isinstance(motion, Home) else None
            )
            if pose is not None:
                outside = self.workspace.refuses(pose)
                if outside:
                    return (index, f"target {_at(pose)} refused: {outside}"), joints
            if self.mount is None:
                continue
            try:
                joints = self._seed() if joints is None else joints
                if isinstance(motion, Home):
                    joints = self.mount.park_joints(self.park)  # homing is a joint move to this configuration
                elif pose is not None:
                    joints = self.mount.solve(pose, joints)
                else:
                    assert isinstance(motion, Swing)
                    refusal = self._check_swing(motion.release_deg, joints)
                    if refusal:
                        return (index, refusal), joints
            except kinematics.Unreachable as exc:
                where = f"target {_at(pose)}" if pose is not None else "the swing"
                return (index, f"{where} refused: {exc}"), joints
        return None, joints

    def _check_swing(self, release_deg: float, joints: np.ndarray) -> str | None:
        assert self.mount is not None
        swing = self.mount.swing
        if not -swing.windup_deg <= release_deg <= swing.end_deg:
            return (
                f"release angle {release_deg:g} deg is outside the swing "
                f"[{-swing.windup_deg:g}, {swing.end_deg:g}]"
            )
        index = swing.joint - 1
        for fraction in np.linspace(0.0, 1.0, 7):
            swept = joints.copy()
            swept[index] += fraction * swing.joint_travel_deg(swing.end_deg)
            violations = kinematics.joint_limit_violations(swept, self.mount.joint_limits_deg)
            if violations:
                return f"the swing would reach {violations[0]}"
            outside = self.workspace.refuses(self.mount.tool_position(swept))
            if outside:
                return f"the swing would take the tool out: {outside}"
        return None

    def _guarded(self, description: str, motion: Motion, send: Callable[[], CommandHandle]) -> CommandHandle:
        refusal, joints = self._walk([motion])
        if refusal:
            self.refusals.append(refusal[1])
            return failed_handle(description, DeviceFault("safety", self.name, refusal[1]))
        if joints is not None and not isinstance(motion, Swing):
            self._last_solution = joints  # where the arm will be: the next target's seed
        return send()

    # -- the Arm protocol -----------------------------------------------------------------------

    def move_to(self, pose: Pose, speed_mm_s: float | None = None) -> CommandHandle:
        """Move, if the target passes the check."""
        return self._guarded(
            f"{self.name} move to {_at(pose)}",
            MoveTo(pose, speed_mm_s),
            lambda: self.arm.move_to(pose, speed_mm_s),
        )

    def swing_and_release(self, release_deg: float) -> CommandHandle:
        """Swing, if the whole swing passes the check."""
        return self._guarded(
            f"{self.name} throw", Swing(release_deg), lambda: self.arm.swing_and_release(release_deg)
        )

    def home(self) -> CommandHandle:
        """Home, if the park pose passes the check (homing is how a faulted arm recovers)."""
        return self._guarded(f"{self.name} home", Home(), self.arm.home)

    def set_gripper(self, closed: bool) -> CommandHandle:
        """The gripper does not move the arm."""
        return self.arm.set_gripper(closed)

    def set_suction(self, on: bool) -> CommandHandle:
        """The suction cup does not move the arm."""
        return self.arm.set_suction(on)

    def halt(self) -> None:
        """Stopping is always allowed."""
        self.arm.halt()

    @property
    def error_code(self) -> int:
        """The arm's controller error code."""
        return self.arm.error_code


def check_motion_script(steps: Sequence[tuple[str, Sequence[tuple[Arm, Motion]]]]) -> str | None:
    """Check a skill's whole script, arm by arm: None, or ``step k/n 'label': arm: reason``.

    ``steps`` are (label, [(arm, motion), ...]) in script order; each arm's motions are checked
    together, in order, so that its joint solutions chain from one target to the next. An arm
    without a guard (no ``first_refusal``) is not checked here.
    """
    per_arm: dict[int, tuple[Arm, list[tuple[int, Motion]]]] = {}
    for index, (_label, motions) in enumerate(steps):
        for arm, motion in motions:
            per_arm.setdefault(id(arm), (arm, []))[1].append((index, motion))
    for arm, indexed in per_arm.values():
        first_refusal = getattr(arm, "first_refusal", None)
        if not callable(first_refusal):
            continue
        refusal = first_refusal([motion for _, motion in indexed])
        if refusal:
            index = indexed[refusal[0]][0]
            return f"step {index + 1}/{len(steps)} '{steps[index][0]}': {arm.name}: {refusal[1]}"
    return None
