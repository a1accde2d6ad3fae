"""The cost of one state-change transaction: the PostgreSQL study store against the SQLite run store.

Puts ``--trials`` trials through propose, begin_attempt, mark_measured and complete on both stores
in this process, alternating trial by trial (SQLite's, then PostgreSQL's) so that the machine's
other load falls on both alike, times each call (one committed transaction), and prints the median
and 95th percentile per transaction, for each kind of change and over all of them, and the ratio
PostgreSQL / SQLite. Both commit durably: SQLite in WAL mode with ``synchronous=FULL``,
PostgreSQL with ``synchronous_commit=on`` and ``fsync`` on; both files on the same file system.
``--no-flush`` turns the commit's flush off in both sessions (SQLite ``synchronous=OFF``,
PostgreSQL ``synchronous_commit=off``) to show what a transaction costs apart from the disk: the
statements, and PostgreSQL's round trips over loopback.

Without ``--study`` it starts a throw-away PostgreSQL server on 127.0.0.211 (as the ``postgres``
user when root, like tests/test_postgres_store.py) and connects over TCP on loopback, as a cell
would to a study server on its own network. With ``--study URL`` it writes into that study (an
empty database, or a study: its trials go to cell ``bench-PID``).

    python tests/benchmarks/store_transactions.py [--trials 300] [--study postgresql://...]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from optimizer.stores.postgres import PostgresTrialStore, study_name  # noqa: E402
from optimizer.stores.sqlite import TrialStore  # noqa: E402

HOST = "127.0.0.211"  # tests/test_postgres_store.py has 127.0.0.210
KINDS = ("propose", "begin_attempt", "mark_measured", "complete")


def one_trial(store: Any, i: int, times: dict[str, list[float]]) -> None:
    """Put trial ``i`` through its four state changes, appending each one's seconds to ``times``."""

    def timed(kind: str, call: Callable[[], Any]) -> Any:
        start = time.perf_counter()
        result = call()
        times[kind].append(time.perf_counter() - start)
        return result

    design = {
        "left_fold_mm": 100.0 + i,
        "left_fold_deg": 45.0,
        "right_fold_mm": 100.0,
        "right_fold_deg": 45.0,
    }
    trial = timed("propose", lambda: store.propose(design, {"branch": "random"}, sim_time=float(i)))
    timed("begin_attempt", lambda: store.begin_attempt(trial, sim_time=float(i)))
    measurement = {"x_m": 3.5, "y_m": 0.2, "landing": "runway", "frames": 42}
    timed("mark_measured", lambda: store.mark_measured(trial, 3.5, measurement, sim_time=float(i)))
    timed("complete", lambda: store.complete(trial, sim_time=float(i)))


def p95(values: list[float]) -> float:
    """The 95th percentile (nearest rank)."""
    ordered = sorted(values)
    return ordered[max(0, int(round(0.95 * len(ordered))) - 1)]


def report(times: dict[str, dict[str, list[float]]]) -> None:
    """Print median and p95 per transaction (ms) for each store, and PostgreSQL / SQLite."""
    print(
        f"{'transaction':<15}{'SQLite median':>15}{'p95':>9}{'PostgreSQL median':>19}{'p95':>9}{'ratio':>8}"
    )
    rows = [(kind, times["sqlite"][kind], times["postgres"][kind]) for kind in KINDS]
    rows.append(("all", sum(times["sqlite"].values(), []), sum(times["postgres"].values(), [])))
    for kind, lite, pg in rows:
        lite_med, pg_med = statistics.median(lite) * 1e3, statistics.median(pg) * 1e3
        print(
            f"{kind:<15}{lite_med:>12.3f} ms{p95(lite) * 1e3:>9.3f}{pg_med:>16.3f} ms{p95(pg) * 1e3:>9.3f}"
            f"{pg_med / lite_med:>7.2f}x"
        )


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=300, help="trials per store (4 transactions each)")
    parser.add_argument("--study", help="an existing study or empty database (default: a throw-away server)")
    parser.add_argument(
        "--no-flush", action="store_true", help="commit without waiting for the disk, in both"
    )
    args = parser.parse_args(argv)

    server = None
    work = Path(tempfile.mkdtemp(prefix="paperbot-bench-"))
    try:
        if args.study:
            study, cell = args.study, f"bench-{os.getpid()}"
        else:
            from tests.postgres_server import start_server

            server = start_server(HOST)
            import psycopg

            with psycopg.connect(server.url("postgres"), autocommit=True) as admin:
                admin.execute("CREATE DATABASE bench")
            study, cell = server.url("bench"), "cell"
        stores = {
            "sqlite": TrialStore(work / "trials.sqlite"),
            "postgres": PostgresTrialStore(study, cell=cell),
        }
        if args.no_flush:
            stores["sqlite"]._db.execute("PRAGMA synchronous=OFF")
            stores["postgres"]._db.execute("SET synchronous_commit = off")
        times = {name: {kind: [] for kind in KINDS} for name in stores}
        warmup = {name: {kind: [] for kind in KINDS} for name in stores}
        for i in range(10):  # connections, caches, psycopg's prepared statements
            for name, store in stores.items():
                one_trial(store, i, warmup[name])
        for i in range(args.trials):
            for name, store in stores.items():
                one_trial(store, i, times[name])
        for store in stores.values():
            store.close()
        own = " (a throw-away server)" if server is not None else ""
        flush = "without waiting for the disk" if args.no_flush else "durable commits"
        print(
            f"{args.trials} trials x 4 transactions per store, alternating, {flush}; study {study_name(study)}{own}"
        )
        report(times)
    finally:
        if server is not None:
            server.stop()
            shutil.rmtree(server.root, ignore_errors=True)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
