"""One study, 1, 2 or 4 simulated cells: the time to the study's last trial, the best reward, and how near two cells' designs came while both were building them.

For each strategy (``--optimizer``, a comma list: the paper's method ``paperbot``, ``ensemble``,
``portfolio``, ``gp``) and each seed, runs the same planned number of trials (``--trials``)
several ways, each as real ``paperbot`` processes:

- ``1 cell, own store``: one ``paperbot run`` with its run directory's SQLite store (the baseline
  of the ratios; ``--no-baseline`` leaves it out);
- ``N cells``, for each N of ``--cells``: that many ``paperbot run --study URL`` processes on one
  new study in PostgreSQL (a throw-away server on 127.0.0.213, as the tests start one), sharing
  the trials between them, each asking with the designs the others are building as pending;
  ``--overlap free`` lets them run as they go, ``--overlap gated`` starts each through
  ``ask_gate.py``, which holds every computed design until every other live cell has computed
  one too, so that the asks overlap for certain and only the proposal's own check in the store
  keeps two cells from building the same design (``--overlap free,gated``: both).

and prints, per run and then per configuration (medians over seeds, the least distance over
seeds): the wall time from starting the processes to the study's last completed trial; the
simulated cell time to it (the slowest cell's clock: what a lab with that many real cells would
wait, each trial's build, throw and reset, and each ask's think time, taken at wall speed, so a
gated run's waits count); the best reward; the strategy's resolution (:func:`design_spread`);
the nearest two designs of different cells were while both were in progress (from each trial's
proposal to its end, by the store's event times) and the number of such pairs nearer than the
strategy's ``same_design_distance`` (duplicates: the figure that must be 0); the re-asks the
proposals recorded (``proposal_tries``); and, gated, how many asks were held together. Several
cells on a 2-core machine share its CPU for thinking: the wall times say what this machine did,
the simulated times what the cells would take with a CPU each.

    python tests/benchmarks/study_cells.py [--seeds 10] [--trials 100] [--optimizer gp] [--cells 1,2,4]
    python tests/benchmarks/study_cells.py --optimizer paperbot,ensemble,portfolio,gp --cells 2,4 \\
        --overlap free,gated --trials 24 --no-baseline --out bench/study-overlap.json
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

from optimizer.stores.postgres import PostgresTrialStore  # noqa: E402
from optimizer.stores.sqlite import TrialStore  # noqa: E402
from tests.helpers import CLI  # noqa: E402

HOST = "127.0.0.213"  # the tests have .210 and .212, the store benchmark .211
GATE = [sys.executable, str(Path(__file__).resolve().parent / "ask_gate.py")]


def run_cells(
    args: argparse.Namespace, strategy: str, seed: int, cells: int, study: str | None, gated: bool, work: Path
) -> dict[str, Any]:
    """Start ``cells`` paperbot processes (one with its own store when ``study`` is None); their figures."""
    common = ["run", "airplane", "--trials", str(args.trials), "--optimizer", strategy]
    common += ["--seed", str(seed), "--space", args.space, "--quiet"]
    if args.sim_speed:
        common += ["--sim-speed", str(args.sim_speed)]
    names = [f"cell{index}" for index in range(cells)]
    procs = []
    started = time.time()
    for name in names:
        run_dir = work / name
        extra = ["--study", study, "--cell-name", name] if study else []
        launcher = GATE + [str(work / "gate"), name, ",".join(names), "--"] if gated else CLI
        procs.append(
            subprocess.Popen(
                launcher + common + ["--run-dir", str(run_dir), *extra],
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
        trials = store.trials()
        events = store.events()
        best = store.best()
    finally:
        store.close()
    completed = [t for t in trials if t.state == "completed"]
    if len(completed) != args.trials:
        raise SystemExit(
            f"{strategy}, {cells} cell(s), seed {seed}: {len(completed)} trials completed, not {args.trials}"
        )
    ended = [e for e in events if e["state"] == "completed"]
    last_wall = max(e["wall"] for e in ended)
    sim_to_last = max(e["sim_time"] or 0.0 for e in ended)  # each cell's clock starts at 0
    by_cell: dict[str, int] = {}
    for t in completed:
        by_cell[t.cell or "cell0"] = by_cell.get(t.cell or "cell0", 0) + 1
    releases = []
    if gated and (work / "gate" / "releases.jsonl").exists():
        releases = [json.loads(line) for line in (work / "gate" / "releases.jsonl").read_text().splitlines()]
    return {
        "strategy": strategy,
        "trials": args.trials,
        "space": args.space,
        "seed": seed,
        "cells": cells,
        "study": study is not None,
        "overlap": "gated" if gated else "free",
        "wall_s": last_wall - started,
        "sim_h": sim_to_last / 3600.0,
        "best": float(best.reward) if best is not None and best.reward is not None else float("nan"),
        "trials_by_cell": by_cell,
        "reasks": sum(len(t.proposal.get("proposal_tries", [])) for t in trials),
        "held_together": sum(len(r["cells"]) for r in releases if len(r["cells"]) > 1),
        "held_alone_after_ceiling": sum(1 for r in releases if r.get("timed_out")),
        **design_spread(args.space, strategy, trials, events),
    }


def design_spread(
    space_name: str, strategy: str, trials: list, events: list[dict[str, Any]]
) -> dict[str, Any]:
    """How close designs came, in the unit cube: two cells' designs in progress together, and to earlier designs.

    A trial is in progress from its first event (its proposal) to its last (completed or failed).
    ``nearest_concurrent``: the least distance between the designs of two trials of different
    cells in progress at the same time (None with one cell); ``duplicates``: the number of such
    pairs nearer than the strategy's ``same_design_distance``, ``same_design_distance`` itself;
    ``resolution``: the median distance between a completed design of the run's second half and
    its nearest earlier one, how finely the strategy samples where it searches.
    """
    from optimizer import make_optimizer
    from optimizer.spaces import get_space

    space = get_space(space_name)
    threshold = make_optimizer(strategy, space, seed=0).same_design_distance
    unit = {t.trial: space.to_unit(space.from_mapping(t.design)) for t in trials}
    span: dict[int, list[float]] = {}
    for event in events:
        start_end = span.setdefault(event["trial"], [event["wall"], event["wall"]])
        start_end[0], start_end[1] = min(start_end[0], event["wall"]), max(start_end[1], event["wall"])
    concurrent = [
        float(np.linalg.norm(unit[a.trial] - unit[b.trial]))
        for i, a in enumerate(trials)
        for b in trials[i + 1 :]
        if a.cell != b.cell
        and a.trial in span
        and b.trial in span
        and span[a.trial][0] < span[b.trial][1]
        and span[b.trial][0] < span[a.trial][1]
    ]
    completed = sorted(t.trial for t in trials if t.state == "completed")
    nearest = [
        min(float(np.linalg.norm(unit[n] - unit[m])) for m in completed[:i])
        for i, n in enumerate(completed)
        if i >= len(completed) // 2
    ]
    return {
        "nearest_concurrent": min(concurrent) if concurrent else None,
        "duplicates": sum(1 for d in concurrent if d < threshold),
        "same_design_distance": threshold,
        "resolution": float(np.median(nearest)) if nearest else None,
    }


def configurations(args: argparse.Namespace) -> list[tuple[int, bool, bool]]:
    """(cells, on a study, gated) for each configuration the options ask for, baseline first."""
    counts = [int(c) for c in args.cells.split(",")]
    modes = [m.strip() for m in args.overlap.split(",")]
    unknown = set(modes) - {"free", "gated"}
    if unknown:
        raise SystemExit(f"--overlap: {', '.join(sorted(unknown))} is not free or gated")
    configs = [] if args.no_baseline else [(1, False, False)]
    return configs + [(n, True, mode == "gated") for mode in modes for n in counts]


def label(cells: int, study: bool, gated: bool) -> str:
    """A configuration's name in the tables: "1 cell, own store", "4 cells, gated"..."""
    name = f"{cells} cell{'s' if cells > 1 else ''}"
    if not study:
        return name + ", own store"
    return name + (", gated" if gated else ", free")


