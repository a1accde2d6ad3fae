"""Motion planning for the emulated xArm: how long a move takes and where the arm is meanwhile.

A move is a joint-space path (waypoints evenly spaced along it) and a trapezoidal speed profile
(accelerate at ``acc``, cruise at ``speed``, brake at ``acc``) over the path's length. Linear moves
are sampled every few millimetres/degrees along the straight TCP line and each sample is solved
with :func:`cell.devices.xarm7_kinematics.inverse` seeded from the previous one, so the joints
the emulator reports always belong to the pose it reports. Joint moves are straight in joint
space and timed by the joint that travels furthest.

Targets the arm cannot reach fail here, before the arm moves, with the controller error code the
real controller raises: 21 (kinematics), 23 (joint limit) or 24 (speed limit: the line passes so
close to a singularity that a joint would have to jump).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cell.devices import xarm7_kinematics as kin
from cell.devices.motion_profile import profile_duration, profile_progress
from cell.devices.xarm7_kinematics import rotation_vector
from cell.emulators.xarm.protocol import ErrorCode

#: Rotational speed and acceleration of a Cartesian move's orientation change. The SDK's speed
#: argument is linear (mm/s); the controller reports 2.7 rad/s^2 as its maximum rotational
#: acceleration and this emulator assumes 1 rad/s as the rotational cruise speed.
ROT_SPEED_RAD_S = 1.0
ROT_ACC_RAD_S2 = 2.7

PATH_STEP_MM = 5.0
PATH_STEP_RAD = math.radians(3.0)
#: A joint moving more than this between two path samples a few mm apart means a branch switch.
MAX_JOINT_STEP_RAD = math.radians(20.0)
#: The xArm 7's joint speed limit (180 deg/s): a line needing more, near a singularity, fails (C24).
MAX_JOINT_SPEED_RAD_S = math.pi
#: Shorter than this a move is "too close to be planned" and is discarded, as on the controller.
MIN_MOVE_MM = 1e-3
MIN_MOVE_RAD = 1e-5


class PlanningError(Exception):
    """A move the controller refuses; ``code`` is the controller error code it raises."""

    def __init__(self, code: int, message: str) -> None:
        """Keep the controller error code with the explanation."""
        super().__init__(message)
        self.code = code


def rotation_from_vector(vector: Sequence[float]) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (rad), by Rodrigues' formula."""
    w = np.asarray(vector, dtype=float)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


@dataclass(frozen=True)
class Trajectory:
    """A planned move: joint waypoints (rad) evenly spaced along the path and its speed profile."""

    kind: str  # "line" or "joint"
    waypoints: np.ndarray  # (n, 7), first = start, last = target
    distance: float  # length the profile runs over (mm for lines, rad for joint moves)
    speed: float
    acc: float

    @property
    def duration_s(self) -> float:
        """How long the move takes on the real arm, in seconds."""
        return profile_duration(self.distance, self.speed, self.acc)

    @property
    def target(self) -> np.ndarray:
        """The joint angles (rad) the move ends at."""
        return self.waypoints[-1]

    def joints_at(self, t_s: float) -> np.ndarray:
        """Joint angles (rad) ``t_s`` seconds into the move (clamped to its start and end)."""
        s = profile_progress(t_s, self.distance, self.speed, self.acc) * (len(self.waypoints) - 1)
        i = min(int(s), len(self.waypoints) - 2)
        frac = s - i
        return self.waypoints[i] + frac * (self.waypoints[i + 1] - self.waypoints[i])


def _limits_rad(limits_deg: Sequence[tuple[float, float]]) -> np.ndarray:
    return np.radians(np.asarray(limits_deg, dtype=float))


def plan_joint(
    start_rad: np.ndarray,
    target_rad: np.ndarray,
    speed_rad_s: float,
    acc_rad_s2: float,
    limits_deg: Sequence[tuple[float, float]] = kin.JOINT_LIMITS_DEG,
) -> Trajectory | None:
    """A straight joint-space move, or None if it is too short to plan; PlanningError (23) outside limits."""
    problems = kin.joint_limit_violations(np.degrees(target_rad), limits_deg)
    if problems:
        raise PlanningError(ErrorCode.JOINT_LIMIT, "joint target: " + "; ".join(problems))
    travel = float(np.max(np.abs(target_rad - start_rad)))
    if travel < MIN_MOVE_RAD:
        return None
    return Trajectory("joint", np.stack([start_rad, target_rad]), travel, speed_rad_s, acc_rad_s2)


