"""The simulated airplane: folds to glider, the real losses, the runway, noise and scale."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cell.sim.airplane_aero import CM0, polar
from cell.sim.airplane_batch import fly_designs
from cell.sim.airplane_folding import SHEET_MASS_KG, fold_plane
from cell.sim.airplane_throw import AIRPLANE5_NAMES, AirplaneCellConditions, fly_design, throw_plane
from cell.sim.glider import lift_slope

#: Best airplane5 design found by tests/benchmarks/airplane_calibration.py (noise off).
BEST5 = {
    "left_fold_mm": 103.5,
    "left_fold_deg": 45.9,
    "right_fold_mm": 102.1,
    "right_fold_deg": 46.8,
    "release_deg": 86.2,
}
#: Best airplane3 design found there, as airplane5 values (mirrored).
BEST3 = {
    "left_fold_mm": 103.5,
    "left_fold_deg": 49.2,
    "right_fold_mm": 103.5,
    "right_fold_deg": 49.2,
    "release_deg": 82.1,
}
#: A cell without its systematic asymmetry, to look at the plane alone.
QUIET = AirplaneCellConditions(right_fold_bias_mm=0.0, cross_draught_mps=0.0)


def test_sheet_mass_and_dart_geometry():
    assert SHEET_MASS_KG == pytest.approx(4.5e-3, abs=0.05e-3)
    dart = fold_plane(108.0, 45.0, 108.0, 45.0)  # both corners onto the centre line
    assert dart.wing_area_m2 == pytest.approx((216 * 279 - 108 * 108) * 1e-6, rel=1e-9)
    assert dart.span_m == pytest.approx(0.216)
    assert dart.aspect_ratio == pytest.approx(0.216**2 / dart.wing_area_m2, rel=1e-9)
    assert dart.cg_y_m == pytest.approx(0.0, abs=1e-12)
    assert dart.trim_bank_rad == pytest.approx(0.0, abs=1e-12)
    assert dart.sheet_mass_kg == pytest.approx(SHEET_MASS_KG)


def test_folding_moves_mass_but_keeps_it():
    a, b = fold_plane(40.0, 60.0, 40.0, 60.0), fold_plane(100.0, 45.0, 100.0, 45.0)
    assert a.mass_kg == pytest.approx(b.mass_kg, rel=1e-12)
    assert a.cg_s_m != pytest.approx(b.cg_s_m, abs=1e-4)
    assert b.wing_area_m2 < a.wing_area_m2


def test_trim_follows_the_static_margin():
    plane = fold_plane(100.0, 45.0, 100.0, 45.0)
    assert plane.regime == "glide" and plane.static_margin > 0
    alpha = CM0 / plane.static_margin / lift_slope(plane.effective_aspect_ratio)
    assert plane.trim_alpha_rad == pytest.approx(alpha, rel=1e-9)
    cl, _ = polar(alpha, plane.effective_aspect_ratio, plane.cd0)
    assert plane.trim_cl == pytest.approx(cl, rel=1e-9)
    # Below the stall the lift is nearly the linear C_L_alpha * alpha (the gentle stall blend starts).
    assert plane.trim_cl == pytest.approx(lift_slope(plane.effective_aspect_ratio) * alpha, rel=0.06)


def test_noiseless_flights_are_deterministic_and_seeded_ones_repeat():
    assert fly_design(BEST5, None) == fly_design(BEST5, None)
    first = [fly_design(BEST5, np.random.default_rng(3)).distance_m for _ in range(2)]
    assert first[0] == first[1]
    assert fly_design(BEST5, np.random.default_rng(4)).distance_m != first[0]


def test_negative_static_margin_stalls_and_drops_short():
    small = fold_plane(30.0, 60.0, 30.0, 60.0)  # small corner folds: CG far aft
    good = fold_plane(100.0, 45.0, 100.0, 45.0)
    assert small.static_margin < 0 and small.regime == "unstable"
    short = throw_plane(small, 80.0, None, QUIET)
    assert short.distance_m < 2.0
    assert throw_plane(good, 80.0, None, QUIET).distance_m > short.distance_m + 4.0


def test_too_much_nose_weight_dives():
    nose_heavy = fold_plane(107.0, 30.0, 107.0, 30.0)
    good = fold_plane(100.0, 45.0, 100.0, 45.0)
    assert nose_heavy.static_margin > 2 * good.static_margin and nose_heavy.trim_cl < 0.1
    assert (
        throw_plane(nose_heavy, 80.0, None, QUIET).distance_m
        < throw_plane(good, 80.0, None, QUIET).distance_m - 3.0
    )


def test_short_fold_leaves_a_floppy_wing():
    short = fold_plane(40.0, 70.0, 40.0, 70.0)
    long = fold_plane(100.0, 45.0, 100.0, 45.0)
    assert short.crease_left_mm < 60.0 and short.bracing_left < 1.0
    assert short.effective_aspect_ratio < short.aspect_ratio
    assert long.bracing_left == 1.0 and long.effective_aspect_ratio == pytest.approx(long.aspect_ratio)


def test_asymmetry_turns_the_plane_into_a_curtain_and_the_mirror_turns_the_other_way():
    left = dict(BEST5, left_fold_mm=107.0, right_fold_mm=101.0, left_fold_deg=45.0, right_fold_deg=45.0)
    right = dict(left, left_fold_mm=101.0, right_fold_mm=107.0)
    a, b = fly_design(left, None, QUIET), fly_design(right, None, QUIET)
    assert a.hit_curtain and b.hit_curtain
    assert a.lateral_m == pytest.approx(-0.75) and b.lateral_m == pytest.approx(0.75)
    assert a.distance_m == pytest.approx(b.distance_m, abs=1e-6)
    symmetric = fly_design(dict(left, right_fold_mm=107.0), None, QUIET)
    assert not symmetric.hit_curtain and symmetric.lateral_m == pytest.approx(0.0, abs=1e-9)
    assert symmetric.distance_m > a.distance_m + 1.0


def test_curtain_drop_distance_is_where_the_drift_reached_the_curtain():
    plane = dataclasses.replace(fold_plane(100.0, 45.0, 100.0, 45.0), trim_bank_rad=math.radians(8.0))
    flight = throw_plane(plane, 80.0, None, QUIET)
    assert flight.hit_curtain and flight.lateral_m == pytest.approx(0.75)
    straight = throw_plane(dataclasses.replace(plane, trim_bank_rad=0.0), 80.0, None, QUIET)
    assert 0.5 < flight.distance_m < straight.distance_m
    assert flight.flight_time_s < straight.flight_time_s


def test_the_end_wall_caps_the_distance():
    plane = fold_plane(100.0, 45.0, 100.0, 45.0)
    superb = dataclasses.replace(plane, trim_cl=0.4, trim_cd=0.02)  # L/D 20: would fly far past 9 m
    flight = throw_plane(superb, 80.0, None, QUIET)
    assert flight.hit_wall and flight.distance_m == 9.0


def test_the_cells_asymmetry_is_compensated_by_an_asymmetric_design():
    best5, best3 = fly_design(BEST5, None), fly_design(BEST3, None)
    assert best5.distance_m >= 6.0
    assert best5.distance_m > best3.distance_m + 0.4
    assert abs(BEST5["left_fold_mm"] - BEST5["right_fold_mm"]) < 5.0  # slightly asymmetric


def test_release_angle_matters_and_the_best_design_is_thrown_late():
    releases = np.linspace(0.0, 90.0, 10)
    d = [fly_design(dict(BEST5, release_deg=r), None).distance_m for r in releases]
    assert d[0] < 4.0 < 6.0 < d[-1]
    assert np.corrcoef(releases, d)[0, 1] > 0.8


def test_repeated_throws_of_a_good_design_scatter_by_tens_of_cm():
    rng = np.random.default_rng(11)
    d = np.array([fly_design(BEST5, rng).distance_m for _ in range(60)])
    assert 0.05 < d.std() < 0.8
    assert abs(d.mean() - fly_design(BEST5, None).distance_m) < 0.6


def test_launch_kinematics():
    c = AirplaneCellConditions()
    speeds = [c.launch(r)[0] for r in (0.0, 45.0, 90.0)]
    assert speeds[0] < speeds[1] < speeds[2] == pytest.approx(c.launch_speed_max_mps)
    level = (c.launch_level_deg) / c.launch_turn
    speed, gamma, height = c.launch(level)
    assert gamma == pytest.approx(0.0, abs=1e-12) and height == pytest.approx(2.0)


def test_random_designs_mostly_land_near_the_start():
    from optimizer.spaces.airplane import airplane5  # the space the cell is driven by

    rng = np.random.default_rng(5)
    z = airplane5().sample(rng, 300)
    d = fly_designs(z, rng).distance_m
    assert np.median(d) < 1.6
    assert 2.0 < d.max() < 8.0


def test_batch_flights_equal_single_flights_draw_for_draw():
    z = np.array(
        [[100.0, 45.0, 100.0, 45.0, r] for r in (20.0, 50.0, 80.0)] + [[40.0, 60.0, 60.0, 30.0, 70.0]]
    )
    batch = fly_designs(z, np.random.default_rng(9))
    rng = np.random.default_rng(9)
    single = [fly_design(dict(zip(AIRPLANE5_NAMES, row, strict=True)), rng) for row in z]
    assert batch.distance_m == pytest.approx([f.distance_m for f in single], abs=1e-9)
    assert list(batch.hit_curtain) == [f.hit_curtain for f in single]


def test_impossible_folds_are_refused():
    with pytest.raises(ValueError, match="cross"):
        fold_plane(130.0, 10.0, 120.0, 10.0)
    with pytest.raises(ValueError, match="nose edge"):
        fold_plane(-5.0, 10.0, 50.0, 10.0)
    with pytest.raises(ValueError, match="missing"):
        fly_design({"left_fold_mm": 50.0}, None)
