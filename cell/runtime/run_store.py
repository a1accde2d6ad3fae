"""Where a run keeps its trials: its own SQLite file, or a study on PostgreSQL that several cells share.

A run made with ``paperbot run ... --study URL`` records in run.json::

    "study": {"url": URL, "name": URL without a password, "cell": NAME, "number": N}

and every command that reads or writes its trials (the session, ``status``, ``log``, ``report``)
opens the study as that cell through :func:`open_run_store`; any other run opens its
``trials.sqlite``. The cell's name is the run's own in the study (its trial in progress, its run
states, its failures in a row); the study's settings (task, design space, trials planned in all)
are shared by every cell that joins, and the first one to join sets them.

A study's password is best kept out of the URL (``~/.pgpass`` or ``PGPASSWORD``): run.json keeps
the URL as it was given, so that a resume can connect again.
"""

from __future__ import annotations

import socket
from typing import Any

from cell.runtime.rundir import RunDirectory, RunDirError
from optimizer.stores.rules import StoreError, TrialStoreBase
from optimizer.stores.sqlite import TrialStore

#: A study's cell N asks with seed ``seed + N * STUDY_SEED_STRIDE``: cells given the same --seed do
#: not draw the same random designs; cell 0 draws what a run on its own would.
STUDY_SEED_STRIDE = 1_000_003


def study_entry(config: dict[str, Any]) -> dict[str, Any] | None:
    """run.json's study entry, or None for a run that keeps its own SQLite store."""
    entry = config.get("study")
    return entry if isinstance(entry, dict) else None


def strategy_seed(config: dict[str, Any]) -> int:
    """The seed the run's strategy is made with: the run's, moved along by the cell's number in a study."""
    entry = study_entry(config)
    return int(config["seed"]) + (int(entry["number"]) * STUDY_SEED_STRIDE if entry else 0)


def host_name() -> str:
    """The name of the machine a cell runs on, as a study records it."""
    return socket.gethostname()


def open_study(url: str, cell: str, readonly: bool = False) -> TrialStoreBase:
    """Open the study ``url`` as ``cell``; a missing database is made (not when ``readonly``).

    Raises StoreError (one line: StudyConnectionError when the server cannot be reached).
    """
    from optimizer.stores.postgres import PostgresTrialStore
    from optimizer.stores.postgres_connection import StudyConnectionError, StudyExistsError

    try:
        return PostgresTrialStore(url, cell=cell, readonly=readonly)
    except StudyConnectionError:
        if readonly:
            raise
        try:
            PostgresTrialStore.create(url)  # makes the database, if that is what was missing
        except StudyExistsError:
            pass  # another cell made it meanwhile
        return PostgresTrialStore(url, cell=cell)


def join_study(
    url: str, cell: str, settings: dict[str, Any], run_dir: str, dry_run: bool = False
) -> tuple[str, int]:
    """Join ``cell`` (the run in ``run_dir``) to the study; returns (the study's name, the cell's number).

    ``dry_run`` checks that it may join (settings, name) without recording anything. Raises
    StoreError (one line) for a study it may not join or cannot reach.
    """
    store = open_study(url, cell)
    try:
        number = store.join(settings, run_dir, host_name(), dry_run=dry_run)  # type: ignore[attr-defined]
        return store.study, number  # type: ignore[attr-defined]
    finally:
        store.close()


def open_run_store(run: RunDirectory, readonly: bool = False) -> TrialStoreBase:
    """The run's trial store, opened for writing (the session) or ``readonly`` (status, log, report).

    For writing, a study is joined as the run's cell (again, after the first session: the same
    run directory may), and the cell's number recorded in run.json if joining gave another.

    A study that cannot be opened is a RunDirError naming it (one line); so is a SQLite file that
    cannot be (see :meth:`RunDirectory.check_store` for what is checked before).
    """
    config = run.read()
    entry = study_entry(config)
    if entry is None:
        return TrialStore(run.store_file, readonly=readonly)
    try:
        store = open_study(entry["url"], entry["cell"], readonly=readonly)
        if not readonly:  # joining (again): checks the settings and that the name is still this run's
            number = store.join(  # type: ignore[attr-defined]
                study_settings(config), str(run.path.resolve()), host_name()
            )
            if number != entry.get("number"):  # another cell joined between plan and first session
                run.update(study={**entry, "number": number})
        return store
    except StoreError as exc:
        raise RunDirError(f"{run.path}: {exc}") from None


def study_settings(config: dict[str, Any]) -> dict[str, Any]:
    """What every cell of a study must share, from a run's configuration."""
    return {
        "task": config["task"],
        "space": config["space"],
        "trials_planned": int(config["trials_planned"]),
    }
