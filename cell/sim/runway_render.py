"""Top-down frames of the simulated runway, for the same camera pipeline that real frames go through.

Each simulated ceiling camera is a pinhole camera about 3.2 m above the floor, looking down
with a small tilt of its own (drawn once per cell from the cell's seed, so the pipeline's
homography has something to find; the pipeline never sees the true one). A frame shows:

- the carpet: a fixed texture per camera (blurred noise for the pile's shading, fine noise for
  its fibres) under a lighting fall-off towards the frame's corners;
- the ArUco floor markers of :func:`cell.vision.runway.standard_layout`, on white cards;
- every plane on the runway: its folded planform (:attr:`cell.sim.airplane_folding.FoldedPlane.planform_mm`),
  white paper, placed with its area centroid where the physics landed it, turned to the heading
  it came to rest at;
- sometimes an occluder: a person crossing the runway (dark clothes, head and shoulders);
- lighting noise per frame: the exposure's gain and offset, and sensor noise per pixel.

Coefficients (grey levels): carpet 95 with 8 (shading) and 5 (fibres) of texture, paper
215 +- 6, clothes 45, sensor noise 2.5, gain 1 +- 0.02, offset +- 1.5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from cell.vision.runway import MARKER_DICTIONARY, CameraView, FloorMarker, RunwayLayout

CAMERA_HEIGHT_M = 3.2
CAMERA_TILT_SD_DEG = 0.5  #: each camera's pitch, roll and yaw away from straight down
CARPET_GREY, CARPET_SHADING, CARPET_FIBRES = 95.0, 8.0, 5.0
PAPER_GREY, PAPER_GREY_SD = 215.0, 6.0
CLOTHES_GREY, HAIR_GREY = 45.0, 30.0
SENSOR_NOISE = 2.5
GAIN_SD, OFFSET_SD = 0.02, 1.5
VIGNETTING = 0.15  #: relative fall-off of light in the frame's corners
CARD_MARGIN = 1.0 / 6.0  #: the white margin around a marker, in marker sides (one ArUco cell)
SUBPIXEL_BITS = 4  #: fillPoly draws at 1/16 px


@dataclass(frozen=True)
class RunwayObject:
    """A shape on the runway floor, in metres: a plane's outline or an occluder's."""

    outline_m: np.ndarray  # (n, 2) polygon in the floor frame
    grey: float


def rotation(pitch_deg: float, roll_deg: float, yaw_deg: float) -> np.ndarray:
    """A small rotation of the camera away from looking straight down."""
    p, r, y = (math.radians(v) for v in (pitch_deg, roll_deg, yaw_deg))
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def floor_to_pixels(view: CameraView, tilt_deg: tuple[float, float, float], height_m: float) -> np.ndarray:
    """The true homography of a pinhole camera ``height_m`` above the centre of ``view``, tilted by ``tilt_deg``.

    Image u runs along floor +x and v along floor +y; the focal length makes the view's x range
    fill the frame's width when the camera looks straight down.
    """
    (x0, x1), (y0, y1) = view.x_range_m, view.y_range_m
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    f = view.width_px * height_m / (x1 - x0)
    k = np.array([[f, 0.0, view.width_px / 2.0], [0.0, f, view.height_px / 2.0], [0.0, 0.0, 1.0]])
    floor_to_camera = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, height_m]])
    return k @ rotation(*tilt_deg) @ floor_to_camera


def _project(homography: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(points_m.reshape(-1, 1, 2).astype(np.float64), homography).reshape(-1, 2)


def _marker_card(marker: FloorMarker, pixels_per_cell: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """The marker's printed card (grey image) and its floor corners (marker plus white margin)."""
    dictionary = cv2.aruco.getPredefinedDictionary(MARKER_DICTIONARY)
    side = 6 * pixels_per_cell  # 4 x 4 cells and a black border cell each side
    image = cv2.aruco.generateImageMarker(dictionary, marker.marker_id, side, borderBits=1)
    card = cv2.copyMakeBorder(image, *(pixels_per_cell,) * 4, cv2.BORDER_CONSTANT, value=255)
    grow = marker.side_m * CARD_MARGIN
    x, y, h = marker.x_m, marker.y_m, marker.side_m / 2.0 + grow
    corners = np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]])
    return card, corners


