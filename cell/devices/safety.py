"""Safety before motion: every arm target, and the path to it, is checked before it is sent.

:class:`GuardedArm` wraps any :class:`~cell.devices.interfaces.Arm`, simulated or real, and checks
each motion before the command reaches the arm: the tool must stay inside the arm's workspace box
(cell frame), and, for an arm whose mount in the cell is known (:class:`ArmMount`), the joints
that carry it there must stay inside the joint limits and away from singularities (xArm 7
kinematics, :mod:`cell.devices.xarm7_kinematics`). A refused motion fails its command with a
``safety`` fault and nothing is sent.

What is checked, motion by motion, from the joints the previous one left:

- a linear move (:class:`MoveTo`): the straight tool line to the target, sampled on the xArm
  controller's own grid (every 5 mm and 3 degrees, each sample solved from the previous one:
  :func:`cell.devices.path_check.sample_line`). Every sample's tool position must be inside the
  workspace box, every joint at least :data:`LIMIT_MARGIN_DEG` inside its range, no joint may step
  more than :data:`MAX_JOINT_STEP_DEG` between two samples (the controller refuses 20: a branch
  switch at a range end or a singularity), and no joint may need more than
  :data:`JOINT_SPEED_LIMIT_DEG_S` at the move's top speed (:data:`SINGULARITY_SPEED_MARGIN` of the
  xArm 7's 180 deg/s, which the controller refuses near a singularity). The top speed is the
  move's own (``MoveTo.speed_mm_s``) or the arm's configured one (:class:`LineSpeed`);
- homing (:class:`Home`): the joint move to the park configuration, interpolated every degree, the
  tool inside the box all the way and the joints inside their ranges;
- the throwing swing (:class:`Swing`): the release angle inside the swing, and the swing joint's
  whole travel, every degree, inside its range with the tool inside the box.

A refusal names the sample and the limit: ``line point 40% of the way (312, 48, 120): J2 =
-117.6 deg is within 1 deg of its range [-118, 120]``.

Skills check a whole motion script when it starts (:func:`check_motion_script`), before its first
move, so a design that would take an arm out of bounds half-way through a fold is refused
before the fold begins. The check chains the joints from one motion to the next, as the arm
would travel them.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cell.devices import xarm7_kinematics as kinematics
from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.interfaces import Arm, Pose
from cell.devices.path_check import LINE_STEP_MM, LineSamples, LineSpeed, sample_joint_move, sample_line

TOOL_DOWN_ROLL_DEG = 180.0
"""Every target of the cell's skills has the tool pointing straight down (roll 180, pitch 0)."""

NOMINAL_SEED_DEG = np.array([0.0, -20.0, 0.0, 60.0, 0.0, 80.0, 0.0])
"""A tool-down, elbow-up configuration of the xArm 7 to solve from when nothing better is known
(and the configuration family the park pose is always solved in, so homing is repeatable)."""

LIMIT_MARGIN_DEG = 0.5
"""Every joint of a line's samples stays at least this far inside its range."""
MAX_JOINT_STEP_DEG = 10.0
"""No joint may step more than this between two line samples (the controller refuses 20 deg)."""
XARM7_JOINT_SPEED_DEG_S = 180.0
"""The xArm 7's joint speed limit: a line that needs more, near a singularity, is refused (C24)."""
SINGULARITY_SPEED_MARGIN = 0.8
"""The guard allows a line this share of the joint speed limit at the move's top speed..."""
JOINT_SPEED_LIMIT_DEG_S = SINGULARITY_SPEED_MARGIN * XARM7_JOINT_SPEED_DEG_S
"""...144 deg/s: the singularity margin."""
RANGE_END_DEG = 5.0
"""A joint this close to its range end when the joints jump is said to have run into it."""
SAME_START_DEG = 0.05
"""A motion checked from joints this close (each joint) to where it starts now needs no new check."""
REACHED_DEG = 1.0
"""A controller reading this close (each joint) to where the last motion sent ends means the arm is there."""
CHECKED_LINES_KEPT = 64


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


