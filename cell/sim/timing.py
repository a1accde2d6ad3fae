"""Timed commands on the cell's clock (simulated or wall), for simulated devices.

A :class:`TimedCommand` completes when a poll finds the simulated clock past its duration and then
applies its effect (or fails part-way, with a fault and its own effect), so simulated devices
need no threads.
"""

from __future__ import annotations

from collections.abc import Callable

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault

FailAt = tuple[float, DeviceFault, Callable[[], None] | None]
"""A failure part-way through a command: (fraction of its duration, the fault, an effect or None)."""


class TimedCommand:
    """A command that completes at a simulated time, or fails part-way."""

    def __init__(
        self,
        clock: Clock,
        description: str,
        duration_s: float,
        on_done: Callable[[], object],
        fail_at: FailAt | None = None,
        on_cancel: Callable[[], None] | None = None,
    ) -> None:
        """A command of ``duration_s`` simulated seconds whose handle is :attr:`handle`."""
        self.clock = clock
        self.start = clock.now()
        self.duration = max(duration_s, 0.0)
        self.on_done = on_done
        self.fail_at = fail_at
        self.on_cancel = on_cancel
        self.handle = CommandHandle(description, poll_hook=self._poll, cancel_hook=self._cancel)

    def _poll(self, handle: CommandHandle) -> None:
        elapsed = self.clock.now() - self.start
        if self.duration > 0:
            handle.set_progress(elapsed / self.duration)
        if self.fail_at is not None and elapsed >= self.fail_at[0] * self.duration:
            _, fault, effect = self.fail_at
            if effect is not None:
                effect()
            handle.fail(fault)
        elif elapsed >= self.duration:
            try:
                handle.succeed(self.on_done())
            except DeviceFault as fault:
                handle.fail(fault)

    def _cancel(self, handle: CommandHandle) -> None:
        if self.on_cancel is not None:
            self.on_cancel()
