"""Moved to :mod:`optimizer.stores.postgres_connection`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.stores.postgres_connection` instead.
"""

import warnings

from optimizer.stores.postgres_connection import (  # noqa: F401
    CREATE_DATABASE_TIMEOUT_MS,
    DEFAULT_TIMEOUTS,
    INSTALL_HINT,
    LOCK_TIMEOUT_MS,
    STATEMENT_TIMEOUT_MS,
    TCP_USER_TIMEOUT_MS,
    StudyConnectionError,
    StudyExistsError,
    StudyTimeouts,
    connect,
    conninfo_of,
    create_database,
    duration,
    first_line,
    import_psycopg,
    study_name,
)

__all__ = [
    "CREATE_DATABASE_TIMEOUT_MS",
    "DEFAULT_TIMEOUTS",
    "INSTALL_HINT",
    "LOCK_TIMEOUT_MS",
    "STATEMENT_TIMEOUT_MS",
    "StudyConnectionError",
    "StudyExistsError",
    "StudyTimeouts",
    "TCP_USER_TIMEOUT_MS",
    "connect",
    "conninfo_of",
    "create_database",
    "duration",
    "first_line",
    "import_psycopg",
    "study_name",
]

warnings.warn(
    "optimizer.study_connection moved to optimizer.stores.postgres_connection; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
