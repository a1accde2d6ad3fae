"""The simulated ceiling cameras: rendered frames of the runway, measured by the real camera pipeline.

Nothing here hands the landing to the skill: the cameras render what is on the floor
(:mod:`cell.sim.runway_render`) and the landing is what :mod:`cell.vision.landing` makes of those
frames, as it would of a real camera's. A camera miss (:data:`camera_miss` faults) is a person
crossing the runway while the cameras look, which the pipeline refuses to measure through; a
throw that left no new plane, or two, is refused by the pipeline in the same way.

Between throws the runway is cleared (``ClearRunway``: the operator, or a sweeper, picks the
planes up) and a new background of the empty runway is taken. Its frames' noise is drawn from
the cell's own seed, so every background of a run is the same image, and a landing's
measurement depends only on the cell, the plane and the attempt's own frame noise: a run
interrupted and resumed measures what the uninterrupted run measured.

Timing (simulated seconds): a background takes ``background_s`` (1.5 s: three frames a camera
and the marker calibration), a landing search ``locate_s`` (2 s) after the plane is at rest.
The image work (rendering and the pipeline) runs on the cameras' worker thread, never on the
tick; a command is done when its simulated time is up and the worker has answered.
"""

from __future__ import annotations

import math
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from cell.devices.clock import Clock
from cell.devices.handles import CommandHandle, DeviceFault
from cell.devices.interfaces import Landing
from cell.sim.faults import FaultInjector
from cell.sim.random_streams import KeyedStream
from cell.sim.runway_render import (
    PAPER_GREY,
    PAPER_GREY_SD,
    RunwayObject,
    SimCamera,
    person_outline,
    plane_outline,
)
from cell.sim.world import AirplaneWorld, PlaneOnRunway
from cell.vision.landing import CameraMiss, LandingMeasurement, ViewModel, build_view_model, merge_views
from cell.vision.runway import RunwayLayout, standard_layout

BACKGROUND_S = 1.5
LOCATE_S = 2.0
BACKGROUND_FRAMES = 3
REST_HEADING_SD_DEG = 25.0  #: how far from its flight path a landed plane points (it skids and turns)


