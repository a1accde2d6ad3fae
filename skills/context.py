"""What every skill can reach: the cell, its clock, the optimizer, the trial store, the run's plan.

The runner builds one :class:`SkillContext` per run and the tree registry binds it into every
node (``functools.partial(cls, context=ctx)``), so nodes can be constructed without a context
(``paperbot tree check`` / ``show``) and only touch devices once ticked.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cell.devices.clock import Clock
from cell.devices.handles import DeviceFault
from cell.devices.interfaces import AirplaneCell
from optimizer.base import Optimizer
from optimizer.space import DesignSpace
from optimizer.store_rules import TrialStoreBase

STOP_THE_RUN = {
    "emergency_stop": "release it",
    "paper_out": "refill the paper tray",
    "cutter_disconnected": "reconnect the cutter's serial cable",
    "loadcell_disconnected": "reconnect the load cells' serial cable",
}
"""Fault kinds after which nothing may move until a person acts (and what they must do): the run
pauses at once, arms untouched, and ``paperbot resume`` goes on once it is done."""


@dataclass
class SkillContext:
    """Shared state of one run, reachable from every node."""

    cell: AirplaneCell
    optimizer: Optimizer
    space: DesignSpace
    space_name: str
    store: TrialStoreBase
    trials_planned: int
    max_consecutive_failures: int = 5
    thinker: ThreadPoolExecutor = field(
        default_factory=lambda: ThreadPoolExecutor(1, thread_name_prefix="optimizer")
    )
    current_trial: int | None = None
    pending_ask: Future | None = None
    ask_started_at: float = 0.0
    ask_done_at: float = 0.0
    ask_pending: list[int] = field(default_factory=list)  # other cells' trials in progress when the ask began
    ask_observations: int = 0  # the trials the optimizer had been told when the ask began
    artifacts_dir: Path | None = None  # where skills save what a trial made (RUN_DIR/trials)
    last_fault: DeviceFault | None = None
    abort_reason: str | None = None
    stop_request: str | None = None  # a fault that stops the run now (see record_fault)
    redo_attempt: bool = False  # a trial resumed after a stop: its next attempt redoes the interrupted one
    trials_recorded: int = 0  # trials completed or failed in this session (progress displays poll this)
    session_ending: bool = False  # the runner is halting the tree to end the session (retry counts are kept)
    carried_failures: dict[str, int] = field(default_factory=dict)  # retry counts of the resumed trial
    stats: dict[str, Any] = field(default_factory=lambda: {"optimizer_wait_s": 0.0, "faults": {}})
    told: set[int] = field(default_factory=set)  # the completed trials the optimizer has been told
    proposal_refused: str | None = None  # why the store refused the last proposal (a full study), else None

    # -- the optimizer and the store agree (several cells may write one study) ------------------

    def tell(self, trial: int, design: dict[str, float], reward: float) -> None:
        """Tell the optimizer a completed trial's reward, once (the trial's number is remembered)."""
        if trial in self.told:
            return
        self.optimizer.tell(np.asarray(self.space.from_mapping(design)), float(reward))
        self.told.add(trial)

    def catch_up(self) -> int:
        """Tell the optimizer the completed trials it has not been told, in trial order; returns how many.

        With one cell the tree has told every completed trial itself and this finds none. In a
        study several cells share, it tells this cell's optimizer what the other cells measured
        since its last ask (and a trial whose tell a lost connection interrupted).
        """
        fresh = [r for r in self.store.trials("completed") if r.trial not in self.told]
        for record in fresh:
            self.tell(record.trial, record.design, float(record.reward))  # type: ignore[arg-type]
        return len(fresh)

    def all_trials_started(self) -> tuple[bool, str]:
        """(no more trials to start, what the count is): the trial loop's test.

        Done when the completed trials reach the plan, or, in a study, when the completed ones and
        those other cells are building reach it and this cell has none of its own in progress (a
        trial it must finish after a stop). One cell: completed against planned, as always.
        """
        done = self.store.counts()["completed"]
        others = len(self.store.others_in_progress())
        said = f"{done}/{self.trials_planned} trials completed" + (
            f", {others} in progress on other cells" if others else ""
        )
        if done >= self.trials_planned:
            return True, said
        return done + others >= self.trials_planned and self.store.in_progress() is None, said

    def keep_measured_trial(self) -> int | None:
        """A trial a stop caught ``measured`` keeps its measurement: complete it and tell it (what RecordTrial does).

        Returns its number, or None when this cell's trial in progress (if any) is not measured.
        """
        caught = self.store.in_progress()
        if caught is None or caught.state != "measured" or caught.reward is None:
            return None
        self.store.complete(caught.trial, sim_time=self.sim_time)
        self.tell(caught.trial, caught.design, float(caught.reward))
        return caught.trial

    @property
    def clock(self) -> Clock:
        """The cell's clock (simulated or wall)."""
        return self.cell.clock

    @property
    def sim_time(self) -> float | None:
        """Simulated seconds for the records of a simulated cell; None on the wall clock (records carry wall time)."""
        return self.cell.clock.now() if getattr(self.cell.clock, "simulated", False) else None

    # -- retry counts that outlive the process (trees.builtins.RetryMemory) ----------------------

    def resume_trial(self, trial: int) -> None:
        """Pick up a trial a stop interrupted: load the retry counts its last session left.

        Each retry node still counting when the session ended starts its first run in this session
        from that count, so a trial never gets more attempts than its tree allows however often
        the run was interrupted.
        """
        kept: dict[str, int] = {}
        for event in self.store.events(trial):
            if event["state"] == "retry_count":
                kept[event["detail"]["node"]] = int(event["detail"]["failures"])
        self.carried_failures = {node: n for node, n in kept.items() if n > 0}

    def recall_failures(self, node: str) -> int:
        """The count ``node`` starts from: the one carried over from a stopped session, once; else 0."""
        return self.carried_failures.pop(node, 0)

    def remember_failures(self, node: str, failures: int) -> None:
        """Keep ``node``'s failure count with the current trial's events (outside a trial: nothing)."""
        if self.current_trial is None:
            return
        self.carried_failures.pop(node, None)
        self.store.note(
            self.current_trial, "retry_count", {"node": node, "failures": failures}, sim_time=self.sim_time
        )

    def record_fault(self, fault: DeviceFault, node: str) -> None:
        """Remember a fault for the trial's failure reason, count it, and append it to the store's events.

        A fault that no recovery may touch (:data:`STOP_THE_RUN`: an emergency stop, an empty paper tray) asks the
        runner to stop the run at once, the arms left where they are.
        """
        self.last_fault = fault
        if fault.kind in STOP_THE_RUN and self.stop_request is None:
            self.stop_request = (
                f"{fault.kind} on {fault.device} ({node}): {fault.message}; {STOP_THE_RUN[fault.kind]}"
            )
        faults = self.stats["faults"]
        faults[fault.kind] = faults.get(fault.kind, 0) + 1
        self.store.note(
            self.current_trial,
            "fault",
            {"kind": fault.kind, "device": fault.device, "message": fault.message, "node": node},
            sim_time=self.sim_time,
        )
