"""Moved to :mod:`optimizer.stores.postgres`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.stores.postgres` instead.
"""

import warnings

from optimizer.stores.postgres import (  # noqa: F401
    DEFAULT_CELL,
    PostgresTrialStore,
)

__all__ = ["DEFAULT_CELL", "PostgresTrialStore"]

warnings.warn(
    "optimizer.store_postgres moved to optimizer.stores.postgres; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
