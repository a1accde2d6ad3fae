"""Run the whole test suite on a loaded machine, several times, and report which tests failed.

A test that passes on an idle machine and fails on a busy one (a sleep before an assert, a wall
time bound, a race) costs a CI run each time it strikes. This script looks for them: it starts
``--burners`` processes that each keep a CPU busy (default 3, on the 2-core CI machine that is
more work than cores), runs ``python -m pytest`` (the README's test command, with its
configuration) ``--runs`` times beside them, optionally in a shuffled order (``--random-order``:
the files, and the tests in each, shuffled from a seed, so that a test relying on another's
leftovers shows), and prints per run the counts and the wall time, then every test that failed
in any run with the runs it failed in.

    python tests/benchmarks/stress_suite.py                       # 3 runs beside 3 burners
    python tests/benchmarks/stress_suite.py --runs 1 --random-order
    python tests/benchmarks/stress_suite.py --burners 0 --runs 1 -- tests/test_runs.py

Exit code 0 when every run passed, 1 when a test failed in any run. The figures it prints (wall
time per run, with and without burners) are what a change's note quotes; nothing here is a test.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def burn(stop: multiprocessing.synchronize.Event) -> None:
    """Keep one CPU busy until ``stop`` is set (pure Python arithmetic: no I/O, no memory growth)."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF


@dataclass
class SuiteRun:
    """One run of the suite: its counts, its wall time and the tests that failed in it."""

    number: int
    seed: int | None
    returncode: int
    wall_s: float
    passed: int = 0
    failed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    def line(self) -> str:
        order = f"random order seed {self.seed}" if self.seed is not None else "configured order"
        return (
            f"run {self.number}: {self.passed} passed, {len(self.failed)} failed, {len(self.skipped)} skipped "
            f"in {self.wall_s:.0f} s ({order}, pytest exit code {self.returncode})"
        )


def read_junit(path: Path, run: SuiteRun) -> None:
    """Count the run's outcomes from pytest's JUnit XML report (one <testcase> per test)."""
    if not path.exists():
        run.failed.append("(no report: pytest did not get as far as writing it)")
        return
    for case in ElementTree.parse(path).getroot().iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        if case.find("failure") is not None or case.find("error") is not None:
            run.failed.append(name)
        elif case.find("skipped") is not None:
            run.skipped.append(name)
        else:
            run.passed += 1


def run_suite(number: int, seed: int | None, pytest_args: list[str], workdir: Path) -> SuiteRun:
    """``python -m pytest`` once from the repository root, its report in ``workdir``."""
    report = workdir / f"run{number}.xml"
    command = [sys.executable, "-m", "pytest", f"--junitxml={report}", "-p", "no:cacheprovider"]
    if seed is not None:
        command += ["--random-order", str(seed)]
    started = time.monotonic()
    result = subprocess.run(
        command + pytest_args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    run = SuiteRun(number, seed, result.returncode, time.monotonic() - started)
    read_junit(report, run)
    (workdir / f"run{number}.log").write_text(result.stdout)
    return run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--burners", type=int, default=3, help="CPU-burning processes beside the suite (default 3)"
    )
    parser.add_argument("--runs", type=int, default=3, help="how many times to run the suite (default 3)")
    parser.add_argument(
        "--random-order",
        nargs="?",
        const=-1,
        type=int,
        default=None,
        metavar="SEED",
        help="shuffle the test order, from SEED (a new random seed per run without one)",
    )
    parser.add_argument("pytest_args", nargs="*", help="passed on to pytest (after --), e.g. a test file")
    args = parser.parse_args(argv)

    stop = multiprocessing.Event()
    burners = [multiprocessing.Process(target=burn, args=(stop,), daemon=True) for _ in range(args.burners)]
    for burner in burners:
        burner.start()
    print(
        f"{args.runs} run(s) of the suite beside {args.burners} CPU burner(s) on {os.cpu_count()} CPUs",
        flush=True,
    )
    runs: list[SuiteRun] = []
    try:
        with tempfile.TemporaryDirectory(prefix="paperbot-stress-") as folder:
            workdir = Path(folder)
            for number in range(1, args.runs + 1):
                seed = args.random_order
                if seed == -1:
                    seed = random.SystemRandom().randrange(1, 1_000_000)
                run = run_suite(number, seed, args.pytest_args, workdir)
                runs.append(run)
                print(run.line(), flush=True)
                for name in run.failed:
                    print(f"    FAILED {name}", flush=True)
                if run.failed:
                    kept = REPO / "bench" / f"stress-run{number}.log"  # bench/ is git-ignored
                    kept.parent.mkdir(exist_ok=True)
                    kept.write_text((workdir / f"run{number}.log").read_text(errors="replace"))
                    print(f"    (its output: {kept})", flush=True)
    finally:
        stop.set()
        for burner in burners:
            burner.join(timeout=5)
            if burner.is_alive():
                burner.terminate()

    failures: dict[str, list[int]] = {}
    for run in runs:
        for name in run.failed:
            failures.setdefault(name, []).append(run.number)
    print()
    if not failures:
        walls = ", ".join(f"{run.wall_s:.0f} s" for run in runs)
        print(f"every run passed ({walls})")
        return 0
    print(f"{len(failures)} test(s) failed in at least one run:")
    for name, numbers in sorted(failures.items()):
        print(f"  {name}: run(s) {', '.join(map(str, numbers))} of {len(runs)}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
