"""Reaching a study's PostgreSQL server: psycopg imported on first use, the connection's settings, the database made.

psycopg 3 is imported only when a study is opened (``pip install 'paperbot[study]'``), so that the
product runs without it. A connection is autocommit (the store begins and commits each transaction
itself) with TCP keepalives and ``tcp_user_timeout``, so that a link that goes silent is noticed in
about 30 s, and with ``lock_timeout`` and ``statement_timeout`` (:class:`StudyTimeouts`), so that a
server that answers but makes the session wait (a lock another session holds, a statement that does
not end) gives up on its own: nothing waits on the server for ever. Messages name the study by its
URL without a password.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from optimizer.stores.rules import StoreError

if TYPE_CHECKING:
    import psycopg

INSTALL_HINT = "PostgreSQL studies need psycopg 3: pip install 'paperbot[study]'"

TCP_USER_TIMEOUT_MS = 30_000
"""How long data sent to the server may stay unacknowledged before the link counts as lost (libpq's
``tcp_user_timeout``); with the keepalives, a link that goes silent is noticed in about 30 s."""
LOCK_TIMEOUT_MS = 10_000
"""How long one statement of a cell's session waits for a lock (``lock_timeout``) before it fails.

Every lock the store takes (a trial's row, the study's counter row, the schema's advisory lock) is
held by another cell only for that cell's one transaction, a few statements: milliseconds. A wait of
10 s means that the holder is stuck (a client hung inside a transaction, an operator's ``LOCK
TABLE``), and the cell is better off parked and retrying than waiting on. Below
:data:`STATEMENT_TIMEOUT_MS`, which counts lock waits too, so that a lock wait is named as one."""
STATEMENT_TIMEOUT_MS = 20_000
"""How long one statement of a cell's session may run on the server (``statement_timeout``).

The store's statements (a transition's few row changes, a study's reads, making or upgrading the
tables) take milliseconds even on a loaded server; 20 s is far above any of them. Above
:data:`LOCK_TIMEOUT_MS`, and under :data:`TCP_USER_TIMEOUT_MS`: a server that answers but never
finishes holds a call up no longer than one that went silent does."""
CREATE_DATABASE_TIMEOUT_MS = 120_000
"""``statement_timeout`` of the one session that makes a study's database (``CREATE DATABASE``).

