"""The trapezoidal velocity profile of a motion: accelerate, cruise, decelerate.

Both the xArm driver (the planned duration of a move, against which a stalled move is detected)
and the controller emulator (how far along a move the arm is) use the same profile, the one the
xArm controller plans with: constant acceleration ``acc`` up to ``speed``, cruise, and the same
deceleration; a move too short to reach ``speed`` is a triangle.
"""

from __future__ import annotations

import math


def profile_duration(distance: float, speed: float, acc: float) -> float:
    """Seconds to travel ``distance`` with a trapezoidal profile (triangular when too short to cruise)."""
    if distance <= 0.0:
        return 0.0
    if distance >= speed * speed / acc:
        return distance / speed + speed / acc
    return 2.0 * math.sqrt(distance / acc)


def profile_progress(t: float, distance: float, speed: float, acc: float) -> float:
    """Fraction of ``distance`` covered ``t`` seconds into the profile of :func:`profile_duration`."""
    total = profile_duration(distance, speed, acc)
    if distance <= 0.0 or t >= total:
        return 1.0
    if t <= 0.0:
        return 0.0
    peak = min(speed, math.sqrt(distance * acc))  # cruise speed, or the top of the triangle
    t_acc = peak / acc
    if t < t_acc:
        covered = 0.5 * acc * t * t
    elif t < total - t_acc:
        covered = 0.5 * acc * t_acc * t_acc + peak * (t - t_acc)
    else:
        left = total - t
        covered = distance - 0.5 * acc * left * left
    return min(1.0, max(0.0, covered / distance))
