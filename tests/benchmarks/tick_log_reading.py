"""Reading one trial or one tick of a long night's tick log: time and memory, indexed against a full load.

Makes a real run of a few trials on the simulated cell (with faults, so recoveries are in the
log), then a log of ``--trials`` trials by replaying its records through the tick log writer
with trial and tick numbers shifted (a new session every 100 trials, as resumes make them), so
the index beside it is the one a run writes. Then, in this process:

- indexed: :func:`cell.runtime.ticklog_reader.read_tick_log` for a trial and for a tick, at the
  start, middle and end of the log;
- baseline: what ``paperbot log`` did before the index, every line parsed into a list, then
  filtered;
- the whole tree at a tick and at a trial's end (:func:`cell.runtime.tree_at_tick.tree_at`,
  ``paperbot log --at-tick N``), which replays the changes of the tick's session only;

and prints the median time and the peak Python memory (tracemalloc) of each, their ratios, and
the wall time and peak resident memory of ``paperbot log RUN --trial N`` as a command.

    python tests/benchmarks/tick_log_reading.py [--trials 2000] [--source-trials 10]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cell.runtime.session import execute, plan_run
from cell.runtime.ticklog import TickLog
from cell.runtime.ticklog_reader import read_tick_log
from cell.runtime.tree_at_tick import tree_at

SESSION_EVERY = 100
"""Trials per session of the made-up log (a resume every 100 trials)."""


def load_everything(log: Path) -> list[dict[str, Any]]:
    """The baseline: every line of the log parsed, as ``paperbot log`` read it before the index."""
    records = []
    with log.open(encoding="utf-8", errors="replace") as f:
        for raw in f:
            try:
                records.append(json.loads(raw))
            except json.JSONDecodeError:
                continue
    return records


def make_long_log(source: Path, target: Path, trials: int) -> tuple[int, float]:
    """Replay ``source``'s log into ``target`` until it holds ``trials`` trials; returns (lines, seconds)."""
    records = [r for r in load_everything(source / "ticks.jsonl")]
    per_copy = max(r.get("trial") or 0 for r in records)
    ticks = max(r.get("tick") or 0 for r in records)
    log_file = target / "ticks.jsonl"
    started = time.perf_counter()
    lines, copy, writer, session = 0, 0, None, -1
    while copy * per_copy < trials:
        if (copy * per_copy) // SESSION_EVERY != session:
            session = (copy * per_copy) // SESSION_EVERY
            if writer is not None:
                writer.close()
            writer = TickLog(log_file, session)
        assert writer is not None
        for record in records:
            shifted = dict(record)
            if shifted.get("trial") is not None:
                shifted["trial"] += copy * per_copy
            if shifted.get("tick") is not None:
                shifted["tick"] += copy * ticks
            writer.replay(shifted)
            lines += 1
        copy += 1
    assert writer is not None
    writer.close()
    return lines, time.perf_counter() - started


def measure(query: Callable[[], int], repeats: int) -> tuple[float, float, int]:
    """(median seconds, peak traced MB, records found) of ``query``."""
    times = []
    found = 0
    for _ in range(repeats):
        started = time.perf_counter()
        found = query()
        times.append(time.perf_counter() - started)
    tracemalloc.start()
    query()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return statistics.median(times), peak / 1e6, found


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=2000, help="trials in the long log (default 2000)")
    parser.add_argument("--source-trials", type=int, default=10, help="trials of the real run replayed")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats per query (median)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="paperbot-log-bench-") as tmp:
        source = plan_run(
            "airplane",
            trials=args.source_trials,
            seed=0,
            optimizer="random",
            faults="0.05",
            run_dir=Path(tmp) / "source",
        )
        assert execute(source).state == "completed"
        long_run = Path(tmp) / "long"
        long_run.mkdir()
        for name in ("run.json", "tree.xml", "trials.sqlite"):
            shutil.copy(source.path / name, long_run / name)
        lines, write_s = make_long_log(source.path, long_run, args.trials)
        log = long_run / "ticks.jsonl"
        size_mb = log.stat().st_size / 1e6
        index_kb = (long_run / "ticks.index.jsonl").stat().st_size / 1e3
        print(f"log: {args.trials} trials, {lines:,} lines, {size_mb:.1f} MB (index {index_kb:.0f} kB)")
        print(
            f"     written through the tick log writer in {write_s:.1f} s ({1e6 * write_s / lines:.1f} us a line)"
        )
        last_tick = max(r.get("tick") or 0 for r in read_tick_log(log, trial=args.trials))

        t_base, m_base, n_base = measure(
            lambda: sum(1 for r in load_everything(log) if r.get("trial") == args.trials // 2), 1
        )
        print(
            f"\nbaseline, load every line then filter (trial {args.trials // 2}): "
            f"{t_base:.2f} s, peak {m_base:.0f} MB, {n_base} records"
        )
        print(
            f"\n{'indexed query':<28} {'records':>8} {'median':>10} {'peak MB':>8} {'x faster':>9} {'x less memory':>14}"
        )
        queries = [(f"--trial {t}", {"trial": t}) for t in (1, args.trials // 2, args.trials)]
        queries += [(f"--tick {k}", {"tick": k}) for k in (5, last_tick // 2, last_tick)]
        for label, query in queries:
            seconds, peak, found = measure(
                lambda q=query: sum(1 for _ in read_tick_log(log, **q)), args.repeats
            )
            print(
                f"{label:<28} {found:>8} {1e3 * seconds:>8.1f}ms {peak:>8.2f} "
                f"{t_base / seconds:>9.0f} {m_base / max(peak, 1e-3):>14.0f}"
            )

        # the whole tree at a tick (replaying the changes of that tick's session) and at a trial's end
        print(f"\n{'tree rebuilt from the log':<28} {'nodes':>8} {'median':>10} {'peak MB':>8}")
        tree_file = long_run / "tree.xml"
        for label, query in [(f"--at-tick {k}", {"tick": k}) for k in (5, last_tick // 2, last_tick)] + [
            (f"--trial {args.trials // 2} --tree", {"trial": args.trials // 2})
        ]:
            seconds, peak, found = measure(
                lambda q=query: len(tree_at(tree_file, log, **q).nodes()), args.repeats
            )
            print(f"{label:<28} {found:>8} {1e3 * seconds:>8.1f}ms {peak:>8.2f}")

        # the command in a process of its own that reports its own peak resident memory: VmHWM of
        # its address space (ru_maxrss would carry over this big process's, from before the exec)
        trial = args.trials // 2
        command = [
            sys.executable,
            "-c",
            "import sys; from cell.runtime.cli import main; "
            f"code = main(['log', {str(long_run)!r}, '--trial', '{trial}']); "
            "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]; "
            "print(hwm, file=sys.stderr); sys.exit(code)",
        ]
        started = time.perf_counter()
        out = subprocess.run(command, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - started
        rss_mb = int(out.stderr.strip().splitlines()[-1]) / 1e3
        print(
            f"\npaperbot log RUN --trial {trial}: {wall:.2f} s wall (interpreter start included), "
            f"peak RSS {rss_mb:.0f} MB, {len(out.stdout.splitlines())} lines printed"
        )


if __name__ == "__main__":
    main()
