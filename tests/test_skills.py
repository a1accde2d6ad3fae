"""Each skill on the simulated cell: what it does to the cell, its faults, and pre-emption."""

from __future__ import annotations

import concurrent.futures
import threading

import numpy as np
import pytest
from py_trees.common import Status

from cell.devices.handles import HandleState
from cell.factory import build_cell
from cell.sheet.airplane_folds import fold_from_crease
from cell.sim.faults import FaultRates
from cell.tasks import TASKS
from optimizer.strategies.random_search import RandomSearch
from skills import (
    AskNextDesign,
    AttachHolder,
    ClearRunway,
    DiscardSheet,
    Fold,
    HomeArms,
    LoadPaper,
    MeasureLanding,
    PressCrease,
    ProposeDesign,
    RecordFailedTrial,
    RecordTrial,
    Tare,
    Throw,
    TrialsRemaining,
)
from skills.design_ports import Side
from skills.trial import BeginAttempt
from tests.helpers import GOOD_DESIGN, bind, make_context, read_output, tick_until_done


def build_plane(ctx, design=GOOD_DESIGN):
    assert tick_until_done(bind(LoadPaper("load", ctx)), ctx) == Status.SUCCESS
    for side in ("left", "right"):
        assert (
            tick_until_done(bind(Fold(f"fold_{side}", ctx), side=Side(side), design=design), ctx)
            == Status.SUCCESS
        )
        assert (
            tick_until_done(bind(PressCrease(f"press_{side}", ctx), side=Side(side), design=design), ctx)
            == Status.SUCCESS
        )
    assert tick_until_done(bind(AttachHolder("holder", ctx)), ctx) == Status.SUCCESS


def test_load_paper_puts_a_sheet_on_the_table_in_about_20_s(sim):
    ctx, world = sim
    start = ctx.clock.now()
    assert tick_until_done(bind(LoadPaper("load", ctx)), ctx) == Status.SUCCESS
    assert world.sheet is not None
    assert 19.9 <= ctx.clock.now() - start <= 20.5


def test_fold_makes_the_crease_the_design_asks_for(sim):
    ctx, world = sim
    tick_until_done(bind(LoadPaper("load", ctx)), ctx)
    node = bind(Fold("fold_left_wing", ctx), side=Side.LEFT, design=GOOD_DESIGN)
    assert tick_until_done(node, ctx) == Status.SUCCESS
    crease = world.sheet.creases["left"]
    fold_mm, fold_deg = fold_from_crease(crease.corner_xy, crease.laid_xy, "left")
    assert fold_mm == pytest.approx(GOOD_DESIGN["left_fold_mm"], abs=1e-6)
    assert fold_deg == pytest.approx(GOOD_DESIGN["left_fold_deg"], abs=1e-6)
    assert not crease.pressed
    assert (
        tick_until_done(bind(PressCrease("press", ctx), side=Side.LEFT, design=GOOD_DESIGN), ctx)
        == Status.SUCCESS
    )
    assert crease.pressed


def test_a_fold_says_which_wing_without_changing_its_class(sim):
    ctx, _ = sim
    tick_until_done(bind(LoadPaper("load", ctx)), ctx)
    node = bind(Fold("fold_right_wing", ctx), side=Side.RIGHT, design=GOOD_DESIGN)
    node.tick_once()
    assert node.feedback_message.startswith("folding right wing: ")
    assert tick_until_done(node, ctx) == Status.SUCCESS
    assert node.feedback_message == "folding right wing: done"
    assert Fold.ACTION == "folding" and PressCrease.ACTION == "pressing"