def plan_line(
    start_rad: np.ndarray,
    start_tcp: np.ndarray,
    target_tcp: np.ndarray,
    tcp_offset: np.ndarray,
    speed_mm_s: float,
    acc_mm_s2: float,
    limits_deg: Sequence[tuple[float, float]] = kin.JOINT_LIMITS_DEG,
) -> Trajectory | None:
    """A straight TCP line from ``start_tcp`` to ``target_tcp`` (4x4, base frame), or None if too short.

    ``tcp_offset`` is the flange-to-TCP transform. Raises PlanningError with code 21, 23 or 24
    when a point of the line cannot be reached or the joints would have to jump.
    """
    p0, p1 = start_tcp[:3, 3], target_tcp[:3, 3]
    r0, r1 = start_tcp[:3, :3], target_tcp[:3, :3]
    turn = rotation_vector(r0.T @ r1)
    length = float(np.linalg.norm(p1 - p0))
    angle = float(np.linalg.norm(turn))
    if length < MIN_MOVE_MM and angle < MIN_MOVE_RAD:
        return None
    steps = max(1, math.ceil(length / PATH_STEP_MM), math.ceil(angle / PATH_STEP_RAD))
    flange_from_tcp = np.linalg.inv(tcp_offset)
    q_prev = np.asarray(start_rad, dtype=float)
    points = [q_prev]
    for i in range(1, steps + 1):
        s = i / steps
        pose = np.eye(4)
        pose[:3, :3] = r0 @ rotation_from_vector(turn * s)
        pose[:3, 3] = p0 + (p1 - p0) * s
        flange = pose @ flange_from_tcp
        try:
            q = np.radians(
                kin.inverse(
                    flange[:3, 3], kin.matrix_to_rpy(flange[:3, :3]), np.degrees(q_prev), 0.0, limits_deg
                )
            )
        except kin.Unreachable as exc:
            where = "target" if i == steps else f"line point {s:.0%} of the way"
            code = ErrorCode.JOINT_LIMIT if exc.reason == "joint_limit" else ErrorCode.KINEMATICS
            raise PlanningError(code, f"{where} unreachable: {exc}") from None
        if float(np.max(np.abs(q - q_prev))) > MAX_JOINT_STEP_RAD:
            # The joints would have to jump: a joint ran into its range end (the solver then took
            # another branch), or the line passes a singularity (joint speeds without bound).
            lo, hi = _limits_rad(limits_deg).T
            at_end = [
                k + 1 for k in range(7) if min(q_prev[k] - lo[k], hi[k] - q_prev[k]) < math.radians(5.0)
            ]
            if at_end:
                raise PlanningError(
                    ErrorCode.JOINT_LIMIT, f"line drives J{at_end[0]} to its range end {s:.0%} of the way"
                )
            raise PlanningError(ErrorCode.SPEED_LIMIT, f"line passes a singularity {s:.0%} of the way")
        points.append(q)
        q_prev = q
    # The profile runs over whichever of translation and rotation takes longer.
    if profile_duration(length, speed_mm_s, acc_mm_s2) >= profile_duration(
        angle, ROT_SPEED_RAD_S, ROT_ACC_RAD_S2
    ):
        trajectory = Trajectory("line", np.stack(points), length, speed_mm_s, acc_mm_s2)
    else:
        trajectory = Trajectory("line", np.stack(points), angle, ROT_SPEED_RAD_S, ROT_ACC_RAD_S2)
    # Joint speeds at the profile's top speed: near a singularity they exceed what the joints can do.
    top = min(trajectory.speed, math.sqrt(trajectory.distance * trajectory.acc))
    step_s = trajectory.distance / steps / top
    joint_speed = np.abs(np.diff(trajectory.waypoints, axis=0)).max(axis=1) / step_s
    worst = int(np.argmax(joint_speed))
    if joint_speed[worst] > MAX_JOINT_SPEED_RAD_S:
        raise PlanningError(
            ErrorCode.SPEED_LIMIT,
            f"line passes a singularity {(worst + 1) / steps:.0%} of the way: a joint would need "
            f"{math.degrees(joint_speed[worst]):.0f} deg/s",
        )
    return trajectory
