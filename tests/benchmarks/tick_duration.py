"""How long one tick of the tree takes, with the store and file work on the tick thread and off it.

The airplane tree runs a few trials per configuration, twice in this process: once as the
controller did before its workers (``SkillContext(inline_io=True)``: every store change, image and
pattern file, and motion-script check made on the tick thread: the baseline) and once as it runs
now (store, files and checks on their workers, the tick only polls). Each ``tick()`` of the tree
is timed with the wall clock; the script prints the ticks' p99 and max, and the ratio of the
baseline's to today's.

Configurations: the simulated cell and the example real cell (``cell/examples/two-xarms.yaml``,
both arms on xArm controller emulators on loopback, through the xArm SDK); the trial store in
SQLite and in PostgreSQL (a throw-away server, as the tests start it); the link to the store
healthy and stalled (every store call waits ``--stall-s`` before it reaches the store: a study
server that stopped answering for a while, or a disk that hangs).

    python tests/benchmarks/tick_duration.py [--trials 2] [--stall-s 0.5] [--cells sim,xarm]
        [--stores sqlite,postgres]

The emulated cell needs root (the emulator binds port 502); PostgreSQL needs its server binaries
(``apt-get install postgresql``); a configuration that cannot start says why and is skipped.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from cell.factory import build_airplane_cell  # noqa: E402
from cell.runtime.runner import Runner  # noqa: E402
from cell.runtime.ticklog import TickLog  # noqa: E402
from cell.tasks import load_cell_config  # noqa: E402
from optimizer import make_optimizer  # noqa: E402
from optimizer.spaces import get_space  # noqa: E402
from optimizer.stores.sqlite import TrialStore  # noqa: E402
from skills.context import SkillContext  # noqa: E402
from tests.benchmarks.tick_cost import quick_xarm_cell  # noqa: E402
from trees.loader import load_tree  # noqa: E402
from trees.registry import TASK_TREES, skill_nodes  # noqa: E402

PG_HOST = "127.0.0.211"
XARM_HOSTS = ("127.0.0.212", "127.0.0.213")


class StalledStore:
    """A trial store behind a link that stalls: every call waits ``stall_s`` before it reaches the store."""

    def __init__(self, store: Any, stall_s: float) -> None:
        """Delay every method call of ``store`` by ``stall_s`` wall seconds."""
        self._store = store
        self._stall_s = stall_s
        self.calls = 0

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._store, name)
        if not callable(attribute) or name == "close":
            return attribute

        def stalled(*args: Any, **kwargs: Any) -> Any:
            self.calls += 1
            time.sleep(self._stall_s)
            return attribute(*args, **kwargs)

        return stalled


def timed_ticks(log: TickLog) -> list[float]:
    """Time every ``log.tick()`` (one tick of the whole tree); returns the list the durations go to."""
    durations: list[float] = []
    tick = log.tick

    def timed(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return tick(*args, **kwargs)
        finally:
            durations.append(time.perf_counter() - started)

    log.tick = timed  # type: ignore[method-assign]
    return durations


def run_once(
    cell_file: str, make_store: Callable[[str], Any], inline_io: bool, trials: int, seed: int, work: Path
) -> dict[str, float]:
    """One run of the airplane tree; its ticks' durations (ms) and what the run did."""
    config = load_cell_config(cell_file)
    cell, _ = build_airplane_cell(config, seed=seed)
    space = get_space("airplane5")
    label = "inline" if inline_io else "workers"
    store = make_store(label)
    ctx = SkillContext(
        cell,
        make_optimizer("random", space, seed=seed),
        space,
        "airplane5",
        store,
        trials,
        inline_io=inline_io,
    )
    root = load_tree(TASK_TREES["airplane"], skill_nodes(), context=ctx)
    log = TickLog(work / f"ticks-{label}.jsonl", 0)
    durations = timed_ticks(log)
    runner = Runner(root, ctx, log, tick_period_s=1.0 / config.tick_hz)
    cell.open()
    try:
        outcome = runner.run()
    finally:
        cell.close()
        ctx.close(60.0)
        log.close()
    if outcome.state != "completed":
        raise RuntimeError(f"the {label} run did not complete: {outcome.state}: {outcome.reason}")
    ms = np.array(durations) * 1e3
    return {
        "ticks": len(ms),
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
        "period_ms": 1e3 / config.tick_hz,
        "wall_s": outcome.wall_s,
    }


