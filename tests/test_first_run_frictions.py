"""What a first run meets, tried as a new user types it: each answer says what is true and what to type.

Each test here fails without its fix: a run directory that answers "starting" from the first
moment, a ``--failures`` that leaves the trial loop's normal end out, help texts that are true,
cell-file errors that name the field, its line and the known names, and the rest.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from cell.config import CellConfigError
from cell.devices.fault_rates import FAULT_KINDS
from cell.devices.handles import DeviceFault
from cell.drivers import xarm_arm
from cell.drivers.xarm_codes import controller_state_text
from cell.runtime import cli
from cell.runtime import report_plots as plots
from cell.runtime.log_query import TrialLoopEnd
from cell.runtime.progress import RunProgress
from cell.runtime.report import counted
from cell.runtime.run_answer import format_answer
from cell.runtime.rundir import RUN_FILE, STARTING_FILE, mark_starting
from cell.runtime.session import PlanError, plan_run
from cell.runtime.status import STATUS_KEYS, run_status
from cell.runtime.ticklog_reader import read_tick_log
from cell.runtime.tree_at_tick import render_tree, tree_at
from cell.sheet.cut_pattern import cut_paths
from cell.tasks import load_cell_config
from cell.vision.runway import standard_layout
from optimizer.spaces import get_space
from skills.context import SkillContext
from tests.helpers import finished_run


def _ended_pid() -> int:
    """The id of a process that has ended (and been reaped)."""
    done = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    return int(done.stdout)


# -- a: status and log of a run that is being created ---------------------------------------------------


def test_status_and_log_answer_starting_while_run_checks_its_inputs(tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    seen: dict[str, object] = {}

    def slow_checks(args, planned_dir):  # the tree, cell and optimizer checks, as `run` does them
        assert planned_dir == run_dir
        seen["status"] = cli.main(["status", str(run_dir)])
        seen["status_out"] = capsys.readouterr().out
        seen["json"] = cli.main(["status", "--json", str(run_dir)])
        seen["json_out"] = json.loads(capsys.readouterr().out)
        seen["log"] = cli.main(["log", str(run_dir)])
        seen["log_out"] = capsys.readouterr().out
        raise cli.CliError("no such optimizer")  # the checks refuse the run

    monkeypatch.setattr(cli, "_plan", slow_checks)
    assert cli.main(["run", "airplane", "--run-dir", str(run_dir)]) == cli.EXIT_USAGE
    assert seen["status"] == 0 and "starting" in str(seen["status_out"])
    assert "not a run directory" not in str(seen["status_out"])
    status = seen["json_out"]
    assert isinstance(status, dict) and status["state"] == "starting" and set(status) == set(STATUS_KEYS)
    assert seen["log"] == 0 and "starting" in str(seen["log_out"])
    assert not run_dir.exists()  # a run that could not be created leaves nothing behind


def test_a_run_in_the_default_directory_is_starting_at_once_and_a_refused_one_leaves_no_folder(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # no runs/ folder yet
    seen: dict[str, object] = {}

    def slow_checks(args, planned_dir):
        seen["dir"] = planned_dir
        seen["status"] = cli.main(["status", str(planned_dir)])
        raise cli.CliError("no such optimizer")

    monkeypatch.setattr(cli, "_plan", slow_checks)
    assert cli.main(["run", "airplane"]) == cli.EXIT_USAGE
    assert str(seen["dir"]).startswith("runs/airplane-") and seen["status"] == 0
    assert "starting" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []  # neither the run's folder nor runs/ is left


def test_a_starting_run_whose_process_ended_says_so(tmp_path, capsys):
    run_dir = tmp_path / "run"
    marker = mark_starting(run_dir, "run")
    assert marker is not None
    holder = json.loads(marker.read_text())
    marker.write_text(json.dumps({**holder, "pid": _ended_pid()}))
    assert cli.main(["status", str(run_dir)]) == cli.EXIT_USAGE
    assert "ended before it was created" in capsys.readouterr().err


def test_log_follow_waits_for_a_starting_run_instead_of_refusing_it(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    assert mark_starting(run_dir, "run") is not None
    created: list[bool] = []

    def run_gets_created(seconds: float) -> None:  # the wait of --follow: the run is created meanwhile
        finished_run(run_dir, "airplane", trials=1)
        created.append(True)

    monkeypatch.setattr(cli.time, "sleep", run_gets_created)
    args = cli.build_parser().parse_args(["log", str(run_dir), "--follow"])
    run = cli._open_for_log(args)
    assert created == [True] and run.run_file == run_dir / RUN_FILE
    assert not (run_dir / STARTING_FILE).exists()  # the run removed its marker once run.json was written
    assert set(run_status(run)) == set(STATUS_KEYS)


# -- b: --failures leaves the trial loop's normal end out -----------------------------------------------


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    """A finished run of two trials on the simulated cell, without faults."""
    run, outcome = finished_run(tmp_path_factory.mktemp("clean") / "run", "airplane", trials=2)
    assert outcome.state == "completed"
    return run


def test_failures_of_a_clean_run_leave_out_the_trial_loops_normal_end(clean_run, capsys):
    assert cli.main(["log", str(clean_run.path), "--failures"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and "no matching log lines" in captured.err
    assert cli.main(["log", str(clean_run.path), "--status", "FAILURE"]) == 0  # every change to FAILURE
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[6] for line in lines] == ["trials_remaining", "one_trial", "trial_loop"]


def _status(node: str, behaviour: str, tick: int = 7, to: str = "FAILURE") -> dict[str, object]:
    return {"event": "status", "session": 0, "tick": tick, "node": node, "behaviour": behaviour, "to": to}


def test_a_trial_loop_that_ends_on_a_failed_trial_is_a_failure():
    loop = "run.all.trial_loop"
    end = TrialLoopEnd()
    normal = [
        _status(f"{loop}.one_trial.trials_remaining", "TrialsRemaining"),
        _status(f"{loop}.one_trial", "Sequence"),
        _status(loop, "KeepRunningUntilFailure"),
        _status("run.all", "Fallback"),  # above the loop: a failure of its own
    ]
    assert [end(r) for r in normal] == [True, True, True, False]
    aborted = [  # too many failed trials: record_failed_trial fails, and the loop with it
        _status(f"{loop}.one_trial.or.record_failed_trial", "RecordFailedTrial", tick=9),
        _status(f"{loop}.one_trial", "Sequence", tick=9),
        _status(loop, "KeepRunningUntilFailure", tick=9),
    ]
    assert [end(r) for r in aborted] == [False, False, False]


# -- c: report's and cell check's help and hints are true ---------------------------------------------


def _help_of(*command: str) -> str:
    parser = cli.build_parser()
    for name in command:  # down the subcommands: parse_args would print and exit
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return " ".join(parser.format_help().split())


def test_report_help_says_what_is_written_and_text_writes_nothing(clean_run, tmp_path, capsys):
    text = _help_of("report")
    assert "default RUN_DIR/report" not in text and "without it nothing is written" in text
    assert "--text" in text and "no plots or report.md even with --out" in text
    out = tmp_path / "report"
    assert cli.main(["report", str(clean_run.path), "--out", str(out), "--text"]) == 0
    assert not out.exists() and "trial" in capsys.readouterr().out
    assert cli.main(["report", str(clean_run.path)]) == 0
    assert f"--out DIR (e.g. {clean_run.path / 'report'})" in capsys.readouterr().err
    assert not (clean_run.path / "report").exists()


def test_cell_check_of_a_missing_file_suggests_what_cell_check_takes(capsys):
    assert cli.main(["cell", "check", "nothere.yaml"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "no such cell file" in err and "--cell" not in err and "paperbot cell check sim" in err


# -- f: cell-file errors: one line per problem, naming the field, its line and the known names ------------

LAB = """\
name: lab-sim
tick_hz: 10
devices:
  folder:  {type: sim_arm, tool: gripper, park: [200, 250]}
  presser: {type: sim_arm, tool: presser, park: [450, 250, 300], speeed_mm_s: 100}
  feeder:  {type: laser_feeder}
  holders: {type: sim_holder_rack, count: 200, slot: [600, 150, 40]}
  cameras: {type: sim_cameras}
