"""A real cell from its cell file: two xArms through the unmodified xArm SDK, each on a controller emulator.

The feeder, holder rack and cameras are simulated; the landing comes from the simulated physics,
the folds from where the emulated arms laid the corners. Every emulator binds its own loopback address (the ``xarm_emulator`` fixture).
The cell file is the example one with quick settings (fast arms, a quick feeder, emulators
running motions 4x faster than a real arm), so a trial takes seconds of wall time.
"""

from __future__ import annotations

import itertools
import json
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from py_trees.common import Status

from cell.devices.handles import HandleState
from cell.devices.interfaces import Pose
from cell.devices.safety import MoveTo
from cell.emulators.xarm import XArmEmulator
from cell.emulators.xarm.controller import serial_numbers_for
from cell.factory import build_airplane_cell
from cell.runtime.rundir import RunDirectory
from cell.runtime.session import CellOpenError, execute, plan_run
from cell.runtime.status import run_status
from cell.tasks import load_cell_config
from optimizer.stores.sqlite import TrialStore
from skills import Fold, HomeArms, LoadPaper
from skills.design_ports import Side
from tests.helpers import CLI, GOOD_DESIGN, bind, context_for, wait_for, wait_until

pytestmark = pytest.mark.device_emulators

EXAMPLE = Path(__file__).resolve().parents[1] / "cell" / "examples" / "two-xarms.yaml"
TIME_SCALE = 4.0
SPEED = 300.0
_hosts = itertools.count(100)


def next_host() -> str:
    """An address no emulator listens on (for a device that cannot be opened)."""
    return f"127.0.0.{next(_hosts)}"


def quick_cell(tmp_path: Path, folder: str, presser: str, **folder_changes) -> Path:
    """The example cell file on two emulator addresses, with quick arms and peripherals."""
    data = yaml.safe_load(EXAMPLE.read_text())
    data["tick_hz"] = 50
    for role, host in (("folder", folder), ("presser", presser)):
        arm = data["devices"][role]
        arm.update(host=host, speed_mm_s=SPEED, acceleration_mm_s2=20000, motion_timeout_margin_s=1.5)
    data["devices"]["folder"].update(folder_changes)
    data["devices"]["feeder"]["feed_s"] = 0.3
    data["devices"]["cameras"].update(background_s=0.1, locate_s=0.1)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture
def emulated(tmp_path, xarm_emulator):
    """Start two emulators (faults per arm by keyword) and write the cell file that names them."""

    def start(folder_faults: str | None = None, presser_faults: str | None = None, **folder_changes):
        folder = xarm_emulator(faults=folder_faults, time_scale=TIME_SCALE)
        presser = xarm_emulator(faults=presser_faults, time_scale=TIME_SCALE)
        return quick_cell(tmp_path, folder.host, presser.host, **folder_changes), folder, presser

    return start


def run_airplane(
    tmp_path: Path, cell_file: Path, trials: int, seed: int = 1, name: str = "run"
) -> RunDirectory:
    run = plan_run(
        "airplane", cell=str(cell_file), trials=trials, optimizer="random", seed=seed, run_dir=tmp_path / name
    )
    return run


def ticks(run: RunDirectory) -> list[dict]:
    return [json.loads(line) for line in run.tick_log_file.read_text().splitlines() if line.strip()]


def motions(emulator: XArmEmulator) -> list:
    return [c for c in emulator.commands if c.name in ("MOVE_LINE", "MOVE_JOINT")]


def test_the_airplane_tree_completes_trials_on_two_emulated_xarms(tmp_path, emulated):
    cell_file, folder, presser = emulated()
    run = run_airplane(tmp_path, cell_file, trials=2)
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    store = TrialStore(run.store_file)
    completed = store.trials("completed")
    assert [t.trial for t in completed] == [1, 2]
    assert all(t.reward is not None and t.reward > 0.0 for t in completed)  # distances from the physics
    store.close()
    # both arms were driven through the SDK: linear moves, the folder's swing, the tools
    assert len(motions(folder)) > 20 and len(motions(presser)) > 10
    assert any(c.name == "MOVE_JOINT" for c in folder.commands)  # the throwing swing
    # the tick log and status carry wall time on a real cell
    lines = ticks(run)
    status_lines = [line for line in lines if line["event"] == "status"]
    assert status_lines and all(line["sim_time"] is None and line["wall"] > 0 for line in status_lines)
    status = run_status(run)
    assert status["clock"] == "wall" and status["started_at"] and status["state"] == "completed"
    assert (
        status["cell_kind"] == "mixed" and run.read()["cell_kind"] == "mixed"
    )  # two xArms, the rest simulated
    log = subprocess.run(
        CLI + ["log", str(run.path), "--trial", "1"], capture_output=True, text=True, timeout=60
    )
    assert log.returncode == 0 and re.search(r"trial    1  \d\d:\d\d:\d\d\.\d  ", log.stdout), log.stdout[
        :300
    ]
    # closed on the way out: the emulators have no client left
    wait_until(
        lambda: folder.snapshot().connected_clients == 0 and presser.snapshot().connected_clients == 0,
        "both emulators to see their clients close",
    )


