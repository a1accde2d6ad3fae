"""The whole real gripper cell from its cell file: two xArms, a GRBL cutter and an HX711 load-cell board.

Every device is driven through its real driver and wire protocol: the arms through the unmodified
xArm SDK on controller emulators (loopback), the cutter through the GRBL driver and the load
cells through the HX711 driver, each on its firmware emulator behind a real pseudo-terminal. The
cell file is the example one (cell/examples/gripper-real.yaml) with the emulators' addresses and
ports and quick settings.

A cell of real devices has no simulated paper (no simulated world is built for it), so the test
puts the paper in: the load-cell board samples a spring between the two emulated grippers
(:mod:`tests.sheet_spring`), stretched by the arms' own tool positions as the pull test moves
them. So the grip force the run records went the whole way: the arms' motion through the SDK, the
force, counts on the wire, the driver's tare and calibration, the paper's filter.
"""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cell.config import parse_cell
from cell.devices.handles import HandleState
from cell.drivers.grbl_gcode import prepare_gcode
from cell.drivers.load_cells import LoadCellCalibration
from cell.emulators.grbl import GrblFirmware
from cell.emulators.hx711 import HX711Firmware
from cell.factory import build_gripper_cell
from cell.runtime.session import CellOpenError, execute, plan_run
from cell.sheet.cut_pattern import cut_paths, to_gcode
from optimizer.spaces.gripper import gripper4
from optimizer.stores.sqlite import TrialStore
from tests.helpers import CLI, wait_for
from tests.sheet_spring import PULLED_N, SheetSpring

pytestmark = pytest.mark.device_emulators

EXAMPLE = Path(__file__).resolve().parents[1] / "cell" / "examples" / "gripper-real.yaml"
TIME_SCALE = 4.0
#: The emulated board's own calibration: the file's slopes, and zero offsets the tare must find.
BOARD = LoadCellCalibration(42800.0, 43150.0, offset_left=61_250.0, offset_right=-48_900.0)


class GripperRig:
    """The emulators of one gripper cell and the cell file that names them."""

    def __init__(self, tmp_path: Path, xarm_emulator, **grbl_options) -> None:
        self.left = xarm_emulator(time_scale=TIME_SCALE)
        self.right = xarm_emulator(time_scale=TIME_SCALE)
        self.grbl = GrblFirmware(
            reboot_on_open=True, **grbl_options
        ).start()  # an Arduino GRBL resets on open
        data = yaml.safe_load(EXAMPLE.read_text())
        devices = data["devices"]
        self.sheet = SheetSpring(
            self.left, self.right, (devices["left_arm"]["base"], devices["right_arm"]["base"])
        )
        self.board = HX711Firmware(BOARD, noise_counts=40.0, force_source=self.sheet, seed=3).start()
        self.cell_file = tmp_path / "gripper.yaml"
        data["tick_hz"] = 50
        for role, arm in (("left_arm", self.left), ("right_arm", self.right)):
            devices[role].update(
                host=arm.host, speed_mm_s=300, acceleration_mm_s2=20000, motion_timeout_margin_s=1.5
            )
        devices["cutter"].update(port=self.grbl.port, wake_delay_s=0.1, reply_timeout_s=3.0)
        devices["load_cells"]["port"] = self.board.port
        self.cell_file.write_text(yaml.safe_dump(data, sort_keys=False))

    def stop(self) -> None:
        self.board.stop()
        self.grbl.stop()


@pytest.fixture
def rig(tmp_path, xarm_emulator):
    made: list[GripperRig] = []

    def start(**grbl_options) -> GripperRig:
        made.append(GripperRig(tmp_path, xarm_emulator, **grbl_options))
        return made[-1]

    yield start
    for r in made:
        r.stop()


def run_gripper(tmp_path: Path, rig: GripperRig, trials: int):
    run = plan_run(
        "gripper",
        cell=str(rig.cell_file),
        trials=trials,
        optimizer="random",
        seed=2,
        run_dir=tmp_path / "run",
    )
    return run, execute(run)


def sent_jobs(rig: GripperRig) -> list[str]:
    """The G-code lines GRBL received, without the unlocks and settings a recovery sends."""
    return [line for line in rig.grbl.received() if not line.startswith("$")]


def status_changes(run) -> list[dict]:
    """The tick log's status changes, each with the node's own name."""
    lines = [json.loads(line) for line in run.tick_log_file.read_text().splitlines() if line.strip()]
    return [dict(x, name=x["node"].rsplit(".", 1)[-1]) for x in lines if x.get("event") == "status"]