faults: {misfed: 0.1, fold_slip: 0.1}
"""


def test_cell_file_errors_name_the_field_its_line_and_the_known_names(tmp_path):
    path = tmp_path / "lab.yaml"
    path.write_text(LAB)
    with pytest.raises(CellConfigError) as error:
        load_cell_config(path)
    lines = str(error.value).splitlines()
    assert sorted(lines) == sorted(
        [
            f"{path}:4: devices.folder.park: needs 3 numbers, got 2",
            f"{path}:5: devices.presser.speeed_mm_s: unknown field 'speeed_mm_s' (did you mean 'speed_mm_s'?)",
            f"{path}:6: devices.feeder: unknown device type 'laser_feeder' (known: 'sim_feeder', 'ipp_feeder')",
            f"{path}:9: faults.misfed: unknown field 'misfed' (did you mean 'misfeed'?; known: "
            + ", ".join(FAULT_KINDS)
            + ")",
        ]
    )


def test_a_cell_of_another_task_is_refused_in_plain_words(tmp_path):
    path = tmp_path / "lab.yaml"
    path.write_text(
        LAB.replace("[200, 250]", "[200, 250, 300]")
        .replace(", speeed_mm_s: 100", "")
        .replace("laser_feeder", "sim_feeder")
        .replace("misfed", "misfeed")
    )
    with pytest.raises(PlanError) as error:
        plan_run("gripper", cell=str(path), run_dir=tmp_path / "run")
    assert str(error.value) == f"{path}: the cell of the airplane task cannot run the gripper task"


# -- g: the tree check names the command that prints the <TreeNodesModel> block --------------------------

UNDECLARED = """\
<?xml version="1.0" encoding="UTF-8"?>
<root BTCPP_format="4">
    <BehaviorTree ID="Main">
        <Sequence name="main">
            <Fold name="fold" side="left" design="{design}"/>
        </Sequence>
    </BehaviorTree>
