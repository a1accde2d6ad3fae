"""What a person watching ``paperbot run``, ``resume`` or ``bench`` sees while it works.

On a terminal, a live display (rich) on stderr: trial k of N, the best reward so far, the skill
running now and its feedback, the faults met so far, and an estimate of the time left from the
wall time the trials of this session took. When stderr is not a terminal (``nohup``, systemd,
a pipe) there is nothing to redraw: one plain line per finished trial, which a journal keeps.
The bench shows its runs the same way.

The display reads the run as it is: the run context's counters (which the skills keep), the
store's counts (asked only when a trial was recorded, so a long run stays cheap) and the tip of
the tree (py_trees' deepest running node); it never changes them.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

import py_trees

REFRESH_S = 0.25  #: the live display is brought up to date at most this often


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}"


def _faults_text(faults: dict[str, int]) -> str:
    if not faults:
        return "no faults"
    total = sum(faults.values())
    kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(faults.items(), key=lambda kv: -kv[1])[:3])
    return f"{total} fault{'s' if total != 1 else ''} ({kinds}{', ...' if len(faults) > 3 else ''})"


def _live_console(console: Any | None, stream: IO[str]) -> Any | None:
    """The rich Console to draw a live display on: the one given, else one on ``stream`` if it is a terminal."""
    if console is None and stream.isatty():
        from rich.console import Console

        return Console(file=stream)
    return console


class RunProgress:
    """The progress of one session of a run; pass it as ``on_tick`` and ``on_tree`` to ``execute``."""

    def __init__(
        self, planned: int, quiet: bool = False, console: Any | None = None, stream: IO[str] | None = None
    ) -> None:
        """Show ``planned`` trials; ``console`` (a rich Console) forces the live display, else it is used on a terminal."""
        self.planned = planned
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.root: py_trees.behaviour.Behaviour | None = None
        self.counts = (0, 0)  # completed, failed, as the store last said
        self._recorded = -1
        self._started = time.monotonic()
        self._first_counts: tuple[int, int] | None = None
        self._refreshed = 0.0
        self._live: Any = None
        if quiet:
            return
        console = _live_console(console, self.stream)
        if console is not None:
            self._start_live(console)

    def _start_live(self, console: Any) -> None:
        from rich.console import Group
        from rich.live import Live
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        from rich.text import Text

        self._bar = Progress(
            TextColumn("[bold]trials"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.description}"),
            console=console,
        )
        self._task = self._bar.add_task("", total=self.planned)
        self._line = Text("")
        self._live = Live(
            Group(self._bar, self._line), console=console, refresh_per_second=4, transient=False
        )
        self._live.start()

    def watch(self, root: py_trees.behaviour.Behaviour) -> None:
        """The tree being run (its tip is the skill shown as running)."""
        self.root = root

    def eta_s(self) -> float | None:
        """Wall seconds left at this session's pace (None before its first trial ends)."""
        if self._first_counts is None:
            return None
        done = sum(self.counts) - sum(self._first_counts)
        if done <= 0:
            return None
        per_trial = (time.monotonic() - self._started) / done
        return per_trial * max(0, self.planned - self.counts[0])

    def running_skill(self) -> str:
        """``name: feedback`` of the deepest running node of the tree, or ``""``."""
        if self.root is None:
            return ""
        tip = self.root.tip()
        if tip is None:
            return ""
        name = tip.name.rsplit(".", 1)[-1]
        return f"{name}: {tip.feedback_message}" if tip.feedback_message else name

    def __call__(self, ctx: Any, tick: int) -> None:
        """Bring the display up to date after tick ``tick`` (cheap: most ticks change nothing shown)."""
        if self.quiet:
            return
        new_trial = ctx.trials_recorded != self._recorded
        if new_trial:
            self._recorded = ctx.trials_recorded
            counts = ctx.store_worker.view.counts  # what the store said after its last change: no wait
            previous, self.counts = self.counts, (counts["completed"], counts["failed"])
            if self._first_counts is None:
                self._first_counts = self.counts
                self._started = time.monotonic()
            if self._live is None and self.counts != previous and sum(self.counts) > sum(previous):
                self._print_trial(ctx)
        if self._live is None:
            return
        now = time.monotonic()
        if not new_trial and now - self._refreshed < REFRESH_S:
            return
        self._refreshed = now
        best = ctx.optimizer.best()
        eta = self.eta_s()
        summary = [
            f"best {best[1]:.3f}" if best else "best -",
            f"{self.counts[1]} failed",
            _faults_text(ctx.stats.get("faults", {})),
            f"ETA {_clock(eta)}" if eta is not None else "ETA -",
        ]
        self._bar.update(self._task, completed=self.counts[0], description=", ".join(summary))
        trial = f"trial {ctx.current_trial}" if ctx.current_trial is not None else "between trials"
        self._line.plain = f"  {trial}  {self.running_skill()}"[:300]

    def _print_trial(self, ctx: Any) -> None:
        last = ctx.store_worker.view.last_finished
        if last is None:
            return
        what = f"{last.reward:.3f}" if last.state == "completed" else f"failed ({last.reason})"
        best = ctx.optimizer.best()
        eta = self.eta_s()
        print(
            f"trial {last.trial}: {what}  ({self.counts[0]}/{self.planned} completed, {self.counts[1]} failed, "
            f"{'best ' + format(best[1], '.3f') if best else 'best -'}, {_faults_text(ctx.stats.get('faults', {}))}"
            + (f", ETA {_clock(eta)}" if eta is not None else "")
            + ")",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        """Stop the live display (the last state stays on the terminal)."""
        if self._live is not None:
            self._live.stop()
            self._live = None


class BenchProgress:
    """The bench's progress: a live bar of runs on a terminal, one line per finished run otherwise."""

    def __init__(
        self, total: int, quiet: bool = False, console: Any | None = None, stream: IO[str] | None = None
    ) -> None:
        """``total`` runs (strategy x space x seed) to do."""
        self.total = total
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self._bar: Any = None
        if quiet:
            return
        console = _live_console(console, self.stream)
        if console is not None:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("[bold]runs"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.description}"),
                console=console,
            )
            self._task = self._bar.add_task("", total=total)
            self._bar.start()

    def __call__(self, record: dict[str, Any], n: int, total: int) -> None:
        """Run ``n`` of ``total`` finished with ``record`` (its strategy, space, seed and curve)."""
        if self.quiet:
            return
        if "regret_so_far" in record:
            best = f"best regret {record['regret_so_far'][-1]:.3g}"
        else:
            best = f"best {record['best_so_far'][-1]:.2f}"
        what = f"{record['optimizer']:>8} {record['space']} seed {record['seed']}: {best}"
        if self._bar is not None:
            self._bar.update(self._task, completed=n, total=total, description=f"last: {what.strip()}")
        else:
            print(f"[{n}/{total}] {what}", file=self.stream, flush=True)

    def close(self) -> None:
        """Stop the live bar."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
