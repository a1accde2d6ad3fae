"""Where the plane landed, from ceiling camera frames: the OpenCV pipeline.

For each camera:

1. **Background** (:class:`ViewModel`): the per-pixel median of a few frames of the runway as it
   is now (planes already on the floor included), and the camera's homography from pixels to
   floor metres, fitted (``cv2.findHomography``) on the corners of the ArUco floor markers it
   finds in that background. A camera that sees fewer than :data:`MIN_MARKERS` markers cannot
   be calibrated: that is a camera fault, not a guess.
2. **Plane** (:func:`find_blobs`): the absolute difference of a new frame against the background,
   blurred, thresholded at a level set from the background's own noise, opened and closed
   (morphology), split into connected blobs. Each blob's outline is mapped to the floor and
   measured there: its area tells a plane (:data:`PLANE_AREA_M2`) from speckle and from
   something much larger (a person, a box); its floor centroid is the landing point.

Then the views are merged (:func:`merge_views`) into one landing in the runway frame: a plane cut
by a frame's edge counts only in the other camera, a plane seen whole by both is the mean of
the two, and anything ambiguous (no plane, two planes, something larger than a plane in view,
two cameras that disagree) is a :class:`CameraMiss` with the reason, never a reward.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cell.vision.runway import MARKER_DICTIONARY, CameraView, RunwayLayout

MIN_MARKERS = 4
"""Markers a camera must see to fit its homography (16 corners; 4 would be the bare minimum)."""

PLANE_AREA_M2 = (0.004, 0.075)
"""Floor area of a paper plane seen from above (m^2): an unfolded A4 sheet is 0.059, a folded dart less."""

MERGE_TOLERANCE_M = 0.08
"""Two cameras that see one plane agree within this; farther apart, they see two things."""

THRESHOLD_FLOOR = 18
"""The difference threshold never goes below this (grey levels), however quiet the background."""


class CameraMiss(Exception):  # noqa: N818 - a miss is an outcome the skill reports, not a bug
    """The frames do not show one plane clearly; the message says what they show instead."""


@dataclass(frozen=True)
class Blob:
    """One connected region of change in a camera's frame, measured on the floor."""

    x_m: float
    y_m: float
    area_m2: float
    area_px: int
    touches_edge: bool


@dataclass
class ViewModel:
    """One camera's background and calibration, made from frames of the runway as it is now."""

    view: CameraView
    background: np.ndarray  # uint8 grey, the per-pixel median
    noise: float  # grey levels: the frames' scatter about the median (robust sigma)
    pixels_to_floor: np.ndarray  # 3 x 3 homography, pixels -> floor metres
    markers_seen: int
    reprojection_mm: float  # RMS distance of the marker corners mapped to the floor from where they are

    @property
    def threshold(self) -> float:
        """The difference that counts as change: 6 sigma of the background's noise, at least :data:`THRESHOLD_FLOOR`."""
        return max(THRESHOLD_FLOOR, 6.0 * self.noise)


