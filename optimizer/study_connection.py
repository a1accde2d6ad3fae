"""Reaching a study's PostgreSQL server: psycopg imported on first use, the connection's settings, the database made.

psycopg 3 is imported only when a study is opened (``pip install 'paperbot[study]'``), so that the
product runs without it. A connection is autocommit (the store begins and commits each transaction
itself) with TCP keepalives and ``tcp_user_timeout``, so that a link that goes silent is noticed in
about 30 s; messages name the study by its URL without a password.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from optimizer.store_rules import StoreError

if TYPE_CHECKING:
    import psycopg

INSTALL_HINT = "PostgreSQL studies need psycopg 3: pip install 'paperbot[study]'"


class StudyConnectionError(StoreError):
    """The study's database cannot be reached, or the connection to it was lost."""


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


def connect(study: str, name: str, application: str, **overrides: Any) -> psycopg.Connection[Any]:
    """An autocommit connection to the study (each transaction is begun and committed explicitly)."""
    psycopg = import_psycopg()
    params = conninfo_of(study)
    params.setdefault("connect_timeout", "10")
    # a link that goes silent (no reset: a pulled cable) is noticed in about 30 s, not TCP's hours
    for key, value in (("keepalives", "1"), ("keepalives_idle", "10"), ("keepalives_interval", "5")):
        params.setdefault(key, value)
    params.setdefault("keepalives_count", "3")
    params.setdefault("tcp_user_timeout", "30000")
    params.setdefault("application_name", application[:63])
    params.update(overrides)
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
    db = connect(study, name, "paperbot create", dbname="postgres")
    try:
        if db.execute("SELECT 1 FROM pg_database WHERE datname = %s", (dbname,)).fetchone():
            return False
        try:
            db.execute(psycopg.sql.SQL("CREATE DATABASE {}").format(psycopg.sql.Identifier(dbname)))
        except (psycopg.errors.DuplicateDatabase, psycopg.errors.UniqueViolation):
            pass  # another cell made it meanwhile (the catalog's unique index may say so first)
        except psycopg.Error as exc:
            raise StoreError(f"study {name}: cannot make its database: {first_line(exc)}") from None
        return True
    finally:
        db.close()


__all__ = [
    "INSTALL_HINT",
    "StudyConnectionError",
    "StudyExistsError",
    "connect",
    "conninfo_of",
    "create_database",
    "first_line",
    "import_psycopg",
    "study_name",
]