def test_cell_check_connect_reports_what_each_emulator_answered(tmp_path, emulated):
    cell_file, folder, presser = emulated()
    result = subprocess.run(
        CLI + ["cell", "check", str(cell_file), "--connect"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert f"folder     xarm at {folder.host}: connected, firmware" in out
    assert f"presser    xarm at {presser.host}: connected, firmware" in out
    folder_sn, presser_sn = (serial_numbers_for(arm.host)[0] for arm in (folder, presser))
    assert folder_sn != presser_sn  # each emulator its own
    assert f"SN {folder_sn}," in out and f"SN {presser_sn}," in out
    assert out.count("no error") == 2 and "feeder     sim_feeder: simulated" in out


def test_a_device_that_cannot_be_opened_stops_the_run_before_anything_moves(tmp_path, emulated):
    cell_file, folder, _presser = emulated()
    data = yaml.safe_load(cell_file.read_text())
    data["devices"]["presser"]["host"] = next_host()  # nothing listens there
    cell_file.write_text(yaml.safe_dump(data))
    run = run_airplane(tmp_path, cell_file, trials=1)
    with pytest.raises(CellOpenError) as err:
        execute(run)
    assert str(err.value) == f"presser (xarm at {data['devices']['presser']['host']}:502): connection refused"
    assert motions(folder) == []  # the folder connected first, but nothing moved
    result = subprocess.run(CLI + ["resume", str(run.path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 4
    assert "presser (xarm at" in result.stderr and "nothing moved" in result.stderr
    assert result.stderr.count("\n") == 1


def test_a_fold_out_of_the_workspace_is_refused_before_any_command_reaches_the_arm(tmp_path, emulated):
    cell_file, folder, _presser = emulated(workspace={"x": [-250, 650], "y": [-450, 450], "z": [-5, 50]})
    data = yaml.safe_load(cell_file.read_text())
    data["devices"]["folder"]["park"] = [200, 250, 40]  # a park pose inside the low box
    cell_file.write_text(yaml.safe_dump(data))
    config = load_cell_config(cell_file)
    cell, _world = build_airplane_cell(config, seed=0)
    ctx = context_for(cell, tmp_path, trials=1)
    cell.open()
    try:
        assert _tick_wall(bind(LoadPaper("load", ctx))) == Status.SUCCESS
        sent_before = len(folder.commands)
        node = bind(Fold("fold_left_wing", ctx), side=Side.LEFT, design=GOOD_DESIGN)
        assert _tick_wall(node) == Status.FAILURE
        assert "safety" in node.feedback_message and "'lift the corner over'" in node.feedback_message
        new = folder.commands[sent_before:]
        assert [c for c in new if c.name in ("MOVE_LINE", "MOVE_JOINT")] == []
        assert not any("RS485" in c.name or "GRIPPER" in c.name for c in new)  # not even the gripper opened
    finally:
        ctx.close()
        cell.close()


CROSSING_BASE = [151.5, 87.6, 0, 180]
"""A folder mounted here (the example cell's arm, moved and turned) reaches every target of the
left-wing fold, but the straight line from its park pose to the first one drives J2 to its range end."""


def test_a_fold_whose_line_crosses_a_joint_limit_is_refused_before_any_frame_is_sent(tmp_path, emulated):
    cell_file, folder, _presser = emulated(base=CROSSING_BASE)
    cell, _world = build_airplane_cell(load_cell_config(cell_file), seed=0)
    ctx = context_for(cell, tmp_path, trials=1)
    cell.open()
    try:
        assert _tick_wall(bind(HomeArms("home", ctx))) == Status.SUCCESS
        assert _tick_wall(bind(LoadPaper("load", ctx))) == Status.SUCCESS
        node = bind(Fold("fold_left_wing", ctx), side=Side.LEFT, design=GOOD_DESIGN)
        guard = cell.folder
        joints = np.array(guard.joints_deg())  # where the homed arm is, read from its controller
        for step in node.plan():  # every target on its own is reachable: a point check passes them all
            for arm, motion in step.motions:
                if arm is guard and isinstance(motion, MoveTo):
                    joints = guard.mount.solve(motion.pose, joints)
        sent_before = len(folder.commands)
        assert _tick_wall(node) == Status.FAILURE
        message = node.feedback_message
        assert message.startswith("safety: fold_left_wing: step 2/9 'move above the corner': folder: "), (
            message
        )
        assert re.search(r"line point \d+% of the way \(.*\): J2 = -11\d\.\d deg is within", message), message
        assert [c for c in folder.commands[sent_before:] if c.name in ("MOVE_LINE", "MOVE_JOINT")] == []
        # the same line sent past the guard: the controller refuses it (C23), so the refusal was due
        first = next(m for st in node.plan() for a, m in st.motions if a is guard and isinstance(m, MoveTo))
        unguarded = guard.arm.move_to(first.pose)
        assert wait_for(unguarded) is HandleState.FAILED and "C23" in str(unguarded.fault), unguarded.fault
    finally:
        ctx.close()
        cell.close()


def _tick_wall(node) -> Status:
    """Tick ``node`` on the wall clock until it leaves RUNNING (the devices are real: they take wall time)."""

    def ticked_to_an_end() -> bool:
        node.tick_once()
        return node.status != Status.RUNNING

    wait_until(ticked_to_an_end, f"{node.name} to finish ({node.feedback_message})")
    return node.status


def _recovered(run: RunDirectory, kind: str) -> None:
    """The fault reached the tree as ``kind``, the recover branch homed the arms, and the trial completed."""
    store = TrialStore(run.store_file)
    faults = [e["detail"] for e in store.events() if e["state"] == "fault"]
    assert any(f["kind"] == kind for f in faults), faults
    assert [t.trial for t in store.trials("completed")] == [1]
    store.close()
    lines = ticks(run)
    homed = [
        line
        for line in lines
        if line["event"] == "status"
        and line["node"].endswith(
            "recover_cell.home_and_discard_retry.home_and_discard.home_arms_timeout.home_arms"
        )
        and line["to"] == "SUCCESS"
    ]
    assert homed, "the recover branch did not home the arms"


@pytest.mark.parametrize(
    ("spec", "kind"),
    [("collision@12", "collision"), ("drop@12", "connection_lost"), ("stall@12", "motion_timeout")],
)
def test_an_arm_fault_reaches_the_tree_and_its_recovery_branch(tmp_path, emulated, spec, kind):
    cell_file, folder, _presser = emulated(folder_faults=spec)
    run = run_airplane(tmp_path, cell_file, trials=1)
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    _recovered(run, kind)


def test_an_emergency_stop_pauses_the_run_without_moving_and_resume_continues(tmp_path, emulated):
    cell_file, folder, _presser = emulated(folder_faults="estop@12")
    run = run_airplane(tmp_path, cell_file, trials=1)
    outcome = execute(run)
    assert outcome.state == "paused"
    assert (
        "emergency_stop on folder" in outcome.reason and "release it, then paperbot resume" in outcome.reason
    )
    # the stop struck the 12th motion frame the controller received, and no motion was sent after
    # it, not even parking (the controller counts every motion frame, refused ones too)
    assert folder.controller.motion_frames == 12
    folder.release_emergency_stop()
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    store = TrialStore(run.store_file)
    assert [t.trial for t in store.trials("completed")] == [1]
    store.close()


def test_kill_9_and_resume_on_the_real_cell_lose_and_duplicate_no_trial(tmp_path, emulated):
    cell_file, _folder, _presser = emulated()
    run_dir = tmp_path / "run"
    args = [
        "run",
        "airplane",
        "--cell",
        str(cell_file),
        "--trials",
        "2",  # killed in trial 2, with trial 1 done: the trial cut off and the one before it
        "--optimizer",
        "random",
        "--run-dir",
        str(run_dir),
        "--quiet",
    ]
    proc = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def trial_1_done_and_trial_2_in_progress() -> bool:
        if not (run_dir / "trials.sqlite").exists():
            return False
        store = TrialStore(run_dir / "trials.sqlite")
        try:
            return store.counts()["completed"] >= 1 and store.in_progress() is not None
        finally:
            store.close()

    wait_until(trial_1_done_and_trial_2_in_progress, "trial 1 recorded and trial 2 begun")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    resumed = subprocess.run(
        CLI + ["resume", str(run_dir), "--quiet"], capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    store = TrialStore(run_dir / "trials.sqlite")
    completed = store.trials("completed")
    assert [t.trial for t in completed] == [1, 2]
    for trial in completed:
        history = store.events(trial.trial)
        proposals = [e for e in history if e["state"] == "proposed"]
        assert len(proposals) == 1 and proposals[0]["detail"]["design"] == trial.design
    store.close()


def test_halt_stops_the_arm_at_once(tmp_path, emulated):
    cell_file, folder, _presser = emulated()
    cell, _world = build_airplane_cell(load_cell_config(cell_file), seed=0)
    cell.open()
    try:
        handle = cell.folder.move_to(Pose(450.0, 0.0, 200.0), speed_mm_s=20.0)  # a slow move
        wait_until(lambda: folder.snapshot().moving, "the folder to start its slow move")
        assert handle.poll() is HandleState.PENDING  # many seconds of travel left
        handle.cancel()  # what terminate(INVALID) and the second Ctrl-C do
        wait_until(lambda: folder.snapshot().state == 4, "the controller to enter its stopped state")
        assert not folder.snapshot().moving
        assert any(c.name == "SET_STATE" and tuple(c.params)[:1] == (4,) for c in folder.commands)
    finally:
        cell.close()
