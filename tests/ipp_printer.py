"""A real IPP printer for tests: CUPS's ``ippeveprinter`` (package cups-ipp-utils) on a private D-Bus.

Shared by the test modules that need a printer (tests/test_ipp_feeder.py, tests/test_all_real_cells.py);
not collected itself (no ``test_`` prefix). A test module names the fixtures it uses among its
own names, ``system_bus`` with ``start_printer`` (pytest finds a fixture among a module's names;
an assignment, not an import, so that ruff does not take a test's argument for a redefinition)::

    from tests import ipp_printer

    system_bus = ipp_printer.system_bus
    start_printer = ipp_printer.start_printer

Each test starts its own printer on a free port and stops it (and the print commands it ran, one
process group) by its PID. ``ippeveprinter`` needs a D-Bus to start (its DNS-SD client connects
to the system bus even with ``-r off``); a private ``dbus-daemon`` on a socket in a temporary
directory, named by ``DBUS_SYSTEM_BUS_ADDRESS``, is enough: no avahi, nothing system-wide.
``-n localhost`` keeps the printer on loopback only (127.0.0.1 and ::1: ippeveprinter must open
an IPv4 and an IPv6 listener on its host name) and the free port keeps the tests apart.

Without ippeveprinter or dbus-daemon a test that needs them skips, naming what is missing; with
the environment variable CI set it fails instead (:func:`_unavailable`).
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import socket
import subprocess
import tempfile
import textwrap
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.helpers import free_port, unavailable

SBIN = ("/usr/sbin", "/usr/local/sbin", "/sbin")  # ippeveprinter lives in sbin, often not on a user's PATH
START_TIMEOUT_S = 10.0

BUS_CONFIG = """\
<!DOCTYPE busconfig PUBLIC "-//freedesktop//DTD D-BUS Bus Configuration 1.0//EN"
 "http://www.freedesktop.org/standards/dbus/1.0/busconfig.dtd">
<busconfig>
  <type>session</type>
  <listen>{address}</listen>
  <auth>EXTERNAL</auth>
  <policy context="default">
    <allow send_destination="*" eavesdrop="true"/>
    <allow eavesdrop="true"/>
    <allow own="*"/>
  </policy>
</busconfig>
"""


def _tool(name: str) -> str | None:
    return shutil.which(name) or shutil.which(name, path=os.pathsep.join(SBIN))


_unavailable = unavailable  # a missing printer emulator skips, or fails under CI


def _stop(proc: subprocess.Popen) -> None:
    """Stop a process we started, and its process group (its children), by its PID."""
    if proc.poll() is None:
        for sig, wait_s in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
    else:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the leader is gone; a print command may not be
        except ProcessLookupError:
            pass


@pytest.fixture(scope="module")
def system_bus() -> Iterator[str]:
    """A private D-Bus for ippeveprinter's DNS-SD client; yields its address."""
    dbus = _tool("dbus-daemon")
    if dbus is None:
        _unavailable(
            "dbus-daemon is not installed (ippeveprinter needs a D-Bus): apt-get install dbus-daemon"
        )
    directory = Path(tempfile.mkdtemp(prefix="ippbus-"))  # short: a socket path has at most 107 bytes
    address = f"unix:path={directory}/bus"
    (directory / "bus.conf").write_text(BUS_CONFIG.format(address=address))
    proc = subprocess.Popen(
        [str(dbus), f"--config-file={directory / 'bus.conf'}", "--nofork", "--print-address"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
        if not ready or not proc.stdout.readline():  # it prints its address once it listens
            _stop(proc)
            _unavailable(f"dbus-daemon did not start: {proc.stderr.read().decode(errors='replace').strip()}")
        yield address
    finally:
        _stop(proc)
        shutil.rmtree(directory, ignore_errors=True)


@dataclass
class Printer:
    """One running ippeveprinter."""

    uri: str
    spool: Path
    log: Path
    proc: subprocess.Popen

    def spooled(self, suffix: str) -> list[Path]:
        """The documents it kept (``-k``), by suffix."""
        return sorted(self.spool.glob(f"*{suffix}"))


def _wait_listening(proc: subprocess.Popen, port: int) -> bool:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return True
        except OSError:
            time.sleep(0.05)
    return False


@pytest.fixture
def start_printer(system_bus: str, tmp_path: Path) -> Iterator[Callable[..., Printer]]:
    """Start an ippeveprinter with a print command (``-c``) and, optionally, its formats (``-f``)."""
    exe = _tool("ippeveprinter")
    if exe is None:
        _unavailable("ippeveprinter is not installed: apt-get install cups-ipp-utils")
    started: list[subprocess.Popen] = []

    def start(command: str, formats: str | None = None) -> Printer:
        problem = "no output"
        for _attempt in range(3):  # a free port may be taken on ::1, or between probe and bind
            port = free_port("127.0.0.1")
            spool, log = tmp_path / f"spool-{port}", tmp_path / f"ippeveprinter-{port}.log"
            spool.mkdir()
            args = [str(exe), "-r", "off", "-n", "localhost", "-p", str(port), "-d", str(spool), "-k"]
            args += ["-M", "PaperBot", "-m", "Test Feeder", "-c", command, "-v"]
            args += ["-f", formats] if formats else []
            with log.open("wb") as out:
                proc = subprocess.Popen(
                    [*args, f"feeder-{port}"],
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    env={**os.environ, "DBUS_SYSTEM_BUS_ADDRESS": system_bus},
                    start_new_session=True,  # its print commands share its process group
                )
            started.append(proc)
            if _wait_listening(proc, port):
                return Printer(f"ipp://127.0.0.1:{port}/ipp/print", spool, log, proc)
            _stop(proc)
            problem = (log.read_text(errors="replace").strip().splitlines() or ["no output"])[-1]
            if "listener" not in problem:
                break
        _unavailable(f"ippeveprinter did not start: {problem}")
        raise AssertionError("unreachable")  # _unavailable skips or fails

    yield start
    for proc in started:
        _stop(proc)


def script(tmp_path: Path, name: str, body: str) -> str:
    """A print command: a shell script ippeveprinter runs with the document's path."""
    path = tmp_path / name
    path.write_text("#!/bin/sh\n" + textwrap.dedent(body))
    path.chmod(0o755)
    return str(path)


def print_command(tmp_path: Path) -> str:
    """The command of a working printer: ippevepcl (reads the raster with libcups), else a reader."""
    return _tool("ippevepcl") or script(tmp_path, "print.sh", 'cat "$1" > /dev/null\n')