def _range_refusal(
    joints_deg: np.ndarray, limits: Sequence[tuple[float, float]], margin: float
) -> str | None:
    """Which joint is outside its range, or within ``margin`` of its end; None when all are clear."""
    outside = kinematics.joint_limit_violations(joints_deg, limits)
    if outside:
        return outside[0]
    for k, (value, (low, high)) in enumerate(zip(joints_deg, limits, strict=True), start=1):
        if value < low + margin or value > high - margin:
            return f"J{k} = {value:.1f} deg is within {margin:g} deg of its range [{low:g}, {high:g}]"
    return None


def configured_speed(arm: Arm) -> LineSpeed:
    """The linear speed and acceleration ``arm`` runs its moves at, as its cell file configured them.

    An xArm driver carries them in its ``settings`` (``speed_mm_s``, ``acceleration_mm_s2``); a
    simulated arm has a ``speed_mm_s``; whatever is missing is the cell file's default.
    """
    settings = getattr(arm, "settings", None)
    default = LineSpeed()
    speed = getattr(settings, "speed_mm_s", None) or getattr(arm, "speed_mm_s", None)
    acceleration = getattr(settings, "acceleration_mm_s2", None)
    return LineSpeed(
        float(speed) if isinstance(speed, int | float) else default.speed_mm_s,
        float(acceleration) if isinstance(acceleration, int | float) else default.acceleration_mm_s2,
    )