def main() -> None:
    """Parse the options, run every (strategy, seed, configuration), print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument(
        "--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1"
    )
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--optimizer", default="gp", help="a strategy, or a comma list of them")
    parser.add_argument("--space", default="airplane5")
    parser.add_argument("--cells", default="1,2,4", help="cell counts to run on a study")
    parser.add_argument("--overlap", default="free", help="free, gated, or free,gated (see above)")
    parser.add_argument(
        "--sim-speed",
        type=float,
        default=None,
        help="run the cells at most this many times real time, so that building takes wall time too",
    )
    parser.add_argument("--no-baseline", action="store_true", help="leave out the 1 cell, own store run")
    parser.add_argument(
        "--host", default=HOST, help="the loopback address of the throw-away PostgreSQL server"
    )
    parser.add_argument("--out", default=None, help="also write every run's figures to this JSON file")
    parser.add_argument(
        "--table-from",
        nargs="+",
        type=Path,
        metavar="RESULTS",
        help="run nothing: print the table of these results files (written by --out)",
    )
    args = parser.parse_args()
    if args.table_from:
        print(summary_table(load_results(args.table_from)))
        return
    command = "python tests/benchmarks/study_cells.py " + " ".join(
        arg for arg in sys.argv[1:] if not arg.startswith("--out") and arg != args.out
    )
    strategies = [s.strip() for s in args.optimizer.split(",")]
    configs = configurations(args)

    from tests.postgres_server import admin, start_server

    server = start_server(args.host)
    work_root = Path(tempfile.mkdtemp(prefix="paperbot-study-bench-"))
    records: list[dict[str, Any]] = []
    try:
        for strategy in strategies:
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                for cells, on_study, gated in configs:
                    mode = ("gated" if gated else "free") if on_study else "own"
                    work = work_root / f"{strategy}-s{seed}-{cells}-{mode}"
                    study = None
                    if on_study:
                        dbname = work.name.replace("-", "_")
                        with admin(server) as db:
                            db.execute(f"CREATE DATABASE {dbname}")
                        study = server.url(dbname)
                    record = run_cells(args, strategy, seed, cells, study, gated, work)
                    records.append(record)
                    if args.out:  # after each run: an interrupted benchmark keeps what it measured
                        results = {"command": command, "runs": records}
                        Path(args.out).write_text(json.dumps(results, indent=1))
                    print(run_line(record), flush=True)
    finally:
        server.stop()
        shutil.rmtree(server.root, ignore_errors=True)
        shutil.rmtree(work_root, ignore_errors=True)
    print()
    print(summary_table([dict(r, command=command) for r in records]))


def run_line(record: dict[str, Any]) -> str:
    """One run's figures, as printed while the benchmark goes."""
    concurrent = record["nearest_concurrent"]
    return (
        f"{record['strategy']:<9} seed {record['seed']}  "
        f"{label(record['cells'], record['study'], record['overlap'] == 'gated'):<18}"
        f" wall {record['wall_s']:7.1f} s  simulated {record['sim_h']:5.2f} h  best {record['best']:.3f}"
        f"  resolution {record['resolution']:.3f}"
        + (
            f"  nearest in progress {concurrent:.3f}  duplicates {record['duplicates']}"
            f"  re-asks {record['reasks']}"
            if concurrent is not None
            else ""
        )
        + (f"  held together {record['held_together']}" if record["overlap"] == "gated" else "")
        + f"  trials {record['trials_by_cell']}"
    )