def test_full_build_throw_and_measure_records_the_flight(sim, tmp_path):
    ctx, world = sim
    ctx.artifacts_dir = tmp_path / "trials"
    assert tick_until_done(bind(ClearRunway("clear", ctx)), ctx) == Status.SUCCESS  # the cameras' background
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    build_plane(ctx)
    assert world.plane_ready() is None and world.sheet.holder_attached
    assert tick_until_done(bind(Throw("throw", ctx), design=GOOD_DESIGN), ctx) == Status.SUCCESS
    assert world.sheet is None and len(world.flights) == 1
    measure = bind(MeasureLanding("measure", ctx), trial=trial)
    assert tick_until_done(measure, ctx) == Status.SUCCESS
    distance = read_output(measure, "distance_m")
    assert distance == pytest.approx(world.flights[0].distance_m, abs=0.01)  # measured in the frames
    assert ctx.store.get(trial).state == "measured"
    saved = sorted(p.name for p in (ctx.artifacts_dir / f"{trial:04d}").iterdir())
    assert saved == ["landing_far.jpg", "landing_far_mask.png", "landing_near.jpg", "landing_near_mask.png"]
    assert tick_until_done(bind(RecordTrial("record", ctx), trial=trial), ctx) == Status.SUCCESS
    assert ctx.store.get(trial).state == "completed"
    assert ctx.optimizer.n_observations == 1 and ctx.optimizer.rewards[0] == pytest.approx(distance)


def test_a_misfeed_fails_load_paper_and_is_recorded_as_a_fault(tmp_path):
    ctx, world = make_context(tmp_path, FaultRates(misfeed=1.0))
    assert tick_until_done(bind(LoadPaper("load", ctx)), ctx) == Status.FAILURE
    assert world.sheet is None
    assert ctx.last_fault.kind == "misfeed"
    assert [e["detail"]["kind"] for e in ctx.store.events() if e["state"] == "fault"] == ["misfeed"]


def test_a_slipped_fold_spoils_the_sheet_and_discard_sheet_removes_it(tmp_path):
    ctx, world = make_context(tmp_path, FaultRates(fold_slip=1.0))
    tick_until_done(bind(LoadPaper("load", ctx)), ctx)
    assert tick_until_done(bind(Fold("fold", ctx), side=Side.LEFT, design=GOOD_DESIGN), ctx) == Status.FAILURE
    assert ctx.last_fault.kind == "fold_slip" and world.sheet.spoiled
    assert tick_until_done(bind(HomeArms("home", ctx)), ctx) == Status.SUCCESS
    discard = bind(DiscardSheet("discard", ctx))
    assert tick_until_done(discard, ctx) == Status.SUCCESS
    assert world.sheet is None and world.discarded_sheets == 1
    assert discard.feedback_message == "sheet discarded"
    again = bind(DiscardSheet("discard_again", ctx))
    assert tick_until_done(again, ctx) == Status.SUCCESS and again.feedback_message == "no sheet on the table"


def _steps_said(node, ctx) -> list[str]:
    """The ``k/n label`` of each step ``node``'s feedback went through, ticked to its end."""
    said: list[str] = []
    while node.status in (Status.INVALID, Status.RUNNING):
        node.tick_once()
        step = node.feedback_message.partition(": ")[2].rpartition(" (")[0]
        if step and step[0].isdigit() and step not in said:
            said.append(step)
        concurrent.futures.wait(ctx.cell.clock.held_work(), timeout=0.1)
        ctx.cell.clock.advance(0.1)
    return said


@pytest.mark.parametrize("sheet", [True, False])
def test_discard_sheet_numbers_only_the_steps_it_runs(sim, sheet):
    ctx, world = sim
    if sheet:
        tick_until_done(bind(LoadPaper("load", ctx)), ctx)
    discard = bind(DiscardSheet("discard", ctx))
    said = _steps_said(discard, ctx)
    assert discard.status == Status.SUCCESS and world.sheet is None
    assert said[4] == "5/8 suction on"  # the cup tries: until then the script is planned as carrying
    if sheet:
        assert said[5:] == ["6/8 lift the sheet", "7/8 carry to the bin", "8/8 suction off"]
    else:  # nothing found: the carrying steps are skipped, the conditional two run instead
        assert said[5:] == ["6/7 suction off", "7/7 lift clear"]


def test_a_lost_holder_fails_attach_holder_and_uses_up_a_holder(tmp_path):
    ctx, world = make_context(tmp_path, FaultRates(holder_miss=1.0))
    before = ctx.cell.holders.holders_left
    assert tick_until_done(bind(AttachHolder("holder", ctx)), ctx) == Status.FAILURE
    assert ctx.last_fault.kind == "holder_miss"
    assert ctx.cell.holders.holders_left == before - 1


