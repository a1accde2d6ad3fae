"""Moved to :mod:`optimizer.stores.postgres_schema`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.stores.postgres_schema` instead.
"""

import warnings

from optimizer.stores.postgres_schema import (  # noqa: F401
    FINISHED_SQL,
    IN_PROGRESS_SQL,
    SCHEMA_LOCK,
    SCHEMA_SQL,
    SCHEMA_VERSION,
    SESSION_SETTINGS,
    STATES_SQL,
    STUDY_SETTINGS,
    TABLES,
    TABLES_V1,
    UPGRADE_FROM_V1_SQL,
)

__all__ = [
    "FINISHED_SQL",
    "IN_PROGRESS_SQL",
    "SCHEMA_LOCK",
    "SCHEMA_SQL",
    "SCHEMA_VERSION",
    "SESSION_SETTINGS",
    "STATES_SQL",
    "STUDY_SETTINGS",
    "TABLES",
    "TABLES_V1",
    "UPGRADE_FROM_V1_SQL",
]

warnings.warn(
    "optimizer.study_schema moved to optimizer.stores.postgres_schema; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