</root>
"""


def test_an_undeclared_node_names_the_command_whose_block_declares_it(tmp_path, capsys):
    path = tmp_path / "mine.xml"
    path.write_text(UNDECLARED)
    assert cli.main(["tree", "check", str(path)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"'paperbot tree model {path}' prints the block" in err and "model_xml" not in err
    assert cli.main(["tree", "model", str(path)]) == 0
    block = capsys.readouterr().out
    assert (
        block.startswith("<TreeNodesModel>")
        and '<Action ID="Fold">' in block
        and "ProposeDesign" not in block
    )
    path.write_text(
        UNDECLARED.replace("    <BehaviorTree", block + "    <BehaviorTree", 1)
    )  # as the message says
    assert cli.main(["tree", "check", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: ok"


# -- h: the emergency stop, the xArm's state, a resumed run --------------------------------------------


class _StoppedController:
    """The SDK's XArmAPI of a controller whose emergency stop stays pressed (error C1, state 4)."""

    error_code = 1

    def __getattr__(self, name):  # clean_warn, clean_error, motion_enable, set_mode, set_state
        return lambda *args: 0

    def get_state(self):
        return 0, 4


def test_an_emergency_stop_while_making_ready_says_release_it_once(monkeypatch):
    monkeypatch.setattr(xarm_arm, "READY_TIMEOUT_S", -1.0)  # the wait has run out at its first look
    settings = SimpleNamespace(host="127.0.0.9", tool="gripper", park=(200.0, 250.0, 300.0))
    arm = xarm_arm.XArmArm("folder", settings)  # type: ignore[arg-type]
    arm._api = _StoppedController()
    with pytest.raises(DeviceFault) as fault:
        arm._ready_for_motion()
    assert fault.value.kind == "emergency_stop"
    ctx = SimpleNamespace(last_fault=None, stop_request=None, stats={"faults": {}})
    with contextlib.suppress(AttributeError):  # the store's part of record_fault: not this test's
        SkillContext.record_fault(ctx, fault.value, "home_arms")  # type: ignore[arg-type]
    assert ctx.stop_request is not None and ctx.stop_request.count("release it") == 1


def test_an_xarm_state_is_said_with_what_it_means():
    assert controller_state_text(2) == "2 (sleeping: idle, ready for motion)"
    assert "not ready for motion" in controller_state_text(4)
    assert cli._describe({"version": "2.5", "state": controller_state_text(2)}) == (
        "connected, firmware 2.5, state 2 (sleeping: idle, ready for motion), no error"
    )


def test_a_resume_says_it_resumes_and_at_which_trial(tmp_path, capsys):
    run = plan_run("airplane", trials=1, optimizer="random", run_dir=tmp_path / "run")
    assert cli.main(["resume", str(run.path), "--no-skill-lines"]) == 0
    err = capsys.readouterr().err
    assert err.splitlines()[0] == f"resuming run {run.path} at trial 1 (0 of 1 completed, 0 failed)"
    status = {**run_status(run), "trials_completed": 3, "trials_failed": 1, "trials_planned": 10}
    assert cli.resume_line({**status, "trial_in_progress": {"trial": 5}}) == (
        f"resuming run {run.path} at trial 5 (3 of 10 completed, 1 failed)"
    )