def load_results(paths: list[Path]) -> list[dict[str, Any]]:
    """The runs of the results files ``--out`` wrote, in order (each file's ``command`` kept in its runs)."""
    runs: list[dict[str, Any]] = []
    for path in paths:
        results = json.loads(Path(path).read_text())
        runs += [dict(run, command=results["command"]) for run in results["runs"]]
    return runs


def summary_table(records: list[dict[str, Any]]) -> str:
    """The Markdown table of medians per (strategy, configuration), ratios against the baseline when run.

    The commands that measured the rows come first; the docs' results page is this table,
    rendered from the committed results files at build time (``docs/hooks/bench_tables.py``).
    """
    commands = list(dict.fromkeys(r.get("command", "") for r in records if r.get("command")))
    lines = [f"`{command}`" for command in commands] + [
        "",
        "Medians over the seeds; nearest in progress the least over them; duplicates, re-asks and"
        " asks held together summed; ratios against one cell with its own store run by the same"
        " command (the same seeds), where it ran.",
        "",
        "| strategy | configuration | seeds | trials | wall s | ratio | simulated h | ratio | best reward"
        " | resolution | nearest in progress (same-design distance) | duplicates | re-asks"
        " | asks held together |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for strategy in dict.fromkeys(r["strategy"] for r in records):
        rows = [r for r in records if r["strategy"] == strategy]
        for cells, study, overlap in dict.fromkeys((r["cells"], r["study"], r["overlap"]) for r in rows):
            group = [r for r in rows if (r["cells"], r["study"], r["overlap"]) == (cells, study, overlap)]
            # the baseline of the same command: the same seeds, measured beside them
            base = [r for r in rows if not r["study"] and r.get("command") == group[0].get("command")]
            base_wall = statistics.median(r["wall_s"] for r in base) if base else None
            base_sim = statistics.median(r["sim_h"] for r in base) if base else None
            wall = statistics.median(r["wall_s"] for r in group)
            sim = statistics.median(r["sim_h"] for r in group)
            nearest = [r["nearest_concurrent"] for r in group if r["nearest_concurrent"] is not None]
            near = f"{min(nearest):.3f} ({group[0]['same_design_distance']:.3f})" if nearest else "-"
            row = [
                strategy,
                label(cells, study, overlap == "gated"),
                str(len({r["seed"] for r in group})),
                str(group[0].get("trials", "")),
                f"{wall:.1f}",
                f"{wall / base_wall:.2f}" if base_wall else "-",
                f"{sim:.2f}",
                f"{sim / base_sim:.2f}" if base_sim else "-",
                f"{statistics.median(r['best'] for r in group):.3f}",
                f"{statistics.median(r['resolution'] for r in group):.3f}",
                near,
                str(sum(r["duplicates"] for r in group)) if study else "-",
                str(sum(r["reasks"] for r in group)) if study else "-",
                str(sum(r["held_together"] for r in group)) if overlap == "gated" else "-",
            ]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
