"""Catch a strategy up with the store: rebuild it in the state it had after the trials the store holds.

A session does not keep its strategy across a stop: each one makes it afresh and tells it every
completed trial, in trial order (in a study, every cell's), skipping the asks whose trials failed
or were caught in progress, so a resumed run asks what an uninterrupted one would have asked.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from optimizer import make_optimizer
from optimizer.base import Optimizer
from optimizer.confirmation import ConfirmationPhase
from optimizer.spaces.design_space import DesignSpace
from optimizer.stores.rules import TrialRecord, TrialStoreBase


def rebuild_optimizer(
    name: str,
    space: DesignSpace,
    seed: int,
    store: TrialStoreBase,
    options: dict[str, Any] | None = None,
    confirm: tuple[int, int] | None = None,
    told: set[int] | None = None,
) -> Optimizer | ConfirmationPhase:
    """A fresh strategy told every completed trial, in trial order (its state after those trials).

    ``confirm`` (planned trials, K) wraps it in the run's confirmation phase; ``told``, if given,
    receives the numbers of the trials it was told (what the session's context starts from).

    The trials that failed after the last completed one, and the trial a stop caught in progress,
    were asked for too: the rebuilt strategy skips those asks, so its next design (after the
    caught trial, which re-runs its recorded design) is the one an uninterrupted run would have
    asked for. In a study several cells share, it is told every cell's completed trials, and
    skips the asks of this store's cell only (with the re-asks of a proposal whose tries repeated
    another cell's design, ``proposal_tries``). Before each of this cell's own trials is told, the
    strategy is given back what its ask reported (:meth:`~optimizer.base.Optimizer.recall_ask`).
    """
    strategy = make_optimizer(name, space, seed=seed, **(options or {}))
    opt = ConfirmationPhase(strategy, *confirm) if confirm else strategy
    completed = store.trials("completed")
    own_completed = store.own(completed)
    own = {record.trial for record in own_completed}
    for record in completed:
        design = np.asarray(space.from_mapping(record.design))
        if record.trial in own:  # what this cell's ask of it reported (the portfolio's predictions)
            opt.recall_ask(design, record.proposal)
        opt.tell(design, float(record.reward))
    if told is not None:
        told.update(record.trial for record in completed)
    last = own_completed[-1].trial if own_completed else 0
    caught = store.in_progress()
    caught_since = caught is not None and caught.trial > last

    def asks(record: TrialRecord) -> int:
        """The asks ``record``'s proposal made: one, and one more per try refused as a repeat."""
        return 1 + len(record.proposal.get("proposal_tries", []))

    asked_since = sum(asks(record) for record in store.own(store.trials("failed")) if record.trial > last)
    opt.skip_asks(asked_since + (asks(caught) if caught_since else 0))
    if caught_since:  # re-run and told in this session, as its ask reported
        opt.recall_ask(np.asarray(space.from_mapping(caught.design)), caught.proposal)
    return opt
