"""Cells whose every device is real-typed: the trees run on drivers alone, each answered by an emulator.

A cell file with no ``sim_*`` device builds no simulated world and imports nothing from
``cell/sim`` (:mod:`cell.factory`). Here each task's tree completes trials on such a cell, in a
run process of its own (a small script calling :func:`cell.runtime.session.plan_run` and
:func:`~cell.runtime.session.execute`), which then reports which ``cell.sim`` modules it had
loaded: none.

Whatever the run measures comes from the emulators, so the test process plays the world:

- the airplane cell: two xArm controller emulators (the presser's vacuum cup senses an object,
  an 8 mm holder stands between the folder's fingers, so its grasp of the holder stalls there
  and reads "held"), an ``ippeveprinter`` as the paper feeder, the counted holder rack, and
  OpenCV cameras reading PNG sequences this test renders (with :mod:`cell.sim.runway_render`,
  in this process only): each trial's landing frame shows one more plane than the background
  before it, so the rewards must be the landings drawn;
- the gripper cell: two xArm emulators, the GRBL firmware emulator and the HX711 board, whose
  forces come from a spring this test puts between the two grippers (the cut sheet,
  :mod:`tests.sheet_spring`), stretched by the emulated arms' own tool positions.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from cell.drivers.load_cells import LoadCellCalibration
from cell.emulators.grbl import GrblFirmware
from cell.emulators.hx711 import HX711Firmware
from cell.emulators.xarm import XArmEmulator
from cell.runtime.rundir import TICK_LOG_FILE, RunDirectory
from cell.runtime.status import run_status
from cell.sheet.airplane_folds import HOLDER_GRIP_MM
from cell.sim.airplane_folding import fold_plane
from cell.sim.runway_render import PAPER_GREY, RunwayObject, SimCamera, plane_outline
from cell.vision.runway import standard_layout
from optimizer.stores.sqlite import TrialStore
from tests import ipp_printer
from tests.ipp_printer import Printer, print_command
from tests.sheet_spring import PULLED_N, SheetSpring

# The printer's fixtures (tests/ipp_printer.py), named in this module so that its tests can ask for them
system_bus = ipp_printer.system_bus
start_printer = ipp_printer.start_printer

pytestmark = pytest.mark.device_emulators

ROOT = Path(__file__).resolve().parents[1]
AIRPLANE_EXAMPLE = ROOT / "cell" / "examples" / "airplane-real.yaml"
GRIPPER_EXAMPLE = ROOT / "cell" / "examples" / "gripper-real.yaml"
TIME_SCALE = 4.0  #: the emulated arms move 4x faster than a real arm
QUICK_ARM = {"speed_mm_s": 300.0, "acceleration_mm_s2": 20000.0, "motion_timeout_margin_s": 1.5}
RUN_TIMEOUT_S = 600  #: only a hang guard on the run process: a run here takes well under a minute

RUN_SCRIPT = """\
import json, sys
from cell.runtime.session import execute, plan_run
task, cell, trials, seed, run_dir = sys.argv[1:6]
run = plan_run(task, cell=cell, trials=int(trials), optimizer="random", seed=int(seed), run_dir=run_dir)
outcome = execute(run)
sim = sorted(m for m in sys.modules if m == "cell.sim" or m.startswith("cell.sim."))
print(json.dumps({"state": outcome.state, "reason": outcome.reason, "sim_modules": sim}))
"""
"""The run process: plan and execute a run, then say how it ended and which cell.sim modules it loaded."""


def run_in_own_process(task: str, cell_file: Path, trials: int, run_dir: Path, seed: int = 1) -> dict:
    """Run ``task`` on ``cell_file`` in a fresh Python process; its last stdout line, read as JSON."""
    result = subprocess.run(
        [sys.executable, "-c", RUN_SCRIPT, task, str(cell_file), str(trials), str(seed), str(run_dir)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def tick_lines(run: RunDirectory) -> list[dict]:
    return [json.loads(line) for line in run.tick_log_file.read_text().splitlines() if line.strip()]


def check_real_run(run: RunDirectory, answer: dict, trials: int) -> list:
    """The run completed every trial, in a process without cell.sim, on a cell kind "real"; its trials."""
    assert answer["state"] == "completed", answer["reason"]
    assert answer["sim_modules"] == []
    assert run.read()["cell_kind"] == "real"
    status = run_status(run)
    assert status["cell_kind"] == "real" and status["state"] == "completed" and status["clock"] == "wall"
    store = TrialStore(run.store_file)
    try:
        completed = store.trials("completed")
        assert [t.trial for t in completed] == list(range(1, trials + 1))
        return completed
    finally:
        store.close()


# -- the airplane cell ------------------------------------------------------------------------------

LAYOUT = standard_layout()  #: the cell file's cameras use the standard layout's defaults too
PLANFORM = fold_plane(60.0, 40.0, 60.0, 40.0).planform_mm
BACKGROUND_FRAMES = 5  #: the cameras' default: frames a ClearRunway reads from each camera
#: Frames of the last scene after those the run reads, so that a read the count above missed finds a
#: frame rather than the end of the recording (the rewards then no longer match, and the test says so).
SPARE_FRAMES = 6
#: Where the planes of the trials come to rest (x m along the runway, y m across it, heading rad):
#: the first under the near camera, the second under the far one.
LANDINGS = ((2.6, 0.20, 0.3), (6.3, -0.25, -0.2))


def plane_at(x_m: float, y_m: float, heading_rad: float) -> RunwayObject:
    return RunwayObject(plane_outline(PLANFORM, x_m, y_m, heading_rad), PAPER_GREY)


def runway_scenes(trials: int, recoveries: dict[int, int] | None = None) -> list[list[RunwayObject]]:
    """What the cameras see, frame by frame, as the airplane tree reads them.

    One frame at open; a background (:data:`BACKGROUND_FRAMES`) at the start; per trial, a
    background for each recovery of that trial (``recoveries``: trial to count; RecoverCell
    clears the runway), the landing frame (one plane more) and the background after it. Planes
    stay on the floor: every scene shows those landed so far.
    """
    landed: list[RunwayObject] = []
    scenes: list[list[RunwayObject]] = [[]] + [[]] * BACKGROUND_FRAMES
    for trial in range(1, trials + 1):
        scenes += [list(landed)] * BACKGROUND_FRAMES * (recoveries or {}).get(trial, 0)
        landed.append(plane_at(*LANDINGS[trial - 1]))
        scenes += [list(landed)] + [list(landed)] * BACKGROUND_FRAMES
    return scenes + [list(landed)] * SPARE_FRAMES


def write_sequences(folder: Path, scenes: list[list[RunwayObject]], seed: int = 3) -> dict[str, str]:
    """One PNG sequence per camera, a frame per scene, as a camera's recording would be."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sources = {}
    for view in LAYOUT.views:
        camera = SimCamera(view, LAYOUT, np.random.default_rng(seed))
        for number, scene in enumerate(scenes):
            frame = cv2.cvtColor(camera.render(scene, rng), cv2.COLOR_GRAY2BGR)  # cameras give colour
            cv2.imwrite(str(folder / f"{view.name}_{number:03d}.png"), frame)
        sources[view.name] = str(folder / f"{view.name}_%03d.png")
    return sources


