"""What a person watching ``paperbot run``, ``resume`` or ``bench`` sees while it works.

On a terminal, a live display (rich) on stderr: trial k of N, the best reward so far, the skill
running now and its feedback, the faults met so far, and an estimate of the time left from the
wall time the trials of this session took, extrapolated with their growth (a model-based
strategy thinks longer as it learns: :meth:`RunProgress.eta_s`). When stderr is not a terminal (``nohup``, systemd,
a pipe) there is nothing to redraw: one plain line per finished trial, which a journal keeps,
and on a cell on the wall clock (real devices, where a trial takes minutes) one line as each
skill starts and ends (:class:`SkillLines`; ``--skill-lines``/``--no-skill-lines`` choose). The
bench shows its runs the same way.

The display reads the run as it is: the run context's counters (which the skills keep), the
store's counts (asked only when a trial was recorded, so a long run stays cheap) and the tip of
the tree (py_trees' deepest running node); it never changes them.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, Any

import numpy as np
import py_trees
from py_trees.common import Status

from cell.tasks import format_reward, task_of_space
from skills.base import Skill

REFRESH_S = 0.25  #: the live display is brought up to date at most this often
SKILL_LINE_CHARS = 400  #: a skill line longer than this (a long fault message) is cut
ETA_AFTER_TRIALS = 3
"""Trials of a session, past its strategy's initial designs, timed before the time left is estimated."""


def _short(name: str) -> str:
    return name.rsplit(".", 1)[-1]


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


class SkillLines:
    """When each skill of a tree starts and ends, told by comparing statuses between ticks.

    The skills are the tree's :class:`~skills.base.Skill` nodes but its conditions (a check such
    as ``trials_remaining`` is not something the cell is doing). After each tick,
    :meth:`changes` compares every skill's status with the one it had after the tick before
    (cheap: a tree has tens of nodes) and says, as lines::

        trial 3: fold_left_wing started
        trial 3: fold_left_wing done in 7.6 s
        trial 3: fold_left_wing failed after 2.1 s: fold_slip: folder: sheet corner slipped ...
        trial 3: fold_left_wing halted after 60.0 s

    (``halted``: stopped while running, by a timeout above it or the run stopping). A success
    shows its feedback when it says more than ``done`` (``landed at 1.75 m``). A skill that
    started and ended within one tick has only its end line (``done in 0.0 s``); one that ended
    and started again within one tick with the same status (not seen in between) has none. The
    trial of both lines is the one under way when the skill started (``between trials`` before
    the first trial's design is proposed).
    """

    def __init__(self, root: py_trees.behaviour.Behaviour) -> None:
        """Watch the skills of ``root``, all of them not yet started."""
        self.skills = [
            node
            for node in root.iterate()
            if isinstance(node, Skill) and getattr(node, "BT_KIND", "Action") != "Condition"
        ]
        self._last: dict[Any, Status] = {}
        #: the running skills: when each started, and in which trial
        self._since: dict[Any, tuple[float, int | None]] = {}

    @staticmethod
    def _prefix(trial: int | None) -> str:
        return f"trial {trial}" if trial is not None else "between trials"

    def changes(self, now: float, trial: int | None) -> list[str]:
        """The lines since the last call: skills that ended, then skills that started.

        ``now`` is the cell's clock (seconds), ``trial`` the trial under way (None between trials).
        """
        ended: list[str] = []
        started: list[str] = []
        for node in self.skills:
            status = node.status
            before = self._last.get(node.id, Status.INVALID)
            if status is before:
                continue
            self._last[node.id] = status
            if status is Status.RUNNING:
                self._since[node.id] = (now, trial)
                started.append(f"{self._prefix(trial)}: {_short(node.name)} started")
                continue
            began, began_in = self._since.pop(node.id, (now, trial))
            what = f"{self._prefix(began_in)}: {_short(node.name)}"
            feedback = node.feedback_message or ""
            if status is Status.SUCCESS:
                # a device skill's label for this run ("folding left wing"), else the class's ACTION
                action = getattr(node, "action", None) or getattr(node, "ACTION", "")
                plain = feedback in ("", "done", f"{action}: done")
                ended.append(f"{what} done in {now - began:.1f} s" + ("" if plain else f": {feedback}"))
            elif status is Status.FAILURE:
                ended.append(
                    f"{what} failed after {now - began:.1f} s" + (f": {feedback}" if feedback else "")
                )
            elif before is Status.RUNNING:  # INVALID: halted while running
                ended.append(f"{what} halted after {now - began:.1f} s")
        return [
            line if len(line) <= SKILL_LINE_CHARS else line[: SKILL_LINE_CHARS - 3] + "..."
            for line in ended + started
        ]


