"""A pytest fixture that starts xArm controller emulators, for tests of anything that drives xArms.

Enable it in a ``conftest.py``::

    pytest_plugins = ["cell.emulators.xarm.pytest_plugin"]

then ask for ``xarm_emulator``, a factory: each call starts one emulator on its own loopback
address (127.0.1.1, 127.0.1.2, ...) and the fixture stops them all after the test::

    def test_my_cell(xarm_emulator):
        arm = xarm_emulator(faults="collision@3", time_scale=4.0)
        XArmAPI(arm.host, is_radian=False, do_not_open=True, forbid_uds=True).connect()

The controller's command port is 502, which needs root (or ``CAP_NET_BIND_SERVICE``). Where
the port cannot be bound the test is skipped with that reason, except under CI (``CI`` set in
the environment), where a skipped emulator test would hide a missing setup: it fails instead.
"""

from __future__ import annotations

import errno
import itertools
import os
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from cell.emulators.xarm.server import XArmEmulator

_addresses = (f"127.0.{block}.{n}" for block in itertools.count(1) for n in range(1, 255))


def next_loopback_address() -> str:
    """A loopback address no other emulator of this test session has had."""
    return next(_addresses)


@pytest.fixture
def xarm_emulator() -> Iterator[Callable[..., XArmEmulator]]:
    """Start emulators on fresh loopback addresses (keywords go to :class:`XArmEmulator`); all stop after the test."""
    started: list[XArmEmulator] = []

    def start(host: str | None = None, **options: Any) -> XArmEmulator:
        for _ in range(100):
            emulator = XArmEmulator(host or next_loopback_address(), **options)
            try:
                emulator.start()
                break
            except PermissionError as exc:
                reason = f"the xArm emulator cannot bind port 502 ({exc}): run as root or grant CAP_NET_BIND_SERVICE"
                if os.environ.get("CI"):
                    pytest.fail(reason)
                pytest.skip(reason)
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE or host is not None:
                    raise
                # another test session on this machine holds that address: take the next one
        else:
            raise RuntimeError("no free loopback address for an xArm emulator after 100 tries")
        started.append(emulator)
        return emulator

    yield start
    for emulator in started:
        emulator.stop()