class AirplaneRig:
    """The airplane cell's emulators, the printer and the cell file that names them all."""

    def __init__(self, tmp_path: Path, xarm_emulator, printer: Printer, folder_object_mm: float) -> None:
        self.printer = printer
        self.folder: XArmEmulator = xarm_emulator(
            time_scale=TIME_SCALE, object_in_gripper_mm=folder_object_mm
        )
        self.presser: XArmEmulator = xarm_emulator(time_scale=TIME_SCALE, object_at_cup=True)
        self.tmp_path = tmp_path
        self.data = yaml.safe_load(AIRPLANE_EXAMPLE.read_text())
        self.data["tick_hz"] = 50
        devices = self.data["devices"]
        for role, arm in (("folder", self.folder), ("presser", self.presser)):
            devices[role].update(host=arm.host, **QUICK_ARM)
        devices["feeder"].update(uri=printer.uri, timeout_s=10.0, poll_s=0.1)
        devices["holders"] = {"type": "holder_rack", "count": 10, "slot": devices["holders"]["slot"]}
        self.cell_file = tmp_path / "airplane.yaml"

    def write_cell_file(self, trials: int, recoveries: dict[int, int] | None = None) -> Path:
        sources = write_sequences(self.tmp_path / "frames", runway_scenes(trials, recoveries))
        self.data["devices"]["cameras"].update(
            near=sources["near"], far=sources["far"], settle_s=0.0, background_frames=BACKGROUND_FRAMES
        )
        self.cell_file.write_text(yaml.safe_dump(self.data, sort_keys=False))
        assert all(not entry["type"].startswith("sim_") for entry in self.data["devices"].values())
        return self.cell_file


