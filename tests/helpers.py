"""What many test modules share: waiting on events, a missing service, and driving one skill.

- A manual clock (:class:`ManualClock`) for an emulator that takes one: time moves only when the
  test says, and :meth:`ManualClock.settle` waits until the emulator's own thread has run a turn.
  A wall clock for the runner (:class:`SteppingWallClock`) whose sleeps only move it on.
- Waiting. A test never sleeps for a fixed time and then asserts: it waits on the event itself (a
  command handle resolved, a state an emulator reports, a row in the store, a line in a log),
  polling it (:func:`wait_until`, :func:`wait_for`, :func:`tick_log_line`). The ceiling :data:`WAIT_S` only keeps a
  broken product from hanging the suite for ever; it is generous because a CI machine may be
  loaded several times over, and reaching it is a failure that says what was awaited.
- A service a test needs that this machine lacks (:func:`unavailable`): skipped with the reason,
  or failed under CI, which installs every one of them (``.ci/run``).
- A finished run on the simulated cell (:func:`finished_run`), for the tests that read one, and a
  good cell file to spoil one thing of (:data:`AIRPLANE_SIM_CELL_YAML`).
- One skill on the simulated cell (:func:`make_context`, :func:`bind`, :func:`tick_until_done`):
  a run context as a session would make it, the node's ports wired as the XML parser wires them,
  ticked on the simulated clock.

Fixtures stay in ``tests/conftest.py``; test modules import from here, never from conftest.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TypeVar

import py_trees
import pytest
from py_trees.common import Status

from cell.devices.clock import WallClock
from cell.devices.fault_rates import FaultRates
from cell.devices.handles import CommandHandle, HandleState
from cell.factory import build_airplane_cell
from cell.tasks import load_cell_config
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.stores.sqlite import TrialStore
from skills.context import SkillContext

if TYPE_CHECKING:
    from cell.runtime.rundir import RunDirectory
    from cell.runtime.runner import RunOutcome

AIRPLANE_SIM_CELL_YAML = """\
name: lab
task: airplane
devices:
  folder: {type: sim_arm, tool: gripper, park: [200, 250, 300]FOLDER}
  presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
  feeder: {type: sim_feeder}
  holders: {type: sim_holder_rack}
  cameras: {type: sim_cameras}
"""
"""A good cell file of the simulated airplane cell; ``FOLDER`` is where a test adds settings of the
folding arm (``.replace("FOLDER", ", speed_mm_s: .nan")``) to make one thing wrong, on line 4."""

ALIAS_BOMB_YAML = "".join(
    f"{name}: &{name} [{', '.join([f'*{before}' if before else '0'] * 9)}]\n"
    for before, name in zip(["", *"abcdef"], "abcdefg", strict=True)
)
"""Seven lines of YAML whose aliases, nine to a level, expand to millions of values."""

CLI = [sys.executable, "-m", "cell.runtime.cli"]
"""``paperbot`` as this interpreter runs it (the venv's, whatever PATH says): the tests' command line."""


def free_port(host: str) -> int:
    """A TCP port on ``host`` that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


WAIT_S = 120.0
"""The ceiling on any wait for an event in a test: only a guard against hanging for ever (a loaded
machine, three CPU burners beside the suite's two workers, slows the slowest waits here to tens of s)."""

POLL_S = 0.005
"""How often a wait looks again (a short poll of the event itself, not a pause before an assert)."""

T = TypeVar("T")


def wait_until(
    predicate: Callable[[], T], what: str = "", timeout_s: float = WAIT_S, poll_s: float = POLL_S
) -> T:
    """Poll ``predicate`` until it returns something true and return that; AssertionError naming ``what`` at the ceiling.

    ``poll_s``: the pause between looks; longer for a predicate that costs the machine something
    (one that opens a database connection each time would otherwise load the very processes it
    waits on).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"still waiting after {timeout_s:g} s for {what or predicate!r}")
        time.sleep(poll_s)


def wait_for(handle: CommandHandle, timeout_s: float = WAIT_S) -> HandleState:
    """Poll ``handle`` until it leaves PENDING and return its state; AssertionError at the ceiling."""
    wait_until(lambda: handle.poll() is not HandleState.PENDING, f"{handle!r} to resolve", timeout_s)
    return handle.state


def tick_log_line(run_dir: Path, proc: subprocess.Popen, **fields: Any) -> dict[str, Any]:
    """The running run's first tick-log line that has ``fields`` (waited for; the run must not end first)."""
    path, offset = run_dir / "ticks.jsonl", [0]

    def found() -> dict[str, Any] | None:
        assert proc.poll() is None, f"the run ended first: {proc.communicate()[1]}"
        if not path.exists():  # the run makes it once its directory is set up
            return None
        with path.open("rb") as log:
            log.seek(offset[0])
            data = log.read()
        whole = data.rfind(b"\n") + 1  # a line still being written is read next time
        offset[0] += whole
        for raw in data[:whole].splitlines():
            line = json.loads(raw) if raw.strip() else {}
            if all(line.get(key) == value for key, value in fields.items()):
                return line
        return None

    return wait_until(found, f"a tick-log line with {fields}")


@contextlib.contextmanager
def killed_if_left(proc: subprocess.Popen) -> Iterator[subprocess.Popen]:
    """``proc``, killed on the way out if it still runs then (a test that failed before it ended)."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


# -- a clock the test moves ---------------------------------------------------------------------------


class ManualClock:
    """An emulator's time base (``clock=...``) that moves only when the test says.

    ``thread`` is the emulator's thread that reads the clock once per turn of its loop (the GRBL
    firmware's ``grbl-firmware``, the xArm emulator's ticker); :meth:`settle` waits until it has
    read the clock twice more, so one whole turn then ran at the clock's time: its timers counted
    down, its holds ended or not, what had arrived was answered. :meth:`running` lets time pass
    while something else waits (the SDK with ``wait=True``), at most as fast as real time.
    """

    def __init__(self, thread: str, start: float = 1000.0) -> None:
        self._now = start
        self._thread = thread
        self._turn_reads = 0
        self._read = threading.Condition()

    def __call__(self) -> float:
        with self._read:
            if threading.current_thread().name == self._thread:
                self._turn_reads += 1
                self._read.notify_all()
            return self._now

    def advance(self, seconds: float) -> None:
        """Move the clock on by ``seconds``."""
        with self._read:
            self._now += seconds

    def advance_to(self, t: float) -> None:
        """Move the clock on to ``t`` (never back: it is a monotonic clock)."""
        with self._read:
            assert t >= self._now, "a monotonic clock does not go back"
            self._now = t

    def settle(self) -> None:
        """Wait until the emulator's thread has run a whole turn at the clock's time."""
        with self._read:
            target = self._turn_reads + 2
            if not self._read.wait_for(lambda: self._turn_reads >= target, WAIT_S):
                raise AssertionError(f"{self._thread} ran no turn at t={self._now:g} within {WAIT_S:g} s")

    @contextlib.contextmanager
    def running(self, step_s: float = 0.005):
        """Within the block, time passes in steps of ``step_s`` a step's real time apart (or later)."""
        stop = threading.Event()

        def run() -> None:
            while not stop.wait(step_s):
                self.advance(step_s)

        thread = threading.Thread(target=run, name="test-clock", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()


class SteppingWallClock(WallClock):
    """A wall clock whose ``sleep`` only moves it on: the runner's waits take no real time."""

    def __init__(self, start: float = 5000.0) -> None:
        self._now = start
        self._lock = threading.Lock()
        self.slept = 0.0

    def now(self) -> float:
        with self._lock:
            return self._now

    def sleep(self, seconds: float) -> None:
        with self._lock:
            self._now += seconds
            self.slept += seconds
        time.sleep(0)  # let the other threads run, as a real sleep does


# -- a service this machine lacks ---------------------------------------------------------------------


def unavailable(reason: str) -> NoReturn:
    """Skip the test for ``reason`` (what is missing and how to install it); fail instead under CI.

    CI (the environment variable ``CI`` set, as ``.ci/run`` runs) installs every service the
    tests start, so there a missing one is a broken setup, not a reason to skip.
    """
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI is set: .ci/run installs it)", pytrace=False)
    pytest.skip(reason)


