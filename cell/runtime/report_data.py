"""What ``paperbot report`` reads from a run directory, and the readings it makes of the saved files.

:func:`read_run` reads run.json, the status and the store once (read-only, no lock; a store that
cannot be read is a sentence for the report, not an error); the other functions read what the
skills saved in the trial folders (landing frames and masks, force traces) and what the tick log
says of faults. :mod:`cell.runtime.report` turns these into the report's sections and figures.
"""

from __future__ import annotations

import json
import re
import sqlite3
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cell.runtime import report_plots as plots
from cell.runtime.run_store import open_run_store
from cell.runtime.rundir import RunDirectory, RunDirError
from cell.runtime.status import run_status
from cell.vision.landing import PLANE_AREA_M2, CameraMiss, build_view_model, find_blobs
from cell.vision.runway import RunwayLayout, standard_layout
from optimizer.stores.rules import StoreError, TrialRecord

FAULT_FEEDBACK = re.compile(r"^([a-z][a-z0-9_]*): [^:]+: ")
"""A skill's FAILURE feedback that names its fault: ``kind: device: message`` (``Skill.fail_with``)."""

LAST_FAULT = re.compile(r"last fault ([a-z][a-z0-9_]*):")
"""The fault kind in a failed trial's reason (``RecordFailedTrial``)."""

TIMEOUT_KIND = "timed out (Timeout node)"
"""A Timeout decorator that failed its child: the tick log shows it, the store records no fault for it."""


@dataclass
class RunData:
    """Everything the report reads from a run directory, read once."""

    run: RunDirectory
    config: dict[str, Any]
    status: dict[str, Any] | None
    problem: str | None  # why the status or the store could not be read (None: read, or not yet made)
    trials: list[TrialRecord]
    events: list[dict[str, Any]]

    @property
    def task(self) -> str:
        return str(self.config.get("task", "?"))

    @property
    def completed(self) -> list[TrialRecord]:
        return [t for t in self.trials if t.state == "completed" and t.reward is not None]

    @property
    def best(self) -> TrialRecord | None:
        """The store's rule: the highest reward, the earliest trial on ties."""
        return min(self.completed, key=lambda t: (-float(t.reward or 0.0), t.trial), default=None)


def read_run(run: RunDirectory) -> RunData:
    """Read run.json, the status and the store (read-only); a store that cannot be read is a problem, not an error."""
    config = run.read()
    try:
        status = run_status(run)
        if run.check_store():  # not born yet: nothing recorded
            return RunData(run, config, status, None, [], [])
        store = open_run_store(run, readonly=True)
        try:
            return RunData(run, config, status, None, store.trials(), store.events())
        finally:
            store.close()
    except (RunDirError, StoreError, sqlite3.Error, OSError) as exc:
        return RunData(run, config, None, str(exc), [], [])


def tick_log_faults(path: Path) -> Counter[str]:
    """Fault kinds the tick log shows: skills' FAILURE lines naming a fault, and Timeout nodes that ran out.

    Read line by line (a log of millions of lines stays cheap: only lines saying FAILURE are
    parsed); a line torn by a kill is skipped. A missing log counts nothing.
    """
    counts: Counter[str] = Counter()
    if not path.is_file():
        return counts
    with path.open("rb") as log:
        for raw in log:
            if b'"FAILURE"' not in raw:
                continue
            try:
                record = json.loads(raw)
            except ValueError:
                continue
            if (
                not isinstance(record, dict)
                or record.get("event") != "status"
                or record.get("to") != "FAILURE"
            ):
                continue
            feedback = str(record.get("feedback") or "")
            match = FAULT_FEEDBACK.match(feedback)
            if match:
                counts[match.group(1)] += 1
            elif record.get("behaviour") == "Timeout" and feedback.startswith("timed out"):
                counts[TIMEOUT_KIND] += 1
    return counts


def reason_group(reason: str | None) -> str:
    """A failed trial's reason, grouped: the last fault's kind where the reason names one."""
    if not reason:
        return "no reason recorded"
    match = LAST_FAULT.search(reason)
    if match:
        return match.group(1)
    return reason.split(";")[0][:48]


