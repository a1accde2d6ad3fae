"""The simulated kirigami pull test: mechanics, the fixture's traces, noise, and the paper's scale."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cell.signals.grip_force import grip_force
from cell.sim.gripper import (
    D_MM,
    MEMBER_NAMES,
    GripperCellConditions,
    chain_members,
    elastica,
    euler_load_n,
    lateral_contraction_mm,
    peak_forces,
    pull_test,
    pull_tests,
)
from optimizer.spaces.gripper import GRIPPER4_NAMES, gripper4

#: Best designs per object size found by tests/benchmarks/gripper_calibration.py (noise off).
BEST = {
    1.5: [7.5, 38.5, 39.4, 7.9],
    5.0: [22.7, 28.4, 27.7, 29.5],
    8.0: [12.6, 16.9, 53.2, 60.0],
}
SIZES = (1.5, 5.0, 8.0)


def as_design(values):
    return dict(zip(GRIPPER4_NAMES, values, strict=True))


def test_euler_load_matches_the_reference_example():
    # physics.md: E = 4 GPa, t = 0.14 mm, w = 10 mm, L = 40 mm, clamped: EI = 9.1e-6 N m^2, P = 0.23 N
    ei = 4e9 * 10e-3 * (0.14e-3) ** 3 / 12.0
    assert ei == pytest.approx(9.15e-6, rel=1e-3)
    assert euler_load_n(10.0, 40.0, end_factor=4.0) == pytest.approx(4 * math.pi**2 * ei / 0.04**2)
    assert euler_load_n(10.0, 40.0, end_factor=4.0) == pytest.approx(0.226, abs=0.001)
    assert euler_load_n(10.0, 40.0) == pytest.approx(0.226 / 4, abs=0.001)  # pinned, the model's ends


def test_elastica_limits_and_known_values():
    # small shortening: apex (2/pi) sqrt(L delta), load P_cr (1 + delta / 2L)
    small = elastica(0.004)
    assert small.apex_ratio == pytest.approx(2.0 / math.pi * math.sqrt(0.004), rel=2e-3)
    assert small.load_factor == pytest.approx(1.002, abs=1e-4)
    # end rotation 90 deg (k = sin 45): K = 1.85407, E = 1.35064
    k, kk, ee = math.sin(math.pi / 4), 1.854075, 1.350644
    right = elastica(2.0 * (1.0 - ee / kk))
    assert 2.0 * (1.0 - ee / kk) == pytest.approx(0.54305, abs=1e-5)
    assert right.end_rotation_rad == pytest.approx(math.pi / 2, abs=1e-4)
    assert right.load_factor == pytest.approx((2 * kk / math.pi) ** 2, rel=1e-5)  # 1.3932
    assert right.apex_ratio == pytest.approx(k / kk, rel=1e-5)  # 0.3814
    # legs touching (delta = L): alpha = 130.7 deg, P = 2.18 P_cr, apex 0.392 L
    full = elastica(1.0)
    assert math.degrees(full.end_rotation_rad) == pytest.approx(130.71, abs=0.01)
    assert full.load_factor == pytest.approx(2.183, abs=1e-3)
    assert full.apex_ratio == pytest.approx(0.3916, abs=1e-3)
    r = np.linspace(0, 1, 50)
    s = elastica(r)
    assert np.all(np.diff(s.load_factor) > 0) and np.all(np.diff(s.end_rotation_rad) > 0)


def test_lateral_contraction_of_the_rhombus():
    assert lateral_contraction_mm(0.0) == pytest.approx(0.0)
    # corners 53.88 + 15 = 68.88 mm from the centre, edges 76.2 mm: the side corners at 32.58 mm
    assert lateral_contraction_mm(30.0) == pytest.approx(D_MM - math.sqrt(76.2**2 - (D_MM + 15.0) ** 2))
    assert lateral_contraction_mm(30.0) == pytest.approx(21.30, abs=0.01)
    u = np.linspace(0, 30, 31)
    assert np.all(np.diff(lateral_contraction_mm(u)) > 0)


def test_chain_members_by_hand():
    # d = 10, Lc = 20, Ls = 40, g = 10: central cuts from 5 to 25, side cuts to 20 (on x = +-10)
    m = chain_members(np.array([[10.0, 20.0, 40.0, 10.0]]))
    names = dict(
        zip(MEMBER_NAMES, zip(m.inner[0], m.outer[0], m.length[0], m.width[0], strict=True), strict=True)
    )
    assert names["bridge"] == pytest.approx((-5.0, 5.0, 10.0, 20.0))
    assert names["inner strips"] == pytest.approx((5.0, 20.0, 15.0, 20.0))
    assert names["edge strips"] == pytest.approx((20.0, 25.0, 5.0, 2.0 * (D_MM - 22.5)))
    assert names["window top"][2] == 0.0  # the side cuts end before the central cuts
    assert names["corner"] == pytest.approx((25.0, D_MM, D_MM - 25.0, D_MM - 25.0))
    # side cuts that do not reach the central cuts leave no bridge and no inner strips
    m = chain_members(np.array([[10.0, 20.0, 10.0, 20.0]]))
    assert m.length[0, 0] == 0.0 and m.length[0, 1] == 0.0 and m.length[0, 2] == pytest.approx(20.0)


def test_traces_have_the_fixture_format():
    r = pull_test(as_design(BEST[5.0]), 5.0, None)
    t = r.traces
    assert t.time_s.shape == t.left_n.shape == t.right_n.shape == (240,)
    assert t.time_s[0] == 0.0 and t.time_s[-1] == pytest.approx(239 / 80)
    assert np.all(np.diff(t.time_s) == pytest.approx(1 / 80))
    # noiseless and centred: both sides alike, starting at zero, peaking at the true force
    assert np.array_equal(t.left_n, t.right_n)
    assert t.left_n[0] == 0.0
    assert r.true_peak_left_n == pytest.approx(t.left_n.max())
    assert r.true_grip_force_n == pytest.approx(0.825, abs=0.01)
    assert r.measured_grip_force_n == pytest.approx(grip_force(t.left_n, t.right_n).force_n)
    assert r.measured_grip_force_n <= r.true_grip_force_n
    assert r.buckling_member == "edge strips"
    assert r.built_design == pytest.approx(as_design(BEST[5.0]))
    with pytest.raises(ValueError, match="missing"):
        pull_test({"side_cut_offset_mm": 10.0}, 5.0, None)


def test_seeded_runs_repeat_and_the_batch_matches_single_trials():
    z = np.array([BEST[5.0], BEST[8.0], BEST[1.5]])
    a = pull_tests(z, 5.0, np.random.default_rng(11))
    b = pull_tests(z, 5.0, np.random.default_rng(11))
    assert np.array_equal(a.left_n, b.left_n) and np.array_equal(a.right_n, b.right_n)
    rng = np.random.default_rng(11)
    for i, row in enumerate(z):
        one = pull_test(as_design(row), 5.0, rng)
        assert np.array_equal(one.traces.left_n, a.left_n[i])
        assert one.measured_grip_force_n == pytest.approx(a.measured_grip_force_n[i])


def test_sensor_noise_drift_and_spikes_at_their_rates():
    # a design that never grips the 8 cm object: the traces are the sensor's error alone
    c = GripperCellConditions()
    z = np.tile(BEST[1.5], (200, 1))
    batch = pull_tests(z, 8.0, np.random.default_rng(5), c)
    assert np.all(batch.true_peak_left_n < 0.02)
    errors = np.concatenate([batch.left_n, batch.right_n])
    spikes = np.abs(errors) > 0.15
    assert spikes.mean() == pytest.approx(c.spike_rate, rel=0.25)
    clean = np.where(spikes, np.nan, errors)
    residual = clean - np.nanmean(clean, axis=1, keepdims=True)
    detrended = residual - np.nanmean(residual * (batch.time_s - 1.5), axis=1, keepdims=True) / np.mean(
        (batch.time_s - 1.5) ** 2
    ) * (batch.time_s - 1.5)
    assert np.nanstd(detrended) == pytest.approx(c.noise_sd_n, rel=0.1)
    # the measurement removes the spikes: measured forces stay near zero
    assert np.all(batch.measured_grip_force_n < 0.05)
    quiet = dataclasses.replace(c, spike_rate=0.0, noise_sd_n=0.0, drift_sd_n_per_s=0.0, offset_sd_n=0.0)
    q = pull_tests(z[:5], 8.0, np.random.default_rng(5), quiet)
    assert np.abs(q.left_n).max() < 0.02


def noiseless_forces() -> dict[float, list[float]]:
    """``forces[design_size][i]``: noiseless peak force (N) of BEST[design_size] on the object SIZES[i]."""
    return {s: [float(peak_forces(np.array(BEST[s]), t)[0]) for t in SIZES] for s in SIZES}


def test_the_best_design_depends_on_the_object_size():
    forces = noiseless_forces()
    for i, target in enumerate(SIZES):
        own = forces[target][i]
        assert all(own > forces[other][i] + 0.2 for other in SIZES if other != target), (target, forces)


def test_the_calibrated_designs_keep_the_models_noiseless_forces():
    # A regression check of the model, not a comparison with the paper: the noiseless peak forces the
    # calibrated model gives BEST (tests/benchmarks/gripper_calibration.py; its measured, noisy counterparts
    # are the table in cell/sim/gripper.py). A change to the model's mechanics or coefficients shows here;
    # test_measured_forces_match_the_papers_table_i compares with the paper.
    forces = noiseless_forces()
    assert forces[5.0] == pytest.approx([0.2489, 0.8117, 0.0], abs=0.005)
    assert forces[1.5] == pytest.approx([0.5542, 0.0120, 0.0], abs=0.005)
    assert forces[8.0] == pytest.approx([0.0, 0.2877, 1.1273], abs=0.005)


#: The paper's force figures (mean, sd in N; sd None where the paper gives none): Fig. 5 and the abstract for
#: the 5 cm design on the 5 cm object, Table I for the rest (the "adapted" designs were found in 50 trials).
PAPER_FORCES_N = {
    (5.0, 5.0): (0.93, None),
    (5.0, 1.5): (0.302, 0.012),
    (5.0, 8.0): (0.055, 0.027),
    (1.5, 1.5): (0.442, 0.080),
    (8.0, 8.0): (1.131, 0.235),
}
PAPER_REL_TOLERANCE = 0.25
"""The model is calibrated to the paper's scale, not fitted to each figure (cell/sim/gripper.py: its 5 cm
optimum is about 15 % under 0.93 N): a figure matches when the model's mean measurement is within 25 % of
the paper's mean, or within two of the paper's standard deviations where that is wider."""


def test_measured_forces_match_the_papers_table_i():
    measured = {}
    for (design, size), (mean, sd) in PAPER_FORCES_N.items():
        z = np.tile(BEST[design], (40, 1))
        m = pull_tests(z, size, np.random.default_rng(1)).measured_grip_force_n.mean()
        measured[design, size] = m
        allowed = max(PAPER_REL_TOLERANCE * mean, 2 * sd if sd is not None else 0.0)
        assert abs(m - mean) <= allowed, f"{design} cm design on {size} cm: {m:.3f} N, paper {mean} N"
    # the paper's own comparison: adapting to the object gives 46 % more force at 1.5 cm, >20 x at 8 cm
    assert measured[1.5, 1.5] >= 1.46 * measured[5.0, 1.5]
    assert measured[8.0, 8.0] > 20 * measured[5.0, 8.0]


def test_random_designs_mostly_fail_and_stay_in_the_paper_range():
    space = gripper4()
    z = space.sample(np.random.default_rng(8), 2000)
    for size in SIZES:
        f = peak_forces(z, size)
        assert np.all(f >= 0.0) and f.max() < 1.2
        assert np.median(f) < 0.05  # most random cuts grip nothing
    f5 = peak_forces(z, 5.0)
    best_of_100 = np.median([f5[i : i + 100].max() for i in range(0, 2000, 100)])
    assert 0.55 < best_of_100 < 0.8  # paper: random search's best of 100 about 0.68 N


def test_noisy_trials_scatter_like_the_paper():
    z = np.tile(BEST[8.0], (30, 1))
    m = pull_tests(z, 8.0, np.random.default_rng(3)).measured_grip_force_n
    assert m.mean() == pytest.approx(1.07, abs=0.08)  # paper: 1.131 +- 0.235
    assert 0.03 < m.std() < 0.25


def test_a_stiffer_sheet_grips_harder():
    z = np.array(BEST[8.0])
    soft = peak_forces(z, 8.0, GripperCellConditions(youngs_modulus_pa=3e9))[0]
    stiff = peak_forces(z, 8.0, GripperCellConditions(youngs_modulus_pa=5e9))[0]
    assert soft < peak_forces(z, 8.0)[0] < stiff
