"""Real cameras through cv2.VideoCapture: image sequences written from rendered frames stand in for the devices."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from cell.devices.clock import WallClock
from cell.devices.handles import CommandHandle, HandleState
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.opencv_cameras import OpenCVCameras
from cell.factory import build_airplane_cell
from cell.sim.airplane_folding import fold_plane
from cell.sim.runway_render import PAPER_GREY, RunwayObject, SimCamera, person_outline, plane_outline
from cell.tasks import load_cell_config
from cell.vision.runway import standard_layout
from tests.helpers import wait_for

LAYOUT = standard_layout()
PLANE = fold_plane(60.0, 40.0, 60.0, 40.0)


def wait(handle: CommandHandle) -> CommandHandle:
    """``handle`` once it is resolved (the tests' one wait, :func:`tests.helpers.wait_for`)."""
    wait_for(handle)
    return handle


def write_sequences(folder: Path, scenes: list[list[RunwayObject]], seed: int = 3) -> dict[str, str]:
    """One PNG sequence per camera, a frame per scene, as a camera's recording would be."""
    rng = np.random.default_rng(seed)
    cameras = [SimCamera(view, LAYOUT, np.random.default_rng(seed)) for view in LAYOUT.views]
    sources = {}
    for camera in cameras:
        for number, scene in enumerate(scenes):
            frame = cv2.cvtColor(camera.render(scene, rng), cv2.COLOR_GRAY2BGR)  # cameras give colour
            cv2.imwrite(str(folder / f"{camera.view.name}_{number:03d}.png"), frame)
        sources[camera.view.name] = str(folder / f"{camera.view.name}_%03d.png")
    return sources


def test_a_landing_is_measured_from_the_frames_a_capture_device_gives(tmp_path):
    plane = RunwayObject(plane_outline(PLANE.planform_mm, 5.6, -0.25, 0.4), PAPER_GREY)
    # the frame read at open, five of the empty runway for the background, then the landed plane
    sources = write_sequences(tmp_path, [[]] * 6 + [[plane]])
    cameras = OpenCVCameras("cameras", WallClock(), sources, LAYOUT, background_frames=5, settle_s=0.0)
    cameras.open()
    try:
        assert cameras.describe()["state"] == "frames near 960x440, far 960x440"
        background = wait(cameras.capture_background())
        assert background.state is HandleState.DONE
        assert [m.markers_seen >= 10 for m in cameras.models] == [True, True]
        landing = wait(cameras.locate_landing())
        assert landing.state is HandleState.DONE, landing.fault
        assert abs(landing.result.x_m - 5.6) < 0.01 and abs(landing.result.y_m + 0.25) < 0.01
        saved = cameras.last_measurement.save(tmp_path / "trial")
        assert {p.name for p in saved} >= {"landing_near.jpg", "landing_far_mask.png"}
        after = wait(cameras.locate_landing())  # the recording has ended
        assert after.state is HandleState.FAILED and "gave no frame" in after.fault.message
    finally:
        cameras.close()


def test_a_person_in_the_frames_is_a_camera_miss(tmp_path):
    plane = RunwayObject(plane_outline(PLANE.planform_mm, 2.0, 0.0, 0.0), PAPER_GREY)
    sources = write_sequences(tmp_path, [[]] * 6 + [[plane, *person_outline(2.6, 0.3, 0.0)]])
    cameras = OpenCVCameras("cameras", WallClock(), sources, LAYOUT, background_frames=5, settle_s=0.0)
    cameras.open()
    try:
        assert wait(cameras.capture_background()).state is HandleState.DONE
        landing = wait(cameras.locate_landing())
        assert landing.state is HandleState.FAILED and landing.fault.kind == "camera_miss"
        assert "larger than a plane" in landing.fault.message
    finally:
        cameras.close()


def test_a_source_that_does_not_open_is_refused_at_open_naming_it(tmp_path):
    sources = {"near": str(tmp_path / "none_%03d.png"), "far": str(tmp_path / "none_%03d.png")}
    cameras = OpenCVCameras("cameras", WallClock(), sources, LAYOUT)
    with pytest.raises(DeviceOpenError, match=r"cameras \(near=.*none_%03d.png\)"):
        cameras.open()


def test_a_locate_before_any_background_is_a_miss(tmp_path):
    cameras = OpenCVCameras("cameras", WallClock(), write_sequences(tmp_path, [[]]), LAYOUT)
    cameras.open()
    try:
        handle = cameras.locate_landing()
        assert handle.state is HandleState.FAILED and "no background" in handle.fault.message
    finally:
        cameras.close()


def test_a_cell_file_names_opencv_cameras_and_the_factory_builds_them(tmp_path):
    cell_file = tmp_path / "cell.yaml"
    cell_file.write_text(
        """\
name: lab
tick_hz: 10
devices:
  folder: {type: sim_arm, tool: gripper, park: [200, 250, 300]}
  presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
  feeder: {type: sim_feeder}
  holders: {type: sim_holder_rack, count: 200}
  cameras: {type: opencv_cameras, near: 0, far: "rtsp://127.0.0.1:8554/far", settle_s: 3}
"""
    )
    config = load_cell_config(cell_file, "airplane")
    cell, _ = build_airplane_cell(config, seed=0)
    assert isinstance(cell.cameras, OpenCVCameras)
    assert cell.cameras.sources == {"near": 0, "far": "rtsp://127.0.0.1:8554/far"}
    assert not config.simulated  # real cameras put the cell on the wall clock
    cell_file.write_text(cell_file.read_text().replace("near: 0", "near: -1"))
    from cell.config import CellConfigError

    with pytest.raises(
        CellConfigError, match=r"cell.yaml:8: devices.cameras.near.*V4L2 device index is 0 or more"
    ):
        load_cell_config(cell_file, "airplane")