def reached(changes: list[dict], name: str, status: str) -> list[dict]:
    return [x for x in changes if x["name"] == name and x["to"] == status]


def test_the_gripper_tree_completes_trials_on_the_real_drivers_of_every_device(tmp_path, rig):
    r = rig()
    run, outcome = run_gripper(tmp_path, r, trials=2)
    assert outcome.state == "completed", outcome.reason
    store = TrialStore(run.store_file)
    completed = store.trials("completed")
    store.close()
    assert [t.trial for t in completed] == [1, 2]

    # the cutter was sent exactly each trial's pattern, with the cell file's knife and sheet origin
    cutter = yaml.safe_load(r.cell_file.read_text())["devices"]["cutter"]
    knife, origin = cutter["knife"], tuple(cutter["sheet_origin_mm"])
    expected: list[str] = []
    for trial in completed:
        gcode = to_gcode(
            cut_paths(trial.design),
            feed_mm_min=cutter["feed_mm_min"],
            plunge_mm_min=knife["plunge_mm_min"],
            safe_z_mm=knife["up_z_mm"],
            cut_z_mm=knife["down_z_mm"],
            origin_mm=origin,
        )
        expected += [line for _, line in prepare_gcode(gcode)]
    assert sent_jobs(r) == expected
    assert f"X{origin[0]:.3f} Y{origin[1]:.3f}" in " ".join(expected)  # the sheet's corner on the mat
    assert any(line.startswith("G1") and "Z-0.300" in line for line in expected)  # the knife down
    for trial in completed:  # what was cut is on record
        assert (run.path / "trials" / f"{trial.trial:04d}" / "cut.svg").is_file()

    # the force came over the wire: counts, tare (the board's offsets are far from zero), calibration
    assert r.sheet.pulls == 2
    assert r.sheet.peak_n == pytest.approx(PULLED_N, rel=0.02)  # the arms pulled the sheet 30 mm
    for trial in completed:
        assert trial.reward == pytest.approx(PULLED_N, rel=0.05), trial.trial
    assert len(r.board.sent) > 2 * 240  # both recordings and the tares were read from the stream

    # the arms went through the SDK; every device was closed on the way out
    assert any(c.name == "MOVE_LINE" for c in r.left.commands)
    assert any(c.name == "MOVE_LINE" for c in r.right.commands)
    cuts = reached(status_changes(run), "cut_sheet", "SUCCESS")
    assert len(cuts) == 2 and all(x["sim_time"] is None for x in cuts)  # the wall clock of a real cell


def test_a_cutter_that_boots_in_alarm_lock_is_unlocked_by_the_recovery_and_the_trial_completes(tmp_path, rig):
    r = rig(start_in_alarm=True)
    run, outcome = run_gripper(tmp_path, r, trials=1)
    assert outcome.state == "completed", outcome.reason
    assert "$X" in r.grbl.received()  # the recovery's unlock
    changes = status_changes(run)
    (failure,) = reached(changes, "cut_sheet", "FAILURE")
    assert "alarm lock" in failure["feedback"], failure
    assert len(reached(changes, "recover_cutter", "SUCCESS")) == 1
    store = TrialStore(run.store_file)
    (trial,) = store.trials("completed")
    store.close()
    assert trial.reward is not None and trial.reward > 0.0
    assert len([line for line in sent_jobs(r) if line == "M2"]) == 1  # one job ran through, after the unlock


def test_an_error_mid_cut_halts_the_knife_and_the_sheet_is_cut_again(tmp_path, rig):
    r = rig(errors={12: 33})  # GRBL refuses the 12th line it receives: error:33 (invalid target)
    run, outcome = run_gripper(tmp_path, r, trials=1)
    assert outcome.state == "completed", outcome.reason
    assert "!" in r.grbl.realtime_received()  # feed hold before the reset
    jobs = sent_jobs(r)
    assert jobs.count("M2") == 1 and jobs.count("G21") == 2  # the first job stopped, the second cut
    changes = status_changes(run)
    (failure,) = reached(changes, "cut_sheet", "FAILURE")
    assert "error:33" in failure["feedback"], failure
    assert len(reached(changes, "recover_cutter", "SUCCESS")) == 1


