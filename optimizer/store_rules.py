"""Moved to :mod:`optimizer.stores.rules`; this module re-exports its names and goes in release 0.2.

Importing it warns (``DeprecationWarning``): import from :mod:`optimizer.stores.rules` instead.
"""

import warnings

from optimizer.stores.rules import (  # noqa: F401
    ALLOWED_FROM,
    COLUMNS,
    FINISHED,
    IN_PROGRESS,
    RUN_STATES,
    TRIAL_STATES,
    AllTrialsStartedError,
    DesignTakenError,
    NearCheck,
    StoreError,
    TrialRecord,
    TrialStoreBase,
    all_started,
    busy,
    check_run_state,
    check_transition,
    decode,
    encode,
    encode_detail,
    event_from_row,
    missing_trial,
    next_attempt,
    proposed_detail,
    record_from_row,
)

__all__ = [
    "ALLOWED_FROM",
    "AllTrialsStartedError",
    "COLUMNS",
    "DesignTakenError",
    "FINISHED",
    "IN_PROGRESS",
    "NearCheck",
    "RUN_STATES",
    "StoreError",
    "TRIAL_STATES",
    "TrialRecord",
    "TrialStoreBase",
    "all_started",
    "busy",
    "check_run_state",
    "check_transition",
    "decode",
    "encode",
    "encode_detail",
    "event_from_row",
    "missing_trial",
    "next_attempt",
    "proposed_detail",
    "record_from_row",
]

warnings.warn(
    "optimizer.store_rules moved to optimizer.stores.rules; the old name goes in release 0.2",
    DeprecationWarning,
    stacklevel=2,
)
