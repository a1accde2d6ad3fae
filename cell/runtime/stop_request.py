"""Stopping a running run from outside it: ``paperbot stop RUN_DIR [--after-trial]`` and the dashboard's buttons.

The run is found through its lock (:func:`cell.runtime.rundir.read_lock_holder`): the process
that holds it wrote its pid and host there, so nobody looks a PID up.

- A plain stop sends that process SIGINT, which the runner handles as it handles Ctrl-C
  (:mod:`cell.runtime.stop_signals`): the running skill finishes, the arms park, the run pauses.
- A stop after the trial writes the request file ``RUN_DIR/stop_after_trial``
  (:data:`STOP_REQUEST_FILE`). The runner does not look for it on the tick: a
  :class:`StopRequestWatcher` thread of its own polls for the file every :data:`POLL_S` and sets a
  flag the tick reads. Once the trial in progress is recorded (completed or failed), the runner
  stops as on a first signal: it lets the running skill finish, parks and pauses. The runner
  removes the file when its session starts and when it ends, so a request is never left to stop
  a later session.

Either way ``paperbot resume RUN_DIR`` goes on from the trial store.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time
from pathlib import Path

from cell.runtime.rundir import RunDirectory, RunDirError, read_lock_holder, write_json_atomic
from cell.runtime.status import run_status

STOP_REQUEST_FILE = "stop_after_trial"
"""The request file in the run directory: stop once the trial in progress is recorded."""

POLL_S = 0.2
"""How often the runner's watcher thread looks for the request file."""


class StopRequestWatcher:
    """A thread that polls for the request file, off the tick, and sets :attr:`requested` once it is there."""

    def __init__(self, path: Path | None, poll_s: float = POLL_S) -> None:
        """Watch ``path`` (None: nothing is watched, nothing is ever requested)."""
        self.path = path
        self.poll_s = poll_s
        self.requested = False
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Remove a request an earlier session left, then start watching."""
        if self.path is None:
            return
        self.clear()
        self._thread = threading.Thread(target=self._watch, name="stop-request", daemon=True)
        self._thread.start()

    def clear(self) -> None:
        """Remove the request file (a read-only or vanished directory is no error)."""
        if self.path is not None:
            with contextlib.suppress(OSError):
                self.path.unlink(missing_ok=True)

    def close(self) -> None:
        """Stop watching and remove the request file: it has been acted on, or the session is over anyway."""
        self._stopped.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.clear()

    def _watch(self) -> None:
        assert self.path is not None
        while not self._stopped.wait(self.poll_s):
            if self.path.exists():
                self.requested = True
                return


def running_pid(run: RunDirectory) -> int:
    """The pid of the process running ``run`` on this host; RunDirError (one line) if none runs it here."""
    holder = read_lock_holder(run.path)
    status = run_status(run)
    if status["state"] != "running" or status["stale"] or holder is None:
        raise RunDirError(f"{run.path}: not running (state {status['state']}): there is nothing to stop")
    if holder.get("host") != socket.gethostname():
        raise RunDirError(
            f"{run.path}: runs on {holder.get('host', '?')} (process {holder['pid']}): "
            "run 'paperbot stop' there"
        )
    return int(holder["pid"])


def request_stop(run_dir: str | Path, after_trial: bool = False) -> str:
    """Ask the process running ``run_dir`` to stop; returns what was asked, in one line.

    Raises RunDirError when the run does not run on this host, or the request file cannot be written.
    """
    run = RunDirectory.open(run_dir)
    pid = running_pid(run)
    if after_trial:
        try:
            write_json_atomic(
                run.path / STOP_REQUEST_FILE,
                {"after": "trial", "requested": time.time(), "by_pid": os.getpid()},
            )
        except OSError as exc:
            raise RunDirError(
                f"{run.path}: the stop request cannot be written ({exc.strerror or exc}); "
                "'paperbot stop' without --after-trial stops it after the running skill"
            ) from None
        return (
            f"asked process {pid} to stop {run.path} once the trial in progress is recorded "
            "(then it parks and pauses)"
        )
    try:
        os.kill(pid, signal.SIGINT)
    except OSError as exc:
        raise RunDirError(f"{run.path}: process {pid} cannot be signalled ({exc.strerror or exc})") from None
    return f"sent SIGINT to process {pid}: {run.path} finishes the running skill, parks and pauses"
