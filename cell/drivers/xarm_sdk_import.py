"""Importing UFACTORY's xArm SDK so that several processes can do it at once, and quietly.

Two things the SDK does when it is imported that a cell controller must not inherit:

- it creates its log directory, ``~/.UFACTORY/log/xarm/sdk``, by checking that it is absent and
  then calling ``os.makedirs`` (``xarm/core/utils/log.py``). Two processes importing it for the
  first time on a machine (two cells on one host, two pytest-xdist workers) race between the
  check and the call, and the loser's import fails with ``FileExistsError``;
- it prints its version on stdout, which is the CLI's output (JSON for ``status --json``).

:func:`prepare_sdk_import` makes the directory first, race-free (``exist_ok``), so the SDK's own
check finds it; :func:`quiet_sdk_import` does that and keeps the version line off stdout. Every
import of the SDK in the product goes through the latter.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Iterator
from pathlib import Path


def sdk_log_directory() -> Path:
    """Where the SDK keeps its log (the SDK's own expression: the user's home, ``.UFACTORY/log/xarm/sdk``)."""
    return Path(os.path.join(os.path.expanduser("~"), ".UFACTORY", "log", "xarm", "sdk"))


def prepare_sdk_import() -> None:
    """Create the SDK's log directory if it is missing, safely when other processes do the same.

    A directory that cannot be made (a read-only home) is left for the SDK's import to report
    in its own words.
    """
    with contextlib.suppress(OSError):
        os.makedirs(sdk_log_directory(), exist_ok=True)


@contextlib.contextmanager
def quiet_sdk_import() -> Iterator[None]:
    """Wrap the SDK's import: its log directory made first, its version line kept off stdout."""
    prepare_sdk_import()
    with contextlib.redirect_stdout(io.StringIO()):
        yield


__all__ = ["prepare_sdk_import", "quiet_sdk_import", "sdk_log_directory"]