@dataclass(frozen=True)
class LandingMeasurement:
    """A landing in the runway frame, and how it was seen."""

    x_m: float
    y_m: float
    area_m2: float
    cameras: tuple[str, ...]  # the views that saw it whole
    masks: dict[str, np.ndarray]  # the thresholded change of each view (for the operator's report)
    frames: dict[str, np.ndarray]  # the frames it was measured on

    def save(self, folder: Path, frames: bool = True) -> list[Path]:
        """Write each view's frame (JPEG) and change mask (PNG) into ``folder``; returns what was written.

        ``frames=False`` writes the masks only (``paperbot run --images masks``: a few kB a trial
        where the frames take about 150 kB). A file that cannot be written (a full disk) is left
        out: the images are for the operator's report, the measurement itself is in the trial store.
        """
        folder.mkdir(parents=True, exist_ok=True)
        written = []
        for name, frame in self.frames.items():
            for path, image, options in (
                (folder / f"landing_{name}.jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 85]),
                (folder / f"landing_{name}_mask.png", self.masks[name], []),
            ):
                if (frames or path.suffix != ".jpg") and cv2.imwrite(str(path), image, options):
                    written.append(path)
        return written


def drop_frames(folder: Path) -> list[Path]:
    """Remove the landing frames (JPEG) from a trial's ``folder``, keeping its masks; returns what was removed.

    ``paperbot run --images failed`` calls it when a trial completes: only the trials that did
    not complete keep the frames they were measured on.
    """
    removed = []
    for path in sorted(folder.glob("landing_*.jpg")):
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def grey(frame: np.ndarray) -> np.ndarray:
    """A frame as 8-bit grey (colour frames from real cameras are BGR)."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.dtype != np.uint8:
        frame = np.clip(frame, 0, 255).astype(np.uint8)
    return frame


def build_view_model(view: CameraView, frames: list[np.ndarray], layout: RunwayLayout) -> ViewModel:
    """The background (median of ``frames``) and the homography fitted on the markers it shows.

    Raises:
        CameraMiss: fewer than :data:`MIN_MARKERS` of the layout's markers are visible.
    """
    if not frames:
        raise ValueError("a background needs at least one frame")
    stack = np.stack([grey(f) for f in frames])
    background = np.median(stack, axis=0).astype(np.uint8)
    if len(frames) > 1:
        deviation = np.abs(stack.astype(np.int16) - background.astype(np.int16))
        noise = float(np.median(deviation)) * 1.4826
    else:
        noise = 3.0
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(MARKER_DICTIONARY), cv2.aruco.DetectorParameters()
    )
    corners, ids, _ = detector.detectMarkers(background)
    image_points, floor_points = [], []
    seen = 0
    for marker_corners, marker_id in zip(corners, ids.ravel() if ids is not None else [], strict=False):
        marker = layout.marker(int(marker_id))
        if marker is None:
            continue  # not one of ours (a stray card): ignore it
        seen += 1
        image_points.append(marker_corners.reshape(4, 2))
        floor_points.append(marker.corners())
    if seen < MIN_MARKERS:
        raise CameraMiss(
            f"camera {view.name}: {seen} floor marker(s) found, {MIN_MARKERS} needed to calibrate "
            "(is something lying on them, or is the camera moved?)"
        )
    image = np.concatenate(image_points).astype(np.float64)
    floor = np.concatenate(floor_points)
    homography, _ = cv2.findHomography(image, floor, method=0)
    if homography is None:
        raise CameraMiss(f"camera {view.name}: the floor markers do not give a homography")
    mapped = cv2.perspectiveTransform(image.reshape(-1, 1, 2), homography).reshape(-1, 2)
    rms_mm = 1000.0 * float(np.sqrt(np.mean(np.sum((mapped - floor) ** 2, axis=1))))
    return ViewModel(view, background, noise, homography, seen, rms_mm)


def change_mask(model: ViewModel, frame: np.ndarray) -> np.ndarray:
    """Where ``frame`` differs from the background: difference, blur, threshold, open, close."""
    difference = cv2.absdiff(grey(frame), model.background)
    difference = cv2.GaussianBlur(difference, (5, 5), 0)
    _, mask = cv2.threshold(difference, model.threshold, 255, cv2.THRESH_BINARY)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))


def find_blobs(model: ViewModel, mask: np.ndarray, min_area_m2: float = PLANE_AREA_M2[0] / 4) -> list[Blob]:
    """The blobs of a change mask, each measured on the floor; speckle below ``min_area_m2`` dropped."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    height, width = mask.shape
    blobs = []
    for contour in contours:
        points = contour.reshape(-1, 2).astype(np.float64)
        if len(points) < 3:
            continue
        floor = cv2.perspectiveTransform(points.reshape(-1, 1, 2), model.pixels_to_floor).reshape(-1, 2)
        moments = cv2.moments(floor.astype(np.float32))
        area = abs(float(moments["m00"]))
        if area < min_area_m2 or moments["m00"] == 0:
            continue
        x, y, w, h = cv2.boundingRect(contour)
        blobs.append(
            Blob(
                x_m=float(moments["m10"] / moments["m00"]),
                y_m=float(moments["m01"] / moments["m00"]),
                area_m2=area,
                area_px=int(cv2.contourArea(contour)),
                touches_edge=x <= 1 or y <= 1 or x + w >= width - 1 or y + h >= height - 1,
            )
        )
    return blobs


def plane_in_view(model: ViewModel, frame: np.ndarray) -> tuple[Blob | None, np.ndarray]:
    """The one plane a camera sees whole (None if it sees none whole), and its change mask.

    Raises:
        CameraMiss: the camera sees something larger than a plane, or two planes.
    """
    mask = change_mask(model, frame)
    blobs = find_blobs(model, mask)
    low, high = PLANE_AREA_M2
    large = [b for b in blobs if b.area_m2 > high]
    if large:
        raise CameraMiss(
            f"camera {model.view.name}: something larger than a plane in view "
            f"({large[0].area_m2:.2f} m^2 at x={large[0].x_m:.2f} m): a person or an object on the runway?"
        )
    planes = [b for b in blobs if b.area_m2 >= low]
    whole = [b for b in planes if not b.touches_edge]
    if len(whole) > 1:
        where = ", ".join(f"x={b.x_m:.2f} m" for b in whole)
        raise CameraMiss(f"camera {model.view.name}: two plane-sized blobs ({where}); which one landed?")
    return (whole[0] if whole else None), mask


def merge_views(models: list[ViewModel], frames: dict[str, np.ndarray]) -> LandingMeasurement:
    """One landing from the frames of every camera (``frames`` by view name).

    Raises:
        CameraMiss: no camera sees a plane whole, the cameras see different things, or one of
            them sees something it should not (see :func:`plane_in_view`).
    """
    seen: list[tuple[str, Blob]] = []
    masks: dict[str, np.ndarray] = {}
    for model in models:
        blob, masks[model.view.name] = plane_in_view(model, frames[model.view.name])
        if blob is not None:
            seen.append((model.view.name, blob))
    if not seen:
        raise CameraMiss("no plane found in the runway images")
    if len(seen) == 2:
        (_, a), (_, b) = seen
        apart = float(np.hypot(a.x_m - b.x_m, a.y_m - b.y_m))
        if apart > MERGE_TOLERANCE_M:
            raise CameraMiss(
                f"the cameras see different planes (x={a.x_m:.2f} m and x={b.x_m:.2f} m, {apart:.2f} m apart)"
            )
    xs = [b.x_m for _, b in seen]
    ys = [b.y_m for _, b in seen]
    areas = [b.area_m2 for _, b in seen]
    return LandingMeasurement(
        x_m=float(np.mean(xs)),
        y_m=float(np.mean(ys)),
        area_m2=float(np.mean(areas)),
        cameras=tuple(name for name, _ in seen),
        masks=masks,
        frames=dict(frames),
    )