@pytest.fixture
def airplane_rig(tmp_path, xarm_emulator, start_printer):
    def start(folder_object_mm: float = HOLDER_GRIP_MM) -> AirplaneRig:
        return AirplaneRig(tmp_path, xarm_emulator, start_printer(print_command(tmp_path)), folder_object_mm)

    return start


def throws(run: RunDirectory) -> list[str]:
    """How each throw ended, in order (the tick log's throw_plane lines)."""
    return [
        line["to"]
        for line in tick_lines(run)
        if line["event"] == "status"
        and line["node"].endswith(".throw_plane")
        and line["to"] in ("SUCCESS", "FAILURE")
    ]


def check_landings(completed: list) -> None:
    """Each trial's reward is where its plane lies in the frames, within a centimetre."""
    for trial, (x_m, y_m, _heading) in zip(completed, LANDINGS[: len(completed)], strict=True):
        assert trial.reward == pytest.approx(x_m, abs=0.01), trial.trial
        assert trial.measurement["y_m"] == pytest.approx(y_m, abs=0.01), trial.trial


def test_the_airplane_tree_completes_trials_on_a_cell_of_real_devices_only(tmp_path, airplane_rig):
    rig = airplane_rig()
    cell_file = rig.write_cell_file(trials=2)
    run_dir = tmp_path / "run"
    answer = run_in_own_process("airplane", cell_file, 2, run_dir)
    run = RunDirectory.open(run_dir)
    completed = check_real_run(run, answer, trials=2)
    check_landings(completed)
    store = TrialStore(run.store_file)
    assert [e for e in store.events() if e["state"] == "fault"] == []
    store.close()
    # both throws held their plane (the fingers stalled on the 8 mm holder), swung and let go
    assert throws(run) == ["SUCCESS", "SUCCESS"]
    assert any(c.name == "MOVE_JOINT" for c in rig.folder.commands)  # the throwing swing
    assert len(rig.printer.spooled(".pwg")) == 2  # a page printed for each trial's sheet


