"""The tick never waits on the store, a file or a device, and a second signal halts the arms at once.

Each test holds one thing on a gate it opens itself (a store call, the trial files' worker, a call
on the tick thread that stopped answering) and waits on the events that show the rest went on:
ticks counted while the gate was closed, the stop frames in the xArm emulators' command records.
No test sleeps before it asserts or bounds a wall time; each gate has a deadline only so that a
broken controller fails the test instead of hanging it.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from cell.runtime.session import execute, plan_run
from cell.runtime.status import run_status
from cell.runtime.stop_signals import StopSignals
from cell.vision.landing import LandingMeasurement
from optimizer.stores.sqlite import TrialStore
from tests.helpers import GATE_S, TICKS_WHILE_STALLED, Gate, gate_once
from tests.test_real_cell import quick_cell


class TickCounter:
    """``on_tick``: counts the ticks that begin while ``gate`` holds its call, and opens it after enough.

    Only while the call is really held: a call let go at :data:`GATE_S` (the gate never opened,
    because the ticks did not come) ends the count, so ticks after it do not pass for ticks beside it.
    """

    def __init__(self, gate: Gate) -> None:
        self.gate = gate
        self.while_held = 0

    def __call__(self, _ctx, _tick: int) -> None:
        if self.gate.entered.is_set() and not self.gate.released.is_set() and not self.gate.opened.is_set():
            self.while_held += 1
            if self.while_held >= TICKS_WHILE_STALLED:
                self.gate.opened.set()


def _sim_run(tmp_path, task: str = "airplane", trials: int = 2):
    return plan_run(task, trials=trials, optimizer="random", seed=4, run_dir=tmp_path / "run")


def test_a_store_call_held_30_s_does_not_hold_the_tick(tmp_path, monkeypatch):
    gate = Gate()
    gate_once(monkeypatch, TrialStore, "mark_measured", gate)  # the first measurement's commit stalls
    counter = TickCounter(gate)
    outcome = execute(_sim_run(tmp_path), on_tick=counter)
    assert outcome.state == "completed", outcome.reason
    assert gate.threads == ["trial-store"]  # the store's own worker made the call, not the tick
    assert counter.while_held >= TICKS_WHILE_STALLED  # the tree went on ticking meanwhile
    store = TrialStore(tmp_path / "run" / "trials.sqlite")
    try:
        assert [r.state for r in store.trials()] == ["completed", "completed"]  # and nothing was lost
    finally:
        store.close()


def test_a_hung_file_worker_does_not_hold_the_tick(tmp_path, monkeypatch):
    gate = Gate()
    gate_once(monkeypatch, LandingMeasurement, "save", gate)  # the first trial's images hang
    counter = TickCounter(gate)
    outcome = execute(_sim_run(tmp_path), on_tick=counter)
    assert outcome.state == "completed", outcome.reason
    assert gate.threads == ["trial-files"]
    assert counter.while_held >= TICKS_WHILE_STALLED
    assert (tmp_path / "run" / "trials" / "0001").is_dir()  # saved once the worker went on


def test_the_cut_pattern_is_written_off_the_tick(tmp_path, monkeypatch):
    import skills.cutting

    gate = Gate()
    original = skills.cutting.save_cut_pattern

    def gated(folder, design):
        if not gate.entered.is_set():
            gate.hold()
        original(folder, design)

    monkeypatch.setattr(skills.cutting, "save_cut_pattern", gated)
    counter = TickCounter(gate)
    outcome = execute(_sim_run(tmp_path, task="gripper", trials=1), on_tick=counter)
    assert outcome.state == "completed", outcome.reason
    assert gate.threads == ["trial-files"] and counter.while_held >= TICKS_WHILE_STALLED
    assert (tmp_path / "run" / "trials" / "0001" / "cut.svg").is_file()


def _stops(emulator) -> list:
    return [c for c in emulator.commands if c.name == "SET_STATE" and tuple(c.params)[:1] == (4,)]


@pytest.mark.parametrize("second", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_second_signal_halts_the_arms_while_the_tick_thread_is_stuck(
    tmp_path, monkeypatch, xarm_emulator, second
):
    """A call on the tick thread that stopped answering (here: the tick's progress hook) cannot keep
    the second signal from the arms: the emulators receive the stop while that call still hangs."""
    folder = xarm_emulator(time_scale=4.0)
    presser = xarm_emulator(time_scale=4.0)
    cell_file = quick_cell(tmp_path, folder.host, presser.host)
    run = plan_run(
        "airplane", cell=str(cell_file), trials=1, optimizer="random", seed=1, run_dir=tmp_path / "run"
    )
    stuck = Gate()
    seen: dict[str, float] = {}
    first_counted = threading.Event()
    received = StopSignals.received

    def counted(self, signum: int) -> None:
        received(self, signum)
        first_counted.set()

    monkeypatch.setattr(StopSignals, "received", counted)

    def on_tick(ctx, _tick: int) -> None:
        moving = any(c.name == "MOVE_LINE" for c in folder.commands)
        if moving and not stuck.entered.is_set():
            stuck.hold()  # the tick thread is stuck here until the test lets it go

    def signaller() -> None:
        assert stuck.entered.wait(GATE_S), "the tick never got stuck"
        stops_before = len(_stops(folder)), len(_stops(presser))
        os.kill(os.getpid(), signal.SIGINT)
        # two like signals pending together are one (POSIX does not queue them): a person's second
        # Ctrl-C comes after the first was taken, so the second is sent once the first is counted
        assert first_counted.wait(GATE_S), "the first signal was never counted"
        os.kill(os.getpid(), second)
        seen["signalled"] = time.monotonic()
        deadline = time.monotonic() + GATE_S
        while time.monotonic() < deadline and not (
            len(_stops(folder)) > stops_before[0] and len(_stops(presser)) > stops_before[1]
        ):
            folder.snapshot()  # the record is read under the emulator's lock: wait on it, not a sleep
            time.sleep(0.01)
        both = len(_stops(folder)) > stops_before[0] and len(_stops(presser)) > stops_before[1]
        seen["stopped_while_stuck"] = float(both and not stuck.opened.is_set())
        stuck.opened.set()

    thread = threading.Thread(target=signaller, name="signaller")
    thread.start()
    try:
        outcome = execute(run, on_tick=on_tick)
    finally:
        stuck.opened.set()
        thread.join()
    assert seen.get("stopped_while_stuck") == 1.0, "the stop did not reach both arms while the tick was stuck"
    assert _stops(folder) and _stops(presser)
    assert outcome.state == "paused"
    assert outcome.reason == f"halted at once by a second {signal.Signals(second).name}"
    assert run_status(run)["state"] == "paused"


def test_an_arm_that_stops_answering_holds_neither_the_tick_nor_the_other_arms_halt(
    tmp_path, monkeypatch, xarm_emulator
):
    """The folding arm's controller goes silent mid-move (frames lost both ways, sockets open): the
    tree goes on ticking, and a second SIGINT still reaches the pressing arm at once."""
    folder = xarm_emulator(time_scale=4.0)
    presser = xarm_emulator(time_scale=4.0)
    cell_file = quick_cell(tmp_path, folder.host, presser.host)
    run = plan_run(
        "airplane", cell=str(cell_file), trials=1, optimizer="random", seed=1, run_dir=tmp_path / "run"
    )
    first_counted, second_counted = threading.Event(), threading.Event()
    received = StopSignals.received

    def counted(self, signum: int) -> None:
        received(self, signum)
        (first_counted if self.count == 1 else second_counted).set()

    monkeypatch.setattr(StopSignals, "received", counted)
    ticks_while_silent = 0
    silent = threading.Event()

    def on_tick(_ctx, _tick: int) -> None:
        nonlocal ticks_while_silent
        if not silent.is_set() and any(c.name == "MOVE_LINE" for c in folder.commands):
            folder.go_silent()
            silent.set()
        elif silent.is_set():
            ticks_while_silent += 1
            if ticks_while_silent == TICKS_WHILE_STALLED:
                signaller.start()

    def signal_twice() -> None:
        os.kill(os.getpid(), signal.SIGINT)
        assert first_counted.wait(GATE_S), "the first signal was never counted"
        stops_before = len(_stops(presser))
        os.kill(os.getpid(), signal.SIGINT)
        assert second_counted.wait(GATE_S)
        deadline = time.monotonic() + GATE_S
        while time.monotonic() < deadline and len(_stops(presser)) <= stops_before:
            time.sleep(0.01)  # polls the emulator's record: the event itself, up to a deadline

    signaller = threading.Thread(target=signal_twice, name="signaller")
    try:
        outcome = execute(run, on_tick=on_tick)
    finally:
        folder.answer_again()
        if signaller.ident is not None:  # started
            signaller.join()
    assert ticks_while_silent >= TICKS_WHILE_STALLED  # the silent controller held no tick
    assert _stops(presser), "the pressing arm never received the stop"
    assert outcome.state == "paused"
    assert outcome.reason == "halted at once by a second SIGINT"