def trial_duration(events: list[dict[str, Any]], simulated: bool) -> float | None:
    """Seconds from a trial's first event (its proposal) to its last, on the simulated clock or the wall's."""
    times = (
        [e["sim_time"] for e in events if e["sim_time"] is not None]
        if simulated
        else [e["wall"] for e in events]
    )
    return float(max(times) - min(times)) if times else None


def trial_points(data: RunData, simulated: bool) -> list[plots.TrialPoint]:
    by_trial: dict[int, list[dict[str, Any]]] = {}
    for event in data.events:
        if event["trial"] is not None:
            by_trial.setdefault(int(event["trial"]), []).append(event)
    return [
        plots.TrialPoint(
            trial=t.trial,
            state=t.state,
            reward=t.reward if t.state == "completed" else None,
            attempts=t.attempts,
            duration_s=trial_duration(by_trial.get(t.trial, []), simulated),
        )
        for t in data.trials
    ]


def trial_folder(data: RunData, trial: int) -> Path:
    return data.run.path / "trials" / f"{trial:04d}"


def runway_layout(config: dict[str, Any]) -> RunwayLayout:
    """The runway the cell's cameras were calibrated on (the floor markers of its cell file)."""
    cameras = config.get("cell", {}).get("devices", {}).get("cameras", {})
    sizes = {k: float(cameras[k]) for k in ("marker_side_m", "marker_y_m") if k in cameras}
    return standard_layout(**sizes)


def landing_outlines(
    folder: Path, layout: RunwayLayout, landing: tuple[float, float]
) -> tuple[list[np.ndarray], float | None, str | None]:
    """A trial's landing blobs on the floor, from its saved frames and change masks.

    Each view's homography is fitted, as the landing pipeline does it
    (:func:`~cell.vision.landing.build_view_model`), on the floor markers its saved frame shows;
    the mask's outlines (speckle dropped as :func:`~cell.vision.landing.find_blobs` drops it)
    are mapped through it. Returns ``(floor polygons, distance in m from the nearest plane-sized
    blob's centroid to the stored landing point, or None, a sentence on what was missing)``.
    """
    polygons: list[np.ndarray] = []
    nearest: float | None = None
    missing: list[str] = []
    for view in layout.views:
        mask_path, frame_path = folder / f"landing_{view.name}_mask.png", folder / f"landing_{view.name}.jpg"
        if not mask_path.is_file() or not frame_path.is_file():
            missing.append(f"{view.name}: no saved frame and mask")
            continue
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
        frame = cv2.imread(str(frame_path), cv2.IMREAD_UNCHANGED)
        if mask is None or frame is None:
            missing.append(f"{view.name}: frame or mask unreadable")
            continue
        try:
            model = build_view_model(view, [frame], layout)
        except CameraMiss as exc:
            missing.append(f"{view.name}: {exc}")
            continue
        mask = np.where(mask > 127, 255, 0).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            points = contour.reshape(-1, 1, 2).astype(np.float64)
            if len(points) < 3:
                continue
            floor = cv2.perspectiveTransform(points, model.pixels_to_floor).reshape(-1, 2)
            if abs(cv2.contourArea(floor.astype(np.float32))) >= PLANE_AREA_M2[0] / 4:
                polygons.append(floor)
        for blob in find_blobs(model, mask, PLANE_AREA_M2[0]):
            apart = float(np.hypot(blob.x_m - landing[0], blob.y_m - landing[1]))
            nearest = apart if nearest is None else min(nearest, apart)
    return polygons, nearest, ("; ".join(missing) if missing and not polygons else None)


def read_traces(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """``(t_s, left_n, right_n)`` from a trial's force_traces.csv, or a sentence on why not."""
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        return f"{path.name} unreadable ({exc})"
    if table.shape[1] != 3 or table.shape[0] < 14:
        return (
            f"{path.name} holds a {table.shape[0]} x {table.shape[1]} table, not t_s,left_n,right_n samples"
        )
    return table[:, 0], table[:, 1], table[:, 2]