def test_cell_check_connect_reports_the_cutter_and_the_load_cells(tmp_path, rig):
    r = rig()
    result = subprocess.run(
        CLI + ["cell", "check", str(r.cell_file), "--connect"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert f"cutter     grbl at {r.grbl.port}: connected, firmware Grbl 1.1h, state Idle, no error" in out, (
        out
    )
    # the board's rate, and its readings with the file's calibration and no tare yet: its zero offsets
    left, right = BOARD.offset_left / 42800.0, BOARD.offset_right / 43150.0
    number = r"([-+]?[\d.]+)"
    found = re.search(
        rf"load_cells hx711 at {r.board.port}: connected, state {number} Hz, left {number} N, right {number} N, no error",
        out,
    )
    assert found, out
    assert float(found[1]) == pytest.approx(80.0, abs=0.5)
    assert (float(found[2]), float(found[3])) == pytest.approx((left, right), abs=0.005)


def test_a_cutter_port_that_does_not_exist_stops_the_run_before_anything_moves(tmp_path, rig):
    r = rig()
    data = yaml.safe_load(r.cell_file.read_text())
    data["devices"]["cutter"]["port"] = str(tmp_path / "no-such-tty")
    r.cell_file.write_text(yaml.safe_dump(data, sort_keys=False))
    run = plan_run("gripper", cell=str(r.cell_file), trials=1, optimizer="random", run_dir=tmp_path / "run")
    with pytest.raises(CellOpenError) as err:
        execute(run)
    assert str(err.value).startswith(f"cutter ({tmp_path / 'no-such-tty'}): cannot open")
    assert not [c for c in r.left.commands if c.name in ("MOVE_LINE", "MOVE_JOINT")]  # nothing moved


def test_a_cutter_unplugged_mid_run_pauses_the_run_for_a_person_and_loses_no_trial(tmp_path, rig):
    r = rig()

    def unplug_after_the_first_pull() -> None:
        deadline = time.monotonic() + 120.0  # a hang guard only: the run ends long before
        while not r.sheet.pulls and time.monotonic() < deadline:
            time.sleep(0.05)
        r.grbl.unplug()  # the USB cable comes out while the first sheet is being tested

    threading.Thread(target=unplug_after_the_first_pull, daemon=True).start()
    run, outcome = run_gripper(tmp_path, r, trials=2)
    assert outcome.state == "paused", outcome.reason
    assert "cutter_disconnected on cutter" in outcome.reason
    assert "reconnect the cutter's serial cable, then paperbot resume" in outcome.reason
    store = TrialStore(run.store_file)
    assert [t.trial for t in store.trials("completed")] == [1]
    assert store.trials("failed") == []  # trial 2 is not spent: a resume builds it
    store.close()
    result = subprocess.run(CLI + ["resume", str(run.path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 4  # the port is still gone: refused before anything moves, one line
    assert f"cutter ({r.grbl.port})" in result.stderr and result.stderr.count("\n") == 1


def test_the_cutter_refuses_to_cut_while_the_simulated_mat_still_holds_a_sheet(tmp_path):
    with GrblFirmware(reboot_on_open=True) as grbl:
        config = parse_cell(
            {
                "task": "gripper",
                "devices": {
                    "left_arm": {"type": "sim_arm", "tool": "gripper", "park": [250, 150, 250]},
                    "right_arm": {"type": "sim_arm", "tool": "gripper", "park": [650, 150, 250]},
                    "cutter": {"type": "grbl_cutter", "port": grbl.port, "wake_delay_s": 0.1},
                    "load_cells": {"type": "sim_load_cells"},
                },
            }
        )
        cell, world = build_gripper_cell(config, seed=0)
        assert cell.kind == "mixed"
        cell.open()
        try:
            design = gripper4().as_dict(gripper4().sample(np.random.default_rng(0), 1)[0])
            assert wait_for(cell.cutter.cut(design), timeout_s=10.0) is HandleState.DONE
            assert world.sheet is not None and world.sheet.location == "mat" and world.sheet.design == design
            received = len(grbl.received())
            second = cell.cutter.cut(design)
            assert second.state is HandleState.FAILED and second.fault.kind == "mat_occupied"
            assert len(grbl.received()) == received  # nothing was sent
        finally:
            cell.close()


def test_paperbot_run_drives_the_serial_devices_from_the_cell_file_alone(tmp_path, rig):
    """``paperbot run`` in its own process, nothing patched: the cell file names every port and address."""
    r = rig()
    result = subprocess.run(
        CLI
        + ["run", "gripper", "--cell", str(r.cell_file), "--trials", "1", "--optimizer", "random"]
        + ["--seed", "4", "--run-dir", str(tmp_path / "cli-run")],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stderr
    store = TrialStore(tmp_path / "cli-run" / "trials.sqlite")
    (trial,) = store.trials("completed")
    store.close()
    assert "M2" in sent_jobs(r) and sent_jobs(r)[-1] == "M2"  # its cut went through GRBL
    assert trial.reward == pytest.approx(PULLED_N, rel=0.05)  # the spring this process put between the arms
