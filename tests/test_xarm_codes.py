"""The xArm's codes as the cell's fault kinds: what the tree's recovery and the operator read."""

from __future__ import annotations

import pytest

from cell.drivers.xarm_codes import controller_error_text, fault_of_controller_error, fault_of_sdk_code


@pytest.mark.parametrize(
    ("code", "kind", "title"),
    [
        (1, "emergency_stop", "Emergency Stop Button"),
        (2, "emergency_stop", "Emergency IO"),
        (22, "self_collision", "Self-Collision"),
        (23, "joint_limit", "Angle Exceed Limit"),
        (31, "collision", "Collision Caused Abnormal Current"),
        (35, "safety_boundary", "Safety Boundary Limit"),
        (24, "arm_error", "Speed Exceeds Limit"),
    ],
)
def test_controller_errors_map_to_fault_kinds_with_the_vendors_title(code, kind, title):
    got_kind, message = fault_of_controller_error(code)
    assert got_kind == kind
    assert message.startswith(f"controller error C{code}: ") and title.lower() in message.lower()


def test_sdk_codes_map_to_fault_kinds_and_defer_to_the_controllers_error():
    assert fault_of_sdk_code(-1)[0] == "connection_lost"
    assert fault_of_sdk_code(-9)[0] == "emergency_stop"
    assert fault_of_sdk_code(100)[0] == "motion_timeout"
    assert fault_of_sdk_code(1, controller_error=31) == fault_of_controller_error(31)
    kind, message = fault_of_sdk_code(9)
    assert kind == "arm_error" and "not ready for motion" in message
    assert "unknown controller error" in controller_error_text(999)
