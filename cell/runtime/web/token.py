"""The dashboard's token: every control (a POST) needs it, and so does any bind but loopback's.

Made with :func:`secrets.token_urlsafe` at the first start and kept, mode 0600, in the runs
folder (:data:`TOKEN_FILE`); printed once, when it is made. A folder that cannot be written (a
read-only copy of a night's runs) keeps it in memory only, for this start, and says so.

A control sends it in the form (``token``) or in the ``X-Paperbot-Token`` header, never in a
cookie alone: a page of another site that makes the browser post to the dashboard cannot read
it, so the controls are safe from cross-site request forgery.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

TOKEN_FILE = ".paperbot-serve-token"
HEADER = "x-paperbot-token"


@dataclass(frozen=True)
class Token:
    """The token, where it is kept (None: in memory only) and whether this start made it."""

    value: str
    path: Path | None
    made: bool

    def matches(self, offered: str | None) -> bool:
        """Whether ``offered`` is the token (compared in constant time)."""
        return bool(offered) and secrets.compare_digest(str(offered).encode(), self.value.encode())


def load_or_make(folder: Path) -> Token:
    """The token kept in ``folder``, or a new one written there with mode 0600 (in memory where it cannot be)."""
    path = folder / TOKEN_FILE
    try:
        value = path.read_text().strip()
        if value:
            with contextlib.suppress(OSError):  # a copy that lost its mode (a backup restored) gets it back
                os.chmod(path, 0o600)
            return Token(value, path, made=False)
    except OSError:
        pass
    value = secrets.token_urlsafe(24)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(value + "\n")
        os.chmod(path, 0o600)
    except OSError:
        return Token(value, None, made=True)
    return Token(value, path, made=True)
