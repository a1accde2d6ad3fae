"""A simulated xArm 7: timed motions on the simulated clock, workspace checks, arm errors.

The arm knows nothing of paper. What its gripper, suction cup and motions do to the things in
the cell is decided by the task's simulated world, through the small :class:`ArmWorld`
protocol (the airplane world, the gripper world), so one arm model serves every cell.

Timing coefficients (simulated seconds): moves take distance / speed + ``SETTLE_S`` (75 mm/s
unless configured: careful paper handling; the xArm 7 allows up to 1000 mm/s), the gripper
``GRIPPER_S``, the suction cup ``SUCTION_S``, the throwing swing ``SWING_S``, and homing adds
``HOME_EXTRA_S``. Arm errors strike at the rate of the cell's fault injector, per minute of
motion, leave controller error C31 ("collision caused by abnormal current") until ``home``.
"""

from __future__ import annotations

from typing import Protocol

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault, HandleState, failed_handle
from cell.devices.interfaces import Pose
from cell.devices.safety import Workspace
from cell.sim.faults import FaultInjector
from cell.sim.timing import FailAt, TimedCommand

SETTLE_S = 0.5
GRIPPER_S = 0.6
SUCTION_S = 0.5
SWING_S = 2.0
HOME_EXTRA_S = 1.0
ARM_ERROR_CODE = 31


class ArmBody(Protocol):
    """What a world may read of the arm that acted: a :class:`SimArm`, or a real arm coupled to the world."""

    name: str
    tool: str
    pose: Pose
    clock: Clock


class ArmWorld(Protocol):
    """What an arm's actions do to the simulated cell; each hook runs when the action completes.

    A :class:`SimArm` calls them; so does a real arm in a partly simulated cell
    (:class:`cell.sim.world_coupling.WorldCoupledArm`).
    """

    def gripper_closed(self, arm: ArmBody) -> bool:
        """The gripper closed at ``arm.pose``: return whether it holds something."""
        ...

    def gripper_opened(self, arm: ArmBody) -> None:
        """The gripper opened at ``arm.pose``."""
        ...

    def suction_switched(self, arm: ArmBody, on: bool) -> bool:
        """The suction cup switched at ``arm.pose``: return whether it holds something."""
        ...

    def motion_starting(self, arm: ArmBody, target: Pose) -> FailAt | None:
        """A move to ``target`` starts: a fault the world causes during it (a corner slipping), or None."""
        ...

    def motion_done(self, arm: ArmBody, start: Pose, end: Pose) -> None:
        """The arm moved from ``start`` to ``end``."""
        ...

    def arm_stopped(self, arm: ArmBody) -> None:
        """The arm stopped abruptly (an error, or homing cancelled what it held)."""
        ...

    def swing_released(self, arm: ArmBody, release_deg: float, now: float) -> bool:
        """The throwing swing let go at ``release_deg``: return whether something was released."""
        ...