# -- e: the tree at a tick never shows an old feedback as current ------------------------------------------


def test_the_tree_at_a_tick_shows_the_current_attempt_and_dates_old_feedback(tmp_path):
    run, outcome = finished_run(tmp_path / "run", "airplane", trials=1, faults="fold_slip=0.5")
    assert outcome.state == "completed"
    records = [r for r in read_tick_log(run.tick_log_file) if r.get("event") == "status"]
    restart = next(  # the build's second attempt starts; the retry itself stays RUNNING, unlogged
        r["tick"] for r in records if r["node"].endswith(".build_or_recover") and r["from"] == "FAILURE"
    )
    changes = {r["tick"] for r in records}
    tick = next(
        t for t in range(restart + 2, restart + 10_000) if t not in changes
    )  # a tick that changed nothing
    started = next(r["tick"] for r in records if r["node"].endswith(".build_attempts"))
    snapshot = tree_at(run.tree_copy, run.tick_log_file, tick=tick)
    lines = {line.split("] ")[1].split()[0]: line for line in render_tree(snapshot).splitlines()}
    assert f"attempt 2 of 3 running (1 attempt failed since tick {started})" in lines["build_attempts"]
    assert "attempt 1 of 3" not in lines["build_attempts"]
    stale = [n for n in snapshot.nodes() if n.status == "RUNNING" and n.feedback and n.changed_at < tick]
    others = [n for n in stale if n.kind != "RetryUntilSuccessful"]
    assert others, "no node running on an old feedback at this tick"
    for node in others:
        assert (
            f"last feedback at tick {node.changed_at} ({tick - node.changed_at} ticks earlier): "
            in lines[node.name]
        )


# -- d: the time left accounts for asks that grow slower ----------------------------------------------------


class _Session:
    """What RunProgress reads of a session's run context, moved on by the test one trial at a time."""

    def __init__(self, n_initial: int) -> None:
        self.trials_recorded = 0
        self.current_trial = None
        self.stats = {"faults": {}}
        self.optimizer = SimpleNamespace(n_initial=n_initial, best=lambda: (None, 6.5))
        self.store_worker = SimpleNamespace(
            view=SimpleNamespace(counts={"completed": 0, "failed": 0}, last_finished=None)
        )

    def finish(self, trial: int) -> None:
        self.trials_recorded = trial
        self.store_worker.view.counts = {"completed": trial, "failed": 0}
        self.store_worker.view.last_finished = SimpleNamespace(trial=trial, state="completed", reward=6.5)


def test_the_eta_waits_for_model_based_trials_and_extrapolates_their_growth():
    now = [0.0]
    stream = io.StringIO()
    progress = RunProgress(10, stream=stream, task="airplane", clock=lambda: now[0])
    session = _Session(n_initial=2)
    progress(session, 0)  # the session starts
    etas = []
    for trial in range(1, 6):  # trial k takes 10 + 5 k s: the strategy thinks longer as it learns
        now[0] += 10 + 5 * trial
        session.finish(trial)
        progress(session, trial)
        etas.append(progress.eta_s())
    assert etas[:4] == [None] * 4  # not before three trials past the two initial designs
    assert etas[4] == pytest.approx(
        sum(10 + 5 * k for k in range(6, 11))
    )  # 250 s, where the pace so far says 125
    lines = stream.getvalue().splitlines()
    assert "ETA" not in lines[3] and lines[4].endswith("ETA 0:04:10)")
    assert "best 6.500 m" in lines[4]


def test_the_confirmed_answers_measurements_carry_their_unit():
    answer = {
        "design": {"left_fold_mm": 100.0},
        "expected_reward": 6.4,
        "rule": "best_mean",
        "after_trials": 12,
        "measurements": [{"design": {"left_fold_mm": 100.0}, "rewards": [6.412, 6.501], "mean": 6.4565}],
    }
    lines = format_answer(answer, "gripper")
    assert lines[-1].endswith("mean 6.457 N of 2 [6.412, 6.501 N]")