def test_a_camera_miss_is_a_fault_not_a_reward(tmp_path):
    ctx, world = make_context(tmp_path, FaultRates(camera_miss=1.0))
    assert tick_until_done(bind(ClearRunway("clear", ctx)), ctx) == Status.SUCCESS
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    build_plane(ctx)
    tick_until_done(bind(Throw("throw", ctx), design=GOOD_DESIGN), ctx)
    assert tick_until_done(bind(MeasureLanding("measure", ctx), trial=trial), ctx) == Status.FAILURE
    assert ctx.last_fault.kind == "camera_miss" and "larger than a plane" in ctx.last_fault.message
    assert ctx.store.get(trial).state == "building" and ctx.store.get(trial).reward is None


def test_clear_runway_makes_the_last_plane_background(sim):
    ctx, world = sim
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    build_plane(ctx)
    tick_until_done(bind(Throw("throw", ctx), design=GOOD_DESIGN), ctx)
    ctx.cell.clock.advance(10.0)
    assert tick_until_done(bind(ClearRunway("clear", ctx)), ctx) == Status.SUCCESS
    assert tick_until_done(bind(MeasureLanding("measure", ctx), trial=trial), ctx) == Status.FAILURE
    assert "no plane found" in ctx.last_fault.message  # the plane was picked up with the runway cleared


def test_a_measurement_needs_a_background_first(sim):
    ctx, world = sim
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    build_plane(ctx)
    tick_until_done(bind(Throw("throw", ctx), design=GOOD_DESIGN), ctx)
    assert tick_until_done(bind(MeasureLanding("measure", ctx), trial=trial), ctx) == Status.FAILURE
    assert "no background taken yet" in ctx.last_fault.message


def test_an_arm_error_needs_home_arms_to_clear(tmp_path):
    ctx, world = make_context(tmp_path, FaultRates(arm_error=1.0))
    tick_until_done(bind(LoadPaper("load", ctx)), ctx)
    assert tick_until_done(bind(Fold("fold", ctx), side=Side.LEFT, design=GOOD_DESIGN), ctx) == Status.FAILURE
    assert ctx.last_fault.kind == "arm_error" and ctx.cell.folder.error_code != 0
    assert tick_until_done(bind(HomeArms("home", ctx)), ctx) == Status.SUCCESS
    assert ctx.cell.folder.error_code == 0 and ctx.cell.folder.pose == ctx.cell.folder.park


def test_terminate_invalid_halts_the_running_motion(sim):
    ctx, world = sim
    tick_until_done(bind(LoadPaper("load", ctx)), ctx)
    node = bind(Fold("fold", ctx), side=Side.LEFT, design=GOOD_DESIGN)
    for _ in range(1000):  # until the script passed its check (off the tick) and a motion is under way
        node.tick_once()
        if node._handles:
            break
        concurrent.futures.wait(ctx.cell.clock.held_work())
        ctx.cell.clock.advance(0.1)
    assert node.status == Status.RUNNING
    handles = list(node._handles)
    node.stop(Status.INVALID)
    assert handles and all(h.state is HandleState.CANCELLED for h in handles)


GATE_DEADLINE_S = 20.0
"""How long a gated ask waits for the test to open its gate (only a broken, synchronous ask waits that long)."""


class GatedAsks(RandomSearch):
    """Random search whose asks block, wherever they run, until the test opens the gate.

    An ask made on the tick thread would block the tick (until the deadline, after which it
    answers anyway, so that a broken implementation fails the test rather than hanging it).
    """

    def __init__(self, space) -> None:
        super().__init__(space, seed=0)
        self.started = threading.Event()  # an ask is thinking
        self.gate = threading.Event()
        self.threads: list[str] = []
        self.answers: list[np.ndarray] = []

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        self.threads.append(threading.current_thread().name)
        self.started.set()
        self.gate.wait(timeout=GATE_DEADLINE_S)
        return super()._propose(rng)

    def ask(self) -> np.ndarray:
        z = super().ask()
        self.answers.append(z.copy())
        return z


@pytest.fixture
def gated(sim):
    """The sim context with a :class:`GatedAsks` strategy; its gate is opened at the end whatever happened."""
    ctx, world = sim
    strategy = GatedAsks(ctx.space)
    ctx.optimizer = strategy
    yield ctx, strategy
    strategy.gate.set()  # so that the context's worker can shut down


