"""A full-size study under faults: three simulated cells, 100 trials, SIGKILLs and dropped links meanwhile.

Starts a throw-away PostgreSQL server (127.0.0.214) behind a :class:`tests.link_proxy.LinkProxy`,
then three ``paperbot run --study`` processes through the proxy. While they run, at random
moments (seeded): one cell at a time is killed with SIGKILL and resumed at once with ``paperbot
resume`` (``--kills``), and the link to the server is cut for a few seconds (``--cuts``). When every
cell has exited, the study must hold trials 1..N, each completed exactly once, each proposed,
built and completed by one cell only, every kill's trial re-run by the cell that held it; the
script prints what happened and what it checked, and exits 1 if any check fails.

    python tests/benchmarks/study_soundness.py [--trials 100] [--kills 6] [--cuts 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from optimizer.stores.postgres import PostgresTrialStore  # noqa: E402
from optimizer.stores.rules import StoreError  # noqa: E402
from tests.helpers import CLI  # noqa: E402

HOST = "127.0.0.214"
CELLS = ("a", "b", "c")


def completed_count(study: str) -> int:
    """The study's completed trials now (0 before its tables are made)."""
    try:
        with PostgresTrialStore(study, readonly=True) as store:
            return store.counts()["completed"]
    except StoreError:
        return 0


def main() -> int:
    """Run the campaign; 0 when every check held."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--kills", type=int, default=6)
    parser.add_argument("--cuts", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--optimizer", default="random")
    parser.add_argument("--sim-speed", default="40", help="each cell at most this many times real time")
    args = parser.parse_args()

    from tests.link_proxy import LinkProxy
    from tests.postgres_server import admin, start_server

    rng = random.Random(args.seed)
    server = start_server(HOST)
    work = Path(tempfile.mkdtemp(prefix="paperbot-study-soundness-"))
    proxy = LinkProxy(HOST, (server.host, server.port))
    with admin(server) as db:
        db.execute("CREATE DATABASE soundness")
    direct = server.url("soundness")
    study = proxy.route(direct)
    kills: list[dict] = []
    cuts = 0
    try:
        run = ["run", "airplane", "--trials", str(args.trials), "--optimizer", args.optimizer]
        run += ["--seed", str(args.seed), "--sim-speed", args.sim_speed, "--quiet", "--study", study]
        procs = {
            name: subprocess.Popen(
                CLI + run + ["--cell-name", name, "--run-dir", str(work / name)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            for name in CELLS
        }
        # the faults at evenly spread points of progress, in a seeded order
        faults = ["kill"] * args.kills + ["cut"] * args.cuts
        rng.shuffle(faults)
        marks = [round(args.trials * (i + 1) / (len(faults) + 1)) for i in range(len(faults))]
        for fault, mark in zip(faults, marks, strict=True):
            while completed_count(direct) < mark and any(p.poll() is None for p in procs.values()):
                time.sleep(0.1)
            if fault == "cut":
                proxy.cut()
                time.sleep(rng.uniform(2.0, 6.0))
                proxy.restore()
                cuts += 1
                print(f"at {mark} completed: link cut and restored", flush=True)
                continue
            name = rng.choice([n for n, p in procs.items() if p.poll() is None] or list(CELLS))
            with PostgresTrialStore(direct, cell=name, readonly=True) as reader:
                holding = reader.in_progress()
            procs[name].send_signal(signal.SIGKILL)
            procs[name].wait()
            kills.append({"cell": name, "trial": holding.trial if holding else None, "at": mark})
            print(f"at {mark} completed: killed cell {name} holding trial {kills[-1]['trial']}", flush=True)
            procs[name] = subprocess.Popen(
                CLI + ["resume", str(work / name), "--quiet"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
        failures = []
        for name, proc in procs.items():
            _, err = proc.communicate(timeout=1800)
            if proc.returncode != 0:
                failures.append(f"cell {name} exited {proc.returncode}: {err.strip()[-300:]}")
        with PostgresTrialStore(direct, readonly=True) as store:
            trials, events = store.trials(), store.events()
    finally:
        proxy.close()
        server.stop()
        shutil.rmtree(server.root, ignore_errors=True)

    checks: dict[str, bool] = {}
    checks["every cell exited 0"] = not failures
    checks[f"trials are 1..{args.trials}"] = [t.trial for t in trials] == list(range(1, args.trials + 1))
    checks["every trial completed"] = all(t.state == "completed" for t in trials)
    per_trial = {t.trial: [e for e in events if e["trial"] == t.trial] for t in trials}
    checks["each completed exactly once"] = all(
        [e["state"] for e in h].count("completed") == 1 for h in per_trial.values()
    )
    checks["each proposed exactly once"] = all(
        [e["state"] for e in h].count("proposed") == 1 for h in per_trial.values()
    )
    checks["each touched by its own cell only"] = all(
        {e["cell"] for e in per_trial[t.trial]} == {t.cell} for t in trials
    )
    killed = [k for k in kills if k["trial"] is not None]
    checks["each killed trial completed by the cell that held it"] = all(
        trials[k["trial"] - 1].cell == k["cell"] and trials[k["trial"] - 1].state == "completed"
        for k in killed
    )
    lost = sum(
        sum(1 for line in (work / n / "ticks.jsonl").read_text().splitlines() if '"store_lost"' in line)
        for n in CELLS
    )
    back = sum(
        sum(1 for line in (work / n / "ticks.jsonl").read_text().splitlines() if '"store_back"' in line)
        for n in CELLS
    )
    checks["every lost connection came back"] = lost == back
    by_cell = {n: sum(1 for t in trials if t.cell == n) for n in CELLS}
    shutil.rmtree(work, ignore_errors=True)
    print()
    print(
        f"{args.trials} trials, 3 cells ({json.dumps(by_cell)}), {len(kills)} SIGKILLs"
        f" ({len(killed)} mid-trial), {cuts} link cuts ({lost} connections lost and regained in the tick logs)"
    )
    for what, held in checks.items():
        print(f"  {'ok  ' if held else 'FAIL'} {what}")
    for failure in failures:
        print(f"  {failure}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
