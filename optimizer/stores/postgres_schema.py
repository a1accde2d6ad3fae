"""The tables of a study in PostgreSQL: their SQL, the schema's version, and what every cell's session sets.

Kept apart from the store's transactions (:mod:`optimizer.stores.postgres`) so that the schema can be
read as one piece: the trial states and the one-in-progress-per-cell rule are CHECK constraints and a
partial unique index, so the database itself refuses what the store's rules refuse.
"""

from __future__ import annotations

from optimizer.stores.rules import FINISHED, IN_PROGRESS, TRIAL_STATES

SCHEMA_VERSION = 2
#: The study's tables: a database holding any other is not a study.
TABLES = frozenset({"paperbot_study", "trials", "events", "run_states", "cells"})
#: Schema 1 (before cells joined by name) had no cells table and no settings; opening it for
#: writing upgrades it in place (under the schema lock), read-only reads it as it is.
TABLES_V1 = TABLES - {"cells"}
#: The settings every cell of a study must share: its trials are one search's.
STUDY_SETTINGS = ("task", "space", "trials_planned")
SCHEMA_LOCK = 0x7061706572626F74  # the advisory lock ('paperbot') that serializes making the tables
#: What the store sets on its session once connected. ``lock_timeout`` and ``statement_timeout`` are
#: set at connect by :func:`optimizer.stores.postgres_connection.connect` (every session a cell opens has them).
#: Making and upgrading the tables needs no longer ones: its statements take milliseconds, and the
#: locks it waits for (:data:`SCHEMA_LOCK`, and the upgrade's ALTER TABLE on paperbot_study) are held
#: by other cells for one short transaction each; a wait past ``lock_timeout`` is a stuck holder,
#: reported as StudyConnectionError like any other, not a migration that needed more time.
SESSION_SETTINGS = (
    "SET synchronous_commit = on",  # every commit is on disk before it returns, whatever the server's default
    "SET idle_in_transaction_session_timeout = '60s'",  # a client stuck inside a transaction frees its locks
)
#: The trial states as SQL lists, for the CHECK constraints, the indexes and the store's queries.
STATES_SQL = ", ".join(f"'{s}'" for s in TRIAL_STATES)
IN_PROGRESS_SQL = ", ".join(f"'{s}'" for s in IN_PROGRESS)
FINISHED_SQL = ", ".join(f"'{s}'" for s in FINISHED)

# JSON columns are TEXT holding json.dumps's text, as in SQLite: the same bytes in both stores, the
# design's key order kept (jsonb sorts keys), and NaN or an infinity in a measurement accepted (json
# and jsonb refuse them). A reader can still cast: design::jsonb.
#: The cells that joined the study, by name: each name is one run directory's (schema 2).
_CELLS = """
CREATE TABLE cells (
    cell text PRIMARY KEY,
    number integer NOT NULL UNIQUE,
    run_dir text NOT NULL,
    host text NOT NULL,
    joined_wall double precision NOT NULL
);
"""
SCHEMA_SQL = f"""
CREATE TABLE paperbot_study (
    only_row boolean PRIMARY KEY DEFAULT true CHECK (only_row),
    schema_version integer NOT NULL,
    last_trial bigint NOT NULL DEFAULT 0,
    created_wall double precision NOT NULL,
    settings text
);
CREATE TABLE trials (
    trial bigint PRIMARY KEY,
    cell text NOT NULL,
    state text NOT NULL CHECK (state IN ({STATES_SQL})),
    design text NOT NULL,
    proposal text NOT NULL DEFAULT '{{}}',
    reward double precision,
    measurement text,
    reason text,
    attempts integer NOT NULL DEFAULT 0,
    created_wall double precision NOT NULL,
    updated_wall double precision NOT NULL,
    sim_time double precision
);
CREATE UNIQUE INDEX trials_one_in_progress_per_cell ON trials (cell) WHERE state IN ({IN_PROGRESS_SQL});
CREATE INDEX trials_finished_by_cell ON trials (cell, trial) WHERE state IN ({FINISHED_SQL});
CREATE TABLE events (
    id bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    trial bigint,
    cell text NOT NULL,
    state text NOT NULL,
    wall double precision NOT NULL,
    sim_time double precision,
    detail text
);
CREATE INDEX events_by_trial ON events (trial, id);
CREATE TABLE run_states (
    id bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    cell text NOT NULL,
    state text NOT NULL CHECK (state IN ('running', 'paused', 'completed', 'aborted', 'failed')),
    reason text,
    wall double precision NOT NULL
);
CREATE INDEX run_states_by_cell ON run_states (cell, id);
{_CELLS}"""
UPGRADE_FROM_V1_SQL = f"""
ALTER TABLE paperbot_study ADD COLUMN settings text;
{_CELLS}
UPDATE paperbot_study SET schema_version = 2;
"""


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
