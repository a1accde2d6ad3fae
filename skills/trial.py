"""Trial bookkeeping nodes: propose a design, count attempts, record the outcome, loop until done.

These nodes are the only place where the tree meets the optimizer (``ask`` in
:class:`ProposeDesign`, ``tell`` in :class:`RecordTrial`) and the trial store. The order of a
trial is the one DESIGN.md fixes: the design is committed to the store *before* anything is
built, the measurement is committed when it is taken, and the optimizer is told only after the
store has the trial ``completed``.
"""

from __future__ import annotations

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from optimizer.store_rules import AllTrialsStartedError
from skills.base import Skill
from skills.context import SkillContext

TRIAL_PORT = PortInformation(int, required=True, description="trial number")


class ProposeDesign(Skill):
    """Ask the optimizer for the next design, off the tick thread; commit it to the store as ``proposed``.

    While the strategy thinks (a surrogate fit may take seconds) the node returns RUNNING. When
    the store holds a trial still in progress (a resumed run), that trial and its recorded
    design are used instead, without asking.

    FAILURE, with no trial, when the store refuses the proposal because the planned trials are
    all completed or in progress: in a study several cells share, the others took the last ones
    while this cell was thinking (:class:`RecordFailedTrial` then records nothing).
    """

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS = {
        "design": PortInformation(
            dict, required=False, description="the design to build, {parameter: value}"
        ),
        "trial": PortInformation(int, required=False, description="its trial number"),
    }

    def initialise(self) -> None:
        """Start thinking (or pick up a pending ask or an unfinished trial)."""
        ctx = self.ctx
        ctx.proposal_refused = None
        self._since = ctx.clock.now()
        self._resumed = ctx.store.in_progress()
        if self._resumed is None and ctx.pending_ask is None:
            start_thinking(ctx)

    def update(self) -> Status:
        """Poll the optimizer; when it answers, commit the trial and write the ports."""
        ctx = self.ctx
        if self._resumed is not None:
            trial, design = self._resumed.trial, self._resumed.design
            ctx.redo_attempt = True  # the attempt the stop interrupted starts over under its own number
            ctx.resume_trial(trial)  # and its retry nodes go on counting from where they were
            self.feedback_message = f"trial {trial}: re-running its recorded design after a stop"
        else:
            future = ctx.pending_ask
            assert future is not None
            if not future.done():
                self.feedback_message = f"thinking over {ctx.optimizer.n_observations} observations"
                return Status.RUNNING
            ctx.pending_ask = None
            z = future.result()  # an optimizer error is a software fault: it stops the run
            design = ctx.space.as_dict(z)
            now = ctx.clock.now()
            thought, waited = ctx.ask_done_at - ctx.ask_started_at, now - self._since
            info = {
                **ctx.optimizer.last_ask_info,
                "thought_s": round(thought, 3),
                "cell_waited_s": round(waited, 3),
            }
            if ctx.store.cell is not None:  # a study: what this cell's ask knew of the other cells
                info["observations"] = ctx.ask_observations
                info["pending_trials"] = list(ctx.ask_pending)
            try:
                trial = ctx.store.propose(design, info, sim_time=ctx.sim_time, trial_limit=ctx.trials_planned)
            except AllTrialsStartedError as full:  # other cells of the study took the last trials meanwhile
                self.feedback_message = ctx.proposal_refused = str(full)
                return Status.FAILURE
            self.feedback_message = (
                f"trial {trial}: thought {thought:.1f} s, cell waited {waited:.1f} s: "
                + ", ".join(f"{k}={v:.1f}" for k, v in design.items())
            )
        ctx.stats["optimizer_wait_s"] += ctx.clock.now() - self._since
        ctx.current_trial = trial
        ctx.last_fault = None
        self._set_output("design", dict(design))
        self._set_output("trial", int(trial))
        return Status.SUCCESS


def start_thinking(ctx: SkillContext) -> None:
    """Submit the next ``ask`` to the optimizer's worker thread (the fit runs off the tick).

    First, on the tick thread (the store's one user): the optimizer is told what other cells of
    a shared study completed since, and asked with the designs they are building as pending, so
    it does not propose one of them again. With one cell there are neither.
    """
    ctx.catch_up()
    others = ctx.store.others_in_progress()
    ctx.ask_pending = [record.trial for record in others]
    ctx.ask_observations = ctx.optimizer.n_observations
    pending = np.array([ctx.space.from_mapping(r.design) for r in others], dtype=float) if others else None
    ctx.ask_started_at = ctx.ask_done_at = ctx.clock.now()
    if pending is None:  # one cell: ask() exactly as before pending designs existed
        ctx.pending_ask = ctx.thinker.submit(ctx.optimizer.ask)
    else:
        ctx.pending_ask = ctx.thinker.submit(ctx.optimizer.ask, pending=pending)

    def finished(_future: object) -> None:
        ctx.ask_done_at = ctx.clock.now()  # the runner keeps simulated time in step with wall time meanwhile

    ctx.pending_ask.add_done_callback(finished)


