"""A network namespace of the test's own: its loopback only, and loopback addresses nobody else uses.

Tests bind fixed addresses (an xArm controller emulator on port 502 of 127.0.0.21, a dashboard on
127.0.0.231); a page of the docs that shows such a command is run as written inside a namespace
where nothing else on the machine can hold those ports, and where no packet can leave: the
namespace's only device is its loopback. An address that is no loopback address may be put on
that device too (the dashboard's off-machine client), and still reaches nothing but it.

:func:`private_network` moves the calling thread into a new namespace for the ``with`` block;
processes started inside it share the namespace; on leaving, the thread returns to the
namespace it came from. It needs root (CAP_SYS_ADMIN) and iproute2's ``ip``; without them the
test is skipped with the reason (a failure under CI, which runs as root and installs iproute2).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import subprocess
from collections.abc import Iterator

from tests.helpers import unavailable

CLONE_NEWNET = 0x40000000  #: unshare(2)/setns(2): the network namespace


@contextlib.contextmanager
def private_network(*extra_addresses: str) -> Iterator[None]:
    """The calling thread in a new network namespace, its loopback up with ``extra_addresses`` on it too."""
    ip = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip") if os.path.exists(p)), None)
    if ip is None:
        unavailable("iproute2's ip is not installed (apt-get install iproute2)")
    libc = ctypes.CDLL(None, use_errno=True)
    original = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        if libc.unshare(CLONE_NEWNET) != 0:
            unavailable(
                f"a network namespace of the test's own needs root: {os.strerror(ctypes.get_errno())}"
            )
        try:
            commands = [["link", "set", "lo", "up"]]
            commands += [["addr", "add", f"{address}/32", "dev", "lo"] for address in extra_addresses]
            for command in commands:
                subprocess.run([ip, *command], check=True, capture_output=True, timeout=60)
            yield
        finally:
            if libc.setns(original, CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), "could not return to the test's network namespace")
    finally:
        os.close(original)
