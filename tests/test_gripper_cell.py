"""The gripper cell on the simulated cell: its skills, their faults, and whole runs."""

from __future__ import annotations

import numpy as np
import pytest
from py_trees.common import Status

from cell.factory import build_gripper_cell
from cell.runtime.session import PlanError, execute, plan_run
from cell.signals.grip_force import grip_force
from cell.sim.faults import FaultRates
from cell.tasks import load_cell_config
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.stores.sqlite import TrialStore
from skills import Cut, DiscardCutSheet, GraspCorners, MeasureForce, PickSheet, PlaceOnFixture, PullTest, Tare
from skills.context import SkillContext
from tests.helpers import bind, read_output, tick_until_done

pytestmark = pytest.mark.slow(seconds=45)

DESIGN = {
    "side_cut_offset_mm": 18.0,
    "central_cut_length_mm": 25.0,
    "side_cut_length_mm": 18.0,
    "central_gap_mm": 36.0,
}


def gripper_context(tmp_path, faults: FaultRates | None = None, size_cm: float = 5.0):
    config = load_cell_config("sim", "gripper")
    if faults is not None:
        config = config.model_copy(update={"faults": faults})
    cell, world = build_gripper_cell(config, seed=1, object_size_cm=size_cm)
    space = get_space("gripper4")
    store = TrialStore(tmp_path / f"trials-{size_cm}.sqlite")
    ctx = SkillContext(
        cell, make_optimizer("random", space, seed=1), space, "gripper4", store, trials_planned=3
    )
    return ctx, world


def cut_and_place(ctx):
    assert tick_until_done(bind(Cut("cut", ctx), design=DESIGN), ctx) == Status.SUCCESS
    assert tick_until_done(bind(PickSheet("pick", ctx)), ctx) == Status.SUCCESS
    assert tick_until_done(bind(PlaceOnFixture("place", ctx)), ctx) == Status.SUCCESS
    assert tick_until_done(bind(GraspCorners("grasp", ctx)), ctx) == Status.SUCCESS


def pull(ctx):
    assert tick_until_done(bind(Tare("tare", ctx)), ctx) == Status.SUCCESS
    node = bind(PullTest("pull", ctx))
    status = tick_until_done(node, ctx)
    return status, (read_output(node, "traces") if status == Status.SUCCESS else None)


def test_cut_place_grasp_pull_and_measure(tmp_path):
    ctx, world = gripper_context(tmp_path)
    trial = ctx.store.propose(DESIGN)
    ctx.store.begin_attempt(trial)
    cut_and_place(ctx)
    assert world.sheet.location == "fixture" and len(world.sheet.corners_held) == 2
    status, traces = pull(ctx)
    assert status == Status.SUCCESS
    assert traces["left_n"].shape == (240,) and traces["right_n"].shape == (240,)
    measure = bind(MeasureForce("measure", ctx), traces=traces, trial=trial)
    assert tick_until_done(measure, ctx) == Status.SUCCESS
    force = read_output(measure, "force_n")
    assert force == pytest.approx(grip_force(traces["left_n"], traces["right_n"]).force_n)
    assert force > 0.1, "this design grips the 5 cm object"
    assert ctx.store.get(trial).reward == pytest.approx(force)


def test_the_object_on_the_fixture_changes_the_force(tmp_path):
    forces = {}
    for size in (1.5, 8.0):
        ctx, world = gripper_context(tmp_path, size_cm=size)
        cut_and_place(ctx)
        _, traces = pull(ctx)
        forces[size] = grip_force(traces["left_n"], traces["right_n"]).force_n
    assert forces[1.5] != pytest.approx(forces[8.0], abs=0.05)


def test_a_failed_cut_leaves_a_torn_sheet_that_discard_bins(tmp_path):
    ctx, world = gripper_context(tmp_path, FaultRates(cut_fail=1.0))
    assert tick_until_done(bind(Cut("cut", ctx), design=DESIGN), ctx) == Status.FAILURE
    assert ctx.last_fault.kind == "cut_failed" and world.sheet.spoiled
    discard = bind(DiscardCutSheet("discard", ctx))
    assert tick_until_done(discard, ctx) == Status.SUCCESS
    assert world.sheet is None and world.discarded == 1 and "from the mat" in discard.feedback_message