class GuardedArm:
    """An arm whose every motion, and the path to it, is checked before it is sent (the :class:`Arm` protocol, and :meth:`check`).

    ``joints`` reads the arm's present joint angles (a real arm's controller report), the seed of
    the first joint solution; without it the guard keeps its own from the last target it passed.
    ``speed`` is how fast the arm runs a linear move that names no speed of its own (default: what
    the arm says it is configured to, :func:`configured_speed`).
    """

    def __init__(
        self,
        arm: Arm,
        workspace: Workspace,
        park: Pose,
        mount: ArmMount | None = None,
        joints: Callable[[], Sequence[float] | None] | None = None,
        speed: LineSpeed | None = None,
    ) -> None:
        """Guard ``arm``; with ``mount`` the joint limits and the paths' joints are checked too."""
        self.arm = arm
        self.name = arm.name
        self.workspace = workspace
        self.park = park
        self.mount = mount
        self.speed = speed or configured_speed(arm)
        self._joints = joints
        self._last_solution: np.ndarray | None = None
        # lines already checked (start joints, move, verdict): a script's check, made off the tick,
        # makes each of its moves' own check at send time a lookup
        self._checked: deque[tuple[np.ndarray, tuple[Any, ...], tuple[str | None, np.ndarray]]] = deque(
            maxlen=CHECKED_LINES_KEPT
        )
        self._checked_lock = threading.Lock()
        self.refusals: list[str] = []  #: every refused target, for the record

    def __getattr__(self, attribute: str) -> Any:
        """Everything else (``pose``, ``tool``, ``open``, ``describe``...) is the arm's own."""
        return getattr(self.arm, attribute)

    # -- checking -----------------------------------------------------------------------------

    def _seed(self) -> np.ndarray:
        """Where the arm's next motion starts: its controller's reading, or the joints its last motion ends at.

        When the reading is within :data:`REACHED_DEG` of where the last motion sent ends, the arm is
        taken to be there: the controller's report lags its motion by a report period, and the end
        joints are what the controller's own plan of that motion ends at.
        """
        reading = self._joints() if self._joints is not None else None
        if reading is not None:
            present = np.asarray(reading, dtype=float)
            last = self._last_solution
            if last is not None and np.all(np.abs(present - last) <= REACHED_DEG):
                return last
            return present
        if self._last_solution is not None:
            return self._last_solution
        assert self.mount is not None
        return self.mount.park_joints(self.park)  # raises if the park pose itself is out

    def check(self, motions: Sequence[Motion]) -> str | None:
        """None if every motion, travelled in order from where the arm is, stays in bounds; else why not."""
        refusal, _ = self._walk(motions)
        return refusal[1] if refusal else None

    def knows(self, motions: Sequence[Motion]) -> bool:
        """Whether every one of ``motions``, from where the arm is now, has a kept verdict (no path to sample).

        A step whose motions are known is sent at once; otherwise (the arm is not where the script's
        check left it: a retry, a recovery) the skill checks the step on its checks worker first, so
        that sampling a path never stretches a tick.
        """
        if self.mount is None:
            return True
        try:
            start = self._seed()
        except kinematics.Unreachable:
            return True  # refused at once when sent
        for motion in motions:
            verdict = self._kept(start, motion)
            if verdict is None:
                return False
            if verdict[0] is not None:
                return True
            start = verdict[1]
        return True

    def first_refusal(self, motions: Sequence[Motion]) -> tuple[int, str] | None:
        """The index of the first motion refused and why, or None when all pass."""
        return self._walk(motions)[0]

    def _walk(self, motions: Sequence[Motion]) -> tuple[tuple[int, str] | None, np.ndarray | None]:
        """Check ``motions`` in order, chaining the joints; (first refusal or None, last joints)."""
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
                start = self._seed() if joints is None else joints
                refusal, end = self._remembered(start, motion)
            except kinematics.Unreachable as exc:
                where = f"target {_at(pose)}" if pose is not None else "the swing"
                return (index, f"{where} refused: {exc}"), joints
            if refusal:
                return (index, refusal), joints
            joints = end
        return None, joints

    def _remembered(self, start: np.ndarray, motion: Motion) -> tuple[str | None, np.ndarray]:
        """The motion from ``start``: (refusal or None, the joints it ends at), each verdict kept.

        A skill's script is checked on a worker before its first step; the check of each motion
        as it is sent then finds that verdict (same motion, limits and start) instead of sampling
        the path again on the tick thread.
        """
        kept = self._kept(start, motion)
        if kept is not None:
            return kept
        assert self.mount is not None
        if isinstance(motion, MoveTo):
            verdict = self._sample_line(start, motion)
        elif isinstance(motion, Home):  # homing is a joint move to the park configuration
            verdict = self._check_joint_move(start, self.mount.park_joints(self.park))
        else:
            verdict = self._check_swing(motion.release_deg, start), start
        with self._checked_lock:
            self._checked.append((np.array(start, dtype=float), self._limits(motion), verdict))
        return verdict

    def _limits(self, motion: Motion) -> tuple[Any, ...]:
        return (motion, self.workspace, self.mount, self.speed, self.park)

    def _kept(self, start: np.ndarray, motion: Motion) -> tuple[str | None, np.ndarray] | None:
        """The verdict kept for ``motion`` from ``start`` (within :data:`SAME_START_DEG`), or None."""
        limits = self._limits(motion)
        with self._checked_lock:
            for checked_start, checked_limits, verdict in self._checked:
                if checked_limits == limits and np.all(np.abs(checked_start - start) <= SAME_START_DEG):
                    return verdict
        return None

    def _sample_line(self, start: np.ndarray, move: MoveTo) -> tuple[str | None, np.ndarray]:
        """The linear move's samples against the box, the joint ranges and the singularity margin."""
        assert self.mount is not None
        position, rpy = self.mount.to_base(move.pose)
        speed = LineSpeed(move.speed_mm_s, self.speed.acceleration_mm_s2) if move.speed_mm_s else self.speed
        samples = sample_line(start, position, rpy, self.mount.tcp_offset_mm, speed)
        if samples is None:  # too short to plan: the arm stays where it is
            return None, start
        target = f"target {_at(move.pose)}"
        solved, last = len(samples.joints_deg), len(samples.fractions) - 1
        inside = [self.workspace.refuses(self._cell(samples, i)) is None for i in range(solved)]
        problem = next(
            (
                (i, refusal)
                for i in range(1, solved)
                if (refusal := self._sample_refusal(samples, i, speed, any(inside[:i])))
            ),
            None,
        )
        if problem is None and samples.unreachable is None:
            return None, samples.end_joints
        try:  # a target out of reach is named as such, not by where its line first meets trouble
            self.mount.solve(move.pose, start)
        except kinematics.Unreachable as exc:
            return f"{target} refused: {exc}", start
        i, refusal = problem if problem is not None else (solved, f"unreachable: {samples.unreachable}")
        if i == last:
            return f"{target} refused: {refusal}", start
        where = f"line point {samples.fractions[i]:.0%} of the way {_at(self._cell(samples, i))}"
        return f"{where}: {refusal}", start

    def _cell(self, samples: LineSamples, i: int) -> Pose:
        assert self.mount is not None
        return self.mount.to_cell(samples.positions_mm[i], 0.0)

    def _sample_refusal(self, samples: LineSamples, i: int, speed: LineSpeed, entered: bool) -> str | None:
        """Why line sample ``i`` (solved) is refused, or None; the box counts once the tool has ``entered`` it."""
        assert self.mount is not None
        outside = self.workspace.refuses(self._cell(samples, i)) if entered else None
        if outside:
            return outside
        joints, previous = samples.joints_deg[i], samples.joints_deg[i - 1]
        limits = self.mount.joint_limits_deg
        out_of_range = _range_refusal(joints, limits, LIMIT_MARGIN_DEG)
        if out_of_range:
            return out_of_range
        step = np.abs(joints - previous)
        k = int(np.argmax(step))
        if step[k] > MAX_JOINT_STEP_DEG:
            at_end = [
                j + 1
                for j, (value, (low, high)) in enumerate(zip(previous, limits, strict=True))
                if min(value - low, high - value) < RANGE_END_DEG
            ]
            cause = f"J{at_end[0]} is at its range end" if at_end else "a singularity"
            return (
                f"J{k + 1} would jump {step[k]:.0f} deg within {LINE_STEP_MM:g} mm "
                f"(over {MAX_JOINT_STEP_DEG:g}): {cause}"
            )
        joint_speed = step[k] / samples.interval_s
        if joint_speed > JOINT_SPEED_LIMIT_DEG_S:
            return (
                f"J{k + 1} would need {joint_speed:.0f} deg/s at {speed.speed_mm_s:g} mm/s, over the "
                f"{JOINT_SPEED_LIMIT_DEG_S:.0f} deg/s margin of the xArm 7's "
                f"{XARM7_JOINT_SPEED_DEG_S:.0f}: too close to a singularity"
            )
        return None

    def _check_joint_move(self, start: np.ndarray, target: np.ndarray) -> tuple[str | None, np.ndarray]:
        """A joint-space move's samples: the tool inside the box, the joints inside their ranges."""
        assert self.mount is not None
        samples = sample_joint_move(start, target)
        entered = self.workspace.refuses(self.mount.tool_position(start)) is None
        for i in range(1, len(samples)):
            tool = self.mount.tool_position(samples[i])
            outside = self.workspace.refuses(tool)
            problem = (outside if entered else None) or _range_refusal(
                samples[i], self.mount.joint_limits_deg, 0.0
            )
            if problem:
                return f"the joint move {i / (len(samples) - 1):.0%} of the way {_at(tool)}: {problem}", start
            entered = entered or outside is None
        return None, target

    def _check_swing(self, release_deg: float, joints: np.ndarray) -> str | None:
        assert self.mount is not None
        swing = self.mount.swing
        if not -swing.windup_deg <= release_deg <= swing.end_deg:
            return (
                f"release angle {release_deg:g} deg is outside the swing "
                f"[{-swing.windup_deg:g}, {swing.end_deg:g}]"
            )
        swept = joints.copy()
        swept[swing.joint - 1] += swing.joint_travel_deg(swing.end_deg)
        for sample in sample_joint_move(joints, swept):
            violations = kinematics.joint_limit_violations(sample, self.mount.joint_limits_deg)
            if violations:
                return f"the swing would reach {violations[0]}"
            outside = self.workspace.refuses(self.mount.tool_position(sample))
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

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        """The gripper does not move the arm: passed through, with the arm's answer."""
        return self.arm.set_gripper(closed, object_mm)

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
