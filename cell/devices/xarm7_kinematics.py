"""Forward and inverse kinematics of the UFACTORY xArm 7, in plain numpy.

The geometry is UFACTORY's published standard Denavit-Hartenberg table for the xArm 7
(``a``, ``d``, ``alpha`` below, no joint offsets): with all joints at zero the flange sits at
(206, 0, 120.5) mm pointing straight down (roll 180, pitch 0, yaw 0).

Conventions are the controller's: positions in mm in the arm's base frame, orientation as
roll-pitch-yaw in degrees with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, joint angles in degrees.
A TCP offset is a translation along the flange's z axis.

:func:`inverse` is a damped-least-squares solver seeded from the caller's joints (normally the
arm's current ones). The xArm 7 has one redundant degree of freedom (the elbow can swing about
the shoulder-wrist line); the solver spends it on staying close to the seed, so consecutive
solves along a path move the elbow smoothly. It is used by the cell's safety guard before every
motion and by the controller emulator, so it is written to take a few milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Standard DH parameters (UFACTORY, xArm 7): link lengths a and offsets d in mm, twists in rad.
DH_A_MM = (0.0, 0.0, 52.5, 77.5, 0.0, 76.0, 0.0)
DH_D_MM = (267.0, 0.0, 293.0, 0.0, 342.5, 0.0, 97.0)
DH_ALPHA_RAD = (-math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)

#: The xArm 7's published joint ranges in degrees (J1..J7).
JOINT_LIMITS_DEG: tuple[tuple[float, float], ...] = (
    (-360.0, 360.0),
    (-118.0, 120.0),
    (-360.0, 360.0),
    (-11.0, 225.0),
    (-360.0, 360.0),
    (-97.0, 180.0),
    (-360.0, 360.0),
)

# Farthest the flange can be from the shoulder (J2 axis at z = d1): upper arm, forearm and the
# wrist offsets laid end to end. Anything beyond this (plus the TCP offset) is out of reach.
_UPPER_ARM_MM = math.hypot(DH_D_MM[2], DH_A_MM[2])
_FOREARM_MM = math.hypot(DH_A_MM[3], DH_D_MM[4])
_WRIST_MM = DH_A_MM[5] + DH_D_MM[6]
_MAX_REACH_MM = _UPPER_ARM_MM + _FOREARM_MM + _WRIST_MM

# Solver settings: tolerances far below the arm's 0.1 mm repeatability.
_POS_TOL_MM = 1e-4
_ROT_TOL_RAD = 1e-6
_ORIENT_WEIGHT_MM = 300.0  # makes 1 rad of orientation error count like 300 mm of position error
_DAMPING_MM = 2.0
_NULL_GAIN = 0.2
_MAX_STEP_RAD = 0.35
_MAX_ITER = 60

_COS_ALPHA = tuple(math.cos(al) for al in DH_ALPHA_RAD)
_SIN_ALPHA = tuple(math.sin(al) for al in DH_ALPHA_RAD)


class Unreachable(ValueError):  # noqa: N818 - the name is the public API
    """The pose cannot be reached; the message says why, :attr:`reason` says it for programs.

    ``reason`` is ``"out_of_reach"`` (farther than the arm can stretch), ``"joint_limit"`` (a
    solution exists only with a joint outside its range) or ``"no_convergence"`` (the solver found
    no solution from the seed or its fallbacks, e.g. at a singular or self-folded pose).
    """

    def __init__(self, message: str, reason: str) -> None:
        """Store the human message and the machine-readable reason."""
        super().__init__(message)
        self.reason = reason


def rpy_to_matrix(rpy_deg: Sequence[float]) -> np.ndarray:
    """Rotation matrix of roll-pitch-yaw angles in degrees: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    roll, pitch, yaw = (math.radians(float(v)) for v in rpy_deg)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(rotation: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw in degrees of a rotation matrix (inverse of :func:`rpy_to_matrix`).

    At pitch = +-90 deg (gimbal lock) roll is set to 0 and the whole turn is given to yaw.
    """
    r = np.asarray(rotation, dtype=float)
    cos_pitch = math.hypot(r[0, 0], r[1, 0])
    pitch = math.atan2(-r[2, 0], cos_pitch)
    if cos_pitch > 1e-9:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:
        roll = 0.0
        yaw = math.atan2(-r[0, 1], r[1, 1])
    return np.degrees([roll, pitch, yaw])


def _dh(i: int, theta: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = _COS_ALPHA[i], _SIN_ALPHA[i]
    a, d = DH_A_MM[i], DH_D_MM[i]
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _frames(q_rad: np.ndarray, tcp_z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint axes (7, 3), joint origins (7, 3) and the TCP transform (4, 4) for ``q_rad``."""
    t = np.eye(4)
    axes = np.empty((7, 3))
    origins = np.empty((7, 3))
    for i in range(7):
        axes[i] = t[:3, 2]
        origins[i] = t[:3, 3]
        t = t @ _dh(i, q_rad[i])
    if tcp_z:
        t = t.copy()
        t[:3, 3] += t[:3, 2] * tcp_z
    return axes, origins, t


def _as_joints(joints: Sequence[float], what: str) -> np.ndarray:
    q = np.asarray(joints, dtype=float).reshape(-1)
    if q.shape != (7,):
        raise ValueError(f"{what} needs 7 joint angles, got {q.shape[0]}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{what} has a non-finite joint angle: {q.tolist()}")
    return q


def forward(joints_deg: Sequence[float], tcp_offset_z_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, z) in mm and (roll, pitch, yaw) in degrees of the TCP in the arm's base frame."""
    q = np.radians(_as_joints(joints_deg, "forward"))
    _, _, t = _frames(q, float(tcp_offset_z_mm))
    return t[:3, 3].copy(), matrix_to_rpy(t[:3, :3])


def rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """Axis times angle (rad) of a rotation matrix (its matrix logarithm)."""
    r = np.asarray(rotation, dtype=float)
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = float(np.linalg.norm(w))
    c = (float(np.trace(r)) - 1.0) / 2.0
    angle = math.atan2(s, c)
    if s > 1e-9:
        return w * (angle / s)
    if c > 0.0:
        return w
    # Half a turn: the axis is the column of (R + I) / 2 with the largest norm.
    m = (r + np.eye(3)) / 2.0
    k = int(np.argmax(np.diag(m)))
    axis = m[:, k] / math.sqrt(max(m[k, k], 1e-12))
    return axis * math.pi


def _rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, base frame) that turns ``current`` into ``target``."""
    return rotation_vector(target @ current.T)


def _wrap_towards(q: np.ndarray, reference: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Shift each angle by whole turns to be nearest ``reference`` while staying inside [lo, hi]."""
    out = q.copy()
    two_pi = 2.0 * math.pi
    for i in range(7):
        best = out[i]
        turns = round((reference[i] - out[i]) / two_pi)
        for k in (turns - 1, turns, turns + 1):
            cand = out[i] + k * two_pi
            if lo[i] - 1e-9 <= cand <= hi[i] + 1e-9 and (
                not (lo[i] - 1e-9 <= best <= hi[i] + 1e-9)
                or abs(cand - reference[i]) < abs(best - reference[i])
            ):
                best = cand
        out[i] = best
    return out