def test_a_grasp_onto_nothing_is_a_holder_miss_and_the_trial_completes_after_the_recovery(
    tmp_path, airplane_rig
):
    rig = airplane_rig(folder_object_mm=0.0)  # no holder between the folder's fingers, at first
    cell_file = rig.write_cell_file(trials=1, recoveries={1: 1})
    run_dir = tmp_path / "run"
    seen = threading.Event()
    done = threading.Event()

    def put_the_holder_back_after_the_miss() -> None:
        """Wait for the throw's holder_miss in the tick log, then let the next grasp find a holder."""
        log = run_dir / TICK_LOG_FILE  # RunDirectory.tick_log_file, before the run process makes the run
        offset, partial = 0, b""
        while not done.is_set():
            if log.exists():
                with log.open("rb") as f:  # bytes: a line still being written may end mid-character
                    f.seek(offset)
                    chunk = f.read()
                offset += len(chunk)
                *lines, partial = (partial + chunk).split(b"\n")
                for line in lines:
                    record = json.loads(line) if line.strip() else {}
                    if (
                        record.get("event") == "status"
                        and str(record.get("node", "")).endswith(".throw_plane")
                        and record.get("to") == "FAILURE"
                        and "holder_miss" in record.get("feedback", "")
                    ):
                        rig.folder.object_in_gripper_mm = HOLDER_GRIP_MM
                        seen.set()
                        return
            done.wait(0.02)  # until the event, or the run's end (its ceiling: the run's hang guard)

    watcher = threading.Thread(target=put_the_holder_back_after_the_miss, daemon=True)
    watcher.start()
    try:
        answer = run_in_own_process("airplane", cell_file, 1, run_dir)
    finally:
        done.set()
        watcher.join()
    assert seen.is_set(), "the throw never reported a holder_miss"
    run = RunDirectory.open(run_dir)
    assert run.tick_log_file == run_dir / TICK_LOG_FILE
    completed = check_real_run(run, answer, trials=1)
    check_landings(completed)
    store = TrialStore(run.store_file)
    faults = [e["detail"] for e in store.events(1) if e["state"] == "fault"]
    store.close()
    assert [(f["kind"], f["device"], f["node"].rsplit(".", 1)[-1]) for f in faults] == [
        ("holder_miss", "folder", "throw_plane")
    ]
    assert faults[0]["message"] == "no holder to grasp on the plane"
    assert throws(run) == ["FAILURE", "SUCCESS"]
    assert len(rig.printer.spooled(".pwg")) == 2  # the rebuild loaded a new sheet
    succeeded = {
        line["node"].rsplit(".", 1)[-1]
        for line in tick_lines(run)
        if line["event"] == "status" and ".recover.recover_cell." in line["node"] and line["to"] == "SUCCESS"
    }
    assert {"home_arms", "discard_sheet", "clear_runway"} <= succeeded, succeeded


# -- the gripper cell -------------------------------------------------------------------------------

#: The emulated board's own calibration: the file's slopes, and zero offsets the tare must find.
BOARD = LoadCellCalibration(42800.0, 43150.0, offset_left=61_250.0, offset_right=-48_900.0)


@pytest.fixture
def gripper_rig(tmp_path, xarm_emulator):
    left = xarm_emulator(time_scale=TIME_SCALE)
    right = xarm_emulator(time_scale=TIME_SCALE)
    data = yaml.safe_load(GRIPPER_EXAMPLE.read_text())
    data["tick_hz"] = 50
    devices = data["devices"]
    spring = SheetSpring(left, right, (devices["left_arm"]["base"], devices["right_arm"]["base"]))
    grbl = GrblFirmware(reboot_on_open=True).start()  # an Arduino GRBL resets on open
    board = HX711Firmware(BOARD, noise_counts=40.0, force_source=spring, seed=3).start()
    try:
        for role, arm in (("left_arm", left), ("right_arm", right)):
            devices[role].update(host=arm.host, **QUICK_ARM)
        devices["cutter"].update(port=grbl.port, wake_delay_s=0.1, reply_timeout_s=3.0)
        devices["load_cells"]["port"] = board.port
        assert all(not entry["type"].startswith("sim_") for entry in devices.values())
        cell_file = tmp_path / "gripper.yaml"
        cell_file.write_text(yaml.safe_dump(data, sort_keys=False))
        yield cell_file, spring, grbl
    finally:
        board.stop()
        grbl.stop()


def test_the_gripper_tree_completes_a_trial_on_a_cell_of_real_devices_only(tmp_path, gripper_rig):
    cell_file, spring, grbl = gripper_rig
    run_dir = tmp_path / "run"
    answer = run_in_own_process("gripper", cell_file, 1, run_dir, seed=2)
    run = RunDirectory.open(run_dir)
    (trial,) = check_real_run(run, answer, trials=1)
    assert "M2" in grbl.received()  # the pattern went through GRBL
    pulled = PULLED_N  # the spring at the end of the pull
    assert spring.peak_n == pytest.approx(pulled, rel=0.02)  # the arms did pull the sheet 30 mm
    assert trial.reward is not None and trial.reward > 0.0
    assert trial.reward == pytest.approx(pulled, rel=0.05)  # counts, tare, calibration, filter
    assert (run.path / "trials" / "0001" / "force_traces.csv").is_file()
