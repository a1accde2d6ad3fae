"""Shared fixtures (a simulated airplane cell with a run context), the markers' wiring and the test order.

Helpers that tests import live in :mod:`tests.helpers`; this file holds only what pytest itself
reads: fixtures, hooks and the ``--random-order`` option.
"""

from __future__ import annotations

import os
import random
import subprocess

import py_trees
import pytest
import torch

import cell.emulators.xarm.pytest_plugin as xarm_plugin
from cell.drivers.xarm_sdk_import import prepare_sdk_import
from tests.helpers import WAIT_S, make_context, unavailable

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

# A study's connection gives up after 10 s by default (optimizer.stores.postgres_connection); the test servers
# answer on loopback, and only a machine loaded many times over makes them slower than that, so the
# tests and the cells they start wait for a connection up to the suite's ceiling instead (libpq's own
# variable, which the product leaves to the user when it is set).
os.environ.setdefault("PGCONNECT_TIMEOUT", str(int(WAIT_S)))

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


@pytest.fixture(autouse=True)
def _fresh_blackboard():
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture
def sim(tmp_path):
    ctx, world = make_context(tmp_path)
    yield ctx, world
    ctx.close()


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs, to fill up (mounting needs root: skipped with the reason elsewhere, failed under CI)."""
    mount_point = tmp_path / "small"
    mount_point.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount_point)], capture_output=True, text=True
    )
    if mounted.returncode != 0:
        unavailable(f"cannot mount a small tmpfs to fill up: {mounted.stderr.strip()}")
    yield mount_point
    subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


#: Markers the tests get from the fixtures they use: what each needs from the machine, so that
#: ``-m "not postgres"`` leaves those out and the reasons of a skip are grouped by what is missing.
#: (Modules whose every test needs a service say so themselves, with ``pytestmark``.)
SERVICE_OF_FIXTURE = {
    "xarm_emulator": "port502",
    "server": "postgres",
    "study": "postgres",
    "start_printer": "ippeveprinter",
    "small_disk": "tmpfs",
    "browser_off_machine": "netns",
}


def _slow_seconds(item: pytest.Item) -> float:
    marker = item.get_closest_marker("slow")
    return float(marker.kwargs.get("seconds", marker.args[0] if marker.args else 1.0)) if marker else 0.0


@pytest.hookimpl(tryfirst=True)  # before ``-m`` selects: the markers below count for it
def pytest_collection_modifyitems(config, items):
    """Mark each test with the services its fixtures need; under pytest-xdist, group and order the files.

    Under ``--dist loadgroup --no-loadscope-reorder`` each file is one group (a file's tests share
    its loopback addresses and module fixtures), the files marked ``device_emulators`` are one
    group together, run first, then the ``slow`` files, longest first; the many short files even
    out the end. ``--random-order SEED`` shuffles the files and the tests in each file instead
    (the groups stay whole).
    """
    for item in items:
        for fixture, marker in SERVICE_OF_FIXTURE.items():
            if fixture in getattr(item, "fixturenames", ()):
                item.add_marker(marker)
    seed = config.getoption("random_order")
    if seed is not None:
        _shuffle(items, seed)
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    for item in items:
        group = "device-emulators" if item.get_closest_marker("device_emulators") else item.path.name
        item.add_marker(pytest.mark.xdist_group(group))
    if seed is None:
        items.sort(key=lambda item: (not item.get_closest_marker("device_emulators"), -_slow_seconds(item)))


def _shuffle(items: list[pytest.Item], seed: int) -> None:
    """Shuffle the files, and the tests in each file, reproducibly from ``seed`` (as pytest-randomly does)."""
    rng = random.Random(seed)
    by_file: dict[str, list[pytest.Item]] = {}
    for item in items:
        by_file.setdefault(str(item.path), []).append(item)
    files = list(by_file.values())
    rng.shuffle(files)
    for tests in files:
        rng.shuffle(tests)
    items[:] = [item for tests in files for item in tests]


def pytest_addoption(parser):
    parser.addoption(
        "--random-order",
        type=int,
        default=None,
        metavar="SEED",
        help="run the test files, and the tests in each, in an order shuffled from SEED "
        "(tests/benchmarks/stress_suite.py uses it to find tests that depend on the order)",
    )


def pytest_report_header(config):
    seed = config.getoption("random_order")
    return f"random order: seed {seed}" if seed is not None else None
