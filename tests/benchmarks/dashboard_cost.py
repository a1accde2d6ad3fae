"""What watching a run from a browser costs the run: its ticks with and without three pages following it.

The airplane run on the simulated cell, flat out (no ``--sim-speed``: every tick as fast as the
machine goes, so anything that takes CPU or disk from the run shows in its ticks), as a
``paperbot run`` process, several times in turn: alone, and with ``paperbot serve`` (its own
process, on 127.0.0.232) and three clients following the run's page (its server-sent event
stream, which is what a page's script reads; ``--clients chromium``: three headless Chromium
pages, Debian's, through Selenium). From each session's record in run.json: wall seconds per
tick (what the run takes, the dashboard's share of the machine included) and the runner's own
tick overhead (tree traversal and tick logging) per tick. The dashboard never writes to the run
directory nor takes its lock: its cost is CPU and reads.

    python tests/benchmarks/dashboard_cost.py [--trials 8] [--repeats 3] [--clients sse|chromium]
        [--sim-speed S]

``--sim-speed S`` paces the runs as a watched run usually is (the wall time per tick is then the
pace; the runner's overhead per tick is what to compare).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import httpx  # noqa: E402

from tests.helpers import WAIT_S, killed_if_left, tick_log_line  # noqa: E402
from tests.web_processes import dashboard, start_run  # noqa: E402

HOST = "127.0.0.232"
WATCHERS = 3


def sse_watcher(url: str, stop: threading.Event) -> Callable[[], None]:
    """A client that follows ``url``'s event stream until ``stop``; returns its join."""

    def follow() -> None:
        try:
            with httpx.stream("GET", url, timeout=WAIT_S) as response:
                for _line in response.iter_lines():
                    if stop.is_set():
                        return
        except httpx.HTTPError:
            return  # the server went away at the end

    thread = threading.Thread(target=follow, daemon=True)
    thread.start()
    return lambda: thread.join(timeout=WAIT_S)


def chromium_watcher(url: str, stop: threading.Event) -> Callable[[], None]:
    """A headless Chromium page on ``url`` (Debian's chromium and chromedriver); returns its quit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(executable_path="/usr/bin/chromedriver"), options=options)
    driver.get(url)
    return driver.quit


def one_run(
    folder: Path, trials: int, seed: int, watched: str | None, sim_speed: float | None = None
) -> dict[str, float]:
    """One run, alone (``watched`` None) or followed by three watchers of that kind; its per-tick figures."""
    runs = folder / ("watched" if watched else "alone")
    runs.mkdir(parents=True, exist_ok=True)
    run_dir = runs / f"run{seed}"
    with ExitStack() as stack:
        proc = stack.enter_context(
            killed_if_left(start_run(run_dir, trials=trials, seed=seed, sim_speed=sim_speed))
        )
        if watched:
            tick_log_line(run_dir, proc, event="run_started")
            base, _token = stack.enter_context(dashboard(runs, HOST))
            stop = threading.Event()
            make = sse_watcher if watched == "sse" else chromium_watcher
            page = f"{base}/run/{run_dir.name}" + ("/events" if watched == "sse" else "")
            ends = [make(page, stop) for _ in range(WATCHERS)]
            stack.callback(lambda: [end() for end in ends])
            stack.callback(stop.set)
        proc.communicate(timeout=30 * WAIT_S)
    session = json.loads((run_dir / "run.json").read_text())["sessions"][-1]
    return {
        "wall_ms_per_tick": 1000 * session["wall_s"] / session["ticks"],
        "overhead_us_per_tick": 1e6 * session["tick_overhead_s"] / session["ticks"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--clients", choices=("sse", "chromium"), default="sse")
    parser.add_argument(
        "--sim-speed", type=float, default=None, help="pace the runs (default: flat out); e.g. 20"
    )
    args = parser.parse_args()
    figures: dict[str, list[dict[str, float]]] = {"alone": [], "watched": []}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for kind, watched in (("alone", None), ("watched", args.clients)):
                figures[kind].append(
                    one_run(Path(tmp) / str(repeat), args.trials, repeat, watched, args.sim_speed)
                )
                print(f"repeat {repeat} {kind}: {figures[kind][-1]}", flush=True)
    print(f"\n{args.trials} trials per run, {args.repeats} runs each, {WATCHERS} {args.clients} watchers")
    print(f"{'':10} {'wall ms/tick (median)':>22} {'runner overhead us/tick (median)':>34}")
    for kind, rows in figures.items():
        wall = statistics.median(r["wall_ms_per_tick"] for r in rows)
        overhead = statistics.median(r["overhead_us_per_tick"] for r in rows)
        print(f"{kind:10} {wall:22.3f} {overhead:34.1f}")


if __name__ == "__main__":
    main()
