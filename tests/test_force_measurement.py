"""The paper's force measurement: median 5 ('valid'), mean 10 ('valid'), peak; the two cells' mean."""

from __future__ import annotations

import numpy as np
import pytest

from cell.signals.grip_force import (
    channel_peak,
    filtered_peaks,
    grip_force,
    median_filter,
    moving_average,
)


def test_constant_trace_reads_its_value():
    trace = np.full(240, 0.42)
    peak = channel_peak(trace)
    assert peak.force_n == pytest.approx(0.42, abs=1e-12)
    assert median_filter(trace).shape == (236,)  # 240 - 5 + 1
    assert moving_average(median_filter(trace)).shape == (227,)  # 236 - 10 + 1


def test_step_reaches_its_height_once_the_mean_is_past_it():
    trace = np.zeros(240)
    trace[120:] = 1.0
    smooth = moving_average(median_filter(trace))
    # median output i covers samples i..i+4: it is 1 from i = 118 (three of five samples are 1)
    med = median_filter(trace)
    assert med[117] == 0.0 and med[118] == 1.0
    # the mean output j covers median outputs j..j+9: it climbs by 0.1 from j = 109 to j = 118
    assert smooth[108] == 0.0
    assert smooth[109] == pytest.approx(0.1)
    assert smooth[113] == pytest.approx(0.5)
    assert smooth[118] == pytest.approx(1.0)
    peak = channel_peak(trace)
    assert peak.force_n == pytest.approx(1.0)
    assert peak.index == 118
    assert peak.time_s == pytest.approx((118 + 6.5) / 80.0)


def test_single_spike_is_removed_wherever_it_is():
    for where in (0, 1, 100, 238, 239):
        trace = np.full(240, 0.5)
        trace[where] = 5.0
        assert channel_peak(trace).force_n == pytest.approx(0.5, abs=1e-12), where
    # two neighbouring spikes are removed too; three in a row are a real force for a median of 5
    trace = np.full(240, 0.5)
    trace[50:52] = 5.0
    assert channel_peak(trace).force_n == pytest.approx(0.5)
    trace[50:53] = 5.0
    assert channel_peak(trace).force_n > 0.5


def test_short_ramp_by_hand():
    # samples 0, 1, ..., 14 (N). Median of 5, 'valid': windows 0-4 .. 10-14 give 2, 3, ..., 12 (11 values).
    # Mean of 10, 'valid': (2 + ... + 11) / 10 = 6.5 and (3 + ... + 12) / 10 = 7.5. Peak: 7.5, the
    # second mean, which covers input samples 1..14; its centre is sample 7.5.
    trace = np.arange(15.0)
    assert median_filter(trace).tolist() == [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
    assert moving_average(median_filter(trace)).tolist() == pytest.approx([6.5, 7.5])
    peak = channel_peak(trace)
    assert peak.force_n == pytest.approx(7.5)
    assert peak.index == 1
    assert peak.time_s == pytest.approx(7.5 / 80.0)


def test_two_cells_combine_as_the_sample_wise_mean():
    left, right = np.full(240, 1.0), np.full(240, 0.5)
    g = grip_force(left, right)
    assert g.force_n == pytest.approx(0.75)
    assert (g.left_n, g.right_n) == pytest.approx((1.0, 0.5))
    assert g.weaker_side_n == pytest.approx(0.5)
    # peaks at different moments do not add up: each side pushes 1 N, but never together
    left, right = np.zeros(240), np.zeros(240)
    left[:120], right[120:] = 1.0, 1.0
    g = grip_force(left, right)
    assert (g.left_n, g.right_n) == pytest.approx((1.0, 1.0))
    assert g.force_n == pytest.approx(0.5)
    # each channel's spikes are removed before the two are combined
    left, right = np.full(240, 0.3), np.full(240, 0.3)
    left[10], right[11] = 4.0, -4.0
    assert grip_force(left, right).force_n == pytest.approx(0.3)


def test_batch_peaks_match_single_traces():
    rng = np.random.default_rng(3)
    traces = rng.normal(0.2, 0.05, size=(6, 240))
    expected = [channel_peak(t).force_n for t in traces]
    assert filtered_peaks(traces) == pytest.approx(expected)


def test_bad_traces_are_refused():
    with pytest.raises(ValueError, match="at least 14"):
        channel_peak(np.zeros(13))
    with pytest.raises(ValueError, match="differ in length"):
        grip_force(np.zeros(240), np.zeros(239))
    with pytest.raises(ValueError, match="non-finite"):
        channel_peak(np.r_[np.zeros(100), np.nan, np.zeros(100)])
    with pytest.raises(ValueError, match="one-dimensional"):
        channel_peak(np.zeros((2, 240)))