def wait_for_answer(ctx) -> None:
    """Wait (with a deadline) until the pending ask has answered."""
    done, _ = concurrent.futures.wait([ctx.design_future], timeout=GATE_DEADLINE_S)
    assert done, "the released ask did not answer"


def test_propose_design_thinks_off_the_tick_and_commits_before_building(gated):
    ctx, strategy = gated
    node = bind(ProposeDesign("propose", ctx))
    node.tick_once()
    assert node.status == Status.RUNNING  # the tick came back while the ask blocks
    assert strategy.started.wait(timeout=GATE_DEADLINE_S), "no ask started"
    assert strategy.threads[0].startswith("optimizer")  # on the context's worker, not the tick's thread
    for _ in range(3):  # the tree keeps ticking while the strategy thinks
        ctx.cell.clock.advance(0.1)
        node.tick_once()
        assert node.status == Status.RUNNING
        assert node.feedback_message == "thinking over 0 observations"
    assert ctx.store.counts()["proposed"] == 0  # nothing is committed before the answer
    strategy.gate.set()
    wait_for_answer(ctx)
    assert tick_until_done(node, ctx) == Status.SUCCESS
    trial, design = read_output(node, "trial"), read_output(node, "design")
    assert len(strategy.answers) == 1 and design == ctx.space.as_dict(strategy.answers[0])
    record = ctx.store.get(trial)
    assert record.state == "proposed" and record.design == design
    assert ctx.space.is_feasible(ctx.space.from_mapping(design))
    assert ctx.design_future is None


def test_ask_next_design_thinks_while_the_cell_resets_and_propose_design_takes_its_answer(gated):
    ctx, strategy = gated
    think_ahead = bind(AskNextDesign("think_ahead", ctx))
    think_ahead.tick_once()
    assert think_ahead.status == Status.SUCCESS  # at once, while the ask still blocks
    assert strategy.started.wait(timeout=GATE_DEADLINE_S), "no ask started"
    assert strategy.threads == [strategy.threads[0]] and strategy.threads[0].startswith("optimizer")
    pending = ctx.design_future
    assert pending is not None and not pending.done()
    # the cell resets (the tree's reset_cell) while the ask is thinking
    assert tick_until_done(bind(ClearRunway("clear_runway_after", ctx)), ctx) == Status.SUCCESS
    assert tick_until_done(bind(HomeArms("park_arms_after", ctx)), ctx) == Status.SUCCESS
    assert not pending.done()
    again = bind(AskNextDesign("think_ahead_again", ctx))
    assert tick_until_done(again, ctx) == Status.SUCCESS and again.feedback_message == "already thinking"
    assert ctx.design_future is pending
    strategy.gate.set()
    wait_for_answer(ctx)
    propose = bind(ProposeDesign("propose", ctx))
    propose.tick_once()
    assert propose.feedback_message == "committing the proposal"  # the answer was there: no second ask
    assert tick_until_done(propose, ctx) == Status.SUCCESS
    assert len(strategy.threads) == 1 and len(strategy.answers) == 1
    design = read_output(propose, "design")
    assert design == ctx.space.as_dict(strategy.answers[0])
    assert ctx.store.get(read_output(propose, "trial")).design == design
    assert ctx.design_future is None


def test_ask_next_design_does_not_ask_when_no_trial_remains(gated):
    ctx, strategy = gated
    ctx.trials_planned = 1
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    ctx.store.mark_measured(trial, 1.0, {})
    ctx.store.complete(trial)
    ctx.store_worker.refresh()  # changed beside the store's worker: the tick's view reads it again
    node = bind(AskNextDesign("think_ahead", ctx))
    assert tick_until_done(node, ctx) == Status.SUCCESS
    assert node.feedback_message == "no trial left to think about"
    assert ctx.design_future is None and strategy.threads == []


def test_propose_design_reuses_the_trial_left_in_progress(sim):
    ctx, _ = sim
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
    ctx.store_worker.refresh()
    node = bind(ProposeDesign("propose", ctx))
    assert tick_until_done(node, ctx) == Status.SUCCESS
    assert read_output(node, "trial") == trial and read_output(node, "design") == GOOD_DESIGN
    assert ctx.store.counts()["proposed"] == 0


