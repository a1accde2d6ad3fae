"""The gripper's cut pattern: vector paths, SVG, the PNG the Cricut takes, GRBL G-code."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from cell.sheet.cut_pattern import cut_paths, pixel_of, render_png, to_gcode, to_sheet_frame, to_svg
from cell.sheet.gripper_cuts import HALF_DIAGONAL_MM, SHEET_SIDE_MM
from optimizer.spaces.design_space import DesignError

DESIGN = {
    "side_cut_offset_mm": 12.0,
    "central_cut_length_mm": 25.0,
    "side_cut_length_mm": 40.0,
    "central_gap_mm": 10.0,
}
SVG = "{http://www.w3.org/2000/svg}"


def test_frames_and_paths():
    d = HALF_DIAGONAL_MM
    # the pulling corners are the square's lower-left and upper-right corners
    assert to_sheet_frame(-d, 0.0) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert to_sheet_frame(d, 0.0) == pytest.approx((SHEET_SIDE_MM, SHEET_SIDE_MM))
    assert to_sheet_frame(0.0, d) == pytest.approx((0.0, SHEET_SIDE_MM), abs=1e-9)
    pattern = cut_paths(DESIGN)
    assert [p.name for p in pattern.paths] == [
        "central_upper",
        "central_lower",
        "side_left",
        "side_right",
        "outline",
    ]
    assert len(pattern.cuts) == 4 and pattern.outline.closed
    lengths = {p.name: math.dist(*p.points) for p in pattern.cuts}
    assert lengths == pytest.approx(
        {"central_upper": 25.0, "central_lower": 25.0, "side_left": 40.0, "side_right": 40.0}
    )
    # every cut runs parallel to the lower-right to upper-left diagonal
    for p in pattern.cuts:
        (x0, y0), (x1, y1) = p.points
        assert (x1 - x0) == pytest.approx(-(y1 - y0))
    with pytest.raises(DesignError):
        cut_paths({**DESIGN, "side_cut_length_mm": 80.0})


def test_svg_parses_with_mm_units_and_one_path_per_cut():
    text = to_svg(cut_paths(DESIGN))
    root = ET.fromstring(text)
    assert root.tag == SVG + "svg"
    assert root.get("width") == "76.2mm" and root.get("height") == "76.2mm"
    assert root.get("viewBox") == "0 0 76.2 76.2"
    paths = root.findall(SVG + "path")
    assert len(paths) == 5
    assert {p.get("id") for p in paths} == {
        "cut-central-upper",
        "cut-central-lower",
        "cut-side-left",
        "cut-side-right",
        "cut-outline",
    }
    outline = next(p for p in paths if p.get("id") == "cut-outline")
    assert outline.get("d").endswith("Z")
    for p in paths:
        nums = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", p.get("d"))]
        assert all(0.0 <= v <= 76.2 for v in nums)


def test_png_has_the_sheet_size_and_cut_pixels_on_the_cuts(tmp_path):
    pattern = cut_paths(DESIGN)
    target = tmp_path / "gripper.png"
    image = render_png(pattern, target, dpi=300)
    assert image.shape == (900, 900) and image.dtype == np.uint8  # 3 in at 300 dpi
    back = cv2.imread(str(target), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(back, image)
    for p in pattern.cuts:
        (x0, y0), (x1, y1) = p.points
        for f in (0.1, 0.5, 0.9):
            col, row = pixel_of((x0 + f * (x1 - x0), y0 + f * (y1 - y0)), 900)
            assert image[row, col] == 0, (p.name, f)
    # the outline runs along the border; the sheet's centre and a point between cuts are white
    assert image[0, 450] == 0 and image[899, 450] == 0 and image[450, 0] == 0 and image[450, 899] == 0
    col, row = pixel_of((38.1, 38.1), 900)
    assert image[row, col] == 255  # the centre is the bridge between the central cuts
    col, row = pixel_of(to_sheet_frame(6.0, 10.0), 900)
    assert image[row, col] == 255  # on the inner strip, half-way between central and side cut
    assert 0.005 < np.mean(image == 0) < 0.05
    assert render_png(pattern, tmp_path / "low.png", dpi=100).shape == (300, 300)


def test_gcode_stays_on_the_sheet_and_cuts_only_with_the_knife_down():
    lines = to_gcode(cut_paths(DESIGN))
    assert lines[1:3] == ["G21", "G90"]
    assert lines[-1] == "M2"
    z, plunges, cut_moves = None, 0, 0
    pos = None
    for line in lines:
        if line.startswith("("):
            continue
        words = dict((w[0], float(w[1:])) for w in line.split()[1:])
        code = line.split()[0]
        assert code in {"G0", "G1", "G21", "G90", "M2"}, line
        if "Z" in words:
            if code == "G1" and words["Z"] < 0:
                plunges += 1
                assert "F" in words
            z = words["Z"]
        if "X" in words:
            assert 0.0 <= words["X"] <= SHEET_SIDE_MM + 1e-9 and 0.0 <= words["Y"] <= SHEET_SIDE_MM + 1e-9
            if code == "G1":
                assert z is not None and z < 0, "a cutting move with the knife up"
                cut_moves += 1
            else:
                assert z is not None and z > 0, "a travel move with the knife down"
            pos = (words["X"], words["Y"])
    assert plunges == 5  # four cuts and the outline
    assert cut_moves == 4 + 4  # one move per cut, four for the outline
    assert z > 0 and pos == (0.0, 0.0)
    assert any("F600" in line for line in lines)
    shifted = to_gcode(cut_paths(DESIGN), origin_mm=(10.0, 20.0))
    assert "G0 X10.000 Y20.000" in shifted
