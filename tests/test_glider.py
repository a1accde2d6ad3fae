"""The point-mass glider reproduces Stengel's paper-dart figures (shared/reference/physics.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.sim.glider import (
    CURTAIN,
    GROUND,
    TIMEOUT,
    WALL,
    GliderParams,
    GlideState,
    StopLimits,
    equilibrium_glide,
    induced_drag_factor,
    lift_slope,
    simulate_glide,
    simulate_glides,
)

DART = GliderParams()  # Stengel: 3 g, S = 0.017 m^2, AR = 0.86, e = 0.9, C_D0 = 0.02
CL_BEST = 0.2205


def test_polar_check_values():
    assert lift_slope(0.86) == pytest.approx(1.294, abs=5e-4)
    assert induced_drag_factor(0.86, 0.9) == pytest.approx(0.4113, abs=5e-5)
    assert DART.cl_best == pytest.approx(0.2205, abs=5e-5)
    assert DART.drag_coefficient(DART.cl_best) == pytest.approx(0.0400, abs=5e-5)
    assert DART.ld_max == pytest.approx(5.51, abs=0.005)
    assert math.degrees(DART.alpha_for(DART.cl_best)) == pytest.approx(9.8, abs=0.05)


def test_equilibrium_glide_check_values():
    speed, gamma = equilibrium_glide(DART, DART.cl_best)
    assert speed == pytest.approx(3.549, abs=5e-4)
    assert math.degrees(gamma) == pytest.approx(-10.28, abs=5e-3)


def test_equilibrium_glide_is_steady_and_flies_11_m_from_2_m():
    speed, gamma = equilibrium_glide(DART, CL_BEST)
    result = simulate_glide(DART, GlideState(speed, gamma, 2.0), CL_BEST, record=True)
    assert result.reason == GROUND
    assert result.final.x == pytest.approx(11.0, abs=0.05)
    assert result.final.x == pytest.approx(2.0 / math.tan(-gamma), rel=1e-6)
    path = result.path
    assert path is not None
    assert np.ptp(path[:, 1]) < 1e-9 and np.ptp(path[:, 2]) < 1e-9  # V and gamma stay put


@pytest.mark.parametrize(("launch_speed", "expected_m"), [(2.0, 7.6), (5.0, 14.0), (8.0, 15.9)])
def test_level_launch_check_values(launch_speed, expected_m):
    result = simulate_glide(DART, GlideState(launch_speed, 0.0, 2.0), CL_BEST)
    assert result.reason == GROUND
    assert result.final.x == pytest.approx(expected_m, abs=0.1)


def test_step_size_is_converged():
    coarse = simulate_glide(DART, GlideState(8.0, 0.0, 2.0), CL_BEST, dt=0.01).final.x
    fine = simulate_glide(DART, GlideState(8.0, 0.0, 2.0), CL_BEST, dt=0.001).final.x
    assert abs(coarse - fine) < 1e-3


def test_phugoid_period_is_about_stengels():
    speed, gamma = equilibrium_glide(DART, CL_BEST)
    result = simulate_glide(
        DART, GlideState(speed * 1.1, gamma, 50.0), CL_BEST, limits=StopLimits(t_max=8.0), record=True
    )
    assert result.path is not None
    t, v = result.path[:, 0], result.path[:, 1]
    peaks = t[1:-1][(v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])]
    period = float(np.mean(np.diff(peaks)))
    assert period == pytest.approx(1.7, abs=0.15)  # Stengel: 1.7 s (his lift details differ slightly)


def test_bank_turns_towards_the_lower_wing_and_stops_at_the_curtain():
    limits = StopLimits(curtain_y=0.75)
    right = simulate_glide(DART, GlideState(3.5, -0.18, 2.0), CL_BEST, bank=math.radians(10), limits=limits)
    left = simulate_glide(DART, GlideState(3.5, -0.18, 2.0), CL_BEST, bank=math.radians(-10), limits=limits)
    assert right.reason == CURTAIN and right.final.y == pytest.approx(0.75, abs=1e-9)
    assert left.reason == CURTAIN and left.final.y == pytest.approx(-0.75, abs=1e-9)
    assert right.final.x == pytest.approx(left.final.x, abs=1e-9)
    assert right.final.heading > 0.0 > left.final.heading
    straight = simulate_glide(DART, GlideState(3.5, -0.18, 2.0), CL_BEST, limits=limits)
    assert straight.reason == GROUND and right.final.x < straight.final.x


def test_cross_wind_carries_the_glider_sideways():
    speed, gamma = equilibrium_glide(DART, CL_BEST)
    result = simulate_glide(DART, GlideState(speed, gamma, 2.0), CL_BEST, wind=(0.0, 0.1))
    assert result.final.y == pytest.approx(0.1 * result.time, rel=1e-6)


def test_wall_and_timeout_events():
    wall = simulate_glide(DART, GlideState(5.0, 0.0, 2.0), CL_BEST, limits=StopLimits(wall_x=9.0))
    assert wall.reason == WALL and wall.final.x == pytest.approx(9.0, abs=1e-9)
    timeout = simulate_glide(DART, GlideState(5.0, 0.0, 2.0), CL_BEST, limits=StopLimits(t_max=0.5))
    assert timeout.reason == TIMEOUT and timeout.time == pytest.approx(0.5, abs=1e-9)


def test_batch_matches_single_flights():
    speeds = np.array([2.0, 5.0, 8.0, 3.5, 3.5])
    gammas = np.array([0.0, 0.0, 0.0, -0.18, -0.18])
    banks = np.array([0.0, 0.0, 0.0, 0.2, -0.1])
    winds = np.array([0.0, 0.05, 0.0, 0.0, 0.1])
    cd = DART.drag_coefficient(CL_BEST)
    limits = StopLimits(curtain_y=0.75, wall_x=15.0)
    batch = simulate_glides(
        DART.mass_kg,
        DART.wing_area_m2,
        CL_BEST,
        cd,
        speeds,
        gammas,
        2.0,
        bank=banks,
        wind_y=winds,
        limits=limits,
    )
    for i in range(speeds.size):
        one = simulate_glide(
            DART,
            GlideState(speeds[i], gammas[i], 2.0),
            CL_BEST,
            bank=banks[i],
            wind=(0.0, winds[i]),
            limits=limits,
        )
        assert batch.reason[i] == one.reason
        assert batch.x[i] == pytest.approx(one.final.x, abs=1e-9)
        assert batch.y[i] == pytest.approx(one.final.y, abs=1e-9)
        assert batch.time[i] == pytest.approx(one.time, abs=1e-9)
