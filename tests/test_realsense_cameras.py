"""The RealSense driver on pyrealsense2's own software device, fed with rendered runway frames."""

from __future__ import annotations

import importlib
import sys
import time

import numpy as np
import pytest

from cell.devices.clock import WallClock
from cell.devices.handles import CommandHandle, HandleState
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.realsense_cameras import RealSenseCameras, load_library
from cell.sim.airplane_folding import fold_plane
from cell.sim.runway_render import PAPER_GREY, RunwayObject, SimCamera, plane_outline
from cell.vision.runway import standard_layout
from tests.helpers import unavailable, wait_for

pytestmark = pytest.mark.realsense

LAYOUT = standard_layout()


def pyrealsense2():
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        unavailable(
            f"pyrealsense2 cannot be imported ({exc}): pip install 'paperbot[realsense]' and libusb-1.0-0"
        )


def wait(handle: CommandHandle) -> CommandHandle:
    """``handle``, once resolved."""
    wait_for(handle)
    return handle


class SoftwareCamera:
    """A pyrealsense2 software device with one BGR colour stream, and a way to push frames into it."""

    def __init__(self, rs, width: int, height: int, fps: int = 30) -> None:
        self.rs = rs
        self.device = rs.software_device()
        self.sensor = self.device.add_sensor("RGB Camera")
        intrinsics = rs.intrinsics()
        intrinsics.width, intrinsics.height = width, height
        intrinsics.ppx, intrinsics.ppy, intrinsics.fx, intrinsics.fy = width / 2, height / 2, 600.0, 600.0
        intrinsics.model = rs.distortion.none
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid = rs.stream.color, 0, 0
        stream.width, stream.height, stream.fps, stream.bpp = width, height, fps, 3
        stream.fmt, stream.intrinsics = rs.format.bgr8, intrinsics
        self.profile = self.sensor.add_video_stream(stream)
        self.number = 0
        self.frames: list[np.ndarray] = []  # kept alive: the frame points at their pixels

    def push(self, grey: np.ndarray) -> None:
        image = np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))
        self.frames.append(image)
        frame = self.rs.software_video_frame()
        frame.pixels, frame.bpp, frame.stride = image, 3, image.shape[1] * 3
        frame.timestamp, frame.frame_number = self.number * 33.3, self.number
        frame.domain = self.rs.timestamp_domain.hardware_clock
        frame.profile = self.profile.as_video_stream_profile()
        self.sensor.on_video_frame(frame)
        self.number += 1


def test_a_landing_is_measured_from_frames_a_realsense_device_streams():
    rs = pyrealsense2()
    rng = np.random.default_rng(5)
    renderers = {view.name: SimCamera(view, LAYOUT, np.random.default_rng(5)) for view in LAYOUT.views}
    software = {name: SoftwareCamera(rs, 960, 440) for name in renderers}
    cameras = RealSenseCameras(
        "cameras",
        WallClock(),
        {"near": "sw-near", "far": "sw-far"},
        LAYOUT,
        background_frames=3,
        settle_s=0.0,
        width=960,
        height=440,
        devices={name: camera.device for name, camera in software.items()},
    )

    def show(scene):
        for name, camera in software.items():
            camera.push(renderers[name].render(scene, rng))

    # the driver reads one frame at open: push it from another thread as a camera would stream
    import threading

    streaming = threading.Event()

    def stream_empty_runway():
        while not streaming.is_set():
            show([])
            time.sleep(0.02)

    pusher = threading.Thread(target=stream_empty_runway, daemon=True)
    pusher.start()
    try:
        cameras.open()
        assert cameras.describe()["state"] == "frames near 960x440, far 960x440"
        background = wait(cameras.capture_background())
        assert background.state is HandleState.DONE, background.fault
        streaming.set()
        pusher.join()
        plane = RunwayObject(plane_outline(fold_plane(60, 40, 60, 40).planform_mm, 3.3, 0.2, 0.5), PAPER_GREY)
        show([plane])
        landing = wait(cameras.locate_landing())
        assert landing.state is HandleState.DONE, landing.fault
        assert abs(landing.result.x_m - 3.3) < 0.01 and abs(landing.result.y_m - 0.2) < 0.01
    finally:
        streaming.set()
        cameras.close()


def test_a_stream_of_another_size_is_refused_at_open_naming_the_camera():
    rs = pyrealsense2()
    software = {name: SoftwareCamera(rs, 640, 480) for name in ("near", "far")}
    cameras = RealSenseCameras(
        "cameras",
        WallClock(),
        {"near": "sw-near", "far": "sw-far"},
        LAYOUT,
        devices={name: camera.device for name, camera in software.items()},
    )
    with pytest.raises(
        DeviceOpenError, match=r"cameras \(near=sw-near\): no colour stream of BGR 1280x720 at 30 fps"
    ):
        cameras.open()


def test_a_missing_library_is_one_line_saying_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if not installed
    with pytest.raises(DeviceOpenError, match=r"pip install 'paperbot\[realsense\]'"):
        load_library("cameras", "near=123")


def test_a_cell_file_names_realsense_cameras_by_serial_number(tmp_path):
    from cell.config import CellConfigError
    from cell.factory import build_airplane_cell
    from cell.tasks import load_cell_config

    cell_file = tmp_path / "cell.yaml"
    cell_file.write_text(
        """\
name: lab
devices:
  folder: {type: sim_arm, tool: gripper, park: [200, 250, 300]}
  presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
  feeder: {type: sim_feeder}
  holders: {type: sim_holder_rack, count: 200}
  cameras: {type: realsense_cameras, near: "035422070123", far: "035422070456", fps: 15}
"""
    )
    cell, _ = build_airplane_cell(load_cell_config(cell_file, "airplane"), seed=0)
    assert isinstance(cell.cameras, RealSenseCameras)
    assert cell.cameras.sources == {"near": "035422070123", "far": "035422070456"}
    assert (cell.cameras.width, cell.cameras.height, cell.cameras.fps) == (1280, 720, 15)
    cell_file.write_text(cell_file.read_text().replace("fps: 15", "fps: 200"))
    with pytest.raises(
        CellConfigError, match=r"cell.yaml:7: devices.cameras.fps: Input should be less than or equal to 60"
    ):
        load_cell_config(cell_file, "airplane")
