"""xArm 7 kinematics: hand-checked forward poses, inverse round trips, reach and joint limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.devices import xarm7_kinematics as kin

HOME = [0.0, 10.0, 0.0, 60.0, 0.0, 50.0, 0.0]  # a tool-down working configuration
TOOL_DOWN = (180.0, 0.0)


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def assert_pose(joints, position, rpy, tcp=0.0, mm=0.1, deg=0.1):
    got_p, got_r = kin.forward(joints, tcp)
    assert np.linalg.norm(got_p - np.asarray(position)) < mm, (got_p, position)
    # compare orientations as rotations (roll 180 and -180 are the same pose)
    r_err = kin.rpy_to_matrix(got_r).T @ kin.rpy_to_matrix(rpy)
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r_err) - 1) / 2))))
    assert angle < deg, (got_r, rpy)


def test_zero_pose_computed_by_hand():
    # All joints 0: x = a3 + a4 + a6 = 52.5 + 77.5 + 76; z = d1 + d3 - d5 - d7 = 267 + 293 - 342.5 - 97;
    # the flange's z axis points down: roll 180, pitch 0, yaw 0.
    position, rpy = kin.forward([0] * 7)
    np.testing.assert_allclose(position, [206.0, 0.0, 120.5], atol=1e-9)
    assert angle_diff(rpy[0], 180.0) < 1e-9 and abs(rpy[1]) < 1e-9 and abs(rpy[2]) < 1e-9


def test_tcp_offset_runs_along_the_flange_z():
    position, _ = kin.forward([0] * 7, tcp_offset_z_mm=50.0)
    np.testing.assert_allclose(position, [206.0, 0.0, 70.5], atol=1e-9)  # tool down: 50 mm lower


def test_base_joint_turns_the_whole_pose_about_z():
    position, rpy = kin.forward([90, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(position, [0.0, 206.0, 120.5], atol=1e-9)
    assert angle_diff(rpy[2], 90.0) < 1e-9 and angle_diff(rpy[0], 180.0) < 1e-9


def test_last_joint_only_turns_the_tool_yaw():
    # Rx(180) @ Rz(t) == Rz(-t) @ Rx(180): turning J7 by +30 deg gives yaw -30 with the tool still down.
    position, rpy = kin.forward([0, 0, 0, 0, 0, 0, 30])
    np.testing.assert_allclose(position, [206.0, 0.0, 120.5], atol=1e-9)
    assert angle_diff(rpy[2], -30.0) < 1e-9 and angle_diff(rpy[0], 180.0) < 1e-9 and abs(rpy[1]) < 1e-9


def test_rpy_matrix_round_trip_and_convention():
    r = kin.rpy_to_matrix([10, 20, 30])
    c = math.cos
    s = math.sin
    rz = np.array(
        [
            [c(math.radians(30)), -s(math.radians(30)), 0],
            [s(math.radians(30)), c(math.radians(30)), 0],
            [0, 0, 1],
        ]
    )
    ry = np.array(
        [
            [c(math.radians(20)), 0, s(math.radians(20))],
            [0, 1, 0],
            [-s(math.radians(20)), 0, c(math.radians(20))],
        ]
    )
    rx = np.array(
        [
            [1, 0, 0],
            [0, c(math.radians(10)), -s(math.radians(10))],
            [0, s(math.radians(10)), c(math.radians(10))],
        ]
    )
    np.testing.assert_allclose(r, rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(kin.matrix_to_rpy(r), [10, 20, 30], atol=1e-9)


def random_tool_down_poses(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        radius, bearing = rng.uniform(150, 650), rng.uniform(-math.pi, math.pi)
        yield (
            [radius * math.cos(bearing), radius * math.sin(bearing), rng.uniform(0, 500)],
            [*TOOL_DOWN, rng.uniform(-180, 180)],
        )


def test_inverse_reaches_random_tool_down_tabletop_poses():
    solved = 0
    for position, rpy in random_tool_down_poses(60, seed=7):
        joints = kin.inverse(position, rpy, HOME)
        assert kin.joint_limit_violations(joints) == []
        assert_pose(joints, position, rpy)
        solved += 1
    assert solved == 60


def test_inverse_round_trips_forward_of_random_configurations():
    rng = np.random.default_rng(3)
    lo, hi = np.array(kin.JOINT_LIMITS_DEG).T
    for _ in range(30):
        q = rng.uniform(np.maximum(lo, -150) + 5, np.minimum(hi, 150) - 5)
        position, rpy = kin.forward(q, tcp_offset_z_mm=40.0)
        seed = q + rng.normal(0, 8, 7)
        solution = kin.inverse(position, rpy, seed, tcp_offset_z_mm=40.0)
        assert_pose(solution, position, rpy, tcp=40.0)


def test_inverse_from_the_answer_returns_the_answer():
    q = np.array([20.0, 30.0, -10.0, 80.0, 5.0, 50.0, 10.0])
    position, rpy = kin.forward(q)
    np.testing.assert_allclose(kin.inverse(position, rpy, q), q, atol=1e-6)


def test_small_moves_keep_the_elbow_near_the_seed():
    q = np.array([20.0, 30.0, -10.0, 80.0, 5.0, 50.0, 10.0])
    position, rpy = kin.forward(q)
    for step in ([2, 0, 0], [0, -2, 0], [0, 0, 2], [1, 1, -1]):
        solution = kin.inverse(position + np.array(step), rpy, q)
        assert np.max(np.abs(solution - q)) < 3.0, solution - q


def test_inverse_wraps_unlimited_joints_towards_the_seed():
    seed = [0.0, 10.0, 0.0, 60.0, 0.0, 50.0, 300.0]  # J7 far round
    position, rpy = kin.forward(seed)
    solution = kin.inverse(position, [rpy[0], rpy[1], rpy[2] + 5.0], seed)
    assert abs(solution[6] - 295.0) < 1.0  # not 295 - 360


def test_pose_far_away_is_out_of_reach():
    with pytest.raises(kin.Unreachable, match="out of reach") as info:
        kin.inverse([1500.0, 0.0, 200.0], [180, 0, 0], HOME)
    assert info.value.reason == "out_of_reach"
    assert isinstance(info.value, ValueError)


def test_pose_needing_a_joint_beyond_its_range_names_the_joint():
    limits = list(kin.JOINT_LIMITS_DEG)
    limits[0] = (-10.0, 10.0)  # J1 may not turn the arm towards +y
    with pytest.raises(kin.Unreachable, match=r"J1 = .* deg is outside \[-10, 10\]") as info:
        kin.inverse([0.0, 400.0, 200.0], [180, 0, 90], HOME, limits=limits)
    assert info.value.reason == "joint_limit"


def test_joint_limit_violations():
    assert kin.joint_limit_violations([0, 0, 0, 90, 0, 90, 0]) == []
    assert kin.joint_limit_violations([0, 0, 0, -20, 0, 0, 0]) == ["J4 = -20.0 deg is outside [-11, 225]"]
    assert kin.joint_limit_violations([400, -120, 0, 0, 0, 181, 0]) == [
        "J1 = 400.0 deg is outside [-360, 360]",
        "J2 = -120.0 deg is outside [-118, 120]",
        "J6 = 181.0 deg is outside [-97, 180]",
    ]
    assert kin.JOINT_LIMITS_DEG[3] == (-11.0, 225.0)


def test_bad_inputs_are_value_errors():
    with pytest.raises(ValueError, match="7 joint angles"):
        kin.forward([0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        kin.inverse([math.nan, 0, 0], [180, 0, 0], HOME)