class AskNextDesign(Skill):
    """Start thinking about the next trial's design now, so the fit overlaps the cell's reset.

    The paper thought before each trial while the cell stood still; placed right after
    :class:`RecordTrial`, this node lets the surrogate fit while the cell clears the runway and
    parks its arms, and :class:`ProposeDesign` then picks up the answer. Succeeds at once.
    """

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}

    def update(self) -> Status:
        """Submit the ask unless one is pending or no trial remains."""
        ctx = self.ctx
        if ctx.pending_ask is not None:
            self.feedback_message = "already thinking"
        elif ctx.all_trials_started()[0]:
            self.feedback_message = "no trial left to think about"
        else:
            start_thinking(ctx)
            self.feedback_message = f"thinking ahead over {ctx.optimizer.n_observations} observations"
        return Status.SUCCESS


class BeginAttempt(Skill):
    """Mark the trial ``building`` and count one more build attempt."""

    STARTS_ATTEMPT = True
    """A retry above this node counts attempts and keeps its count across a resume (trees.builtins)."""

    INPUT_PORTS = {"trial": TRIAL_PORT}
    OUTPUT_PORTS: dict = {}

    def update(self) -> Status:
        """Commit the attempt; never RUNNING."""
        ctx = self.ctx
        trial = self.get_input("trial")
        attempt = ctx.store.begin_attempt(trial, sim_time=ctx.sim_time, redo=ctx.redo_attempt)
        ctx.redo_attempt = False
        ctx.cell.begin_attempt(
            trial, attempt
        )  # simulated devices key its randomness on (seed, trial, attempt)
        self.feedback_message = f"attempt {attempt}"
        return Status.SUCCESS


class RecordTrial(Skill):
    """Complete the measured trial in the store, then tell the optimizer its reward."""

    INPUT_PORTS = {"trial": TRIAL_PORT}
    OUTPUT_PORTS = {"reward": PortInformation(float, required=False, description="the reward told")}

    def update(self) -> Status:
        """Store first, then tell: the store is the source of truth for resume."""
        ctx = self.ctx
        record = ctx.store.get(self.get_input("trial"))
        if record.state != "measured" or record.reward is None:
            self.feedback_message = f"trial {record.trial} is {record.state}, not measured: nothing to record"
            return Status.FAILURE
        ctx.store.complete(record.trial, sim_time=ctx.sim_time)
        ctx.tell(record.trial, record.design, float(record.reward))
        ctx.trials_recorded += 1
        self._set_output("reward", float(record.reward))
        self.feedback_message = f"trial {record.trial}: reward {record.reward:.3f}"
        return Status.SUCCESS


class RecordFailedTrial(Skill):
    """Retries and recovery are exhausted: record the trial ``failed`` with the last fault as its reason.

    Returns FAILURE (which stops the trial loop, and the run is aborted with the arms parked)
    once ``max_consecutive_failures`` trials have failed in a row; SUCCESS otherwise, so the run
    goes on with the next trial.
    """

    INPUT_PORTS = {"trial": TRIAL_PORT}
    OUTPUT_PORTS: dict = {}

    def update(self) -> Status:
        """Commit the failure and decide whether the run can go on."""
        ctx = self.ctx
        if ctx.proposal_refused is not None:  # no trial was proposed: the study is full
            self.feedback_message = f"no trial to record: {ctx.proposal_refused}"
            return Status.FAILURE
        record = ctx.store.get(self.get_input("trial"))
        if record.state in ("completed", "failed"):
            self.feedback_message = f"trial {record.trial} already {record.state}"
            return Status.SUCCESS
        fault = ctx.last_fault
        reason = f"retries exhausted; last fault {fault.kind}: {fault}" if fault else "retries exhausted"
        ctx.store.fail(record.trial, reason, sim_time=ctx.sim_time)
        ctx.trials_recorded += 1
        in_a_row = ctx.store.consecutive_failures()
        if in_a_row >= ctx.max_consecutive_failures:
            ctx.abort_reason = f"{in_a_row} trials failed in a row (last: {reason})"
            self.feedback_message = ctx.abort_reason
            return Status.FAILURE
        self.feedback_message = f"trial {record.trial} failed ({in_a_row} in a row): {reason}"
        return Status.SUCCESS


class _TrialCount(Skill):
    """A condition on the number of completed trials against the plan."""

    BT_KIND = "Condition"
    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}

    def _all_done(self) -> bool:
        done, self.feedback_message = self.ctx.all_trials_started()
        return done


class TrialsRemaining(_TrialCount):
    """SUCCESS while fewer trials are completed than planned (the trial loop's condition).

    In a study several cells share, the trials other cells are building count as started
    (:meth:`SkillContext.all_trials_started`): the study ends at its planned total, not past it.
    """

    def update(self) -> Status:
        """Compare the store's completed count with the plan."""
        return Status.FAILURE if self._all_done() else Status.SUCCESS


class AllTrialsDone(_TrialCount):
    """SUCCESS when every planned trial is completed (tells a finished loop from an aborted one)."""

    def update(self) -> Status:
        """Compare the store's completed count with the plan."""
        return Status.SUCCESS if self._all_done() else Status.FAILURE
