"""Moved to :mod:`optimizer.stores.sqlite`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.stores.sqlite` instead.
"""

import warnings

from optimizer.stores.sqlite import (  # noqa: F401
    TrialStore,
    connect_readonly,
)

__all__ = ["TrialStore", "connect_readonly"]

warnings.warn(
    "optimizer.store moved to optimizer.stores.sqlite; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
