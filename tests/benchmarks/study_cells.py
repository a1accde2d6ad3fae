"""One study, 1, 2 or 4 simulated cells: the time to the study's last trial and the best reward it found.

For each seed, runs the same planned number of trials (``--trials``, 100) four ways, each as real
``paperbot`` processes:

- ``1 cell, own store``: one ``paperbot run`` with its run directory's SQLite store (the baseline);
- ``1 cell``, ``2 cells``, ``4 cells``: that many ``paperbot run --study URL`` processes on one new
  study in PostgreSQL (a throw-away server on 127.0.0.213, as the tests start one), sharing the
  trials between them, each asking with the designs the others are building as pending.

and prints, per configuration, the median over seeds of: the wall time from starting the
processes to the study's last completed trial; the design resolution and the least distance
to a pending design (:func:`design_spread`, the least over seeds); the simulated cell time to it (the slowest
cell's clock: what a lab with that many real cells would wait, each trial's build, throw and
reset, and each ask's think time, taken at wall speed); the best reward; and the ratios against
the baseline. Several cells on a 2-core machine share its CPU for thinking: the wall times say
what this machine did, the simulated times what the cells would take with a CPU each.

    python tests/benchmarks/study_cells.py [--seeds 10] [--trials 100] [--optimizer gp] [--cells 1,2,4]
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
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from optimizer.store import TrialStore  # noqa: E402
from optimizer.store_postgres import PostgresTrialStore  # noqa: E402

HOST = "127.0.0.213"  # the tests have .210 and .212, the store benchmark .211
CLI = [sys.executable, "-m", "cell.runtime.cli"]


def run_cells(
    args: argparse.Namespace, seed: int, cells: int, study: str | None, work: Path
) -> dict[str, Any]:
    """Start ``cells`` paperbot processes (one with its own store when ``study`` is None); their figures."""
    common = ["run", "airplane", "--trials", str(args.trials), "--optimizer", args.optimizer]
    common += ["--seed", str(seed), "--space", args.space, "--quiet"]
    procs = []
    started = time.time()
    for index in range(cells):
        run_dir = work / f"cell{index}"
        extra = ["--study", study, "--cell-name", f"cell{index}"] if study else []
        procs.append(
            subprocess.Popen(
                CLI + common + ["--run-dir", str(run_dir), *extra],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    for proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"a cell failed (exit {proc.returncode}): {err.strip()}")
    store = TrialStore(work / "cell0" / "trials.sqlite", readonly=True) if study is None else None
    store = store or PostgresTrialStore(study, readonly=True)  # type: ignore[arg-type]
    try:
        completed = store.trials("completed")
        events = [e for e in store.events() if e["state"] == "completed"]
        best = store.best()
    finally:
        store.close()
    if len(completed) != args.trials:
        raise SystemExit(
            f"{cells} cell(s), seed {seed}: {len(completed)} trials completed, not {args.trials}"
        )
    last_wall = max(e["wall"] for e in events)
    sim_to_last = max(e["sim_time"] or 0.0 for e in events)  # each cell's clock starts at 0
    by_cell: dict[str, int] = {}
    for t in completed:
        by_cell[t.cell or "cell0"] = by_cell.get(t.cell or "cell0", 0) + 1
    spread = design_spread(args.space, completed)
    return {
        "seed": seed,
        "cells": cells,
        "study": study is not None,
        "wall_s": last_wall - started,
        "sim_h": sim_to_last / 3600.0,
        "best": float(best.reward) if best is not None and best.reward is not None else float("nan"),
        "trials_by_cell": by_cell,
        **spread,
    }


def design_spread(space_name: str, trials: list) -> dict[str, float | None]:
    """How close designs came, in the unit cube: to what was pending at their ask, and to earlier designs.

    ``nearest_pending``: the least distance between a design and any design other cells were
    building when it was asked for (None with one cell). ``resolution``: the median distance
    between a design of the run's second half and its nearest earlier design, how finely the
    strategy samples where it searches.
    """
    from optimizer.spaces import get_space

    space = get_space(space_name)
    unit = {t.trial: space.to_unit(space.from_mapping(t.design)) for t in trials}
    gaps = [
        float(np.linalg.norm(unit[t.trial] - unit[other]))
        for t in trials
        for other in t.proposal.get("pending_trials", [])
        if other in unit
    ]
    ordered = sorted(unit)
    nearest = [
        min(float(np.linalg.norm(unit[n] - unit[m])) for m in ordered[:i])
        for i, n in enumerate(ordered)
        if i >= len(ordered) // 2
    ]
    return {
        "nearest_pending": min(gaps) if gaps else None,
        "resolution": float(np.median(nearest)) if nearest else None,
    }


def main() -> None:
    """Parse the options, run every (seed, configuration), print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--optimizer", default="gp")
    parser.add_argument("--space", default="airplane5")
    parser.add_argument("--cells", default="1,2,4", help="cell counts to run on a study")
    parser.add_argument("--out", default=None, help="also write every run's figures to this JSON file")
    args = parser.parse_args()
    counts = [int(c) for c in args.cells.split(",")]

    from tests.postgres_server import admin, start_server

    server = start_server(HOST)
    work_root = Path(tempfile.mkdtemp(prefix="paperbot-study-bench-"))
    records: list[dict[str, Any]] = []
    try:
        for seed in range(args.seeds):
            configs: list[tuple[int, bool]] = [(1, False)] + [(n, True) for n in counts]
            for cells, on_study in configs:
                work = work_root / f"s{seed}-{cells}-{'study' if on_study else 'own'}"
                study = None
                if on_study:
                    dbname = work.name.replace("-", "_")
                    with admin(server) as db:
                        db.execute(f"CREATE DATABASE {dbname}")
                    study = server.url(dbname)
                record = run_cells(args, seed, cells, study, work)
                records.append(record)
                label = f"{cells} cell{'s' if cells > 1 else ''}" + ("" if on_study else ", own store")
                pending = record["nearest_pending"]
                print(
                    f"seed {seed}  {label:<18} wall {record['wall_s']:7.1f} s  simulated {record['sim_h']:5.2f} h"
                    f"  best {record['best']:.3f}  resolution {record['resolution']:.3f}"
                    + (f"  nearest pending {pending:.3f}" if pending is not None else "")
                    + f"  trials {record['trials_by_cell']}",
                    flush=True,
                )
    finally:
        server.stop()
        shutil.rmtree(server.root, ignore_errors=True)
        shutil.rmtree(work_root, ignore_errors=True)
    if args.out:
        Path(args.out).write_text(json.dumps(records, indent=1))

    def median(cells: int, study: bool, key: str) -> float:
        return statistics.median(r[key] for r in records if r["cells"] == cells and r["study"] == study)

    base_wall, base_sim = median(1, False, "wall_s"), median(1, False, "sim_h")
    print()
    print(
        f"{args.trials} trials in all, {args.optimizer} on {args.space}, median of {args.seeds} seed(s);"
        " ratios against one cell with its own store"
    )
    print(
        f"{'configuration':<20} {'wall s':>8} {'ratio':>6} {'simulated h':>12} {'ratio':>6} {'best reward':>12}"
        f" {'resolution':>11} {'nearest pending':>16}"
    )
    for cells, study in [(1, False)] + [(n, True) for n in counts]:
        label = f"{cells} cell{'s' if cells > 1 else ''}" + (" on a study" if study else ", own store")
        wall, sim = median(cells, study, "wall_s"), median(cells, study, "sim_h")
        nearest = [r["nearest_pending"] for r in records if r["cells"] == cells and r["study"] == study]
        nearest = [n for n in nearest if n is not None]
        print(
            f"{label:<20} {wall:8.1f} {wall / base_wall:6.2f} {sim:12.2f} {sim / base_sim:6.2f}"
            f" {median(cells, study, 'best'):12.3f} {median(cells, study, 'resolution'):11.3f}"
            + (f" {min(nearest):16.3f}" if nearest else f" {'-':>16}")
        )


if __name__ == "__main__":
    main()
