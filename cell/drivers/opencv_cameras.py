"""Real ceiling cameras through OpenCV's ``VideoCapture``: a V4L2 device, a network stream, or files.

Each camera of the runway layout (``near``, ``far``) is opened from its ``source``: an integer
is a V4L2 device index (``/dev/video0`` is 0), a string is anything ``cv2.VideoCapture`` opens
(an ``rtsp://`` or ``http://`` stream, a video file, or an image sequence such as
``frames/near_%04d.png``). What is done with the frames is :class:`~cell.drivers.frame_cameras.FrameCameras`'.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.frame_cameras import FrameCameras


class OpenCVCameras(FrameCameras):
    """The runway's cameras read with ``cv2.VideoCapture``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """As :class:`FrameCameras`; ``sources`` are V4L2 indexes or what ``cv2.VideoCapture`` opens."""
        super().__init__(*args, **kwargs)
        self._captures: dict[str, cv2.VideoCapture] = {}

    def _open_camera(self, view: str, source: int | str) -> None:
        capture = cv2.VideoCapture(source)
        if not capture.isOpened():
            raise DeviceOpenError(self.name, f"{view}={source}", "OpenCV could not open this source")
        self._captures[view] = capture

    def _read(self, view: str) -> np.ndarray | None:
        ok, frame = self._captures[view].read()
        return frame if ok and frame is not None else None

    def _release(self) -> None:
        for capture in self._captures.values():
            capture.release()
        self._captures.clear()
