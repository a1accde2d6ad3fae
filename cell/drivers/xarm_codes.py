"""What the xArm SDK and controller report, as the cell's fault kinds with messages a person can act on.

Two sources of codes reach the driver (read from ``xarm-python-sdk`` 1.18.4):

- the SDK's return codes (``xarm/x3/code.py``, ``APIState``): ``-1`` not connected, ``-9``
  emergency stop, ``1`` the controller has an uncleared error, ``3`` no reply in time, ``9`` the
  state is not ready for motion, ``100`` a wait ran out, ...;
- the controller's error codes (``xarm/core/config/x_code.py``, ``ControllerErrorCodeMap``),
  read from the report stream: ``1``-``3`` emergency stop, ``22`` self-collision, ``23`` joint
  angle limit, ``31`` collision (abnormal current), ``35`` safety boundary, ...

Each maps to one fault kind of the cell (:class:`~cell.devices.handles.DeviceFault`): the tree's
recovery branches read the kind, the operator reads the message, which carries the vendor's
own title for the code.
"""

from __future__ import annotations

from cell.drivers.xarm_sdk_import import quiet_sdk_import

EMERGENCY_STOP_ERRORS = frozenset({1, 2, 3})

CONTROLLER_FAULT_KINDS: dict[int, str] = {
    1: "emergency_stop",
    2: "emergency_stop",
    3: "emergency_stop",
    22: "self_collision",
    23: "joint_limit",
    31: "collision",
    35: "safety_boundary",
}
"""Controller error code -> fault kind; every other controller error is an ``arm_error``."""

SDK_FAULT_KINDS: dict[int, str] = {
    -1: "connection_lost",
    -9: "emergency_stop",
    -7: "joint_limit",
    -6: "safety_boundary",
    -8: "joint_limit",
    3: "connection_lost",
    100: "motion_timeout",
}
"""SDK return code -> fault kind; other non-zero codes are ``arm_error`` (1: see the controller error)."""

SDK_CODE_TEXT: dict[int, str] = {
    -1: "not connected to the controller",
    -2: "not ready (motion not enabled or state not set)",
    -6: "Cartesian target beyond the TCP limits",
    -7: "joint target beyond the joint limits",
    -8: "target out of range",
    -9: "emergency stop",
    1: "the controller has an uncleared error",
    2: "the controller has an uncleared warning",
    3: "no reply from the controller in time",
    9: "the controller's state is not ready for motion",
    10: "the controller found the command invalid",
    12: "parameter error",
    41: "suction cup did not switch in time",
    100: "wait timed out",
    102: "end-effector fault",
}


CONTROLLER_STATE_TEXT: dict[int, str] = {
    0: "ready: just set to motion",
    1: "in motion",
    2: "sleeping: idle, ready for motion",
    3: "suspended: a motion paused",
    4: "stopped: not ready for motion until motion is enabled and the state set to 0",
    5: "configuration changed: not ready for motion until the state is set to 0",
}
"""The controller's states (the SDK's ``XArmAPI.state``; xarm/x3/base.py), in words."""


def controller_state_text(state: int) -> str:
    """``2 (sleeping: idle, ready for motion)``: a controller state with what it means."""
    meaning = CONTROLLER_STATE_TEXT.get(int(state))
    return f"{state} ({meaning})" if meaning else f"{state} (not a state the xArm SDK documents)"


def controller_error_text(code: int) -> str:
    """The vendor's title for a controller error code, e.g. 31 -> 'Collision Caused Abnormal Current'."""
    try:
        with quiet_sdk_import():  # importing the SDK prints its version and makes its log directory
            from xarm.core.config.x_code import ControllerErrorCodeMap
    except ImportError:  # pragma: no cover - the SDK is a dependency
        return f"controller error C{code}"
    entry = ControllerErrorCodeMap.get(code)
    title = entry["en"]["title"] if entry else "unknown controller error"
    return f"controller error C{code}: {title}"


def fault_of_controller_error(code: int) -> tuple[str, str]:
    """(fault kind, message) for a controller error code (non-zero)."""
    return CONTROLLER_FAULT_KINDS.get(code, "arm_error"), controller_error_text(code)


def fault_of_sdk_code(code: int, controller_error: int = 0) -> tuple[str, str]:
    """(fault kind, message) for an SDK return code, using the controller's error when it has one."""
    if controller_error:
        return fault_of_controller_error(controller_error)
    kind = SDK_FAULT_KINDS.get(code, "arm_error")
    return kind, f"SDK code {code}: {SDK_CODE_TEXT.get(code, 'unexpected return code')}"
