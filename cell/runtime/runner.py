"""The tick runner: ticks a tree at a fixed period until it finishes, and handles stop signals.

On the real cell each tick waits for the next period of wall time. On the simulated cell the
clock is advanced by one period per tick without waiting, except while the optimizer is
thinking: then the runner waits for it in wall time and advances the simulated clock by the
wall time that passed, so simulated time stays honest about the cell standing idle.

Signals (after Bluesky's RunEngine): the first SIGINT, SIGTERM or SIGHUP lets the running skill finish,
halts the tree, parks the arms and marks the run ``paused``; a second one halts the arms at once,
from a watcher thread of its own (:mod:`cell.runtime.stop_signals`), whatever the tick is doing,
and the tree on the next tick. Either way ``paperbot resume RUN_DIR`` continues from the trial
store. An emergency stop reported by an arm pauses the run at once without parking (nothing may
move until a person releases it).

Nothing on the tick waits on a disk or a network: the trial store, the trial's files and the
motion checks run on the context's workers (:mod:`skills.context`). The runner raises, on the
tick, the first failure of a store job nobody waited for, so a full disk or a lost study ends or
parks the run as a failed call on the tick would.

A study shared by several cells that stops answering (a dropped network, a restarted server) is
not a failure: the runner halts the tree, parks the arms and tries the study again, with a
growing delay, until it answers; then the tree starts over from what the study holds.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import py_trees
from py_trees.common import Status

from cell.devices.clock import WallClock
from cell.devices.handles import HandleState
from cell.runtime.stop_request import StopRequestWatcher
from cell.runtime.stop_signals import STOP_SIGNALS, StopSignals
from cell.runtime.ticklog import TickLog
from optimizer.stores.postgres_connection import StudyConnectionError
from skills.base import Skill
from skills.context import SkillContext

if TYPE_CHECKING:
    from cell.runtime.groot2_publisher import Groot2Publisher

PARK_TIMEOUT_S = 120.0
STORE_RETRY_FIRST_S = 1.0
STORE_RETRY_MAX_S = 30.0
STOP_POLL_S = 0.05  #: how often a wait for a lost study looks for a stop signal
"""A study that cannot be reached is tried again after 1 s, then twice as long each time, at most 30 s."""
__all__ = ["STOP_SIGNALS", "RunOutcome", "Runner"]


@dataclass
class RunOutcome:
    """How a session of the runner ended."""

    state: str  # completed | paused | aborted | failed
    reason: str
    ticks: int
    wall_s: float
    sim_s: float
    tick_overhead_s: float = 0.0
    faults: dict[str, int] = field(default_factory=dict)


def _running_skills(root: py_trees.behaviour.Behaviour) -> set[str]:
    return {n.name for n in root.iterate() if isinstance(n, Skill) and n.status == Status.RUNNING}


class Runner:
    """Ticks one tree over one run context."""

    def __init__(
        self,
        root: py_trees.behaviour.Behaviour,
        context: SkillContext,
        tick_log: TickLog,
        tick_period_s: float,
        start_tick: int = 0,
        on_tick: Callable[[int], None] | None = None,
        sim_speed: float | None = None,
        wall: WallClock | None = None,
        stop_request: Path | None = None,
        groot2: Groot2Publisher | None = None,
    ) -> None:
        """Prepare to tick ``root`` every ``tick_period_s`` seconds of the cell's clock.

        ``sim_speed`` caps a simulated cell at that many times real time (None: as fast as it goes).
        ``wall``: the real time the runner paces ticks by, lets simulated time follow while the
        cell waits on real work, and waits out a lost study's retry delays on (its ``now`` and
        ``sleep``; :class:`~cell.devices.clock.WallClock` by default), so that a test can pass a
        clock whose sleeps only move it on. What a tick costs is measured on the real clock
        whatever ``wall`` is. ``stop_request``: the file whose appearance asks the run to stop once
        the trial in progress is recorded (:mod:`cell.runtime.stop_request`; None: not watched).
        ``groot2``: a publisher Groot2 watches the run through (:mod:`cell.runtime.groot2_publisher`),
        handed the statuses after each tick (a snapshot, no I/O on the tick) and closed when the
        session's ticking ends, however it ends.
        """
        self.root = root
        self.context = context
        self.tick_log = tick_log
        self.period = tick_period_s
        self.tick = start_tick
        self.on_tick = on_tick
        self.sim_speed = sim_speed
        self.wall = wall if wall is not None else WallClock()
        self.stop = StopSignals(lambda: _haltable(context.cell))
        self.stop_request = StopRequestWatcher(stop_request)
        self.groot2 = groot2
        if groot2 is not None:
            groot2.watch(root)
        self.longest_tick_s = 0.0  #: the longest tick of this session, wall seconds (the tick never waits)
        tick_log.attach(root, lambda: context.current_trial)

    # -- clock ------------------------------------------------------------------------------------

    def _wait_for_next_tick(self, started_wall: float) -> None:
        clock = self.context.clock
        wall = self.wall
        if not getattr(clock, "simulated", False):
            wall.sleep(max(0.0, self.period - (wall.now() - started_wall)))
            return
        pending = self.context.design_future
        working = [pending] if pending is not None and not pending.done() else []
        working += clock.held_work()  # type: ignore[attr-defined]  # the cameras' image work, store and file jobs
        if working:  # real computation the cell waits on: simulated time goes at wall speed meanwhile
            before = wall.now()
            concurrent.futures.wait(
                working, timeout=self.period, return_when=concurrent.futures.FIRST_COMPLETED
            )
            clock.advance(wall.now() - before)  # type: ignore[attr-defined]
        else:
            if self.sim_speed:
                wall.sleep(max(0.0, self.period / self.sim_speed - (wall.now() - started_wall)))
            clock.advance(self.period)  # type: ignore[attr-defined]

    # -- parking ------------------------------------------------------------------------------------

    def park_arms(self) -> str:
        """Home both arms outside the tree (after a stop or an abort); returns what happened."""
        cell, clock = self.context.cell, self.context.clock
        handles = [arm.home() for arm in cell.arms]
        deadline = clock.now() + PARK_TIMEOUT_S
        while any(h.poll() is HandleState.PENDING for h in handles):
            if self.stop.count >= 2:
                cell.halt()
                return "parking interrupted: arms halted at once by a second signal"
            if clock.now() > deadline:
                cell.halt()
                return "arms did not park in time: halted"
            started = self.wall.now()
            self._wait_for_next_tick(started)
        failed = [h for h in handles if h.state is not HandleState.DONE]
        return "arms parked" if not failed else f"parking failed: {failed[0].fault}"

    def _a_trial_began(self, trial_when_done: int | None) -> bool:
        """Whether a trial is in progress that began after a stop after the trial was due (see :meth:`run`).

        The tick's own trial number (set when a proposal is committed, on the tick thread) is
        compared, not only the store worker's view, which may not show a proposal made a moment ago.
        """
        ctx = self.context
        return ctx.current_trial != trial_when_done or ctx.store_worker.view.in_progress is not None

    # -- main loop --------------------------------------------------------------------------------

    def run(self) -> RunOutcome:
        """Tick until the tree finishes or a stop signal is handled; never raises for a signal."""
        ctx = self.context
        self.stop.__enter__()
        self.stop_request.start()
        after_trial: int | None = None  # a stop after the trial: stop once this many trials are finished
        wall_start, sim_start = self.wall.now(), ctx.clock.now()
        overhead = 0.0
        finishing: set[str] | None = None
        trial_when_done: int | None = None  # the tick's trial when the stop after the trial began finishing
        outcome_state, reason = "", ""
        try:
            while True:
                started, tick_started = self.wall.now(), time.monotonic()
                self.tick += 1
                try:
                    ctx.store_worker.raise_if_failed()  # a posted store change that failed: as if it failed here
                    self.tick_log.tick(self.tick, self.root, ctx.sim_time)
                    if self.groot2 is not None:
                        self.groot2.offer()
                    overhead += time.monotonic() - tick_started
                    if self.on_tick is not None:
                        self.on_tick(self.tick)
                    self.longest_tick_s = max(self.longest_tick_s, time.monotonic() - tick_started)
                except StudyConnectionError as lost:  # the shared study: park, wait for it, go on
                    stopped = self._park_until_the_study_answers(lost)
                    if stopped is not None:
                        outcome_state, reason = "paused", stopped
                        break
                    continue
                if self.root.status == Status.SUCCESS:
                    outcome_state, reason = "completed", self._completion_reason()
                    break
                if self.root.status == Status.FAILURE:
                    outcome_state = "aborted"
                    reason = ctx.abort_reason or f"tree failed: {self._failure_reason()}"
                    self.tick_log.event("abort", tick=self.tick, reason=reason)
                    self.park_arms()
                    break
                if ctx.stop_request is not None:  # an emergency stop: nothing may move, not even to park
                    self.tick_log.event("stop_request", tick=self.tick, reason=ctx.stop_request)
                    self._halt_tree()
                    ctx.cell.halt()
                    outcome_state = "paused"
                    reason = f"{ctx.stop_request}, then paperbot resume"
                    break
                if self.stop.count >= 2:
                    self.tick_log.event(
                        "signal",
                        tick=self.tick,
                        signal=self.stop.signal_name,
                        action="halt now",
                        devices_halted_s_ago=(
                            round(time.monotonic() - self.stop.halted_at, 3) if self.stop.halted_at else None
                        ),
                        halts_not_confirmed=self.stop.not_confirmed,
                    )
                    self._halt_tree()
                    ctx.cell.halt()
                    outcome_state, reason = "paused", f"halted at once by a second {self.stop.signal_name}"
                    break
                if after_trial is None and self.stop_request.requested:
                    view = ctx.store_worker.view
                    after_trial = _finished(view.counts) + (1 if view.in_progress is not None else 0)
                    self.tick_log.event(
                        "stop_after_trial",
                        tick=self.tick,
                        reason="stop after this trial",
                        trial=view.in_progress.trial if view.in_progress is not None else None,
                    )
                trial_done = (
                    after_trial is not None and _finished(ctx.store_worker.view.counts) >= after_trial
                )
                if self.stop.count == 1 or (trial_done and finishing is None):
                    if finishing is None:
                        finishing = _running_skills(self.root)
                        trial_when_done = ctx.current_trial
                        self.tick_log.event(
                            "signal",
                            tick=self.tick,
                            signal=self.stop.signal_name if self.stop.count else "stop request",
                            action="finish running skill, park, pause",
                            running=sorted(finishing),
                        )
                if (
                    finishing is not None
                    and not (finishing & _running_skills(self.root))
                    and self.stop.count == 0
                    and self._a_trial_began(trial_when_done)
                ):
                    # a skill that was finishing began the next trial (a proposal): a stop after the
                    # trial must not pause inside it, so it waits for that trial to be recorded too
                    after_trial = _finished(ctx.store_worker.view.counts) + 1
                    finishing = None
                    self.tick_log.event(
                        "stop_after_trial",
                        tick=self.tick,
                        reason="a trial began while the running skills finished: stop after it",
                        trial=ctx.current_trial,
                    )
                if finishing is not None and not (finishing & _running_skills(self.root)):
                    self._halt_tree()
                    parked = self.park_arms()
                    by = (
                        self.stop.signal_name
                        if self.stop.count
                        else "a stop request after the trial (paperbot stop --after-trial)"
                    )
                    outcome_state, reason = "paused", f"stopped by {by}; {parked}"
                    break
                self._wait_for_next_tick(started)
        except Exception as exc:
            # the way out must not fail in turn: a full disk that broke a write breaks the next ones too
            outcome_state, reason = "failed", f"{type(exc).__name__}: {exc}"
            try:
                self._halt_tree()
            except Exception as stop_exc:  # noqa: BLE001 - the arms are halted below whatever happens
                reason += f"; halting the tree failed too: {type(stop_exc).__name__}: {stop_exc}"
            ctx.cell.halt()
            with contextlib.suppress(OSError):
                self.tick_log.event("error", tick=self.tick, error=reason, traceback=traceback.format_exc())
            try:
                reason += f"; {self.park_arms()}"
            except Exception as park_exc:  # noqa: BLE001 - report, the run is failing anyway
                reason += f"; parking failed too: {park_exc}"
        finally:
            self.stop.__exit__(None, None, None)
            self.stop_request.close()
            if self.groot2 is not None:
                self.groot2.close()
        with contextlib.suppress(OSError):
            self.tick_log.event("run_ended", tick=self.tick, state=outcome_state, reason=reason)
        outcome = RunOutcome(
            state=outcome_state,
            reason=reason,
            ticks=self.tick,
            wall_s=self.wall.now() - wall_start,
            sim_s=ctx.clock.now() - sim_start,
            tick_overhead_s=overhead,
            faults=dict(ctx.stats["faults"]),
        )
        return outcome

    def _completion_reason(self) -> str:
        """Why the tree succeeded: every planned trial completed, or (a study) the rest are other cells'."""
        ctx = self.context
        done = ctx.store_worker.view.counts["completed"]
        if done >= ctx.trials_planned:
            return "all planned trials completed"
        return (
            f"the study's other trials are in progress on other cells ({done}/{ctx.trials_planned} completed)"
        )

    def _park_until_the_study_answers(self, lost: StudyConnectionError) -> str | None:
        """The study's server cannot be reached: halt the tree, park, and wait until it answers again.

        Nothing is lost or counted twice: every change the store made was committed or not, and
        when the connection is back the session goes on from what the study holds, as a resume
        does (the trial in progress re-runs its recorded design; a measured one is kept; what the
        other cells completed meanwhile is told). Returns None once reconnected, or the reason
        the wait ended with the run paused (a stop signal, or an emergency stop of the cell).
        """
        ctx = self.context
        self.tick_log.event("store_lost", tick=self.tick, error=str(lost))
        self._halt_tree()
        parked = self.park_arms()
        self.tick_log.event("store_wait", tick=self.tick, parked=parked)
        delay, tries = STORE_RETRY_FIRST_S, 0
        stopped = f"stopped by {{}} while the study could not be reached; {parked}"
        while True:
            waited_until = self.wall.now() + delay
            while self.wall.now() < waited_until:
                if self.stop.count:
                    return stopped.format(self.stop.signal_name)
                self.wall.sleep(min(STOP_POLL_S, waited_until - self.wall.now()))
            tries += 1
            attempt = ctx.store_job(self._reconnect)  # on the store's thread: a try may wait on the network
            while not attempt.done():
                if self.stop.count:
                    return stopped.format(self.stop.signal_name)
                concurrent.futures.wait([attempt], timeout=0.05)
            try:
                kept, told = attempt.result()
            except StudyConnectionError as again:
                if tries == 1 or tries % 10 == 0:
                    self.tick_log.event("store_still_lost", tick=self.tick, tries=tries, error=str(again))
                delay = min(delay * 2, STORE_RETRY_MAX_S)
                continue
            self.tick_log.event(
                "store_back", tick=self.tick, tries=tries, kept_measured_trial=kept, told=told
            )
            ctx.session_ending = False  # the tree starts over from the study, its retry counts kept
            ctx.current_trial = None
            return None

    def _reconnect(self, store: object) -> tuple[int | None, int]:
        """One try at the study (a store job): reconnect, keep a measured trial, tell what others completed."""
        ctx = self.context
        ctx.store.reconnect()
        ctx.store_worker.forget_failures()  # the events posted while it was lost are lost with it
        return ctx.keep_measured_trial(), ctx.catch_up()

    def _halt_tree(self) -> None:
        """Halt every running node because the session ends (retry nodes keep their counts for resume)."""
        self.context.session_ending = True
        self.root.stop(Status.INVALID)

    def _failure_reason(self) -> str:
        failed = [n for n in self.root.iterate() if n.status == Status.FAILURE and not n.children]
        if not failed:
            return "root failed"
        node = failed[-1]
        return f"{node.name}: {node.feedback_message}"


def _finished(counts: dict[str, int]) -> int:
    """Trials recorded so far, completed or failed."""
    return int(counts.get("completed", 0)) + int(counts.get("failed", 0))


def _haltable(cell: object) -> list[object]:
    """The cell's devices that can be halted: every arm, and any other device with a ``halt()``."""
    arms = list(getattr(cell, "arms", ()))
    others = [d for d in getattr(cell, "devices", ()) if callable(getattr(d, "halt", None)) and d not in arms]
    return arms + others
