"""Each skill on the simulated cell: what it does to the cell, its faults, and pre-emption."""

from __future__ import annotations

import pytest
from py_trees.common import Status

from cell.devices.handles import HandleState
from cell.sim.faults import FaultRates
from optimizer.airplane_geometry import fold_from_crease
from skills import (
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
    Throw,
    TrialsRemaining,
)
from skills.design_ports import Side
from skills.trial import BeginAttempt
from tests.conftest import GOOD_DESIGN, bind, make_context, read_output, tick_until_done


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
    for _ in range(3):
        node.tick_once()
        ctx.cell.clock.advance(0.1)
    assert node.status == Status.RUNNING
    handles = list(node._handles)
    node.stop(Status.INVALID)
    assert handles and all(h.state is HandleState.CANCELLED for h in handles)


def test_propose_design_thinks_off_the_tick_and_commits_before_building(sim):
    ctx, _ = sim
    node = bind(ProposeDesign("propose", ctx))
    status = tick_until_done(node, ctx)
    assert status == Status.SUCCESS
    trial, design = read_output(node, "trial"), read_output(node, "design")
    record = ctx.store.get(trial)
    assert record.state == "proposed" and record.design == design
    assert ctx.space.is_feasible(ctx.space.from_mapping(design))


def test_propose_design_reuses_the_trial_left_in_progress(sim):
    ctx, _ = sim
    trial = ctx.store.propose(GOOD_DESIGN)
    ctx.store.begin_attempt(trial)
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
