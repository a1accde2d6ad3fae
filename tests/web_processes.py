"""Real processes for the dashboard's tests: a ``paperbot run`` on the simulated cell and ``paperbot serve``.

Each test file serves on a loopback address of its own (tests/test_web_dashboard.py 127.0.0.230,
tests/test_web_browser.py 127.0.0.231), on a port the OS picked free. Waits are on events (a
line, an answer) with :data:`tests.helpers.WAIT_S` as their ceiling.

A dashboard bound off loopback is tried without leaving the machine (:func:`off_machine_address`):
in a network namespace of the test's own, an address that is no loopback address (10.231.0.1)
is put on the namespace's loopback device, so the dashboard sees a client off the machine while
every packet stays on that device (:mod:`tests.network_namespace`).
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from cell.runtime.rundir import RunDirectory
from cell.runtime.status import run_status
from cell.runtime.web.token import TOKEN_FILE
from tests.helpers import CLI, free_port, wait_until
from tests.network_namespace import private_network


def start_run(run_dir: Path, trials: int, seed: int = 2, sim_speed: float | None = 20.0) -> subprocess.Popen:
    """``paperbot run airplane`` on the simulated cell at ``sim_speed`` times real time (None: flat out).

    The random strategy: it asks at once.
    """
    args = ["run", "airplane", "--trials", str(trials), "--seed", str(seed), "--optimizer", "random"]
    args += ["--run-dir", str(run_dir), "--quiet"]
    if sim_speed is not None:
        args += ["--sim-speed", str(sim_speed)]
    return subprocess.Popen(
        CLI + args, cwd=run_dir.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def status_of(run_dir: Path) -> dict[str, Any]:
    """``paperbot status --json``'s object of the run."""
    return run_status(RunDirectory.open(run_dir))


@contextlib.contextmanager
def dashboard(runs: Path, host: str) -> Iterator[tuple[str, str]]:
    """``paperbot serve RUNS --host HOST`` as a process: its base URL and token, once it answers."""
    port = free_port(host)
    proc = subprocess.Popen(
        [*CLI, "serve", str(runs), "--host", host, "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    base = f"http://{host}:{port}"

    def answers() -> bool:
        assert proc.poll() is None, f"paperbot serve ended: {proc.communicate()[1]}"
        try:
            return httpx.get(base + "/runs.json", timeout=5).status_code == 200
        except httpx.TransportError:
            return False

    try:
        wait_until(answers, f"paperbot serve answering on {base}")
        yield base, (runs / TOKEN_FILE).read_text().strip()
    finally:
        proc.terminate()
        proc.communicate(timeout=60)


OFF_MACHINE_ADDRESS = "10.231.0.1"  #: no loopback address, yet only ever on a private loopback device


@contextlib.contextmanager
def off_machine_address(address: str = OFF_MACHINE_ADDRESS) -> Iterator[str]:
    """A private network namespace (:func:`tests.network_namespace.private_network`) with ``address`` on its loopback.

    A dashboard bound to ``address`` there takes its clients for clients off the machine (the
    address is not in 127.0.0.0/8), yet nothing can leave the namespace.
    """
    with private_network(address):
        yield address
