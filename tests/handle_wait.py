"""Waiting on a device's command handle in a test: poll it until it is resolved."""

from __future__ import annotations

import time

from cell.devices.handles import CommandHandle, HandleState


def wait_for(handle: CommandHandle, timeout_s: float = 5.0) -> HandleState:
    """Poll ``handle`` until it leaves PENDING; raise ``AssertionError`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while handle.poll() is HandleState.PENDING:
        if time.monotonic() > deadline:
            raise AssertionError(f"{handle!r} still pending after {timeout_s:g} s")
        time.sleep(0.002)
    return handle.state
