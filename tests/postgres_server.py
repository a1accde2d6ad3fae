"""A PostgreSQL server of the tests' own: started on a loopback address, thrown away after.

Used by the PostgreSQL store's tests (tests/test_postgres_store.py), the study tests
(tests/test_study_cells.py) and the store benchmark. PostgreSQL refuses to run as root, so as root
the server runs as the ``postgres`` system user. Without the PostgreSQL binaries, the ``postgres``
user (as root) or psycopg, a test that needs the server skips naming what is missing; with the
environment variable CI set it fails instead (CI must run them).
"""

from __future__ import annotations

import itertools
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from optimizer.stores.postgres_connection import INSTALL_HINT
from tests.helpers import free_port, unavailable

START_TIMEOUT_S = 30


def postgres_bin_dir() -> Path | None:
    """The directory of initdb and pg_ctl: on the PATH, or the newest /usr/lib/postgresql/N/bin (Debian's)."""
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    versions = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"), key=lambda p: int(p.parts[-3]))
    return versions[-1].parent if versions else None


@dataclass
class Server:
    """A PostgreSQL server of our own: its address, its files, and how to run its tools."""

    host: str
    port: int
    root: Path
    bin_dir: Path
    as_user: list[str]

    def url(self, dbname: str) -> str:
        return f"postgresql://paperbot@{self.host}:{self.port}/{dbname}"

    def tool(self, name: str, *args: str, timeout: float = START_TIMEOUT_S) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*self.as_user, str(self.bin_dir / name), *args], capture_output=True, text=True, timeout=timeout
        )

    def start(self) -> subprocess.CompletedProcess:
        options = (
            f"-c listen_addresses={self.host} -p {self.port} -c unix_socket_directories={self.root}"
            " -c max_connections=40 -c shared_buffers=16MB"
        )
        data, log = str(self.root / "data"), str(self.root / "server.log")
        return self.tool(
            "pg_ctl", "-D", data, "-l", log, "-w", "-t", str(START_TIMEOUT_S), "-o", options, "start"
        )

    def stop(self) -> None:
        """Stop the server, and if pg_ctl cannot, kill the postmaster by its PID.

        Immediate shutdown: the server is thrown away, so it need not write a shutdown checkpoint
        (which takes half a minute on a loaded machine after a few dozen databases).
        """
        stopped = self.tool("pg_ctl", "-D", str(self.root / "data"), "-m", "immediate", "-w", "stop")
        pid_file = self.root / "data" / "postmaster.pid"
        if stopped.returncode != 0 and pid_file.exists():
            try:
                os.kill(int(pid_file.read_text().split()[0]), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass


class ServerUnavailableError(Exception):
    """This machine cannot run a PostgreSQL server for us (the reason says what is missing)."""


def start_server(host: str, superuser: str = "paperbot", host_auth: str = "trust") -> Server:
    """A new PostgreSQL server on ``host`` and a free port, its files in a new temporary directory.

    Its one role is ``superuser`` (``paperbot`` by default), trusted on the server's Unix socket;
    connections over loopback authenticate by ``host_auth`` (``trust`` by default; a lab's server
    as Debian makes it has superuser ``postgres`` and ``scram-sha-256``, a password). As root it
    runs as the ``postgres`` system user. Raises ServerUnavailableError when that cannot be,
    RuntimeError when initdb or the start fails. Stop it with ``stop()``, then remove ``root``.
    """
    try:
        import psycopg  # noqa: F401
    except ImportError:
        raise ServerUnavailableError(INSTALL_HINT) from None
    bin_dir = postgres_bin_dir()
    if bin_dir is None or not (bin_dir / "pg_ctl").exists():
        raise ServerUnavailableError(
            "no PostgreSQL server binaries (initdb, pg_ctl): apt-get install postgresql"
        )
    as_user: list[str] = []
    owner = None
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        try:
            owner = pwd.getpwnam("postgres")
        except KeyError:
            raise ServerUnavailableError(
                "running as root and there is no postgres system user to run the server as"
            ) from None
        runuser = shutil.which("runuser") or shutil.which("runuser", path="/usr/sbin:/sbin")
        if runuser is None:
            raise ServerUnavailableError(
                "running as root and there is no runuser to run the server as postgres"
            )
        as_user = [runuser, "-u", "postgres", "--"]
    root = Path(tempfile.mkdtemp(prefix="paperbot-pg-"))
    if owner is not None:
        os.chown(root, owner.pw_uid, owner.pw_gid)
    server = Server(host, free_port(host), root, bin_dir, as_user)
    try:
        made = server.tool(
            "initdb", "-D", str(root / "data"), "-U", superuser, "-A", "trust", "-E", "UTF8", "--no-sync"
        )
        if made.returncode != 0:
            raise RuntimeError(f"initdb failed: {made.stderr.strip()[-500:]}")
        hba = root / "data" / "pg_hba.conf"
        hba.write_text(f"local all all trust\nhost all all 127.0.0.0/8 {host_auth}\n")
        if owner is not None:
            os.chown(hba, owner.pw_uid, owner.pw_gid)
        for _ in range(3):  # the free port may be taken before the server binds it
            started = server.start()
            if started.returncode == 0:
                return server
            server.port = free_port(host)
        log = (root / "server.log").read_text()[-1000:] if (root / "server.log").exists() else ""
        raise RuntimeError(f"the PostgreSQL server did not start: {started.stderr.strip()} {log}")
    except BaseException:
        server.stop()
        shutil.rmtree(root, ignore_errors=True)
        raise


def server_fixtures(host: str) -> tuple[Any, Any]:
    """A test file's ``server`` (one for the module, on ``host``) and ``study`` (a new database per test) fixtures.

    In the test file: ``server, study = server_fixtures("127.0.0.N")``.
    """

    @pytest.fixture(scope="module")
    def server() -> Iterator[Server]:
        yield from running_server(host)

    @pytest.fixture
    def study(server: Server) -> str:
        """A new, empty database of the test's own: the study's URL."""
        return new_database(server)

    return server, study


def running_server(host: str, **options: str) -> Iterator[Server]:
    """A started server on ``host`` for a fixture (skips or fails the tests if it cannot be); ``options``: start_server's."""
    try:
        server = start_server(host, **options)
    except ServerUnavailableError as exc:
        unavailable(str(exc))
    except RuntimeError as exc:
        pytest.fail(str(exc), pytrace=False)
    try:
        yield server
    finally:
        server.stop()
        shutil.rmtree(server.root, ignore_errors=True)


_databases = itertools.count()


def admin(server: Server, dbname: str = "postgres"):
    """An autocommit connection to ``dbname`` as the server's one role."""
    import psycopg

    return psycopg.connect(server.url(dbname), autocommit=True)


def new_database(server: Server, prefix: str = "study") -> str:
    """A new, empty database of the test's own: its URL."""
    dbname = f"{prefix}_{next(_databases)}"
    with admin(server) as db:
        db.execute(f"CREATE DATABASE {dbname}")
    return server.url(dbname)
