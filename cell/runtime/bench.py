"""``paperbot bench``: strategies x seeds x design spaces, on the simulated physics or on test functions.

Two suites (``--suite``):

- ``cell`` (the default), like the paper's Fig. 5 and 6: each (strategy, space, seed) is one run
  of ``trials`` asks and tells against the simulated throw (:func:`cell.sim.airplane_throw.fly_design`)
  or pull test on the 5 cm object (:func:`cell.sim.gripper.pull_test`) on ``airplane5``,
  ``airplane3`` or ``gripper4``, with the physics noise drawn from a stream derived from the
  seed and the trial;
- ``functions``: the same runs on 21 of BoTorch's synthetic test functions on shifted boxes, in
  families of landscape, some noisy, one constrained (:mod:`optimizer.benchmark_functions`),
  whose known optimum gives each trial the simple regret of the run's answer
  ``f(best observed x) - f*``: how far a strategy is from the best, not only how it ranks;
  :mod:`cell.runtime.function_suite` summarises them (normalised regret, wins/ties/losses
  against the GP, leave-one-family-out)::

      paperbot bench --suite functions --optimizers random,gp --seeds 10 --trials 100

Both run without the tree and the cell's clock: the bench measures the strategies, the
tree-level machinery is exercised by ``paperbot run``. Runs go to parallel processes (spawned,
one torch thread each, so two workers fit two cores); with ``--workers 1`` they run one after
the other in the calling process, with the same results.

Outputs in ``--out`` (default ``bench/``); ``runs.jsonl`` grows as runs finish, so an interrupted
bench resumes where it stopped when the same command is given again (a record is keyed by
strategy, with its confirmation phase if ``--confirm K``, space, seed and trials; function names
and cell spaces never collide, so one folder may hold both suites' runs):

- ``curves.json``: for every run, the reward of each trial and its best-so-far curve, the best
  observed design, that design's noiseless reward, and the strategy's think time per ask; for
  the functions suite also each trial's regret and the best-so-far regret (``regret_so_far``);
- cell suite: ``fig5.png``, best-so-far reward against trial, median and interquartile band
  across seeds, one line per strategy (one panel per space); ``fig6.png``, the same for 3
  against 5 parameters, per strategy; ``table.md``, median and interquartile range at the last
  trial, per strategy and space;
- functions suite: ``regret.png``, the answer's regret against evaluation on a log scale,
  median and interquartile band, one panel per function; ``table.md``, the suite's scores per
  strategy and family, then per function the median and IQR of the regret at 30, 60 and the
  last evaluation, the normalised regret, the ratio to gp and the think time per ask.

The answer of a run is its best observed trial (the paper's rule). Because a single noisy throw
can flatter a design, the cell table also gives the noiseless reward of that chosen design, and
every record also holds the strategy's own answer at the end of the run
(:meth:`optimizer.base.Optimizer.answer`: for the GP strategies the observed design with the best
posterior mean) with its noiseless reward (``answer_noiseless``) or regret (``answer_regret``).
A cell record also holds the *expected* reward of both designs (``best_expected``,
``answer_expected``: :func:`expected_reward`, the mean of fresh simulated re-measurements), since
the noiseless reward ignores that the cell never builds a design exactly.

One concept per module: a run and its record (:mod:`cell.runtime.bench_runs`), the cell suite's
rows, table and figures (:mod:`cell.runtime.bench_tables`), the processes and Ray tasks the runs
go to (:mod:`cell.runtime.bench_pools`); this one holds the suites and :func:`bench`, which drives
them and keeps ``runs.jsonl``. Their public names are importable from here as well.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from cell.runtime.bench_pools import PARENT_POLL_S, RAY_LOCAL, _execute, _execute_on_ray
from cell.runtime.bench_runs import (
    GRIPPER_OBJECT_CM,
    OBJECTIVES,
    REMEASUREMENTS,
    BenchRun,
    _add_expected_rewards,
    expected_reward,
    make_run_strategy,
    run_one,
)
from cell.runtime.bench_tables import format_table, plot, summarise
from cell.runtime.function_suite import (
    FUNCTION_OPTIMIZERS,
    format_function_table,
    plot_regret,
    summarise_functions,
)
from optimizer.benchmark_functions import FUNCTIONS, available_functions, get_function
from optimizer.confirmation import check_confirm

__all__ = [
    "GRIPPER_OBJECT_CM",
    "OBJECTIVES",
    "PARENT_POLL_S",
    "RAY_LOCAL",
    "REMEASUREMENTS",
    "SUITES",
    "BenchRun",
    "Suite",
    "bench",
    "expected_reward",
    "format_table",
    "get_suite",
    "make_run_strategy",
    "plot",
    "run_one",
    "summarise",
]


@dataclass(frozen=True)
class Suite:
    """A set of spaces the bench knows, with its defaults and how its results are reported."""

    spaces: tuple[str, ...]  #: the spaces (or functions) it may run
    default_spaces: tuple[str, ...]
    default_trials: int
    default_optimizers: tuple[str, ...] | None  #: None: every strategy but ``fixed``
    summarise: Callable[[list[dict[str, Any]]], list[dict[str, Any]]]
    format_table: Callable[[list[dict[str, Any]], str], str]
    plot: Callable[[list[dict[str, Any]], Path], list[Path]]

    def space(self, name: str) -> Any:
        """The design space of ``name`` (a named cell space or a test function's box)."""
        if name in FUNCTIONS:
            return get_function(name).space()
        from optimizer.spaces import get_space

        return get_space(name)


SUITES: dict[str, Suite] = {
    "cell": Suite(
        spaces=tuple(OBJECTIVES),
        default_spaces=("airplane5", "airplane3"),
        default_trials=100,
        default_optimizers=None,
        summarise=summarise,
        format_table=format_table,
        plot=plot,
    ),
    "functions": Suite(
        spaces=tuple(available_functions()),
        default_spaces=tuple(available_functions()),
        default_trials=100,
        default_optimizers=FUNCTION_OPTIMIZERS,
        summarise=summarise_functions,
        format_table=format_function_table,
        plot=plot_regret,
    ),
}


def get_suite(name: str) -> Suite:
    """The suite called ``name``; ``ValueError`` naming the known suites otherwise."""
    try:
        return SUITES[name]
    except KeyError:
        raise ValueError(f"bench: unknown suite {name!r}; available: {', '.join(SUITES)}") from None


def _append_to(done_file: Path) -> TextIO:
    """``done_file`` opened to append records, after a newline if an interruption tore its last line.

    Without it the first record appended would join the torn fragment on one line, and the next
    resume would drop both.
    """
    torn = False
    if done_file.exists() and done_file.stat().st_size > 0:
        with done_file.open("rb") as existing:
            existing.seek(-1, os.SEEK_END)
            torn = existing.read(1) != b"\n"
    log = done_file.open("a")
    if torn:
        log.write("\n")
    return log


def bench(
    optimizers: Sequence[str],
    spaces: Sequence[str],
    seeds: Sequence[int],
    trials: int,
    workers: int,
    out_dir: Path,
    command: str,
    on_done: Callable[[dict[str, Any], int, int], None] | None = None,
    suite: str = "cell",
    ray_address: str | None = None,
    confirm: int = 0,
) -> list[dict[str, Any]]:
    """Run every combination, write curves.json, the suite's figures and table.md; returns the summary rows.

    ``spaces`` must belong to ``suite`` (cell spaces for ``"cell"``, function names for
    ``"functions"``); an unknown name raises ValueError listing the suite's. The runs go to a
    pool of ``workers`` processes, or, with ``ray_address``, to Ray tasks (:data:`RAY_LOCAL`
    for a Ray started here, else a cluster's address): the same records and runs.jsonl either way.
    With ``confirm`` K, every run spends its last K trials re-measuring its best candidates
    (:class:`optimizer.confirmation.ConfirmationPhase`, as ``paperbot run --confirm K``) and its
    answer is the best mean of those measurements; its records and table rows name the strategy
    ``NAME --confirm K``, so one folder keeps runs with and without the phase apart.
    """
    from optimizer.registry import make_strategy

    chosen = get_suite(suite)
    if workers < 1:
        raise ValueError(f"bench: workers must be at least 1, got {workers}")
    if confirm < 0:
        raise ValueError(f"bench: --confirm must be 0 (none) or more trials, got {confirm}")
    if confirm > 0:
        try:
            check_confirm(trials, confirm)
        except ValueError as exc:
            raise ValueError(f"bench: {exc}") from None
    for space in spaces:
        if space not in chosen.spaces:
            other = next((n for n, s in SUITES.items() if space in s.spaces), None)
            hint = f" ({space!r} is in --suite {other})" if other is not None else ""
            kind = "test function" if suite == "functions" else "objective for space"
            raise ValueError(
                f"bench: no {kind} {space!r} in suite {suite!r}{hint}; available: {', '.join(chosen.spaces)}"
            )
        for name in optimizers:
            # fail now on an unknown or unavailable strategy, or a bad option of one
            make_strategy(name, chosen.space(space), seed=0)
    runs = [BenchRun(o, s, seed, trials, confirm) for s in spaces for o in optimizers for seed in seeds]
    out_dir.mkdir(parents=True, exist_ok=True)
    # every finished run is appended to runs.jsonl at once, so an interrupted bench keeps what it
    # did and the same command later runs only what is missing
    done_file = out_dir / "runs.jsonl"
    finished = {}
    if done_file.exists():
        for line in done_file.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line torn by an interruption
            finished[(record["optimizer"], record["space"], record["seed"], record["trials"])] = record
    keys = [(r.label, r.space, r.seed, r.trials) for r in runs]
    # a cell record written before the expected rewards were measured gets them from its stored
    # designs (the same figures a new run gives), appended so that the next resume finds them
    backfill = [
        key
        for key in keys
        if key in finished and key[1] in OBJECTIVES and "answer_expected" not in finished[key]
    ]
    with _append_to(done_file) as log:
        if backfill:
            print(
                f"bench: measuring the expected rewards of {len(backfill)} earlier records in {done_file} "
                f"({REMEASUREMENTS} simulated trials of two designs each, about a second per record)",
                file=sys.stderr,
                flush=True,
            )
            for key in backfill:
                finished[key] = _add_expected_rewards(finished[key])
                log.write(json.dumps(finished[key]) + "\n")
            log.flush()
        records = [finished[key] for key in keys if key in finished]
        todo = [run for run, key in zip(runs, keys, strict=True) if key not in finished]
        executed = (
            _execute(todo, workers) if ray_address is None else _execute_on_ray(todo, ray_address, workers)
        )
        for record in executed:
            records.append(record)
            log.write(json.dumps(records[-1]) + "\n")
            log.flush()
            if on_done is not None:
                on_done(records[-1], len(records), len(runs))
    order = {(r.label, r.space, r.seed): i for i, r in enumerate(runs)}
    records.sort(key=lambda r: order[(r["optimizer"], r["space"], r["seed"])])
    (out_dir / "curves.json").write_text(json.dumps({"command": command, "runs": records}, indent=1))
    rows = chosen.summarise(records)
    (out_dir / "table.md").write_text(chosen.format_table(rows, command))
    chosen.plot(records, out_dir)
    return rows