def _solve(
    target: np.ndarray, seed: np.ndarray, tcp_z: float, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, bool]:
    """Damped least squares from ``seed`` (rad) towards the 4x4 ``target``; returns (q, converged)."""
    q = np.clip(seed, lo, hi)
    p_target = target[:3, 3]
    r_target = target[:3, :3]
    rest = q.copy()
    eye6 = np.eye(6)
    damping2 = _DAMPING_MM**2
    for _ in range(_MAX_ITER):
        axes, origins, t = _frames(q, tcp_z)
        e_pos = p_target - t[:3, 3]
        e_rot = _rotation_error(r_target, t[:3, :3])
        if float(np.linalg.norm(e_pos)) < _POS_TOL_MM and float(np.linalg.norm(e_rot)) < _ROT_TOL_RAD:
            return q, True
        jac = np.empty((6, 7))
        lever = t[:3, 3] - origins
        jac[0] = axes[:, 1] * lever[:, 2] - axes[:, 2] * lever[:, 1]
        jac[1] = axes[:, 2] * lever[:, 0] - axes[:, 0] * lever[:, 2]
        jac[2] = axes[:, 0] * lever[:, 1] - axes[:, 1] * lever[:, 0]
        jac[3:] = axes.T * _ORIENT_WEIGHT_MM
        err = np.concatenate([e_pos, e_rot * _ORIENT_WEIGHT_MM])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping2 * eye6, err)
        # Spend the redundancy (the direction the Jacobian cannot see) on staying near the seed
        # and away from the ends of the bounded joints' ranges.
        null = np.linalg.svd(jac)[2][-1]
        span = hi - lo
        centre_push = np.where(span < 4 * math.pi, ((lo + hi) / 2 - q) / np.maximum(span, 1e-9), 0.0)
        dq += null * float(null @ (_NULL_GAIN * (rest - q) + 0.05 * centre_push))
        step = float(np.max(np.abs(dq)))
        if step > _MAX_STEP_RAD:
            dq *= _MAX_STEP_RAD / step
        q = np.clip(q + dq, lo, hi)
    return q, False


