"""The rack of sticky holders: a counted fixture at a known pose, the same in a real and a simulated cell.

The presser's suction cup picks the next holder at :meth:`HolderRack.slot_pose`; the attaching
skill takes one off the count for each pick (held or dropped on the way), and pauses the run for a
person when none is left (:data:`skills.context.STOP_THE_RUN`'s ``holders_out``). Nothing here
talks to hardware: a rack has nothing to drive.
"""

from __future__ import annotations

from cell.devices.interfaces import Pose


class HolderRack:
    """The rack of sticky holders (``count`` of them at ``slot``)."""

    def __init__(self, name: str, slot: Pose, count: int) -> None:
        """A rack with ``count`` holders picked at ``slot``."""
        self.name = name
        self._slot = slot
        self._left = count

    @property
    def holders_left(self) -> int:
        """Holders still in the rack."""
        return self._left

    def slot_pose(self) -> Pose:
        """Where the suction cup picks the next holder."""
        return self._slot

    def take_one(self) -> None:
        """A holder left the rack (picked, or dropped on the way)."""
        self._left = max(self._left - 1, 0)
