"""Opening and closing a cell's devices: opened when the tree is set up, closed on every way out.

A device that talks to hardware has ``open()`` (connect, clear, enable; raises
:class:`DeviceOpenError` with one line naming the device, its address and what answered) and
``close()`` (release the connection; never raises). Simulated devices have neither. A run opens
every device before its first tick, so a device that cannot be opened stops the run before
anything moves; the devices already opened are closed again.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


class DeviceOpenError(RuntimeError):
    """A device that could not be opened: which one, at which address, and what answered."""

    def __init__(self, device: str, address: str, answer: str) -> None:
        """One line: ``folder (xarm at 127.0.0.21): connection refused``."""
        super().__init__(f"{device} ({address}): {answer}")
        self.device = device
        self.address = address
        self.answer = answer


def open_devices(devices: Iterable[Any]) -> None:
    """Open every device that has ``open()``, in order; on a failure close those opened and re-raise."""
    opened: list[Any] = []
    try:
        for device in devices:
            opener = getattr(device, "open", None)
            if callable(opener):
                opener()
                opened.append(device)
    except BaseException:
        close_devices(reversed(opened))
        raise


def close_devices(devices: Iterable[Any]) -> list[str]:
    """Close every device that has ``close()``; returns the problems met (closing never raises)."""
    problems = []
    for device in devices:
        closer = getattr(device, "close", None)
        if callable(closer):
            try:
                closer()
            except Exception as exc:  # noqa: BLE001 - closing goes on for the other devices
                problems.append(f"{getattr(device, 'name', device)}: {type(exc).__name__}: {exc}")
    return problems