def test_a_sheet_dropped_while_carried_fails_the_skill_and_lies_on_the_floor(tmp_path):
    ctx, world = gripper_context(tmp_path, FaultRates(sheet_drop=1.0))
    tick_until_done(bind(Cut("cut", ctx), design=DESIGN), ctx)
    assert tick_until_done(bind(PickSheet("pick", ctx)), ctx) == Status.FAILURE  # dropped as it was lifted
    assert ctx.last_fault.kind == "sheet_drop" and world.sheet.location == "floor"
    discard = bind(DiscardCutSheet("discard", ctx))
    assert (
        tick_until_done(discard, ctx) == Status.SUCCESS and discard.feedback_message == "no sheet to discard"
    )


def test_a_load_cell_timeout_fails_the_pull_and_a_repeat_measures(tmp_path):
    ctx, world = gripper_context(tmp_path, FaultRates(loadcell_timeout=1.0))
    cut_and_place(ctx)
    status, _ = pull(ctx)
    assert status == Status.FAILURE and ctx.last_fault.kind == "loadcell_timeout"
    ctx.cell.load_cells.faults.rates = FaultRates()  # the stream comes back
    status, traces = pull(ctx)
    assert status == Status.SUCCESS and np.max(traces["left_n"]) > 0.05


def test_a_gripper_run_of_100_trials_with_faults_completes(tmp_path):
    run = plan_run("gripper", trials=100, seed=4, optimizer="random", faults="0.1", run_dir=tmp_path / "run")
    assert run.read()["space"] == "gripper4" and run.read()["cell"]["object_size_cm"] == 5.0
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    store = TrialStore(run.store_file)
    assert store.counts()["completed"] == 100
    assert (run.path / "trials" / "0001" / "cut.svg").read_text().startswith("<")
    assert (run.path / "trials" / "0100" / "cut.png").stat().st_size > 0
    kinds = {e["detail"]["kind"] for e in store.events() if e["state"] == "fault"}
    assert {"cut_failed", "sheet_drop", "loadcell_timeout"} <= kinds
    for trial in store.trials("completed"):
        measured = [e for e in store.events(trial.trial) if e["state"] == "measured"][-1]
        assert measured["detail"]["force_n"] == trial.reward


def test_object_size_is_for_the_gripper_and_spaces_belong_to_their_task(tmp_path):
    run = plan_run("gripper", trials=1, optimizer="random", object_size_cm=8.0, run_dir=tmp_path / "g")
    assert run.read()["cell"]["object_size_cm"] == 8.0
    with pytest.raises(PlanError, match="--object-size is for the gripper"):
        plan_run("airplane", trials=1, optimizer="random", object_size_cm=8.0, run_dir=tmp_path / "a")
    with pytest.raises(PlanError, match="not a space of the gripper task"):
        plan_run("gripper", trials=1, optimizer="random", space="airplane5", run_dir=tmp_path / "b")


def test_fixed_re_measures_the_best_design_of_a_run_on_another_object(tmp_path, capsys):
    from cell.runtime.cli import main

    first = plan_run("gripper", trials=4, seed=2, optimizer="random", run_dir=tmp_path / "five")
    assert execute(first).state == "completed"
    best = TrialStore(first.store_file).best()
    again = plan_run(
        "gripper",
        trials=3,
        seed=3,
        optimizer="fixed",
        design_from=first.path,
        object_size_cm=8.0,
        run_dir=tmp_path / "eight",
    )
    assert execute(again).state == "completed"
    assert [t.design for t in TrialStore(again.store_file).trials()] == [best.design] * 3
    assert main(["run", "gripper", "--optimizer", "fixed", "--run-dir", str(tmp_path / "x")]) == 2
    assert "needs --design-from" in capsys.readouterr().err
