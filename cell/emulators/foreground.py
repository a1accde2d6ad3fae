"""Running an emulator in the foreground of a shell: announce it, then serve until SIGINT or SIGTERM.

``paperbot emulate xarm``, ``grbl`` and ``hx711`` start their emulator (on loopback, on a pty), print one
line naming where it listens (a script reads the path from it, so it is flushed at once), and serve until
Ctrl-C or ``kill``; either is a normal end, and the command exits 0.
"""

from __future__ import annotations

import signal
import threading


def serve_until_signalled(announcement: str) -> None:
    """Print ``announcement`` (flushed), then block until SIGINT or SIGTERM arrives.

    The handlers are installed only on the main thread (Python allows no other) and are put
    back as they were on return; elsewhere the call returns only when interrupted.
    """
    done = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: done.set())
    try:
        print(announcement, flush=True)
        while not done.wait(0.2):
            pass
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