def test_record_failed_trial_stops_the_run_after_too_many_in_a_row(sim):
    ctx, _ = sim
    ctx.max_consecutive_failures = 2
    for expected in (Status.SUCCESS, Status.FAILURE):
        trial = ctx.store.propose(GOOD_DESIGN)
        ctx.store.begin_attempt(trial)
        assert tick_until_done(bind(RecordFailedTrial(f"fail{trial}", ctx), trial=trial), ctx) == expected
        assert ctx.store.get(trial).state == "failed"
    assert "2 trials failed in a row" in ctx.abort_reason


def test_begin_attempt_counts_and_trials_remaining_compares_with_the_plan(sim):
    ctx, _ = sim
    ctx.trials_planned = 1
    trial = ctx.store.propose(GOOD_DESIGN)
    for n in (1, 2):
        assert tick_until_done(bind(BeginAttempt(f"begin{n}", ctx), trial=trial), ctx) == Status.SUCCESS
    assert ctx.store.get(trial).attempts == 2
    assert tick_until_done(bind(TrialsRemaining("remaining", ctx)), ctx) == Status.SUCCESS
    ctx.store.mark_measured(trial, 1.0, {})
    ctx.store.complete(trial)
    ctx.store_worker.refresh()
    assert tick_until_done(bind(TrialsRemaining("remaining2", ctx)), ctx) == Status.FAILURE


def test_motion_outside_the_workspace_is_refused_before_moving(sim):
    ctx, _ = sim
    from cell.devices.interfaces import Pose

    arm = ctx.cell.folder
    before = arm.pose
    handle = arm.move_to(Pose(2000.0, 0.0, 100.0))
    assert handle.poll() is HandleState.FAILED and handle.fault.kind == "safety"
    assert "outside the workspace" in handle.fault.message and arm.pose == before


def test_an_empty_paper_tray_pauses_the_run_for_a_person(sim):
    from cell.devices.handles import DeviceFault

    ctx, _ = sim
    ctx.record_fault(DeviceFault("misfeed", "feeder", "no sheet reached the table"), "load_paper")
    assert ctx.stop_request is None  # a misfeed is the tree's to recover
    ctx.record_fault(
        DeviceFault("paper_out", "feeder", "media-empty: a person must refill the tray"), "load_paper"
    )
    assert ctx.stop_request.startswith("paper_out on feeder (load_paper)")
    assert ctx.stop_request.endswith("refill the paper tray")


def test_catch_up_tells_and_decodes_only_the_trials_the_optimizer_was_not_told(tmp_path, monkeypatch):
    ctx, _world = make_context(tmp_path, trials=60)
    store = ctx.store
    for i in range(50):
        trial = store.propose(dict(GOOD_DESIGN, release_deg=20.0 + i % 10))
        store.begin_attempt(trial)
        store.mark_measured(trial, float(i), {})
        store.complete(trial)
        if i != 17:  # one completed trial whose tell was lost, as a dropped connection leaves it
            ctx.told.add(trial)
    decoded = []
    record = store._record
    monkeypatch.setattr(store, "_record", lambda row: decoded.append(row) or record(row))
    assert ctx.catch_up() == 1
    assert len(decoded) == 1  # the one record read: an ask's cost does not grow with the store
    assert 18 in ctx.told and ctx.optimizer.n_observations == 1
    assert ctx.catch_up() == 0


def test_a_skill_without_ports_inherits_read_only_empty_ones():
    assert dict(LoadPaper.input_ports()) == {} and dict(LoadPaper.output_ports()) == {}
    assert LoadPaper.INPUT_PORTS is HomeArms.INPUT_PORTS  # one shared mapping...
    with pytest.raises(TypeError):
        LoadPaper.INPUT_PORTS["sheet"] = None  # type: ignore[index]  # ...that no skill can change for all


def test_a_skill_of_one_task_refuses_the_other_tasks_cell(sim):
    ctx, _ = sim
    with pytest.raises(TypeError, match="tare: this skill needs the gripper cell, not AirplaneCell"):
        bind(Tare("tare", ctx)).tick_once()
    ctx.cell = build_cell(TASKS["gripper"].sim_config(), seed=0)
    with pytest.raises(TypeError, match="load: this skill needs the airplane cell, not GripperCell"):
        bind(LoadPaper("load", ctx)).tick_once()
