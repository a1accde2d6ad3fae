"""Shared fixtures: a simulated airplane cell with a run context, and a way to tick one node."""

from __future__ import annotations

import concurrent.futures

import py_trees
import pytest
from py_trees.common import Status

from cell.config import load_cell_config
from cell.factory import build_airplane_cell
from cell.sim.faults import FaultRates
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.store import TrialStore
from skills.context import SkillContext

pytest_plugins = ["cell.emulators.xarm.pytest_plugin"]  # the xarm_emulator fixture

GOOD_DESIGN = {
    "left_fold_mm": 100.0,
    "left_fold_deg": 45.0,
    "right_fold_mm": 100.0,
    "right_fold_deg": 45.0,
    "release_deg": 30.0,
}


@pytest.fixture(autouse=True)
def _fresh_blackboard():
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


def context_for(cell, tmp_path, trials: int = 3, seed: int = 0) -> SkillContext:
    """A run context over ``cell`` with the random strategy on airplane5 and a fresh store."""
    space = get_space("airplane5")
    return SkillContext(
        cell=cell,
        optimizer=make_optimizer("random", space, seed=seed),
        space=space,
        space_name="airplane5",
        store=TrialStore(tmp_path / "trials.sqlite"),
        trials_planned=trials,
    )


def make_context(
    tmp_path, faults: FaultRates | None = None, seed: int = 0, trials: int = 3
) -> tuple[SkillContext, object]:
    """A run context over a fresh simulated cell; returns it and the cell's world."""
    config = load_cell_config("sim")
    if faults is not None:
        config = config.model_copy(update={"faults": faults})
    cell, world = build_airplane_cell(config, seed=seed)
    return context_for(cell, tmp_path, trials, seed), world


@pytest.fixture
def sim(tmp_path):
    ctx, world = make_context(tmp_path)
    yield ctx, world
    ctx.thinker.shutdown(wait=True)
    ctx.store.close()


def bind(node, **values):
    """Wire a node's ports to blackboard keys holding ``values`` (as the XML parser would)."""
    remap = {port: f"/test/{port}" for port in (*node.input_ports(), *node.output_ports())}
    node.setup_ports(port_remappings=remap, subtree_namespace="/")
    writer = py_trees.blackboard.Client(name="test-writer")
    for port in remap:
        writer.register_key(key=remap[port], access=py_trees.common.Access.WRITE)
    for port, value in values.items():
        writer.set(remap[port], value)
    return node


def read_output(node, port):
    return py_trees.blackboard.Blackboard.get(f"/test/{port}")


def tick_until_done(node, ctx, max_ticks: int = 5000, period: float = 0.1) -> Status:
    """Tick ``node`` on the simulated clock until it leaves RUNNING (waiting, as the runner does, for held work)."""
    for _ in range(max_ticks):
        node.tick_once()
        if node.status != Status.RUNNING:
            return node.status
        held = ctx.cell.clock.held_work()
        if held:  # e.g. the cameras' image work: simulated time waits for it
            concurrent.futures.wait(held, timeout=period)
        ctx.cell.clock.advance(period)
    raise AssertionError(f"{node.name} still RUNNING after {max_ticks} ticks: {node.feedback_message}")
