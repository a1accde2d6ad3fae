"""Cells of one study never build the same design, even when they ask at the same moment.

Two cells that ask together know nothing of each other's answer: both asks began before either
proposal was committed. The proposal's own transaction therefore checks the design against every
design the other cells are building (:meth:`optimizer.stores.postgres.PostgresTrialStore.propose`,
``refuse_near``), and a cell whose design repeats one asks again with it pending
(:class:`skills.trial.ProposeDesign`).

Here the asks overlap for certain: two cells of one PostgreSQL study, each with the same
strategy, the same seed and the same observations (so each asks for the same design), and a gate
that holds every first ask open until all cells have asked. Each strategy must then give the cells
designs at least its resolution apart, and the second cell's proposal says which trial its first
try repeated.
"""

from __future__ import annotations

import concurrent.futures
import threading
from typing import Any

import numpy as np
import pytest
from py_trees.common import Status

from cell.factory import build_airplane_cell
from cell.tasks import load_cell_config
from optimizer import make_optimizer
from optimizer.base import MAX_PROPOSAL_ASKS
from optimizer.spaces import get_space
from optimizer.stores.postgres import PostgresTrialStore
from optimizer.stores.rules import DesignTakenError, TrialRecord
from skills.context import SkillContext
from skills.trial import ProposeDesign
from tests.helpers import WAIT_S, bind
from tests.postgres_server import server_fixtures

server, study = server_fixtures("127.0.0.217")  # this file's own loopback address

SPACE = "airplane3"
#: Quick settings of the model-based strategies: the rule under test is the proposal's, not the fit's.
QUICK: dict[str, dict[str, Any]] = {
    "paperbot": {"fit_iterations": 30, "design_steps": 30, "n_starts": 8, "epsilon": 0.0},
    "ensemble": {"members": 2, "fit_steps": 30, "design_steps": 30, "n_initial": 4},
    "gp": {"n_initial": 4},
    "gp_noisy": {"n_initial": 4},
    "portfolio": {},
    "snes": {},
    "grid": {},
    "random": {},
}
MODEL_BASED = ("paperbot", "ensemble", "gp", "gp_noisy", "portfolio")
OBSERVATIONS = 8  #: told to every cell before it asks: past every strategy's initial design


def observations(seed: int = 5) -> list[tuple[np.ndarray, float]]:
    """The same few measured designs for every cell (a smooth bump, so the models agree where to go)."""
    space = get_space(SPACE)
    rng = np.random.default_rng(seed)
    designs = space.sample(rng, OBSERVATIONS)
    unit = space.to_unit(designs)
    rewards = 5.0 - 4.0 * np.sum((unit - 0.7) ** 2, axis=1)
    return list(zip(designs, rewards, strict=True))


class GatedAsks:
    """Holds each cell's first ask open until every cell has made its own: the asks overlap for certain."""

    def __init__(self, cells: int) -> None:
        self.barrier = threading.Barrier(cells, timeout=WAIT_S)
        self.first_designs: list[np.ndarray] = []

    def gate(self, optimizer: Any) -> None:
        ask = optimizer.ask
        gated = [True]

        def held_ask(pending: Any = None) -> np.ndarray:
            design = ask(pending=pending)
            if gated[0]:
                gated[0] = False
                self.first_designs.append(design)
                self.barrier.wait()  # every cell has its answer, none has proposed it yet
            return design

        optimizer.ask = held_ask


def cell_context(study_url: str, name: str, strategy: str, tmp_path) -> SkillContext:
    cell, _world = build_airplane_cell(load_cell_config("sim"), seed=0)
    space = get_space(SPACE)
    optimizer = make_optimizer(strategy, space, seed=3, **QUICK.get(strategy, {}))
    for design, reward in observations():
        optimizer.tell(design, float(reward))
    return SkillContext(
        cell=cell,
        optimizer=optimizer,
        space=space,
        space_name=SPACE,
        store=PostgresTrialStore(study_url, cell=name),
        trials_planned=20,
    )