class SimCameras:
    """Two ceiling cameras over the simulated runway (see the module docstring)."""

    def __init__(
        self,
        name: str,
        clock: Clock,
        world: AirplaneWorld,
        faults: FaultInjector,
        seed: int,
        background_s: float = BACKGROUND_S,
        locate_s: float = LOCATE_S,
        rig_seed: int | None = None,
        layout: RunwayLayout | None = None,
    ) -> None:
        """Cameras over ``world``'s runway; their mounting tilt and the carpet come from ``rig_seed``.

        ``rig_seed`` is the cell's own (the run's seed), so the cameras stay put across sessions;
        per-frame noise comes from the keyed stream started from ``seed``.
        """
        self.name = name
        self.background_s = background_s
        self.locate_s = locate_s
        self.clock = clock
        self.world = world
        self.faults = faults
        self.stream = KeyedStream(seed, 0xCA3)
        self.layout = layout or standard_layout()
        rig = np.random.default_rng([int(seed if rig_seed is None else rig_seed), 0xCA4])
        self.cameras = [SimCamera(view, self.layout, rig) for view in self.layout.views]
        self.models: list[ViewModel] | None = None
        self._empty_runway: list[ViewModel] | None = None  # the background, once computed (always the same)
        self._background_seed = int(rig.integers(2**63))
        self.last_measurement: LandingMeasurement | None = None
        self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"{name}-images")

    # -- the scene ---------------------------------------------------------------------------------

    def _objects(self, now: float, occluded: bool) -> list[RunwayObject]:
        """What lies on the runway now (planes at rest), plus a person if ``occluded``; drawn on the tick."""
        objects = []
        rng = self.stream.rng
        for plane in self.world.planes:
            if plane.lands_at > now or plane.in_background:
                continue  # still in the air, or picked up when the runway was cleared
            if plane.rest_heading_rad is None:
                path = math.atan2(plane.flight.lateral_m, max(plane.flight.distance_m, 0.1))
                plane.rest_heading_rad = path + math.radians(float(rng.normal(0.0, REST_HEADING_SD_DEG)))
                plane.grey = PAPER_GREY + float(rng.normal(0.0, PAPER_GREY_SD))
            objects.append(RunwayObject(_outline(plane), plane.grey))
        if occluded:
            fresh = [p for p in self.world.planes if not p.in_background]
            x = fresh[-1].flight.distance_m if fresh else float(rng.uniform(0.5, 8.5))
            x = min(max(x + float(rng.uniform(-1.0, 1.0)), 0.3), 8.7)
            objects += person_outline(x, float(rng.uniform(-0.5, 0.5)), float(rng.uniform(0, math.pi)))
        return objects

    def _submit(self, work: Any, *args: Any) -> Future[Any]:
        """Run image work on the worker; a simulated clock waits for it (see :meth:`SimClock.hold`)."""
        future = self._worker.submit(work, *args)
        hold = getattr(self.clock, "hold", None)
        if callable(hold):
            hold(future)
        return future

    def _frames(self, objects: list[RunwayObject], seed: int, count: int) -> dict[str, list[np.ndarray]]:
        rng = np.random.default_rng(seed)
        return {cam.view.name: [cam.render(objects, rng) for _ in range(count)] for cam in self.cameras}

    def _calibrate(self) -> list[ViewModel]:
        """The background and calibration of the empty runway (computed once: it is the same every time)."""
        if self._empty_runway is None:
            frames = self._frames([], self._background_seed, BACKGROUND_FRAMES)
            self._empty_runway = [
                build_view_model(cam.view, frames[cam.view.name], self.layout) for cam in self.cameras
            ]
        return self._empty_runway

    def _measure(self, models: list[ViewModel], objects: list[RunwayObject], seed: int) -> LandingMeasurement:
        frames = {name: shots[0] for name, shots in self._frames(objects, seed, 1).items()}
        return merge_views(models, frames)

    # -- commands -----------------------------------------------------------------------------------

    def capture_background(self) -> CommandHandle:
        """Clear the runway and take its background and calibration (``background_s``)."""
        started = self.clock.now()
        job: list[Future[Any]] = []

        def poll(h: CommandHandle) -> None:
            now = self.clock.now()
            if not job:
                job.append(self._submit(self._calibrate))
            if now < started + self.background_s or not job[0].done():
                h.set_progress(0.5)
                return
            try:
                self.models = job[0].result()
            except CameraMiss as exc:
                h.fail(DeviceFault("camera_miss", self.name, str(exc)))
                return
            self.world.absorb_into_background()
            h.succeed(sum(m.markers_seen for m in self.models))

        return CommandHandle(f"{self.name} capture background", poll_hook=poll)

    def locate_landing(self) -> CommandHandle:
        """Find the newest plane at rest: waits while it is still in the air, then measures the frames."""
        occluded = self.faults.happens("camera_miss")
        seed = int(self.stream.rng.integers(2**63))
        ready_at: list[float] = []
        job: list[Future[LandingMeasurement]] = []

        def poll(h: CommandHandle) -> None:
            now = self.clock.now()
            if self.world.newest_landing(now) == "flying":
                h.set_progress(0.1)
                return
            if self.models is None:
                h.fail(DeviceFault("camera_miss", self.name, "no background taken yet: capture one first"))
                return
            if not job:
                ready_at.append(now + self.locate_s)
                job.append(self._submit(self._measure, self.models, self._objects(now, occluded), seed))
            if now < ready_at[0] or not job[0].done():
                h.set_progress(0.5)
                return
            try:
                measurement = job[0].result()
            except CameraMiss as exc:
                h.fail(DeviceFault("camera_miss", self.name, str(exc)))
                return
            self.last_measurement = measurement
            confidence = 0.99 if len(measurement.cameras) == 2 else 0.97
            h.succeed(Landing(max(measurement.x_m, 0.0), measurement.y_m, confidence))

        return CommandHandle(f"{self.name} locate landing", poll_hook=poll)

    def close(self) -> None:
        """Stop the image worker (a measurement in progress is abandoned)."""
        self._worker.shutdown(wait=False, cancel_futures=True)


def _outline(plane: PlaneOnRunway) -> np.ndarray:
    assert plane.rest_heading_rad is not None
    return plane_outline(
        plane.planform_mm, plane.flight.distance_m, plane.flight.lateral_m, plane.rest_heading_rad
    )