class SimCamera:
    """One simulated ceiling camera: its view, its true projection, and its empty-runway image."""

    def __init__(self, view: CameraView, layout: RunwayLayout, rng: np.random.Generator) -> None:
        """A camera over ``view`` with a tilt and a carpet drawn from ``rng`` (the cell's, once)."""
        self.view = view
        tilt = tuple(float(v) for v in rng.normal(0.0, CAMERA_TILT_SD_DEG, 3))
        self.homography = floor_to_pixels(view, tilt, CAMERA_HEIGHT_M + float(rng.normal(0.0, 0.05)))
        shape = (view.height_px, view.width_px)
        shading = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 9)
        shading *= CARPET_SHADING / max(float(shading.std()), 1e-6)
        fibres = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 0.7)
        fibres *= CARPET_FIBRES / max(float(fibres.std()), 1e-6)
        v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float32)
        r2 = ((u - shape[1] / 2) / (shape[1] / 2)) ** 2 + ((v - shape[0] / 2) / (shape[0] / 2)) ** 2
        self.light = (1.0 - VIGNETTING * r2 / 2.0).astype(np.float32)
        floor = CARPET_GREY + shading + fibres
        for marker in layout.markers:
            card, corners = _marker_card(marker)
            target = _project(self.homography, corners).astype(np.float32)
            if not _inside(target, shape):
                continue
            h, w = card.shape
            source = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float32)
            warp = cv2.getPerspectiveTransform(source, target)
            drawn = cv2.warpPerspective(
                card.astype(np.float32), warp, (shape[1], shape[0]), flags=cv2.INTER_AREA
            )
            cover = cv2.warpPerspective(np.ones_like(card, dtype=np.float32), warp, (shape[1], shape[0]))
            floor = floor * (1.0 - cover) + (drawn * 0.9 + 10.0) * cover  # printed white is not pure white
        self.floor = floor.astype(np.float32)

    def render(self, objects: list[RunwayObject], rng: np.random.Generator) -> np.ndarray:
        """One grey frame of the runway with ``objects`` on it, lighting and sensor noise from ``rng``."""
        shape = self.floor.shape
        scene = self.floor.copy()
        scale = 1 << SUBPIXEL_BITS
        for item in objects:
            pixels = _project(self.homography, item.outline_m)
            if not np.any((pixels[:, 0] > -50) & (pixels[:, 0] < shape[1] + 50)):
                continue
            points = np.round(pixels * scale).astype(np.int32).reshape(-1, 1, 2)
            cv2.fillPoly(scene, [points], float(item.grey), lineType=cv2.LINE_AA, shift=SUBPIXEL_BITS)
        gain = 1.0 + float(rng.normal(0.0, GAIN_SD))
        offset = float(rng.normal(0.0, OFFSET_SD))
        noise = rng.standard_normal(shape, dtype=np.float32) * SENSOR_NOISE
        frame = scene * self.light * gain + offset + noise
        return np.clip(frame, 0, 255).astype(np.uint8)


def _inside(points: np.ndarray, shape: tuple[int, int]) -> bool:
    return bool(
        np.all(
            (points[:, 0] >= 0) & (points[:, 0] < shape[1]) & (points[:, 1] >= 0) & (points[:, 1] < shape[0])
        )
    )


def plane_outline(
    planform_mm: tuple[tuple[float, float], ...], x_m: float, y_m: float, heading_rad: float
) -> np.ndarray:
    """A folded plane's outline on the floor: area centroid at (x, y), nose towards ``heading``.

    The planform is (s, y) in mm with s running back from the nose: on the floor the nose
    points along the heading, so s maps to minus the heading's direction.
    """
    plan = np.asarray(planform_mm, dtype=np.float64) / 1000.0
    s, y = plan[:, 0], plan[:, 1]
    cross = s * np.roll(y, -1) - np.roll(s, -1) * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-9:
        cs, cy = float(s.mean()), float(y.mean())
    else:
        cs = float(((s + np.roll(s, -1)) * cross).sum() / (6.0 * area))
        cy = float(((y + np.roll(y, -1)) * cross).sum() / (6.0 * area))
    forward = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    right = np.array([-math.sin(heading_rad), math.cos(heading_rad)])
    local = np.stack([-(s - cs), y - cy], axis=1)
    return np.array([x_m, y_m]) + local[:, :1] * forward + local[:, 1:] * right


def person_outline(x_m: float, y_m: float, facing_rad: float) -> list[RunwayObject]:
    """A person seen from above: shoulders (an ellipse 0.52 x 0.28 m) and a head (0.2 m)."""
    t = np.linspace(0.0, 2.0 * math.pi, 40, endpoint=False)
    c, s = math.cos(facing_rad), math.sin(facing_rad)
    rot = np.array([[c, -s], [s, c]])
    shoulders = (rot @ np.stack([0.14 * np.cos(t), 0.26 * np.sin(t)])).T + [x_m, y_m]
    head = (rot @ np.stack([0.1 * np.cos(t) + 0.03, 0.1 * np.sin(t)])).T + [x_m, y_m]
    return [RunwayObject(shoulders, CLOTHES_GREY), RunwayObject(head, HAIR_GREY)]
