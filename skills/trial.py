"""Trial bookkeeping nodes: propose a design, count attempts, record the outcome, loop until done.

These nodes are the only place where the tree meets the optimizer (``ask`` in
:class:`ProposeDesign`, ``tell`` in :class:`RecordTrial`) and the trial store. The order of a
trial is the one DESIGN.md fixes: the design is committed to the store *before* anything is
built, the measurement is committed when it is taken, and the optimizer is told only after the
store has the trial ``completed``. Each store change runs on the store's own thread
(:mod:`skills.store_worker`): the node returns RUNNING until it is committed, the tick never waits.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from cell.tasks import format_reward, task_of_space
from optimizer.base import MAX_PROPOSAL_ASKS
from optimizer.stores.rules import (
    AllTrialsStartedError,
    DesignTakenError,
    NearCheck,
    TrialRecord,
    TrialStoreBase,
)
from skills.base import Skill
from skills.context import SkillContext

TRIAL_PORT = PortInformation(int, required=True, description="trial number")


class ProposeDesign(Skill):
    """Ask the optimizer for the next design, off the tick thread; commit it to the store as ``proposed``.

    While the strategy thinks (a surrogate fit may take seconds) and while the store commits the
    proposal (on its own thread: :mod:`skills.store_worker`), the node returns RUNNING; it
    succeeds only once the proposal is committed, so nothing is built before the store has it.
    When the store holds a trial still in progress (a resumed run), that trial and its recorded
    design are used instead, without asking.

    FAILURE, with no trial, when the store refuses the proposal because the planned trials are
    all completed or in progress: in a study several cells share, the others took the last ones
    while this cell was thinking (:class:`RecordFailedTrial` then records nothing).

    In a study, the proposal's transaction also checks the design against every design the other
    cells are building at that moment, not only those known when the ask began (two cells asking
    at once know nothing of each other's answer). A design that repeats one (nearer than the
    strategy's :attr:`~optimizer.base.Optimizer.same_design_distance`) is refused, no number
    used, and the strategy asks again with all of them pending; after
    :data:`~optimizer.base.MAX_PROPOSAL_ASKS` asks the design is a uniform draw apart from them.
    The proposal records each refused try (``proposal_tries``: its design, the trial it repeated,
    the distance). One cell never has another's design to repeat: its asks are as they were.
    """

    OUTPUT_PORTS = {
        "design": PortInformation(
            dict, required=False, description="the design to build, {parameter: value}"
        ),
        "trial": PortInformation(int, required=False, description="its trial number"),
    }

    def initialise(self) -> None:
        """Start over: what the store holds is looked at once its queued changes are in."""
        self.ctx.proposal_refused = None
        self._since = self.ctx.clock.now()
        self._resumed: TrialRecord | None = None
        self._started = False
        self._commit: Future[Any] | None = None  # the proposal's commit, or the resumed trial's events
        self._design: dict[str, float] = {}
        self._tries: list[dict[str, Any]] = []  # refused proposals: each repeated another cell's design

    def update(self) -> Status:
        """Poll the store and the optimizer; succeed when the trial is committed, writing the ports."""
        ctx = self.ctx
        if not self._started:
            if not ctx.store_worker.idle():  # a change still queued (a halted build's) may be the trial
                self.feedback_message = "waiting for the trial store"
                return Status.RUNNING
            self._started = True
            self._resumed = ctx.store_worker.view.in_progress
            if self._resumed is not None:
                trial = self._resumed.trial
                self._commit = ctx.store_job(lambda store: store.events(trial))
            elif ctx.design_future is None:
                start_thinking(ctx)
        if self._commit is None:  # thinking
            future = ctx.design_future
            assert future is not None
            if not future.done():
                self.feedback_message = f"thinking over {ctx.optimizer.n_observations} observations"
                return Status.RUNNING
            ctx.design_future = None
            self._design = ctx.space.as_dict(future.result())  # an optimizer error stops the run
            self._commit = self._propose(self._design)
        if not self._commit.done():
            self.feedback_message = (
                "committing the proposal" if self._resumed is None else "reading the trial"
            )
            return Status.RUNNING
        if self._resumed is not None:
            trial, design = self._resumed.trial, self._resumed.design
            ctx.redo_attempt = True  # the attempt the stop interrupted starts over under its own number
            ctx.resume_trial(self._commit.result())  # and its retry nodes go on counting from where they were
            self.feedback_message = f"trial {trial}: re-running its recorded design after a stop"
        else:
            try:
                trial = self._commit.result()  # a lost study or a full disk: raised, the runner handles it
            except AllTrialsStartedError as full:  # other cells of the study took the last trials meanwhile
                self.feedback_message = ctx.proposal_refused = str(full)
                return Status.FAILURE
            except DesignTakenError as taken:  # another cell proposed this design while this one thought
                self._tries.append(
                    {
                        "design": self._design,
                        "repeats_trial": taken.near.trial,
                        "distance": round(taken.distance, 4),
                    }
                )
                self._commit = None
                ask_again(ctx, taken.others, apart=len(self._tries) >= MAX_PROPOSAL_ASKS)
                self.feedback_message = f"{taken}: asking again (try {len(self._tries) + 1})"
                return Status.RUNNING
            design = self._design
            self.feedback_message = (
                f"trial {trial}: thought {ctx.ask_done_at - ctx.ask_started_at:.1f} s, "
                f"cell waited {ctx.clock.now() - self._since:.1f} s: "
                + ", ".join(f"{k}={v:.1f}" for k, v in design.items())
            )
        ctx.stats["optimizer_wait_s"] += ctx.clock.now() - self._since
        ctx.current_trial = trial
        ctx.last_fault = None
        self._set_output("design", dict(design))
        self._set_output("trial", int(trial))
        return Status.SUCCESS

    def _propose(self, design: dict[str, float]) -> Future[int]:
        """Submit the proposal's commit, with what the optimizer said about the design."""
        ctx = self.ctx
        info = {
            **ctx.optimizer.last_ask_info,
            "thought_s": round(ctx.ask_done_at - ctx.ask_started_at, 3),
            "cell_waited_s": round(ctx.clock.now() - self._since, 3),
        }
        refuse_near = None
        if ctx.store.cell is not None:  # a study: what this cell's ask knew of the other cells
            info["observations"] = ctx.ask_observations
            info["pending_trials"] = list(ctx.other_cells_in_progress)
            if self._tries:
                info["proposal_tries"] = list(self._tries)
            refuse_near = repeat_check(ctx, design)
        sim_time, limit = ctx.sim_time, ctx.trials_planned
        return ctx.store_job(
            lambda store: store.propose(
                design, info, sim_time=sim_time, trial_limit=limit, refuse_near=refuse_near
            )
        )


def repeat_check(ctx: SkillContext, design: dict[str, float]) -> NearCheck:
    """The proposal's check: the other cells' trial whose design ``design`` repeats, by the strategy's resolution."""
    optimizer, space = ctx.optimizer, ctx.space
    vector = space.from_mapping(design)

    def check(others: list[TrialRecord]) -> tuple[TrialRecord, float] | None:
        found = optimizer.repeats(vector, [space.from_mapping(r.design) for r in others])
        return (others[found[0]], found[1]) if found is not None else None

    return check


def ask_again(ctx: SkillContext, others: list[TrialRecord], apart: bool) -> None:
    """Submit a new ask with every design the other cells are building pending (on the optimizer's thread).

    ``apart``: the asks so far all repeated one, so take a uniform draw apart from them instead
    (:meth:`~optimizer.base.Optimizer.random_design_apart`).
    """
    ctx.other_cells_in_progress = [record.trial for record in others]
    ctx.ask_observations = ctx.optimizer.n_observations
    pending = np.array([ctx.space.from_mapping(r.design) for r in others], dtype=float)

    def think() -> np.ndarray:
        if apart:
            return ctx.optimizer.random_design_apart(pending)
        return ctx.optimizer.ask(pending=pending)

    _submit_ask(ctx, think)


def start_thinking(ctx: SkillContext) -> None:
    """Submit the next ``ask`` to the optimizer's worker thread (the fit runs off the tick).

    First, on that thread, the store is read (through the store's own thread, which the ask
    waits for, the tick does not): the optimizer is told what other cells of a shared study
    completed since, and asked with the designs they are building as pending, so it does not
    propose one of them again. With one cell there are neither, and it is asked as always.
    """
    ctx.ask_started_at = ctx.ask_done_at = ctx.clock.now()
    ctx.other_cells_in_progress, ctx.ask_observations = [], ctx.optimizer.n_observations
    reading = ctx.store_job(lambda store: (ctx.catch_up(), store.others_in_progress())[1])

    def think() -> np.ndarray:
        others = reading.result()  # the store's answer (a lost study is raised to ProposeDesign)
        ctx.other_cells_in_progress = [record.trial for record in others]
        ctx.ask_observations = ctx.optimizer.n_observations
        if not others:  # one cell: ask() exactly as before pending designs existed
            return ctx.optimizer.ask()
        pending = np.array([ctx.space.from_mapping(r.design) for r in others], dtype=float)
        return ctx.optimizer.ask(pending=pending)

    _submit_ask(ctx, think)


def _submit_ask(ctx: SkillContext, think: Callable[[], np.ndarray]) -> None:
    """Run ``think`` on the optimizer's thread as the context's pending ask, noting when it is done."""
    ctx.design_future = ctx.thinker.submit(think)

    def finished(_future: object) -> None:
        ctx.ask_done_at = ctx.clock.now()  # the runner keeps simulated time in step with wall time meanwhile

    ctx.design_future.add_done_callback(finished)


class AskNextDesign(Skill):
    """Start thinking about the next trial's design now, so the fit overlaps the cell's reset.

    The paper thought before each trial while the cell stood still; placed right after
    :class:`RecordTrial`, this node lets the surrogate fit while the cell clears the runway and
    parks its arms, and :class:`ProposeDesign` then picks up the answer. Succeeds at once.
    """

    def update(self) -> Status:
        """Submit the ask unless one is pending or no trial remains."""
        ctx = self.ctx
        if ctx.design_future is not None:
            self.feedback_message = "already thinking"
        elif ctx.all_trials_started()[0]:
            self.feedback_message = "no trial left to think about"
        else:
            start_thinking(ctx)
            self.feedback_message = f"thinking ahead over {ctx.optimizer.n_observations} observations"
        return Status.SUCCESS


class _StoreStep(Skill, register=False):
    """A bookkeeping node whose change runs on the store's thread: RUNNING until it is committed."""

    def initialise(self) -> None:
        """Nothing submitted yet."""
        self._commit: Future[Any] | None = None

    def submit(self, ctx: SkillContext) -> Future[Any]:
        """Submit this node's store job (the subclass says which)."""
        raise NotImplementedError

    def committed(self, ctx: SkillContext, result: Any) -> Status:
        """What the node does once its job returned ``result``."""
        raise NotImplementedError

    def update(self) -> Status:
        """Submit once, then poll; a store error is raised on the tick (the run ends or parks)."""
        if self._commit is None:
            self._commit = self.submit(self.ctx)
        if not self._commit.done():
            self.feedback_message = "waiting for the trial store"
            return Status.RUNNING
        return self.committed(self.ctx, self._commit.result())


class BeginAttempt(_StoreStep):
    """Mark the trial ``building`` and count one more build attempt."""

    STARTS_ATTEMPT = True
    """A retry above this node counts attempts and keeps its count across a resume (trees.builtins)."""

    INPUT_PORTS = {"trial": TRIAL_PORT}

    def submit(self, ctx: SkillContext) -> Future[Any]:
        """Commit the attempt."""
        trial, sim_time, redo = self.get_input("trial"), ctx.sim_time, ctx.redo_attempt
        ctx.redo_attempt = False
        return ctx.store_job(lambda store: (trial, store.begin_attempt(trial, sim_time=sim_time, redo=redo)))

    def committed(self, ctx: SkillContext, result: Any) -> Status:
        """The simulated devices key their randomness on (seed, trial, attempt)."""
        trial, attempt = result
        ctx.cell.begin_attempt(trial, attempt)
        self.feedback_message = f"attempt {attempt}"
        return Status.SUCCESS


class RecordTrial(_StoreStep):
    """Complete the measured trial in the store, then tell the optimizer its reward."""

    INPUT_PORTS = {"trial": TRIAL_PORT}
    OUTPUT_PORTS = {"reward": PortInformation(float, required=False, description="the reward told")}

    def submit(self, ctx: SkillContext) -> Future[Any]:
        """Store first, then tell: the store is the source of truth for resume."""
        trial, sim_time = self.get_input("trial"), ctx.sim_time

        def complete(store: TrialStoreBase) -> TrialRecord:
            record = store.get(trial)
            if record.state == "measured" and record.reward is not None:
                store.complete(record.trial, sim_time=sim_time)
            return record

        return ctx.store_job(complete)

    def committed(self, ctx: SkillContext, result: Any) -> Status:
        """Tell the optimizer the completed trial."""
        record: TrialRecord = result
        if record.state != "measured" or record.reward is None:
            self.feedback_message = f"trial {record.trial} is {record.state}, not measured: nothing to record"
            return Status.FAILURE
        ctx.tell(record.trial, record.design, float(record.reward))
        ctx.trials_recorded += 1
        ctx.trial_completed_files(record.trial)
        self._set_output("reward", float(record.reward))
        reward = format_reward(task_of_space(ctx.space_name), float(record.reward))
        self.feedback_message = f"trial {record.trial}: reward {reward}"
        return Status.SUCCESS


class RecordFailedTrial(_StoreStep):
    """Retries and recovery are exhausted: record the trial ``failed`` with the last fault as its reason.

    Returns FAILURE (which stops the trial loop, and the run is aborted with the arms parked)
    once ``max_consecutive_failures`` trials have failed in a row; SUCCESS otherwise, so the run
    goes on with the next trial.
    """

    INPUT_PORTS = {"trial": TRIAL_PORT}

    def update(self) -> Status:
        """No trial was proposed (the study is full): nothing to record; else commit the failure."""
        if self.ctx.proposal_refused is not None:
            self.feedback_message = f"no trial to record: {self.ctx.proposal_refused}"
            return Status.FAILURE
        return super().update()

    def submit(self, ctx: SkillContext) -> Future[Any]:
        """Commit the failure (unless the trial finished already) and count the failures in a row."""
        trial, sim_time = self.get_input("trial"), ctx.sim_time
        fault = ctx.last_fault
        reason = f"retries exhausted; last fault {fault.kind}: {fault}" if fault else "retries exhausted"

        def fail(store: TrialStoreBase) -> tuple[TrialRecord, str, int]:
            record = store.get(trial)
            if record.state in ("completed", "failed"):
                return record, reason, 0
            store.fail(record.trial, reason, sim_time=sim_time)
            return record, reason, store.consecutive_failures()

        return ctx.store_job(fail)

    def committed(self, ctx: SkillContext, result: Any) -> Status:
        """Decide whether the run can go on."""
        record, reason, in_a_row = result
        if record.state in ("completed", "failed"):
            self.feedback_message = f"trial {record.trial} already {record.state}"
            return Status.SUCCESS
        ctx.trials_recorded += 1
        if in_a_row >= ctx.max_consecutive_failures:
            ctx.abort_reason = f"{in_a_row} trials failed in a row (last: {reason})"
            self.feedback_message = ctx.abort_reason
            return Status.FAILURE
        self.feedback_message = f"trial {record.trial} failed ({in_a_row} in a row): {reason}"
        return Status.SUCCESS


class _TrialCount(Skill):
    """A condition on the number of completed trials against the plan."""

    BT_KIND = "Condition"

    def _all_trials_started(self) -> bool:
        """Whether no more trials are to be started (:meth:`SkillContext.all_trials_started`); the count is the feedback."""
        started, self.feedback_message = self.ctx.all_trials_started()
        return started


class TrialsRemaining(_TrialCount):
    """SUCCESS while fewer trials are completed than planned (the trial loop's condition).

    In a study several cells share, the trials other cells are building count as started
    (:meth:`SkillContext.all_trials_started`): the study ends at its planned total, not past it.
    """

    def update(self) -> Status:
        """Compare the store's completed count with the plan."""
        return Status.FAILURE if self._all_trials_started() else Status.SUCCESS


class AllTrialsDone(_TrialCount):
    """SUCCESS when every planned trial is completed (tells a finished loop from an aborted one)."""

    def update(self) -> Status:
        """Compare the store's completed count with the plan."""
        return Status.SUCCESS if self._all_trials_started() else Status.FAILURE
