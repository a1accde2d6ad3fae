"""What every real runway camera driver shares: frames in, the landing pipeline, handles out.

A driver says how to open one camera, read one frame and release them all
(:meth:`FrameCameras._open_camera`, :meth:`FrameCameras._read`, :meth:`FrameCameras._release`);
this class does the rest: the background of the empty runway and the markers' homography at
``capture_background``, then, ``settle_s`` after ``locate_landing`` was asked, one frame from each
camera measured by :mod:`cell.vision.landing`. Frames are read and measured on the cameras'
worker thread; the tree polls a handle. A camera that cannot be opened, or gives no frame at
open, is a :class:`~cell.devices.lifecycle.DeviceOpenError` naming it; afterwards a missing frame
is a ``camera_miss`` fault.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.interfaces import Landing
from cell.devices.lifecycle import DeviceOpenError
from cell.vision.landing import CameraMiss, LandingMeasurement, ViewModel, build_view_model, merge_views
from cell.vision.runway import RunwayLayout

log = logging.getLogger(__name__)


class FrameCameras:
    """The runway's cameras, one per view of the layout, read by a driver subclass."""

    def __init__(
        self,
        name: str,
        clock: Clock,
        sources: dict[str, Any],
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
        self._sizes: dict[str, tuple[int, int]] = {}
        self._worker: ThreadPoolExecutor | None = None

    # -- what a driver provides -------------------------------------------------------------------

    def _open_camera(self, view: str, source: Any) -> None:
        """Open one camera; raise DeviceOpenError (or any exception, reported as such) if it cannot be."""
        raise NotImplementedError

    def _read(self, view: str) -> np.ndarray | None:
        """One frame of that camera (grey or BGR), None if it gave none."""
        raise NotImplementedError

    def _release(self) -> None:
        """Release every opened camera (called by :meth:`close`; must not raise)."""
        raise NotImplementedError

    # -- lifecycle ----------------------------------------------------------------------------------

    @property
    def address(self) -> str:
        """The sources, for messages."""
        return ", ".join(f"{view}={source}" for view, source in self.sources.items())

    def open(self) -> None:
        """Open every camera and read one frame from each; refuse (DeviceOpenError) if one gives none."""
        for view in self.layout.views:
            source = self.sources[view.name]
            where = f"{view.name}={source}"
            try:
                self._open_camera(view.name, source)
                frame = self._read(view.name)
            except DeviceOpenError:
                self.close()
                raise
            except Exception as exc:  # noqa: BLE001 - a library's own error, reported in one line
                self.close()
                raise DeviceOpenError(self.name, where, f"{type(exc).__name__}: {exc}") from None
            if frame is None:
                self.close()
                raise DeviceOpenError(self.name, where, "opened, but gave no frame")
            log.info("camera %s (%s): %dx%d frames", view.name, source, frame.shape[1], frame.shape[0])
            self._sizes[view.name] = (frame.shape[1], frame.shape[0])
        self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"{self.name}-images")

    def describe(self) -> dict[str, Any]:
        """What ``cell check --connect`` prints: each camera's frame size."""
        sizes = ", ".join(f"{view} {w}x{h}" for view, (w, h) in self._sizes.items())
        return {"state": f"frames {sizes}", "error": None}

    def close(self) -> None:
        """Release the cameras and stop the worker; safe to call twice."""
        self._release()
        if self._worker is not None:
            self._worker.shutdown(wait=False, cancel_futures=True)
            self._worker = None

    # -- work on the worker thread ---------------------------------------------------------------

    def _grab(self, view: str) -> np.ndarray:
        frame = self._read(view)
        if frame is None:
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

    def _command(
        self,
        description: str,
        work: Callable[[], Any],
        done: Callable[[CommandHandle, Any], None],
        delay_s: float = 0.0,
    ) -> CommandHandle:
        """A handle for ``work`` on the worker, started ``delay_s`` of the cell's clock from now."""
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
            confidence = 0.99 if len(measurement.cameras) == 2 else 0.97
            h.succeed(Landing(max(measurement.x_m, 0.0), measurement.y_m, confidence))

        return self._command(
            f"{self.name} locate landing", lambda: self._measure(models), done, self.settle_s
        )
