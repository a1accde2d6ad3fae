"""Where an xArm 7's joints go along a move: a linear move and a joint move, sampled with its kinematics.

The safety guard (:mod:`cell.devices.safety`) checks the path to each target, not only the
target; this module says what the path is, and the guard judges it.

- A linear move (the tool on a straight line, turning uniformly from its start orientation to the
  target's) is sampled on the controller's own grid: one sample every :data:`LINE_STEP_MM` of
  travel or :data:`LINE_STEP_DEG` of turn, whichever gives more, each solved by
  :func:`cell.devices.xarm7_kinematics.inverse` seeded from the previous sample, flange targets
  and joint ranges as the controller solves them. The xArm controller plans a line this way
  (and the controller emulator, :mod:`cell.emulators.xarm.motion`, with it), so the samples are
  the joints the arm passes through, from the same seeds, and a joint the line would drive out
  of range, or a branch switch, shows at the sample where the controller would meet it.
- Each sample interval also gets the time the arm takes over it at the move's top speed (the
  trapezoidal profile of :mod:`cell.devices.motion_profile`, translation or rotation, whichever
  takes longer, as the controller times it): joint step over that time is the joint speed the
  line needs there, which grows without bound near a singularity.
- A joint move (homing, the swing) is straight in joint space: :func:`sample_joint_move` gives its
  joints every :data:`JOINT_STEP_DEG` of the joint that travels furthest.

Use :func:`sample_line` and :func:`sample_joint_move` for any xArm 7 path in its base frame (mm,
degrees); the cell-frame mount, the limits and their margins are the guard's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cell.devices import xarm7_kinematics as kinematics
from cell.devices.motion_profile import profile_duration

LINE_STEP_MM = 5.0
"""A linear move is sampled at least every 5 mm of tool travel (the xArm controller's grid)..."""
LINE_STEP_DEG = 3.0
"""...and every 3 degrees of tool turn, whichever gives more samples."""
JOINT_STEP_DEG = 1.0
"""A joint move is sampled every 1 degree of its largest joint's travel."""

MAX_TCP_SPEED_MM_S = 1000.0
"""The xArm 7's top linear speed: a faster request runs at this (the controller clamps it)."""
MAX_TCP_ACC_MM_S2 = 50000.0
"""The controller's default top linear acceleration (``tcp_maxacc``)."""
ROT_SPEED_RAD_S = 1.0
"""Rotational cruise speed of a linear move whose turn takes longer than its travel."""
ROT_ACC_RAD_S2 = 2.7
"""Rotational acceleration of such a move (the controller's reported maximum)."""
MIN_MOVE_MM = 1e-3
MIN_MOVE_DEG = math.degrees(1e-5)
"""Shorter than both, a move is not planned at all (the controller discards it)."""


@dataclass(frozen=True)
class LineSpeed:
    """How fast an arm runs its linear moves: the cell file's ``speed_mm_s`` and ``acceleration_mm_s2``."""

    speed_mm_s: float = 75.0
    acceleration_mm_s2: float = 2000.0


@dataclass(frozen=True)
class LineSamples:
    """A linear move sampled from its start (row 0) towards its target.

    ``positions_mm`` (n + 1, 3) are the tool positions on the line (base frame) at ``fractions``
    (0 at the start, 1 at the target); ``joints_deg`` holds the solved joints of the first rows:
    all n + 1 of them, or, when ``unreachable`` is set, the rows before the first sample that could
    not be solved. ``interval_s`` is the time the arm takes between two samples at the move's top
    speed (the joint step over it is the joint speed the line needs).
    """

    fractions: np.ndarray
    positions_mm: np.ndarray
    joints_deg: np.ndarray
    interval_s: float
    unreachable: kinematics.Unreachable | None = None

    @property
    def end_joints(self) -> np.ndarray:
        """The joints the move ends at (the last sample solved)."""
        return self.joints_deg[-1]


def tcp_transform(joints_deg: Sequence[float], tcp_offset_mm: float) -> np.ndarray:
    """The 4x4 tool pose (base frame, mm) of ``joints_deg``, as the controller reports it."""
    position, rpy = kinematics.forward(joints_deg, 0.0)
    flange = np.eye(4)
    flange[:3, :3] = kinematics.rpy_to_matrix(rpy)
    flange[:3, 3] = position
    return _tool_from_flange(flange, tcp_offset_mm)


def _tool_from_flange(flange: np.ndarray, tcp_offset_mm: float) -> np.ndarray:
    tool = flange.copy()
    tool[:3, 3] += flange[:3, 2] * tcp_offset_mm
    return tool


def _turn(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrix turning by the axis-angle vector ``axis_angle`` (rad)."""
    angle = float(np.linalg.norm(axis_angle))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = axis_angle / angle
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * cross + (1.0 - math.cos(angle)) * (cross @ cross)


def _interval_s(length_mm: float, turn_rad: float, steps: int, speed: LineSpeed) -> float:
    """Time between two samples at the top speed of the move's profile (translation or rotation)."""
    linear = min(speed.speed_mm_s, MAX_TCP_SPEED_MM_S)
    acc = min(speed.acceleration_mm_s2, MAX_TCP_ACC_MM_S2)
    if profile_duration(length_mm, linear, acc) >= profile_duration(
        turn_rad, ROT_SPEED_RAD_S, ROT_ACC_RAD_S2
    ):
        distance, top_speed, top_acc = length_mm, linear, acc
    else:
        distance, top_speed, top_acc = turn_rad, ROT_SPEED_RAD_S, ROT_ACC_RAD_S2
    top = min(top_speed, math.sqrt(distance * top_acc))
    return distance / steps / top


def sample_line(
    start_deg: Sequence[float],
    target_position_mm: Sequence[float],
    target_rpy_deg: Sequence[float],
    tcp_offset_mm: float,
    speed: LineSpeed,
    solver_limits_deg: Sequence[tuple[float, float]] = kinematics.JOINT_LIMITS_DEG,
) -> LineSamples | None:
    """The linear move from the joints ``start_deg`` to the target tool pose (base frame), sampled; None if too short to plan.

    ``solver_limits_deg`` are the ranges the controller solves within (its own, the published
    ones); a sample that cannot be solved ends the samples with its :class:`Unreachable`.
    """
    start = np.asarray(start_deg, dtype=float)
    tool0 = tcp_transform(start, tcp_offset_mm)
    p0, r0 = tool0[:3, 3], tool0[:3, :3]
    p1 = np.asarray(target_position_mm, dtype=float)
    r1 = kinematics.rpy_to_matrix(target_rpy_deg)
    turn = kinematics.rotation_vector(r0.T @ r1)
    length = float(np.linalg.norm(p1 - p0))
    angle = float(np.linalg.norm(turn))
    if length < MIN_MOVE_MM and math.degrees(angle) < MIN_MOVE_DEG:
        return None
    steps = max(1, math.ceil(length / LINE_STEP_MM), math.ceil(math.degrees(angle) / LINE_STEP_DEG))
    fractions = np.arange(steps + 1) / steps
    positions = p0 + np.outer(fractions, p1 - p0)
    joints = [start]
    unreachable = None
    for s, position in zip(fractions[1:], positions[1:], strict=True):
        rotation = r0 @ _turn(turn * s)
        flange = position - rotation[:, 2] * tcp_offset_mm
        try:
            joints.append(
                kinematics.inverse(
                    flange, kinematics.matrix_to_rpy(rotation), joints[-1], 0.0, solver_limits_deg
                )
            )
        except kinematics.Unreachable as exc:
            unreachable = exc
            break
    return LineSamples(
        fractions, positions, np.stack(joints), _interval_s(length, angle, steps, speed), unreachable
    )


def sample_joint_move(
    start_deg: Sequence[float], target_deg: Sequence[float], step_deg: float = JOINT_STEP_DEG
) -> np.ndarray:
    """The joints (n + 1, 7) of a straight joint-space move, every ``step_deg`` of its largest joint's travel."""
    start = np.asarray(start_deg, dtype=float)
    target = np.asarray(target_deg, dtype=float)
    steps = max(1, math.ceil(float(np.max(np.abs(target - start))) / step_deg))
    return start + np.outer(np.arange(steps + 1) / steps, target - start)
