"""Measuring skills: where the plane landed (the reward), and re-baselining the runway cameras."""

from __future__ import annotations

from typing import Any

from py_trees.ports import PortInformation

from cell.devices.handles import CommandHandle, DeviceFault, future_handle
from cell.devices.interfaces import Landing
from skills.base import DeviceSkill, Step

MIN_CONFIDENCE = 0.5


class MeasureLanding(DeviceSkill):
    """Locate the newest plane on the runway; its distance is the trial's reward.

    The measurement is committed to the trial store (state ``measured``) before the node
    succeeds, so a crash after it loses nothing; the commit and the images (frames and masks,
    ``RUN_DIR/trials/NNNN/``) are written off the tick. A camera miss is a fault, never a reward.
    """

    TASKS = frozenset({"airplane"})

    INPUT_PORTS = {"trial": PortInformation(int, required=True, description="trial number")}
    OUTPUT_PORTS = {
        "distance_m": PortInformation(float, required=False, description="distance flown along the runway"),
    }
    ACTION = "measuring landing"

    def plan(self) -> list[Step]:
        """Two steps: the cameras locate the plane; the measurement is committed and its images saved."""
        cameras = self.airplane_cell().cameras
        self._landing: Landing | None = None

        def check(results: list[Any]) -> DeviceFault | None:
            landing = results[0]
            if not isinstance(landing, Landing) or landing.confidence < MIN_CONFIDENCE:
                return DeviceFault("camera_miss", cameras.name, f"unreliable landing fix {landing!r}")
            self._landing = landing
            return None

        def record() -> list[CommandHandle]:
            """Off the tick: the store commits the measurement, the files' thread saves what was seen."""
            landing, ctx = self._landing, self.ctx
            assert landing is not None
            trial, sim_time = self.get_input("trial"), ctx.sim_time
            measurement = {"x_m": landing.x_m, "y_m": landing.y_m, "confidence": landing.confidence}
            commit = ctx.store_job(
                lambda store: store.mark_measured(trial, landing.x_m, measurement, sim_time=sim_time)
            )
            handles = [future_handle("commit the measurement", commit)]
            seen = getattr(cameras, "last_measurement", None)  # frames and masks, if it has them
            if seen is not None and ctx.artifacts_dir is not None:
                saving = ctx.file_job(seen.save, ctx.artifacts_dir / f"{trial:04d}", ctx.images != "masks")
                handles.append(future_handle("save the landing images", saving))
            return handles

        return [
            Step("locate the plane on the runway", cameras.locate_landing, check),
            Step("record the landing", record),
        ]

    def finish(self) -> None:
        """Write the distance (the measurement is committed: the last step waited for it)."""
        assert self._landing is not None
        landing = self._landing
        self._set_output("distance_m", float(landing.x_m))
        self.feedback_message = f"landed at {landing.x_m:.2f} m (lateral {landing.y_m:+.2f} m)"


class ClearRunway(DeviceSkill):
    """Make the runway measurable again: planes now on the floor become the cameras' background."""

    TASKS = frozenset({"airplane"})

    ACTION = "clearing runway"

    def plan(self) -> list[Step]:
        """One step: capture a new background."""
        return [Step("capture a new runway background", self.airplane_cell().cameras.capture_background)]