class RunProgress:
    """The progress of one session of a run; pass it as ``on_tick`` and ``on_tree`` to ``execute``."""

    def __init__(
        self,
        planned: int,
        quiet: bool = False,
        console: Any | None = None,
        stream: IO[str] | None = None,
        skill_lines: bool | None = None,
        task: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        heading: str | None = None,
    ) -> None:
        """Show ``planned`` trials; ``console`` (a rich Console) forces the live display, else it is used on a terminal.

        ``clock`` (wall seconds, monotonic) times the trials for the estimate of the time left.
        ``heading`` is a line said once, at the session's first tick (its lock held, its cell
        open), before any other (a resume's ``resuming run ... at trial N``).

        ``task`` (the run's) gives the rewards shown their unit (``best 6.456 m``; :mod:`cell.tasks`).

        ``skill_lines`` True prints a line as each skill starts and ends (:class:`SkillLines`;
        above the live display on a terminal), False never; None (the default) prints them
        when there is no live display and the cell runs on the wall clock (real devices; on the
        simulated cell they would be thousands a minute).
        """
        self.planned = planned
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.skill_lines = skill_lines
        self.task = task
        self._skills: SkillLines | None = None
        self._skills_decided = False
        self._last_ctx: Any = None
        self.root: py_trees.behaviour.Behaviour | None = None
        self.counts = (0, 0)  # completed, failed, as the store last said
        self._recorded = -1
        self._clock = clock
        self._heading = heading
        self._ends: list[
            tuple[int, float]
        ] = []  # (trials finished in the run, clock): at the start, each end
        self._optimizer: Any = None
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
        """The tree being run (its tip is the skill shown as running; its skills the skill lines')."""
        self.root = root
        self._skills, self._skills_decided = None, False

    def _skill_lines_on(self, ctx: Any) -> bool:
        """Whether this session prints skill lines: as asked, else without a live display on the wall clock."""
        if self.skill_lines is not None:
            return self.skill_lines
        return self._live is None and not getattr(ctx.clock, "simulated", False)

    def _show_skills(self, ctx: Any) -> None:
        """Print the skills that ended or started since the last tick (once decided that this session does)."""
        if not self._skills_decided and self.root is not None:
            self._skills_decided = True
            self._skills = SkillLines(self.root) if self._skill_lines_on(ctx) else None
        if self._skills is None:
            return
        for line in self._skills.changes(ctx.clock.now(), ctx.current_trial):
            self._say(line)

    def _say(self, line: str) -> None:
        """One line above the live display, or on the stream without one."""
        if self._live is not None:
            self._live.console.print(line, markup=False, highlight=False)
        else:
            print(line, file=self.stream, flush=True)

    def eta_s(self) -> float | None:
        """Wall seconds left, extrapolated from this session's trials; None until that means something.

        A model-based strategy thinks longer with every observation (a surrogate fitted to more
        trials), and its first ``n_initial`` designs come without a model at all, so the first
        trials' pace says little of the last ones'. The estimate therefore waits for
        :data:`ETA_AFTER_TRIALS` trials of this session past the strategy's initial designs, then
        fits the trials' wall times with a straight line in the trial number (least squares,
        its slope never negative) over them and adds up the line over the trials left.
        """
        left = max(0, self.planned - self.counts[0])
        if left == 0 and self._ends:
            return 0.0
        n_initial = int(getattr(self._optimizer, "n_initial", 0) or 0)
        timed = [(k, d) for k, d in self._durations() if k > n_initial]
        if len(timed) < ETA_AFTER_TRIALS:
            return None
        ks = np.array([k for k, _ in timed], dtype=float)
        ds = np.array([d for _, d in timed], dtype=float)
        slope = max(0.0, float(np.polyfit(ks, ds, 1)[0])) if np.ptp(ks) > 0 else 0.0
        level = float(np.mean(ds - slope * ks))  # the line through the mean with that slope
        last = ks[-1]
        future = last + np.arange(1, left + 1)
        return float(np.sum(np.maximum(level + slope * future, 0.0)))

    def _durations(self) -> list[tuple[int, float]]:
        """(trial number in the run, wall seconds it took) of each trial this session finished after its first."""
        return [
            (number, end - start)
            for (_, start), (number, end) in zip(self._ends[1:], self._ends[2:], strict=False)
        ]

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
        if self._heading is not None:
            self._say(self._heading)
            self._heading = None
        self._last_ctx = ctx
        self._show_skills(ctx)
        new_trial = ctx.trials_recorded != self._recorded
        if new_trial:
            self._recorded = ctx.trials_recorded
            counts = ctx.store_worker.view.counts  # what the store said after its last change: no wait
            previous, self.counts = self.counts, (counts["completed"], counts["failed"])
            self._optimizer = ctx.optimizer
            if not self._ends or sum(self.counts) > self._ends[-1][0]:
                self._ends.append((sum(self.counts), self._clock()))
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
            f"best {format_reward(self.task, best[1])}" if best else "best -",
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
        what = (
            format_reward(self.task, last.reward) if last.state == "completed" else f"failed ({last.reason})"
        )
        best = ctx.optimizer.best()
        eta = self.eta_s()
        print(
            f"trial {last.trial}: {what}  ({self.counts[0]}/{self.planned} completed, {self.counts[1]} failed, "
            f"{'best ' + format_reward(self.task, best[1]) if best else 'best -'}, "
            f"{_faults_text(ctx.stats.get('faults', {}))}"
            + (f", ETA {_clock(eta)}" if eta is not None else "")
            + ")",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        """Stop the live display (the last state stays on the terminal), after the skills the session's end halted."""
        if self._last_ctx is not None and self._skills is not None:
            self._show_skills(self._last_ctx)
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
        else:  # the cell suite: a space of a task, whose reward has a unit
            task = task_of_space(record["space"])
            unit = f" {task.reward_unit}" if task is not None and task.reward_unit else ""
            best = f"best {record['best_so_far'][-1]:.2f}{unit}"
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
