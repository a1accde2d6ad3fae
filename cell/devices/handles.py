"""Command handles: how a skill follows a device command without blocking the tick.

Every device command returns a :class:`CommandHandle` at once. The skill polls
:meth:`CommandHandle.poll` on each tick and reports RUNNING with the handle's progress until the
handle is done or failed; on pre-emption it calls :meth:`CommandHandle.cancel`, which halts the
device. This is the ``Movable.set() -> Status`` pattern of Bluesky, and the goal/poll pattern of
py_trees' action demo.

A failed handle carries a :class:`DeviceFault` whose ``kind`` says which cell fault it was
(``misfeed``, ``fold_slip``, ``holder_miss``, ``camera_miss``, ``arm_error``, ``timeout``,
``safety``...). A fault is never a design outcome: the tree retries or recovers.
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


class HandleState(enum.Enum):
    """Where a command stands."""

    PENDING = "pending"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


class DeviceFault(RuntimeError):  # noqa: N818 - a fault, reported by a device, not a Python error
    """A cell fault reported by a device: what went wrong, on which device, of which kind."""

    def __init__(self, kind: str, device: str, message: str) -> None:
        """Build a fault; ``kind`` is a short machine-readable tag such as ``"misfeed"``."""
        super().__init__(f"{device}: {message}")
        self.kind = kind
        self.device = device
        self.message = message


class CommandHandle:
    """The state of one device command, completed by the device (or its driver thread).

    A device resolves the handle with :meth:`succeed` or :meth:`fail`; a poller may supply a
    ``poll_hook`` that the handle calls on each :meth:`poll`, so simulated devices can resolve
    themselves against the simulated clock without a thread.
    """

    def __init__(
        self,
        description: str,
        poll_hook: Callable[[CommandHandle], None] | None = None,
        cancel_hook: Callable[[CommandHandle], None] | None = None,
    ) -> None:
        """Create a pending handle for the command described by ``description``."""
        self.description = description
        self._state = HandleState.PENDING
        self._result: Any = None
        self._fault: DeviceFault | None = None
        self._progress = 0.0
        self._poll_hook = poll_hook
        self._cancel_hook = cancel_hook
        self._lock = threading.Lock()

    # -- device side ----------------------------------------------------------------------------

    def succeed(self, result: Any = None) -> None:
        """Resolve the command as done with ``result`` (ignored once resolved)."""
        with self._lock:
            if self._state is HandleState.PENDING:
                self._state, self._result, self._progress = HandleState.DONE, result, 1.0

    def fail(self, fault: DeviceFault) -> None:
        """Resolve the command as failed with ``fault`` (ignored once resolved)."""
        with self._lock:
            if self._state is HandleState.PENDING:
                self._state, self._fault = HandleState.FAILED, fault

    def set_progress(self, fraction: float) -> None:
        """Report progress in [0, 1] for feedback messages."""
        self._progress = min(max(fraction, 0.0), 1.0)

    # -- skill side -----------------------------------------------------------------------------

    def poll(self) -> HandleState:
        """Return the command's state now; never blocks."""
        if self._state is HandleState.PENDING and self._poll_hook is not None:
            self._poll_hook(self)
        return self._state

    def cancel(self) -> None:
        """Halt the command if it is still pending (the device stops what it was doing)."""
        with self._lock:
            if self._state is not HandleState.PENDING:
                return
            self._state = HandleState.CANCELLED
        if self._cancel_hook is not None:
            self._cancel_hook(self)

    @property
    def state(self) -> HandleState:
        """The last known state, without polling."""
        return self._state

    @property
    def result(self) -> Any:
        """The command's result once done (None before)."""
        return self._result

    @property
    def fault(self) -> DeviceFault | None:
        """The fault once failed (None otherwise)."""
        return self._fault

    @property
    def progress(self) -> float:
        """Progress in [0, 1]."""
        return self._progress

    def __repr__(self) -> str:
        """Short form for logs."""
        return f"<CommandHandle {self.description!r} {self._state.value} {self._progress:.0%}>"


def done_handle(description: str, result: Any = None) -> CommandHandle:
    """A handle that is already done (for commands with nothing to wait for)."""
    handle = CommandHandle(description)
    handle.succeed(result)
    return handle


def failed_handle(description: str, fault: DeviceFault) -> CommandHandle:
    """A handle that has already failed (a command refused before anything moved)."""
    handle = CommandHandle(description)
    handle.fail(fault)
    return handle


def future_handle(description: str, future: Future[Any]) -> CommandHandle:
    """A handle that follows work running off the tick thread (a store commit, a file written).

    It is done with the job's result when the job returns. A job that raised is not a cell fault
    (a full disk, an unreachable study, a refused state change are not things a retry mends):
    :meth:`CommandHandle.poll` raises the job's exception on the tick thread, where it ends or
    parks the run exactly as if the tick had made the call itself.
    """

    def poll(handle: CommandHandle) -> None:
        if future.done():
            handle.succeed(future.result())  # raises the job's exception, if it had one

    return CommandHandle(description, poll_hook=poll)
