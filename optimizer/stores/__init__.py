"""The trial stores: the rules every store keeps, a run directory's and a study's store.

The rules are in :mod:`.rules`; a run directory's SQLite store is :mod:`.sqlite`; a study's
PostgreSQL store is :mod:`.postgres`, reached through :mod:`.postgres_connection`, with its
tables in :mod:`.postgres_schema`.

The PostgreSQL modules import psycopg only when a study is opened, so importing this package
needs nothing beyond the standard library.
"""

from optimizer.stores.rules import StoreError, TrialRecord, TrialStoreBase
from optimizer.stores.sqlite import TrialStore

__all__ = ["StoreError", "TrialRecord", "TrialStore", "TrialStoreBase"]
