"""The camera pipeline on rendered runway frames: where a plane lies, and every way a frame can mislead."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.sim.airplane_folding import fold_plane
from cell.sim.runway_render import PAPER_GREY, RunwayObject, SimCamera, person_outline, plane_outline
from cell.vision.landing import (
    MIN_MARKERS,
    CameraMiss,
    build_view_model,
    merge_views,
)
from cell.vision.runway import standard_layout

LAYOUT = standard_layout()
PLANE = fold_plane(60.0, 40.0, 60.0, 40.0)


@pytest.fixture(scope="module")
def rig():
    """Two tilted cameras over the runway and their background models of the empty runway."""
    rng = np.random.default_rng(11)
    cameras = [SimCamera(view, LAYOUT, rng) for view in LAYOUT.views]
    models = [build_view_model(c.view, [c.render([], rng) for _ in range(3)], LAYOUT) for c in cameras]
    return cameras, models, rng


def frames(cameras, objects, rng):
    return {c.view.name: c.render(objects, rng) for c in cameras}


def plane_at(x: float, y: float, heading: float = 0.3) -> RunwayObject:
    return RunwayObject(plane_outline(PLANE.planform_mm, x, y, heading), PAPER_GREY)


def test_each_camera_calibrates_on_the_floor_markers_it_sees(rig):
    _, models, _ = rig
    for model in models:
        assert model.markers_seen >= 10, "each camera sees its ten markers on both sides"
        assert model.reprojection_mm < 6.0, f"{model.view.name}: {model.reprojection_mm:.1f} mm"
        assert 0.5 < model.noise < 6.0  # the background's own scatter sets the threshold


@pytest.mark.parametrize(
    ("x", "y", "seen_by"),
    [(0.4, 0.0, ("near",)), (2.7, -0.6, ("near",)), (4.5, 0.3, ("near", "far")), (8.9, 0.7, ("far",))],
)
def test_a_plane_is_located_within_a_centimetre_where_it_lies(rig, x, y, seen_by):
    cameras, models, rng = rig
    landing = merge_views(models, frames(cameras, [plane_at(x, y)], rng))
    assert math.hypot(landing.x_m - x, landing.y_m - y) < 0.01
    assert landing.cameras == seen_by
    assert 0.02 < landing.area_m2 < 0.075
    assert set(landing.masks) == {"near", "far"} and landing.masks["near"].dtype == np.uint8


def test_the_centroid_does_not_depend_on_how_the_plane_points(rig):
    cameras, models, rng = rig
    found = [merge_views(models, frames(cameras, [plane_at(3.0, 0.2, h)], rng)) for h in (-1.2, 0.0, 2.0)]
    assert max(abs(f.x_m - 3.0) for f in found) < 0.01 and max(abs(f.y_m - 0.2) for f in found) < 0.01


def test_an_empty_runway_is_a_miss_not_a_reward(rig):
    cameras, models, rng = rig
    with pytest.raises(CameraMiss, match="no plane found"):
        merge_views(models, frames(cameras, [], rng))


def test_a_person_in_view_is_a_miss(rig):
    cameras, models, rng = rig
    scene = [plane_at(2.0, 0.1), *person_outline(3.0, -0.2, 0.4)]
    with pytest.raises(CameraMiss, match="larger than a plane"):
        merge_views(models, frames(cameras, scene, rng))


def test_two_planes_in_one_view_are_a_miss(rig):
    cameras, models, rng = rig
    with pytest.raises(CameraMiss, match="two plane-sized blobs"):
        merge_views(models, frames(cameras, [plane_at(1.0, 0.0), plane_at(3.0, 0.4)], rng))


def test_cameras_that_disagree_are_a_miss(rig):
    """One plane in each camera's own part of the runway: which landed?"""
    cameras, models, rng = rig
    with pytest.raises(CameraMiss, match="different planes"):
        merge_views(models, frames(cameras, [plane_at(1.5, 0.0), plane_at(7.0, 0.0)], rng))


def test_a_plane_cut_by_a_frame_edge_counts_only_where_it_is_whole(rig):
    cameras, models, rng = rig
    landing = merge_views(models, frames(cameras, [plane_at(4.25, 0.0, 0.0)], rng))  # at the far view's edge
    assert landing.cameras == ("near",) and abs(landing.x_m - 4.25) < 0.01


def test_a_camera_that_sees_too_few_markers_cannot_be_calibrated(rig):
    cameras, _, rng = rig
    near = cameras[0]
    covered = [
        RunwayObject(np.array([[x - 0.6, -1.3], [x + 0.6, -1.3], [x + 0.6, 1.3], [x - 0.6, 1.3]]), 90.0)
        for x in (0.0, 1.5, 3.0, 4.3)
    ]  # boxes over all but a few markers
    with pytest.raises(CameraMiss, match=f"{MIN_MARKERS} needed"):
        build_view_model(near.view, [near.render(covered, rng)], LAYOUT)


def test_colour_frames_from_a_real_camera_go_through_the_same_pipeline(rig):
    cameras, models, rng = rig
    grey_frames = frames(cameras, [plane_at(6.0, -0.3)], rng)
    bgr = {name: np.repeat(frame[:, :, None], 3, axis=2) for name, frame in grey_frames.items()}
    landing = merge_views(models, bgr)
    assert abs(landing.x_m - 6.0) < 0.01 and abs(landing.y_m + 0.3) < 0.01