def _fallback_seeds(seed: np.ndarray, target: np.ndarray) -> list[np.ndarray]:
    """Other starting points: tool-down elbow-up configurations turned towards the target."""
    base_yaw = math.atan2(target[1, 3], target[0, 3])
    seeds = [seed]
    for j2, j4, j6 in ((10.0, 60.0, 50.0), (30.0, 90.0, 60.0), (-10.0, 40.0, 50.0), (45.0, 120.0, 75.0)):
        s = np.radians([0.0, j2, 0.0, j4, 0.0, j6, 0.0])
        s[0] = base_yaw
        seeds.append(s)
    return seeds


def inverse(
    position_mm: Sequence[float],
    rpy_deg: Sequence[float],
    seed_deg: Sequence[float],
    tcp_offset_z_mm: float = 0.0,
    limits: Sequence[tuple[float, float]] = JOINT_LIMITS_DEG,
) -> np.ndarray:
    """Joint angles (deg, 7) reaching the pose, found by damped least squares from seed_deg, within limits; raises Unreachable."""
    p = np.asarray(position_mm, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"inverse needs a finite (x, y, z) position, got {list(np.ravel(position_mm))}")
    rpy = np.asarray(rpy_deg, dtype=float).reshape(-1)
    if rpy.shape != (3,) or not np.all(np.isfinite(rpy)):
        raise ValueError(f"inverse needs a finite (roll, pitch, yaw), got {list(np.ravel(rpy_deg))}")
    seed = np.radians(_as_joints(seed_deg, "inverse seed"))
    lim = np.radians(np.asarray(limits, dtype=float))
    if lim.shape != (7, 2):
        raise ValueError("limits needs one (low, high) pair per joint")
    lo, hi = lim[:, 0], lim[:, 1]
    tcp_z = float(tcp_offset_z_mm)

    target = np.eye(4)
    target[:3, :3] = rpy_to_matrix(rpy)
    target[:3, 3] = p
    shoulder = np.array([0.0, 0.0, DH_D_MM[0]])
    distance = float(np.linalg.norm(p - shoulder))
    if distance > _MAX_REACH_MM + abs(tcp_z):
        raise Unreachable(
            f"pose at {p.round(1).tolist()} mm is out of reach: {distance:.0f} mm from the shoulder, "
            f"the arm reaches {_MAX_REACH_MM + abs(tcp_z):.0f} mm",
            "out_of_reach",
        )

    wide = np.full(7, 4 * math.pi)
    for start in _fallback_seeds(_wrap_towards(seed, seed, lo, hi), target):
        q, ok = _solve(target, start, tcp_z, lo, hi)
        if ok:
            return np.clip(np.degrees(_wrap_towards(q, seed, lo, hi)), np.degrees(lo), np.degrees(hi))
    # No solution inside the ranges: is there one outside them? Then a joint limit is the cause.
    q, ok = _solve(target, seed, tcp_z, -wide, wide)
    if ok:
        q = _wrap_towards(q, seed, lo, hi)
        problems = joint_limit_violations(np.degrees(q), limits)
        if problems:
            raise Unreachable(f"pose needs {problems[0]}", "joint_limit")
    raise Unreachable(
        f"did not converge to pose {p.round(1).tolist()} mm, rpy {rpy.round(1).tolist()} deg "
        f"from seed {np.degrees(seed).round(1).tolist()} deg",
        "no_convergence",
    )


def _fmt(value: float) -> str:
    return f"{value:g}"


def joint_limit_violations(
    joints_deg: Sequence[float], limits: Sequence[tuple[float, float]] = JOINT_LIMITS_DEG
) -> list[str]:
    """One message per joint outside its range, e.g. 'J4 = -20.0 deg is outside [-11, 225]'; [] when all inside."""
    q = np.asarray(joints_deg, dtype=float).reshape(-1)
    out = []
    for k, (value, (low, high)) in enumerate(zip(q, limits, strict=False), start=1):
        if not (low <= value <= high):
            out.append(f"J{k} = {value:.1f} deg is outside [{_fmt(low)}, {_fmt(high)}]")
    return out
