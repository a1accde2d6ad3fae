"""Real ceiling cameras through OpenCV's ``VideoCapture``: a V4L2 device, a network stream, or files.

Each camera of the runway layout (``near``, ``far``) is opened from its ``source``: an integer
is a V4L2 device index (``/dev/video0`` is 0), a string is anything ``cv2.VideoCapture`` opens
(an ``rtsp://`` or ``http://`` stream, a video file, or an image sequence such as
``frames/near_%04d.png``). Frames go through the same pipeline as the simulated cell's
(:mod:`cell.vision.landing`): a background of the empty runway and the markers' homography at
``capture_background``, then, ``settle_s`` after ``locate_landing`` was asked, one frame from each
camera measured against it.

Grabbing and measuring run on the cameras' worker thread; the tree polls a handle. A camera
that cannot be opened or gives no frame is a :class:`~cell.devices.lifecycle.DeviceOpenError` at
open (naming the camera and its source), a ``camera_miss`` fault afterwards.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.interfaces import Landing
from cell.devices.lifecycle import DeviceOpenError
from cell.vision.landing import CameraMiss, LandingMeasurement, ViewModel, build_view_model, merge_views
from cell.vision.runway import RunwayLayout

log = logging.getLogger(__name__)


class OpenCVCameras:
    """The runway's cameras read with ``cv2.VideoCapture`` (see the module docstring)."""

    def __init__(
        self,
        name: str,
        clock: Clock,
        sources: dict[str, int | str],
        layout: RunwayLayout,
        background_frames: int = 5,
        settle_s: float = 2.0,
    ) -> None:
        """Cameras named as the layout's views, each opened from ``sources[view]`` at :meth:`open`."""
        missing = sorted({v.name for v in layout.views} - set(sources))
        if missing:
            raise ValueError(f"{name}: no source for camera(s) {', '.join(missing)}")
        self.name = name
        self.clock = clock
        self.sources = dict(sources)
        self.layout = layout
        self.background_frames = background_frames
        self.settle_s = settle_s
        self.models: list[ViewModel] | None = None
        self.last_measurement: LandingMeasurement | None = None
        self._captures: dict[str, cv2.VideoCapture] = {}
        self._sizes: dict[str, tuple[int, int]] = {}
        self._worker: ThreadPoolExecutor | None = None

    @property
    def address(self) -> str:
        """The sources, for messages."""
        return ", ".join(f"{view}={source}" for view, source in self.sources.items())

    def open(self) -> None:
        """Open every camera and read one frame from each; refuse (DeviceOpenError) if one gives none."""
        for view in self.layout.views:
            source = self.sources[view.name]
            capture = cv2.VideoCapture(source)
            if not capture.isOpened():
                self.close()
                raise DeviceOpenError(self.name, f"{view.name}={source}", "OpenCV could not open this source")
            self._captures[view.name] = capture
            ok, frame = capture.read()
            if not ok or frame is None:
                self.close()
                raise DeviceOpenError(self.name, f"{view.name}={source}", "opened, but gave no frame")
            log.info("camera %s (%s): %dx%d frames", view.name, source, frame.shape[1], frame.shape[0])
            self._sizes[view.name] = (frame.shape[1], frame.shape[0])
        self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"{self.name}-images")

    def describe(self) -> dict[str, Any]:
        """What ``cell check --connect`` prints: each camera's frame size."""
        sizes = ", ".join(f"{view} {w}x{h}" for view, (w, h) in self._sizes.items())
        return {"state": f"frames {sizes}", "error": None}

    def close(self) -> None:
        """Release the cameras and stop the worker."""
        for capture in self._captures.values():
            capture.release()
        self._captures.clear()
        if self._worker is not None:
            self._worker.shutdown(wait=False, cancel_futures=True)
            self._worker = None

    # -- work on the worker thread ---------------------------------------------------------------

    def _grab(self, view: str) -> np.ndarray:
        ok, frame = self._captures[view].read()
        if not ok or frame is None:
            raise CameraMiss(f"camera {view} ({self.sources[view]}) gave no frame")
        return frame

    def _calibrate(self) -> list[ViewModel]:
        return [
            build_view_model(
                view, [self._grab(view.name) for _ in range(self.background_frames)], self.layout
            )
            for view in self.layout.views
        ]

    def _measure(self, models: list[ViewModel]) -> LandingMeasurement:
        return merge_views(models, {view.name: self._grab(view.name) for view in self.layout.views})

    def _command(self, description: str, work: Any, done: Any, delay_s: float = 0.0) -> CommandHandle:
        """A handle for ``work`` on the worker (after ``delay_s`` of the cell's clock); ``done`` turns its result into the handle's."""
        if self._worker is None:
            return failed_handle(
                description, DeviceFault("camera_miss", self.name, "the cameras are not open")
            )
        start_at = self.clock.now() + delay_s
        job: list[Future[Any]] = []

        def poll(h: CommandHandle) -> None:
            if not job:
                if self.clock.now() < start_at:
                    h.set_progress(0.1)
                    return
                assert self._worker is not None
                job.append(self._worker.submit(work))
            if not job[0].done():
                h.set_progress(0.5)
                return
            try:
                done(h, job[0].result())
            except CameraMiss as exc:
                h.fail(DeviceFault("camera_miss", self.name, str(exc)))

        return CommandHandle(description, poll_hook=poll)

    # -- commands -----------------------------------------------------------------------------------

    def capture_background(self) -> CommandHandle:
        """Take the empty runway's background and fit each camera's homography on its markers."""

        def done(h: CommandHandle, models: list[ViewModel]) -> None:
            self.models = models
            h.succeed(sum(m.markers_seen for m in models))

        return self._command(f"{self.name} capture background", self._calibrate, done)

    def locate_landing(self) -> CommandHandle:
        """``settle_s`` from now (the plane has come to rest), measure a frame from each camera."""
        if self.models is None:
            return failed_handle(
                f"{self.name} locate landing",
                DeviceFault("camera_miss", self.name, "no background taken yet: capture one first"),
            )
        models = self.models

        def done(h: CommandHandle, measurement: LandingMeasurement) -> None:
            self.last_measurement = measurement
            h.succeed(
                Landing(
                    max(measurement.x_m, 0.0),
                    measurement.y_m,
                    0.99 if len(measurement.cameras) == 2 else 0.97,
                )
            )

        return self._command(
            f"{self.name} locate landing", lambda: self._measure(models), done, self.settle_s
        )
