"""Shared fixtures: a simulated airplane cell with a run context, and a way to tick one node."""

from __future__ import annotations

import concurrent.futures
import os

import py_trees
import pytest
import torch
from py_trees.common import Status

import cell.emulators.xarm.pytest_plugin as xarm_plugin
from cell.drivers.xarm_sdk_import import prepare_sdk_import
from cell.factory import build_airplane_cell
from cell.sim.faults import FaultRates
from cell.tasks import load_cell_config
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.store import TrialStore
from skills.context import SkillContext

pytest_plugins = ["cell.emulators.xarm.pytest_plugin"]  # the xarm_emulator fixture

# The xArm SDK makes its log directory on import with a check-then-create that two pytest-xdist
# workers collecting at once race on a fresh machine (FileExistsError); test modules import the SDK
# directly (pytest.importorskip), so make the directory here, before any of them is collected.
prepare_sdk_import()

# One intra-op thread for torch, here and (through the environment) in the CLI runs the tests
# start: on the 2-core test machine, with a pytest-xdist worker per core, more threads only contend
# (BoTorch's small GP fits ran about 5x slower with 2 threads than with 1 under load). The cell's
# own surrogate fits use one thread already (optimizer.surrogate.FIT_THREADS), and so does bench.
for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")
torch.set_num_threads(1)

# Under pytest-xdist (``-n 2`` in pyproject's addopts) each worker is a test session of its own, and
# the xarm_emulator fixture's addresses (127.0.1.1, 127.0.1.2, ...) are new only within a session:
# worker N takes its emulators' addresses from 127.N.*.* instead (127.0.*.* for the first, as
# without xdist), so no worker binds an address another worker used (an SDK client a test left
# behind could otherwise reach another test's emulator).
_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
if _worker != "gw0":
    assert hasattr(xarm_plugin, "_addresses"), "the xarm_emulator plugin no longer draws from _addresses"
    _n = int(_worker.removeprefix("gw"))
    xarm_plugin._addresses = (f"127.{_n}.{block}.{host}" for block in range(1, 256) for host in range(1, 255))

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
    ctx.close()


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


def settle(ctx: SkillContext) -> None:
    """Wait until the context's store and file jobs are done (what a session's end waits for)."""
    concurrent.futures.wait(ctx.work_in_flight())


def tick_until_done(node, ctx, max_ticks: int = 5000, period: float = 0.1) -> Status:
    """Tick ``node`` on the simulated clock until it leaves RUNNING (waiting, as the runner does, for held work)."""
    for _ in range(max_ticks):
        node.tick_once()
        if node.status != Status.RUNNING:
            settle(ctx)
            return node.status
        held = ctx.cell.clock.held_work()
        if held:  # e.g. the cameras' image work: simulated time waits for it
            concurrent.futures.wait(held, timeout=period)
        ctx.cell.clock.advance(period)
    raise AssertionError(f"{node.name} still RUNNING after {max_ticks} ticks: {node.feedback_message}")


#: The files whose tests drive emulated devices: xArm controllers on loopback (at wall-clock speed,
#: so these mostly wait), and the GRBL and HX711 firmware on pseudo-terminals, which a driver opens
#: by path (/dev/pts/N), a number the kernel hands out again as soon as it is free. One xdist group:
#: one worker waits through them while the other runs the files that keep a CPU busy, and no
#: driver can open a pty that another worker's emulator took over.
DEVICE_FILES = (
    "test_all_real_cells.py",
    "test_real_cell.py",
    "test_real_gripper_cell.py",
    "test_grbl_cutter_driver.py",
    "test_load_cell_driver.py",
    "test_grbl_firmware.py",
    "test_grbl_error_codes.py",
    "test_emulate_cli.py",
)
#: Then the files that take longest, longest first; the many short files even out the end.
SLOWEST_FILES = (
    "test_resume_and_signals.py",
    "test_study_cells.py",
    "test_bench_ray.py",
    "test_soundness_campaign.py",
    "test_run_directory.py",
    "test_report.py",
    "test_optimizer_baselines.py",
    "test_runs.py",
    "test_log_tree.py",
    "test_gripper_cell.py",
    "test_readme_examples.py",
    "test_bench.py",
    "test_postgres_store.py",
)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup --no-loadscope-reorder``): each file one group (a file's
    tests share its loopback addresses and module fixtures), the device files one group together,
    that group first, then the slowest files; without xdist, nothing changes."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    rank = {name: i for i, name in enumerate(DEVICE_FILES + SLOWEST_FILES)}
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("emulated-devices" if name in DEVICE_FILES else name))
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole, in order
