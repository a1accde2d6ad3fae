"""The gripper's force measurement: two load-cell traces to one grip force, exactly as the paper does it.

Use :func:`grip_force` on the two traces of a pull test (the real HX711 driver's and the
simulated fixture's alike: this module is signal processing only, numpy and nothing else), or
:func:`channel_peak` on one trace. The paper: "A sequence of 240 measurements (80 Hz x 3s) is
collected and applied with median filtering with a window size of 5. The peak value among a
10-step moving average is taken as the maximum force exerted by the Kirigami gripper."

The pipeline, per trace
-----------------------
1. **Median filter, window 5, 'valid'.** Output sample ``i`` is the median of input samples
   ``i .. i+4``: 240 samples give 236, every one from a full window. No padding: an
   edge-replicated median would let a spike in the last (or first) sample through (three of the
   five values in its window would be the spike), while a full window removes any run of up to
   two outlying samples wherever it falls.
2. **Moving average, 10 samples, 'valid'.** Output ``j`` is the mean of median outputs
   ``j .. j+9``: 236 give 227, none of them averaged with padding (which would bias the ends
   towards the padding value).
3. **Peak:** the largest moving-average value. Its time is the centre of the 14 input samples
   that made it (``(j + 6.5) / rate``, the middle of samples ``j .. j+13``).

How the two cells combine
-------------------------
The paper measures "the horizontal gripping force exerted on each side" and reports one force.
Here the grip force is, sample by sample, **the mean of the two sides** (after each side's
median filter, so each channel's spikes are removed on their own; then one moving average and
one peak). Reasons: a gripped object is held by the squeeze of both jaws, and a free object
between two jaws of like stiffness shifts until they push equally, at about the mean of what
they pushed at the fixed fixture; taking the mean sample by sample (rather than the mean of two
peaks reached at different moments) counts only force the two sides exert at the same time;
and the mean keeps the measurement's noise lowest (the two channels' noise is independent). The
smaller side's peak is reported too (:attr:`GripForce.weaker_side_n`), for a stricter reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MEDIAN_WINDOW = 5  #: paper: median filtering with a window size of 5
AVERAGE_WINDOW = 10  #: paper: the peak value among a 10-step moving average
SAMPLE_RATE_HZ = 80.0  #: paper: 80 Hz (240 samples in 3 s)


def _as_trace(trace: np.ndarray, name: str = "trace") -> np.ndarray:
    x = np.asarray(trace, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{name}: a load-cell trace is one-dimensional, got shape {x.shape}")
    if x.size < MEDIAN_WINDOW + AVERAGE_WINDOW - 1:
        raise ValueError(
            f"{name}: {x.size} samples, need at least {MEDIAN_WINDOW + AVERAGE_WINDOW - 1} "
            f"for a {MEDIAN_WINDOW}-sample median and a {AVERAGE_WINDOW}-sample mean"
        )
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: non-finite samples (drop unparsable readings before filtering)")
    return x


def median_filter(trace: np.ndarray, window: int = MEDIAN_WINDOW) -> np.ndarray:
    """Running median over ``window`` samples along the last axis, 'valid': ``len - window + 1`` values.

    Works on one trace or on a stack of traces ``(..., samples)``.
    """
    x = np.asarray(trace, dtype=float)
    return np.median(np.lib.stride_tricks.sliding_window_view(x, window, axis=-1), axis=-1)


def moving_average(trace: np.ndarray, window: int = AVERAGE_WINDOW) -> np.ndarray:
    """Running mean over ``window`` samples along the last axis, 'valid': ``len - window + 1`` values."""
    x = np.asarray(trace, dtype=float)
    return np.lib.stride_tricks.sliding_window_view(x, window, axis=-1).mean(axis=-1)


def filtered_peaks(traces: np.ndarray) -> np.ndarray:
    """The paper's median-5, mean-10 peak of each trace in a stack ``(n, samples)``: ``(n,)`` forces.

    For traces already combined (see :func:`grip_force`); no checks, for batch use.
    """
    return moving_average(median_filter(np.atleast_2d(np.asarray(traces, dtype=float)))).max(axis=-1)


@dataclass(frozen=True)
class ChannelPeak:
    """The filtered peak of one trace."""

    force_n: float  #: largest moving-average value
    index: int  #: its index in the moving-average output (input samples index .. index + 13)
    time_s: float  #: centre of those input samples


def channel_peak(trace: np.ndarray, sample_rate_hz: float = SAMPLE_RATE_HZ) -> ChannelPeak:
    """Median filter, moving average and peak of one load-cell trace (see the module docstring)."""
    smooth = moving_average(median_filter(_as_trace(trace)))
    j = int(np.argmax(smooth))
    span = MEDIAN_WINDOW + AVERAGE_WINDOW - 2  # input samples j .. j + span
    return ChannelPeak(float(smooth[j]), j, (j + span / 2.0) / sample_rate_hz)


@dataclass(frozen=True)
class GripForce:
    """The grip force of one pull test, and what each side did."""

    force_n: float  #: peak of the two sides' mean (the trial's result)
    time_s: float  #: when it was reached (centre of the samples behind it)
    left_n: float  #: the left cell's own filtered peak
    right_n: float  #: the right cell's own filtered peak

    @property
    def weaker_side_n(self) -> float:
        """The smaller of the two sides' peaks (a stricter reading of the grip)."""
        return min(self.left_n, self.right_n)


def grip_force(left: np.ndarray, right: np.ndarray, sample_rate_hz: float = SAMPLE_RATE_HZ) -> GripForce:
    """The grip force of a pull test from its two traces (same length and sample times)."""
    a, b = _as_trace(left, "left trace"), _as_trace(right, "right trace")
    if a.shape != b.shape:
        raise ValueError(f"left and right traces differ in length: {a.size} and {b.size} samples")
    both = moving_average(0.5 * (median_filter(a) + median_filter(b)))
    j = int(np.argmax(both))
    span = MEDIAN_WINDOW + AVERAGE_WINDOW - 2
    return GripForce(
        force_n=float(both[j]),
        time_s=(j + span / 2.0) / sample_rate_hz,
        left_n=channel_peak(a, sample_rate_hz).force_n,
        right_n=channel_peak(b, sample_rate_hz).force_n,
    )
