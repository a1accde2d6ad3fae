"""The paper's ceiling cameras, two Intel RealSense D435i, read through ``pyrealsense2``.

An optional extra (``pip install 'paperbot[realsense]'``): the library is imported only when a
cell file names ``realsense_cameras``, and a missing library, or a missing ``libusb-1.0`` under it
(Debian package ``libusb-1.0-0``), is a one-line :class:`~cell.devices.lifecycle.DeviceOpenError`
saying what to install. Each camera is found by its serial number (``rs-enumerate-devices``
lists them); its colour sensor streams BGR frames of the size and rate asked into a frame
queue, from which the pipeline of :class:`~cell.drivers.frame_cameras.FrameCameras` takes the
newest. Depth is not used: the floor is a plane, and the markers' homography maps it.

``devices`` may hand in devices already made (a ``pyrealsense2.software_device`` fed with
rendered frames in the tests); the sensor code is the same for both.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.frame_cameras import FrameCameras

FRAME_TIMEOUT_MS = 2000
INSTALL_HINT = "pip install 'paperbot[realsense]' (the pyrealsense2 wheel)"


def load_library(device: str, address: str) -> Any:
    """``pyrealsense2``, or a DeviceOpenError saying what is missing and how to install it."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        text = str(exc)
        if "libusb" in text:
            answer = f"pyrealsense2 needs libusb-1.0: install the system package libusb-1.0-0 ({text})"
        else:
            answer = f"the pyrealsense2 library is not installed: {INSTALL_HINT}"
        raise DeviceOpenError(device, address, answer) from None


class RealSenseCameras(FrameCameras):
    """Two RealSense cameras by serial number (see the module docstring)."""

    def __init__(
        self,
        *args: Any,
        width: int = 1280,
        height: int = 720,
        fps: int = 30,
        devices: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        """As :class:`FrameCameras`, ``sources`` being serial numbers; colour frames of ``width`` x ``height`` at ``fps``."""
        super().__init__(*args, **kwargs)
        self.width, self.height, self.fps = width, height, fps
        self._given = dict(devices or {})
        self._sensors: dict[str, Any] = {}
        self._queues: dict[str, Any] = {}

    def _open_camera(self, view: str, source: str) -> None:
        where = f"{view}={source}"
        rs = load_library(self.name, where)
        device = self._given.get(view) or self._find(rs, view, source)
        for sensor in device.query_sensors():
            for profile in sensor.get_stream_profiles():
                video = profile.as_video_stream_profile() if profile.is_video_stream_profile() else None
                if (
                    video is not None
                    and profile.stream_type() == rs.stream.color
                    and profile.format() == rs.format.bgr8
                    and (video.width(), video.height(), profile.fps()) == (self.width, self.height, self.fps)
                ):
                    queue = rs.frame_queue(2)  # the newest frames only: a landing is measured now
                    sensor.open(profile)
                    sensor.start(queue)
                    self._sensors[view], self._queues[view] = sensor, queue
                    return
        raise DeviceOpenError(
            self.name,
            where,
            f"no colour stream of BGR {self.width}x{self.height} at {self.fps} fps on this camera",
        )

    def _find(self, rs: Any, view: str, serial: str) -> Any:
        found = []
        for device in rs.context().query_devices():
            number = device.get_info(rs.camera_info.serial_number)
            if number == serial:
                return device
            found.append(number)
        raise DeviceOpenError(
            self.name,
            f"{view}={serial}",
            f"no RealSense camera with this serial number (connected: {', '.join(found) or 'none'})",
        )

    def _read(self, view: str) -> np.ndarray | None:
        queue = self._queues[view]
        try:
            frame = queue.wait_for_frame(FRAME_TIMEOUT_MS)
        except RuntimeError:  # pyrealsense2's timeout
            return None
        newer = queue.poll_for_frame()
        while newer:  # drop what queued up while nobody looked
            frame, newer = newer, queue.poll_for_frame()
        return np.asanyarray(frame.get_data()).copy()

    def _release(self) -> None:
        for sensor in self._sensors.values():
            for stop in (sensor.stop, sensor.close):
                try:
                    stop()
                except RuntimeError:
                    pass  # already stopped
        self._sensors.clear()
        self._queues.clear()
