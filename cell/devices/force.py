"""Moved to :mod:`cell.signals.grip_force`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`cell.signals.grip_force` instead.
"""

import warnings

from cell.signals.grip_force import (  # noqa: F401
    AVERAGE_WINDOW,
    MEDIAN_WINDOW,
    SAMPLE_RATE_HZ,
    ChannelPeak,
    GripForce,
    channel_peak,
    filtered_peaks,
    grip_force,
    median_filter,
    moving_average,
)

__all__ = [
    "AVERAGE_WINDOW",
    "ChannelPeak",
    "GripForce",
    "MEDIAN_WINDOW",
    "SAMPLE_RATE_HZ",
    "channel_peak",
    "filtered_peaks",
    "grip_force",
    "median_filter",
    "moving_average",
]

warnings.warn(
    "cell.devices.force moved to cell.signals.grip_force; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
