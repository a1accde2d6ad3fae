"""The runway as the ceiling cameras see it: its floor frame, the floor markers, each camera's view.

Floor frame (metres): ``x`` along the runway from the launch line (0) to the end wall (9), ``y``
across it, positive to the right, curtains at ``y = +-0.75``. ArUco markers (OpenCV's 4x4
dictionary, printed black on white cards) are taped to the floor just outside the curtains
every metre and once in the middle of the cameras' overlap, so that each camera sees at least
ten of them; a camera's homography from pixels to the floor is fitted on the corners of the
markers it sees. Two cameras share the runway, each covering a bit more than half of it; a
plane is always whole in at least one of them because the overlap is wider than a plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

RUNWAY_LENGTH_M = 9.0
RUNWAY_HALF_WIDTH_M = 0.75
MARKER_DICTIONARY = cv2.aruco.DICT_4X4_50
"""The ArUco dictionary of the floor markers (4x4 cells: large cells, readable from the ceiling)."""


@dataclass(frozen=True)
class FloorMarker:
    """One ArUco marker on the floor: its id, its centre and side (m), axes along the floor's."""

    marker_id: int
    x_m: float
    y_m: float
    side_m: float

    def corners(self) -> np.ndarray:
        """The four corners in the floor frame, in ArUco's order.

        That is top-left, top-right, bottom-right, bottom-left as the marker image is drawn: its
        top edge towards -y, its left edge towards -x.
        """
        h = self.side_m / 2.0
        x, y = self.x_m, self.y_m
        return np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]], dtype=np.float64)


@dataclass(frozen=True)
class CameraView:
    """The part of the floor one camera covers (m), and the frame size it delivers (px)."""

    name: str
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    width_px: int
    height_px: int


@dataclass(frozen=True)
class RunwayLayout:
    """The markers and the camera views of one runway."""

    markers: tuple[FloorMarker, ...]
    views: tuple[CameraView, ...]
    length_m: float = RUNWAY_LENGTH_M
    half_width_m: float = RUNWAY_HALF_WIDTH_M

    def marker(self, marker_id: int) -> FloorMarker | None:
        """The marker of that id, if the layout has one."""
        for marker in self.markers:
            if marker.marker_id == marker_id:
                return marker
        return None

    def markers_in(self, view: CameraView) -> list[FloorMarker]:
        """The markers wholly inside ``view``'s floor region."""
        (x0, x1), (y0, y1) = view.x_range_m, view.y_range_m
        return [
            m
            for m in self.markers
            if x0 <= m.x_m - m.side_m / 2
            and m.x_m + m.side_m / 2 <= x1
            and y0 <= m.y_m - m.side_m / 2
            and m.y_m + m.side_m / 2 <= y1
        ]


def standard_layout(
    marker_side_m: float = 0.15, marker_y_m: float = 0.92, width_px: int = 960, height_px: int = 440
) -> RunwayLayout:
    """The paper's 9 m x 1.5 m runway with two ceiling cameras, markers along both sides.

    Camera ``near`` covers x in [-0.4, 4.8] m, ``far`` x in [4.2, 9.4] m, both y in +-1.19 m:
    at 960 x 440 px that is about 5.4 mm a pixel, a plane some 40 px long.
    """
    xs = [0.0, 1.0, 2.0, 3.0, 4.0, 4.5, 5.0, 6.0, 7.0, 8.0, 9.0]
    markers = []
    for i, x in enumerate(xs):
        markers.append(FloorMarker(2 * i, x, -marker_y_m, marker_side_m))
        markers.append(FloorMarker(2 * i + 1, x, marker_y_m, marker_side_m))
    views = (
        CameraView("near", (-0.4, 4.8), (-1.19, 1.19), width_px, height_px),
        CameraView("far", (4.2, 9.4), (-1.19, 1.19), width_px, height_px),
    )
    return RunwayLayout(tuple(markers), views)