Making a database copies ``template1`` and writes it all to disk (through the WAL, PostgreSQL 15's
default), which on a loaded server can take longer than :data:`STATEMENT_TIMEOUT_MS`; it is done
once per study, when the first cell starts, before anything moves."""


@dataclass(frozen=True)
class StudyTimeouts:
    """How long a cell's session lets the server make one statement wait: ``lock_timeout``, ``statement_timeout``.

    Both are set at connect (libpq's ``options``, ``-c name=value``), so they hold for the whole
    session from its first statement, and ``RESET`` goes back to them. A pooler that refuses startup
    options (PgBouncer without ``ignore_startup_parameters``) is not supported. Keep ``lock_ms`` below
    ``statement_ms`` (the statement's time counts its lock waits), so that a lock wait is named as such.
    PostgreSQL stops the statement timer before a COMMIT does its work, so the timeout bounds a
    transaction's statements, not its COMMIT: the store's commit runs nothing deferred (no deferred
    constraint or trigger), only the flush to disk.
    """

    lock_ms: int = LOCK_TIMEOUT_MS
    statement_ms: int = STATEMENT_TIMEOUT_MS

    def __post_init__(self) -> None:
        """Refuse a timeout that is not a positive number of milliseconds (0 would be PostgreSQL's "for ever")."""
        for name in ("lock_ms", "statement_ms"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(
                    f"StudyTimeouts.{name} must be a positive number of milliseconds, got {value!r}"
                )

    def options(self) -> str:
        """The two settings as libpq's ``options`` (``-c name=value``, in milliseconds)."""
        return f"-c lock_timeout={self.lock_ms} -c statement_timeout={self.statement_ms}"

    def fired(self, exc: BaseException) -> str | None:
        """What ended the statement that raised ``exc`` when the server gave up on it (a timeout, a cancel); else None.

        ``LockNotAvailable`` (SQLSTATE 55P03) is ``lock_timeout`` (the store takes no lock with NOWAIT);
        ``QueryCanceled`` (57014) is ``statement_timeout``, or a cancel sent to the session.
        """
        errors = import_psycopg().errors
        if isinstance(exc, errors.LockNotAvailable):
            return f"a lock was not granted within lock_timeout ({duration(self.lock_ms)})"
        if isinstance(exc, errors.QueryCanceled):
            if "statement timeout" in str(exc):
                return f"the statement ran past statement_timeout ({duration(self.statement_ms)})"
            return f"the server cancelled the statement ({first_line(exc)})"
        return None


#: The timeouts of every session a cell opens, unless a caller names others.
DEFAULT_TIMEOUTS = StudyTimeouts()


def duration(ms: int) -> str:
    """A number of milliseconds for messages: ``300 ms``, ``10 s``, ``1.5 s``."""
    return f"{ms} ms" if ms < 1000 else f"{ms / 1000:g} s"


class StudyConnectionError(StoreError):
    """The study's database cannot be reached, the connection to it was lost, or the server gave up on a statement.

    The last is a statement past the session's ``lock_timeout`` or ``statement_timeout``
    (:class:`StudyTimeouts`), or cancelled: as for a lost server, the cell parks and retries.
    """


class StudyExistsError(StoreError, FileExistsError):
    """``create`` found a study in the database already (a FileExistsError, as the SQLite store's)."""


def import_psycopg() -> Any:
    """The psycopg module, imported on first use so that the product runs without it."""
    try:
        import psycopg
    except ImportError:
        raise StoreError(INSTALL_HINT) from None
    return psycopg


def first_line(exc: BaseException) -> str:
    """The first line of an error's message (its type's name if it has none): a server's error text, for one-line messages."""
    text = str(exc).strip()
    return text.splitlines()[0].strip() if text else type(exc).__name__


def conninfo_of(study: str) -> dict[str, Any]:
    """The study's URL or conninfo as libpq's keywords; StoreError without echoing it (it may hold a password)."""
    try:
        return dict(import_psycopg().conninfo.conninfo_to_dict(study))
    except import_psycopg().ProgrammingError:
        # not echoed: it may hold a password
        raise StoreError(
            "the study's name cannot be read: give postgresql://user@host:port/dbname or a libpq conninfo"
        ) from None


def study_name(study: str) -> str:
    """The study's name for messages: its URL without a password (``postgresql://user@host:port/dbname``)."""
    params = conninfo_of(study)
    user = f"{params['user']}@" if params.get("user") else ""
    port = f":{params['port']}" if params.get("port") else ""
    return f"postgresql://{user}{params.get('host', '')}{port}/{params.get('dbname', '')}"


def connect(
    study: str, name: str, application: str, timeouts: StudyTimeouts = DEFAULT_TIMEOUTS, **overrides: Any
) -> psycopg.Connection[Any]:
    """An autocommit connection to the study (each transaction is begun and committed explicitly).

    The session's ``lock_timeout`` and ``statement_timeout`` are ``timeouts``'s, whatever the study's
    conninfo says (its own ``options`` are kept, ahead of them); ``overrides`` are libpq keywords.
    """
    psycopg = import_psycopg()
    params = conninfo_of(study)
    if "PGCONNECT_TIMEOUT" not in os.environ:  # libpq's own variable, where a user set it, wins
        params.setdefault("connect_timeout", "10")
    # a link that goes silent (no reset: a pulled cable) is noticed in about 30 s, not TCP's hours
    for key, value in (("keepalives", "1"), ("keepalives_idle", "10"), ("keepalives_interval", "5")):
        params.setdefault(key, value)
    params.setdefault("keepalives_count", "3")
    params.setdefault("tcp_user_timeout", str(TCP_USER_TIMEOUT_MS))
    params.setdefault("application_name", application[:63])
    params.update(overrides)
    # the last -c of a setting wins: the timeouts the messages name are the ones in force
    params["options"] = f"{params.get('options') or ''} {timeouts.options()}".strip()
    try:
        return psycopg.connect(**params, autocommit=True)
    except psycopg.Error as exc:
        raise StudyConnectionError(f"study {name}: cannot connect: {first_line(exc)}") from None


def create_database(study: str, name: str) -> bool:
    """Make the study's database through the server's ``postgres`` database; False if it exists already."""
    psycopg = import_psycopg()
    dbname = conninfo_of(study).get("dbname")
    if not dbname:
        return False
    timeouts = StudyTimeouts(statement_ms=CREATE_DATABASE_TIMEOUT_MS)
    db = connect(study, name, "paperbot create", timeouts, dbname="postgres")
    try:
        if db.execute("SELECT 1 FROM pg_database WHERE datname = %s", (dbname,)).fetchone():
            return False
        try:
            db.execute(psycopg.sql.SQL("CREATE DATABASE {}").format(psycopg.sql.Identifier(dbname)))
        except (psycopg.errors.DuplicateDatabase, psycopg.errors.UniqueViolation):
            pass  # another cell made it meanwhile (the catalog's unique index may say so first)
        except psycopg.Error as exc:
            fired = timeouts.fired(exc)
            if fired:
                raise StudyConnectionError(f"study {name}: cannot make its database: {fired}") from None
            raise StoreError(f"study {name}: cannot make its database: {first_line(exc)}") from None
        return True
    finally:
        db.close()


__all__ = [
    "CREATE_DATABASE_TIMEOUT_MS",
    "DEFAULT_TIMEOUTS",
    "INSTALL_HINT",
    "LOCK_TIMEOUT_MS",
    "STATEMENT_TIMEOUT_MS",
    "TCP_USER_TIMEOUT_MS",
    "StudyConnectionError",
    "StudyExistsError",
    "StudyTimeouts",
    "connect",
    "conninfo_of",
    "create_database",
    "duration",
    "first_line",
    "import_psycopg",
    "study_name",
]