# -- i: the report's plots -------------------------------------------------------------------------------


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions save, drawn as they are saved (their layout final)."""
    figures: list = []

    def keep(figure, path):
        figure.draw_without_rendering()
        figures.append(figure)
        return path

    monkeypatch.setattr(plots, "_save", keep)
    return figures


def _overlaps(box, artists) -> list:
    return [a for a in artists if box.overlaps(a.get_window_extent())]


def test_the_best_landings_label_covers_no_floor_marker(drawn, tmp_path):
    layout = standard_layout()
    best = (7, 6.0, 0.7)  # beside the curtain, next to the marker at x 6 m: the label's first place covers it
    plots.plot_landings(layout, [(1, 2.0, 0.1), best], [], 7, "landings", tmp_path / "l.png")
    ax = drawn[0].axes[0]
    label = next(t for t in ax.texts if t.get_text().startswith("best: trial 7"))
    markers = [p for p in ax.patches if p.get_gid() == "floor marker"]
    assert len(markers) == len(layout.markers)
    assert _overlaps(label.get_window_extent(), markers) == []


def test_the_trial_time_legend_hides_no_bar_of_a_long_run(drawn, tmp_path):
    points = [
        plots.TrialPoint(k, "completed", 1.0, attempts=1, duration_s=100.0 + k % 7) for k in range(1, 101)
    ]
    plots.plot_trial_times(points, "simulated", "time per trial", tmp_path / "t.png")
    figure = drawn[0]
    legends = [*figure.legends, *(ax.get_legend() for ax in figure.axes if ax.get_legend())]
    bars = [bar for container in figure.axes[0].containers for bar in container]
    assert len(bars) == 100 and legends
    for legend in legends:
        assert _overlaps(legend.get_window_extent(), bars) == []


def test_failure_counts_are_singular_for_one_and_agreeing_fault_counts_are_one_bar(drawn, tmp_path):
    assert counted(1, "failed trial") == "1 failed trial" and counted(2, "fault") == "2 faults"
    faults = {"fold_slip": 3, "misfeed": 1}
    plots.plot_failures({"fold_slip": 1}, faults, dict(faults), "1 failed trial", tmp_path / "a.png")
    plots.plot_failures({"fold_slip": 1}, faults, {"fold_slip": 2, "misfeed": 1}, "x", tmp_path / "b.png")
    agree, differ = (figure.axes[1] for figure in drawn)
    assert len(agree.containers) == 1 and "agree" in agree.containers[0].get_label()
    assert len(differ.containers) == 2  # where the records differ, both show


def _distance_to(point, cut) -> float:
    a, b = np.array(cut.points[0]), np.array(cut.points[-1])
    t = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(point - (a + t * (b - a))))


@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_each_gripper_cut_label_sits_by_its_own_cut(drawn, tmp_path, fraction):
    space = get_space("gripper4")
    design = dict(
        zip(space.names, space.project(space.low + fraction * (space.high - space.low)), strict=True)
    )
    pattern = cut_paths(design)
    plots.plot_gripper_design(pattern, "", "best gripper", tmp_path / "g.png")
    ax = drawn[0].axes[0]
    to_data = ax.transData.inverted()
    for cut in pattern.cuts:
        label = next(t for t in ax.texts if t.get_text() == cut.name.replace("_", " "))
        box = label.get_window_extent()
        edge = [
            (x, y)
            for f in np.linspace(0.0, 1.0, 25)
            for x, y in (
                (box.x0 + f * box.width, box.y0),
                (box.x0 + f * box.width, box.y1),
                (box.x0, box.y0 + f * box.height),
                (box.x1, box.y0 + f * box.height),
            )
        ]
        outline = to_data.transform(edge)  # the label's outline in sheet mm
        nearest = min(pattern.cuts, key=lambda c: min(_distance_to(q, c) for q in outline))
        assert nearest.name == cut.name  # the cut nearest the label is the one it names


def test_the_airplane_designs_legend_says_what_shading_and_dashes_are(drawn, tmp_path):
    folds = {"left_fold_mm": 100.0, "left_fold_deg": 45.0, "right_fold_mm": 100.0, "right_fold_deg": 45.0}
    plots.plot_airplane_design(folds, "", "best plane", tmp_path / "p.png")
    labels = [text.get_text() for legend in drawn[0].legends for text in legend.get_texts()]
    assert any(label.startswith("shaded:") for label in labels)
    assert any(label.startswith("dashed:") for label in labels)


def test_ctrl_c_while_log_follow_waits_for_a_starting_run_ends_it_quietly(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    assert mark_starting(run_dir, "run") is not None

    def ctrl_c(seconds: float) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.time, "sleep", ctrl_c)
    assert cli.main(["log", str(run_dir), "--follow"]) == cli.EXIT_OK