@contextmanager
def sqlite_stores(work: Path, stall_s: float) -> Iterator[Callable[[str], Any]]:
    """Fresh SQLite stores, behind a stalled link when ``stall_s``."""

    def make(label: str) -> Any:
        store = TrialStore(work / f"trials-{label}-{time.monotonic_ns()}.sqlite")
        return StalledStore(store, stall_s) if stall_s else store

    yield make


@contextmanager
def postgres_stores(work: Path, stall_s: float) -> Iterator[Callable[[str], Any]]:
    """Fresh studies on a throw-away PostgreSQL server, behind a stalled link when ``stall_s``."""
    import psycopg

    from optimizer.stores.postgres import PostgresTrialStore
    from tests.postgres_server import start_server

    server = start_server(PG_HOST)
    made = iter(range(1_000_000))
    try:

        def make(label: str) -> Any:
            name = f"bench_{label}_{next(made)}"
            with psycopg.connect(server.url("postgres"), autocommit=True) as admin:
                admin.execute(f"CREATE DATABASE {name}")
            store = PostgresTrialStore(server.url(name), cell="cell")
            return StalledStore(store, stall_s) if stall_s else store

        yield make
    finally:
        server.stop()
        shutil.rmtree(server.root, ignore_errors=True)


@contextmanager
def cell_file_for(cell: str, work: Path) -> Iterator[str]:
    """The cell file of ``cell`` ("sim" or "xarm": the example real cell on two emulators)."""
    if cell == "sim":
        yield "sim"
        return
    from cell.emulators.xarm import XArmEmulator

    with ExitStack() as stack:
        emulators = [stack.enter_context(XArmEmulator(host, time_scale=4.0)) for host in XARM_HOSTS]
        yield str(quick_xarm_cell(work, (emulators[0].host, emulators[1].host)))


def main(argv: list[str] | None = None) -> int:
    """Run every configuration, baseline and today's, and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2, help="trials per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stall-s", type=float, default=0.5, help="the stalled link's wait per store call")
    parser.add_argument("--cells", default="sim,xarm", help="sim, xarm (the emulated real cell)")
    parser.add_argument("--stores", default="sqlite,postgres")
    args = parser.parse_args(argv)
    stores = {"sqlite": sqlite_stores, "postgres": postgres_stores}
    print(
        f"airplane tree, {args.trials} trials per run; tick durations in ms (wall clock, one tick of "
        f"the whole tree); stalled link: every store call waits {args.stall_s:g} s"
    )
    header = (
        f"{'cell':<5} {'store':<9} {'link':<8} {'period':>7} | {'ticks':>6} {'p99':>8} {'max':>8}"
        f" (store on the tick) | {'ticks':>6} {'p99':>8} {'max':>8} (workers) | max ratio"
    )
    print(header)
    for cell in args.cells.split(","):
        for store_kind in args.stores.split(","):
            for stall_s in (0.0, args.stall_s):
                link = "stalled" if stall_s else "healthy"
                work = Path(tempfile.mkdtemp(prefix="paperbot-tick-"))
                try:
                    with cell_file_for(cell, work) as cell_file, stores[store_kind](work, stall_s) as make:
                        before = run_once(cell_file, make, True, args.trials, args.seed, work)
                        now = run_once(cell_file, make, False, args.trials, args.seed, work)
                except Exception as exc:  # noqa: BLE001 - a configuration that cannot run is reported, the rest go on
                    print(f"{cell:<5} {store_kind:<9} {link:<8} skipped: {type(exc).__name__}: {exc}")
                    continue
                finally:
                    shutil.rmtree(work, ignore_errors=True)
                print(
                    f"{cell:<5} {store_kind:<9} {link:<8} {now['period_ms']:>5.0f}ms | "
                    f"{before['ticks']:>6} {before['p99']:>8.2f} {before['max']:>8.1f}"
                    f"{'':>20}| {now['ticks']:>6} {now['p99']:>8.2f} {now['max']:>8.1f}"
                    f"{'':>10}| {before['max'] / now['max']:>6.1f}x"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
