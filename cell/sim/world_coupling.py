"""A real arm in a partly simulated cell: what it does to the simulated paper, the simulated world decides.

A cell may mix real and simulated devices, e.g. two real xArms beside a simulated feeder,
holder rack and cameras (a dry run of the arms, or a cell whose printer is out). The simulated
peripherals act on the task's simulated world (:class:`~cell.sim.world.AirplaneWorld`): the
feeder puts a simulated sheet on the table, the cameras see the simulated plane land. For that
sheet to be folded and thrown, the world must learn what the real arms did: that is this wrapper.

:class:`WorldCoupledArm` passes every command to the real arm unchanged and, when the arm reports
the command done, tells the world through the same :class:`~cell.sim.arm.ArmWorld` hooks a
simulated arm calls (the gripper closed here, the swing let go at this angle...). Whether the
gripper holds the sheet is the world's answer, since the sheet exists only there. A fault the
world causes mid-move (a corner slipping, at the cell file's ``fold_slip`` rate) stops the real
arm, as a real slip would be noticed and stopped.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault, HandleState
from cell.devices.interfaces import Arm, Pose
from cell.sim.arm import ArmWorld


class WorldCoupledArm:
    """A real :class:`~cell.devices.interfaces.Arm` whose actions also act on a simulated world."""

    def __init__(self, arm: Arm, world: ArmWorld, clock: Clock, tool: str, park: Pose) -> None:
        """Couple ``arm`` (its tool ``tool``, parked at ``park`` when opened) to ``world``."""
        self.arm = arm
        self.name = arm.name
        self.world = world
        self.clock = clock
        self.tool = tool
        self.park = park
        self.pose = park  #: where the world believes the tool is: the last target the arm reached

    def __getattr__(self, attribute: str) -> Any:
        """Lifecycle and readings (``open``, ``close``, ``describe``, ``joints_deg``...) are the arm's."""
        return getattr(self.arm, attribute)

    def _follow(
        self,
        inner: CommandHandle,
        on_done: Callable[[Any], Any],
        stops_arm: bool = True,
        fail_at: tuple[float, DeviceFault, Callable[[], None] | None] | None = None,
    ) -> CommandHandle:
        """A handle that resolves when ``inner`` does, after telling the world (``on_done``)."""

        def poll(handle: CommandHandle) -> None:
            state = inner.poll()
            if state is HandleState.PENDING:
                handle.set_progress(inner.progress)
                if fail_at is not None and inner.progress >= fail_at[0]:
                    _, fault, effect = fail_at
                    inner.cancel()  # halts the real arm
                    if effect is not None:
                        effect()
                    handle.fail(fault)
            elif state is HandleState.DONE:
                try:
                    handle.succeed(on_done(inner.result))
                except DeviceFault as fault:
                    handle.fail(fault)
            else:
                if stops_arm:
                    self.world.arm_stopped(self)
                handle.fail(
                    inner.fault or DeviceFault("cancelled", self.name, f"{inner.description}: cancelled")
                )

        return CommandHandle(inner.description, poll_hook=poll, cancel_hook=lambda _h: inner.cancel())

    def move_to(self, pose: Pose, speed_mm_s: float | None = None) -> CommandHandle:
        """Move; once there the world sees the move (a presser stroke presses a crease)."""
        start = self.pose
        fail_at = self.world.motion_starting(self, pose)

        def arrived(_result: Any) -> None:
            self.pose = pose
            self.world.motion_done(self, start, pose)

        return self._follow(self.arm.move_to(pose, speed_mm_s), arrived, fail_at=fail_at)

    def set_gripper(self, closed: bool, object_mm: float = 0.0) -> CommandHandle:
        """Close or open; whether a sheet corner or a holder is held is the world's answer.

        ``object_mm`` goes on to the real arm (whose own answer, possibly None for a sheet it
        cannot feel, gives way to the world's: the sheet and the holder exist only there).
        """

        def actuated(_result: Any) -> bool:
            if closed:
                return bool(self.world.gripper_closed(self))
            self.world.gripper_opened(self)
            return False

        return self._follow(self.arm.set_gripper(closed, object_mm), actuated, stops_arm=False)

    def set_suction(self, on: bool) -> CommandHandle:
        """Switch the cup; whether it holds a sheet or a holder is the world's answer."""
        return self._follow(
            self.arm.set_suction(on),
            lambda _r: bool(self.world.suction_switched(self, on)),
            stops_arm=False,
        )

    def swing_and_release(self, release_deg: float) -> CommandHandle:
        """Throw; the world flies the plane from the release angle the arm let go at."""

        def released(result: Any) -> bool:
            return bool(result) and bool(self.world.swing_released(self, release_deg, self.clock.now()))

        return self._follow(self.arm.swing_and_release(release_deg), released)

    def home(self) -> CommandHandle:
        """Recover and park; what the arm held is dropped, as on a simulated arm."""
        self.world.arm_stopped(self)

        def parked(_result: Any) -> None:
            self.pose = self.park

        return self._follow(self.arm.home(), parked)

    def halt(self) -> None:
        """Stop the real arm now."""
        self.arm.halt()

    @property
    def error_code(self) -> int:
        """The real arm's controller error code."""
        return self.arm.error_code
