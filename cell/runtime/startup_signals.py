"""A stop signal before a run starts is one line and an exit, with nothing left behind.

Until the runner takes the stop signals over (:mod:`cell.runtime.stop_signals`, as the first
tick begins), SIGINT, SIGTERM and SIGHUP would otherwise be Python's defaults: a
KeyboardInterrupt traceback of 20 lines when SIGINT comes during the imports, and for SIGTERM
or SIGHUP no word at all and, while ``paperbot run`` checks its inputs, its ``starting``
directory left behind. So, for the ``paperbot`` command only (never in a process that merely
imports the package, such as the tests'):

- during the imports (:func:`guard_imports`, as :mod:`cell.runtime.cli` imports this module first),
  a signal writes ``paperbot: interrupted by SIGTERM while starting; nothing was done`` and exits
  at once with 128 + the signal's number (130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP);
- from the start of ``main`` (:func:`raise_until_the_run_starts`), it raises
  :class:`StartUpInterrupted`, so that what is being made is cleaned up on the way out
  (``paperbot run`` removes the directory it made), and ``main`` says one line and exits the same;
- once the run starts (:func:`release`), the defaults are back, and the runner's own handling
  replaces them while it ticks.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StartUpInterrupted(KeyboardInterrupt):
    """A stop signal before the run started; ``signum`` is which (the exit code is 128 + it)."""

    def __init__(self, signum: int) -> None:
        """The signal ``signum`` arrived."""
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name} before the run started")


def is_the_command() -> bool:
    """Whether this process is the ``paperbot`` command (its console script, or ``python -m cell.runtime.cli``)."""
    main_spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return getattr(main_spec, "name", None) == "cell.runtime.cli" or Path(sys.argv[0]).name == "paperbot"


def _exit_now(signum: int, frame: FrameType | None) -> None:
    name = signal.Signals(signum).name
    os.write(2, f"paperbot: interrupted by {name} while starting; nothing was done\n".encode())
    os._exit(128 + signum)


def _raise(signum: int, frame: FrameType | None) -> None:
    raise StartUpInterrupted(signum)


def guard_imports() -> None:
    """While the command's modules load: a signal is one line and an exit (the command only)."""
    if is_the_command():
        for signum in SIGNALS:
            signal.signal(signum, _exit_now)


def raise_until_the_run_starts() -> None:
    """From ``main``'s start: a signal raises :class:`StartUpInterrupted` (where the imports' guard was set)."""
    if signal.getsignal(signal.SIGTERM) is _exit_now:
        for signum in SIGNALS:
            signal.signal(signum, _raise)


def release() -> None:
    """The run starts (or the command is not one that starts a run): the defaults are back."""
    for signum in SIGNALS:
        if signal.getsignal(signum) in (_exit_now, _raise):
            signal.signal(signum, signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL)


guard_imports()  # on import: cell.runtime.cli imports this module before any other