class SimArm:
    """A simulated xArm 7 with a parallel gripper (``tool="gripper"``) or presser and suction cup."""

    def __init__(
        self,
        name: str,
        tool: str,
        clock: Clock,
        world: ArmWorld,
        faults: FaultInjector,
        park: Pose,
        workspace: Workspace | None = None,
        speed_mm_s: float = 75.0,
    ) -> None:
        """An arm parked at ``park``; ``tool`` is "gripper" or "presser"."""
        if tool not in ("gripper", "presser"):
            raise ValueError(f"arm {name}: tool must be 'gripper' or 'presser', not {tool!r}")
        self.name = name
        self.tool = tool
        self.clock = clock
        self.world = world
        self.faults = faults
        self.park = park
        self.pose = park
        self.workspace = workspace or Workspace()
        self.speed_mm_s = speed_mm_s
        self._error = 0
        self._busy: TimedCommand | None = None
        self.gripper_closed = False
        self.suction_on = False
        self.motion_seconds = 0.0

    @property
    def error_code(self) -> int:
        """Controller error code, 0 when healthy."""
        return self._error

    # -- helpers --------------------------------------------------------------------------------

    def _refuse(self, description: str) -> CommandHandle | None:
        if self._error:
            message = f"controller error C{self._error}: home the arm to clear it"
            return failed_handle(description, DeviceFault("arm_error", self.name, message))
        if self._busy is not None and self._busy.handle.state is HandleState.PENDING:
            return failed_handle(description, DeviceFault("busy", self.name, "a command is still running"))
        return None

    def _start(self, command: TimedCommand) -> CommandHandle:
        self._busy = command
        return command.handle

    def _arm_error(self, duration: float) -> FailAt | None:
        fraction = self.faults.arm_error_during(duration)
        if fraction is None:
            return None

        def trip() -> None:
            self._error = ARM_ERROR_CODE
            self.world.arm_stopped(self)

        fault = DeviceFault("arm_error", self.name, f"stopped with controller error C{ARM_ERROR_CODE}")
        return fraction, fault, trip

    # -- commands -------------------------------------------------------------------------------

    def move_to(self, pose: Pose, speed_mm_s: float | None = None) -> CommandHandle:
        """Linear move to ``pose``; refused with a ``safety`` fault outside the workspace."""
        description = f"{self.name} move to ({pose.x:.0f}, {pose.y:.0f}, {pose.z:.0f})"
        refused = self._refuse(description)
        if refused is not None:
            return refused
        outside = self.workspace.refuses(pose)
        if outside:
            return failed_handle(description, DeviceFault("safety", self.name, f"target refused: {outside}"))
        duration = self.pose.distance_to(pose) / (speed_mm_s or self.speed_mm_s) + SETTLE_S
        self.motion_seconds += duration
        start = self.pose
        fail_at = self._arm_error(duration) or self.world.motion_starting(self, pose)

        def arrive() -> None:
            self.pose = pose
            self.world.motion_done(self, start, pose)

        return self._start(TimedCommand(self.clock, description, duration, arrive, fail_at))

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        """Close (grasp what is under the fingers) or open (let go of it).

        Whether a close holds something is the simulated world's answer, always True or False:
        the simulator knows what is under the fingers whatever ``object_mm`` is.
        """
        description = f"{self.name} gripper {'close' if closed else 'open'}"
        refused = self._refuse(description)
        if refused is not None:
            return refused
        if self.tool != "gripper":
            return failed_handle(description, DeviceFault("config", self.name, "this arm has no gripper"))

        def actuate() -> bool:
            self.gripper_closed = closed
            if closed:
                return self.world.gripper_closed(self)
            self.world.gripper_opened(self)
            return False

        return self._start(TimedCommand(self.clock, description, GRIPPER_S, actuate))

    def set_suction(self, on: bool) -> CommandHandle:
        """Switch the suction cup; the result says whether something is held afterwards."""
        description = f"{self.name} suction {'on' if on else 'off'}"
        refused = self._refuse(description)
        if refused is not None:
            return refused
        if self.tool != "presser":
            return failed_handle(description, DeviceFault("config", self.name, "this arm has no suction cup"))

        def actuate() -> bool:
            self.suction_on = on
            return self.world.suction_switched(self, on)

        return self._start(TimedCommand(self.clock, description, SUCTION_S, actuate))

    def swing_and_release(self, release_deg: float) -> CommandHandle:
        """Throwing swing; what the gripper holds is released at ``release_deg``."""
        description = f"{self.name} throw, release at {release_deg:.1f} deg"
        refused = self._refuse(description)
        if refused is not None:
            return refused
        if not -30.0 <= release_deg <= 90.0:
            fault = DeviceFault("safety", self.name, f"release angle {release_deg:g} deg out of range")
            return failed_handle(description, fault)
        self.motion_seconds += SWING_S
        fail_at = self._arm_error(SWING_S)

        def release() -> bool:
            self.gripper_closed = False
            return self.world.swing_released(self, release_deg, self.clock.now())

        return self._start(TimedCommand(self.clock, description, SWING_S, release, fail_at))

    def home(self) -> CommandHandle:
        """Clear the controller error and move to the park pose."""
        description = f"{self.name} home"
        if self._busy is not None and self._busy.handle.state is HandleState.PENDING:
            self._busy.handle.cancel()
        self._error = 0
        duration = self.pose.distance_to(self.park) / self.speed_mm_s + HOME_EXTRA_S
        self.motion_seconds += duration
        self.world.arm_stopped(self)

        def arrive() -> None:
            self.pose = self.park

        return self._start(TimedCommand(self.clock, description, duration, arrive))

    def halt(self) -> None:
        """Stop the running command now."""
        if self._busy is not None:
            self._busy.handle.cancel()
