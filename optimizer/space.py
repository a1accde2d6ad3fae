"""Moved to :mod:`optimizer.spaces.design_space`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.spaces.design_space` instead.
"""

import warnings

from optimizer.spaces.design_space import (  # noqa: F401
    Constraint,
    DesignError,
    DesignSpace,
)

__all__ = ["Constraint", "DesignError", "DesignSpace"]

warnings.warn(
    "optimizer.space moved to optimizer.spaces.design_space; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