def propose_together(contexts: list[SkillContext]) -> list[ProposeDesign]:
    """Tick one ProposeDesign per cell, in turn, on their simulated clocks, until every one has succeeded.

    Between ticks the loop waits on the work itself (a cell's ask on its thinker, its store jobs),
    so a slow fit on a loaded machine only makes it wait longer; :data:`WAIT_S` bounds each wait.
    """
    nodes = [bind(ProposeDesign(f"propose_{i}", ctx)) for i, ctx in enumerate(contexts)]
    while not all(node.status == Status.SUCCESS for node in nodes):
        assert not any(node.status == Status.FAILURE for node in nodes), [n.feedback_message for n in nodes]
        for node in nodes:
            if node.status != Status.SUCCESS:
                node.tick_once()
        work = [
            f for ctx in contexts for f in (*ctx.cell.clock.held_work(), ctx.design_future) if f is not None
        ]
        if work and not any(f.done() for f in work):
            done, _ = concurrent.futures.wait(work, timeout=WAIT_S, return_when="FIRST_COMPLETED")
            assert done, [n.feedback_message for n in nodes]  # nothing finished within the ceiling: a hang
        for ctx in contexts:
            ctx.cell.clock.advance(0.01)
    return nodes


def study_trials(study_url: str) -> list[TrialRecord]:
    """Every trial of the study, in order."""
    with PostgresTrialStore(study_url, readonly=True) as reader:
        return reader.trials()


CASES = [(strategy, 2) for strategy in QUICK] + [("paperbot", 4), ("gp", 4)]
"""Every strategy with two cells; the paper's method and the GP with four asking at once."""


@pytest.mark.parametrize(("strategy", "cells"), CASES, ids=[f"{s}-{n}cells" for s, n in CASES])
def test_cells_asking_at_the_same_moment_build_designs_apart(study, tmp_path, strategy, cells):
    gate = GatedAsks(cells)
    contexts = [cell_context(study, name, strategy, tmp_path) for name in "abcd"[:cells]]
    try:
        for ctx in contexts:
            gate.gate(ctx.optimizer)
        propose_together(contexts)
        trials = study_trials(study)
    finally:
        for ctx in contexts:
            ctx.close()
    assert len(trials) == cells and {t.cell for t in trials} == set("abcd"[:cells])
    space = get_space(SPACE)
    unit = [space.to_unit(space.from_mapping(t.design)) for t in trials]
    resolution = contexts[0].optimizer.same_design_distance
    for i in range(cells):
        for j in range(i):  # every two of the designs built together
            assert float(np.linalg.norm(unit[i] - unit[j])) >= resolution, (
                trials[j].design,
                trials[i].design,
            )
    asked = [space.to_unit(d) for d in gate.first_designs]
    first_asks_repeat = max(float(np.linalg.norm(a - asked[0])) for a in asked) < resolution
    if strategy in MODEL_BASED:  # same seed, same data: every cell asked for one design
        assert first_asks_repeat, gate.first_designs
    for later in trials[1:]:
        tries = later.proposal.get("proposal_tries", [])
        if first_asks_repeat:  # its first try repeated the design of a trial proposed before it
            assert tries and tries[0]["repeats_trial"] < later.trial and tries[0]["distance"] < resolution
            assert len(tries) <= MAX_PROPOSAL_ASKS
        # its last ask knew every design proposed before it
        assert later.proposal["pending_trials"] == [t.trial for t in trials if t.trial < later.trial]


def test_a_proposal_repeating_another_cells_design_is_refused_and_uses_no_number(study):
    with PostgresTrialStore(study, cell="a") as a, PostgresTrialStore(study, cell="b") as b:
        design = {"x": 1.0}
        assert a.propose(design) == 1
        seen: list[list[int]] = []

        def repeats_any(others: list[TrialRecord]) -> tuple[TrialRecord, float] | None:
            seen.append([o.trial for o in others])
            return (others[0], 0.0) if others else None

        with pytest.raises(DesignTakenError, match="0.0000 from trial 1's \\(cell a's\\)") as refused:
            b.propose(design, refuse_near=repeats_any)
        assert seen == [[1]] and [o.trial for o in refused.value.others] == [1]
        assert b.in_progress() is None
        assert b.propose({"x": 2.0}, refuse_near=lambda others: None) == 2  # the refusal used no number
        assert [e["state"] for e in b.events()] == ["proposed", "proposed"]  # and left no event