# -- a finished run ----------------------------------------------------------------------------------


def finished_run(
    run_dir: Path,
    task: str,
    trials: int,
    faults: str | None = None,
    seed: int = 1,
    optimizer: str = "random",
    **options: Any,
) -> tuple[RunDirectory, RunOutcome]:
    """Plan and execute a run of ``task`` on the simulated cell in ``run_dir``: the run and how it ended.

    ``faults`` is ``--faults``' form (``"fold_slip=0.5,camera_miss=0.3"``); ``options`` go on to
    :func:`cell.runtime.session.plan_run`. The random strategy by default: the tests that read a
    run need its trials, not a good design, and it asks at once.
    """
    from cell.runtime.session import execute, plan_run  # the runtime: only for the tests that run one

    run = plan_run(
        task, trials=trials, seed=seed, optimizer=optimizer, faults=faults, run_dir=run_dir, **options
    )
    return run, execute(run)


# -- one skill on the simulated cell ------------------------------------------------------------------

GOOD_DESIGN = {
    "left_fold_mm": 100.0,
    "left_fold_deg": 45.0,
    "right_fold_mm": 100.0,
    "right_fold_deg": 45.0,
    "release_deg": 30.0,
}
"""An airplane5 design that folds and flies on the simulated cell."""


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
    """What ``node`` wrote to its output ``port`` (wired by :func:`bind`)."""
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


# -- a call held on a gate the test opens ------------------------------------------------------------


GATE_S = 30.0
"""A gated call waits this long at most: the stall of a study whose server stopped answering."""

TICKS_WHILE_STALLED = 20
"""How many ticks the test sees go by while the gated call is held before it opens the gate."""


class Gate:
    """A call that blocks, on whichever thread makes it, until the test opens the gate (or GATE_S)."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.opened = threading.Event()
        self.released = threading.Event()  # the held call went on (opened, or at GATE_S)
        self.threads: list[str] = []
        self.held_at: float | None = None

    def hold(self) -> None:
        self.threads.append(threading.current_thread().name)
        self.held_at = time.monotonic()
        self.entered.set()
        self.opened.wait(GATE_S)
        self.released.set()


def gate_once(monkeypatch, owner: type, method: str, gate: Gate) -> None:
    """Make the first call of ``owner.method`` wait on ``gate``, then do what it does."""
    original = getattr(owner, method)

    def gated(self, *args, **kwargs):
        if not gate.entered.is_set():
            gate.hold()
        return original(self, *args, **kwargs)

    monkeypatch.setattr(owner, method, gated)
