"""The cut sheet between two emulated xArm grippers, as a spring: the forces an HX711 board samples.

A cell of real devices has no simulated paper, so a test of the gripper cell on emulators puts
the paper in itself: when both emulated grippers are closed, the sheet's two grasped corners are
pulled apart by the arms' own tool positions (read from the controller emulators), and the sheet
pulls both load cells alike, slack up to the grasp distance and then
:data:`SHEET_STIFFNESS_N_PER_MM` for every mm farther. Passed to
:class:`cell.emulators.hx711.HX711Firmware` as its ``force_source``, the board samples it at the
moment it takes each sample, as a real board samples the physical pull.
"""

from __future__ import annotations

import math

import numpy as np

from cell.emulators.xarm import XArmEmulator
from optimizer.spaces.gripper import HALF_DIAGONAL_MM
from skills.pull_testing import PULL_PER_ARM_MM

#: 0.05 N for every mm the grippers are farther apart than the grasp: a 30 mm pull reads 1.5 N.
SHEET_STIFFNESS_N_PER_MM = 0.05
#: The sheet's diagonal: the two corners the arms grasp.
GRASP_DISTANCE_MM = 2.0 * HALF_DIAGONAL_MM
#: A gripper holds the sheet's corner when its fingers are this near closed (pulses, 0 closed ..
#: 850 open, about 9.9 a mm): closed on a 0.1 mm sheet, they read 0.
GRIPPER_CLOSED_BELOW = 20.0
#: The spring's force at the end of the pull test (each arm draws back PULL_PER_ARM_MM).
PULLED_N = SHEET_STIFFNESS_N_PER_MM * 2.0 * PULL_PER_ARM_MM


def tool_in_cell(arm: XArmEmulator, base: list[float]) -> np.ndarray:
    """The arm's tool position (mm) in the cell frame: its controller's TCP pose, from the base frame."""
    x, y, z = arm.snapshot().pose[:3]
    bx, by, bz, yaw = base
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    return np.array([bx + c * x - s * y, by + s * x + c * y, bz + z])


class SheetSpring:
    """The forces on the load cells from where the two emulated grippers are (the board's force source).

    ``peak_n`` is the largest force sampled so far, ``pulls`` how many times the force rose past
    half of :data:`PULLED_N` (one per pull test; a grasp a fraction of a mm off the diagonal is not one).
    """

    def __init__(self, left: XArmEmulator, right: XArmEmulator, bases: tuple[list, list]) -> None:
        self.arms = ((left, bases[0]), (right, bases[1]))
        self.peak_n = 0.0
        self.pulls = 0
        self._pulling = False

    def __call__(self) -> tuple[float, float]:
        """(left N, right N) now."""
        force = 0.0
        if all(arm.snapshot().gripper_position <= GRIPPER_CLOSED_BELOW for arm, _ in self.arms):
            (left, left_base), (right, right_base) = self.arms
            distance = float(np.linalg.norm(tool_in_cell(right, right_base) - tool_in_cell(left, left_base)))
            force = SHEET_STIFFNESS_N_PER_MM * max(0.0, distance - GRASP_DISTANCE_MM)
        pulling = force > 0.5 * PULLED_N
        if pulling and not self._pulling:
            self.pulls += 1
        self._pulling = pulling
        self.peak_n = max(self.peak_n, force)
        return force, force
