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
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from cell.runtime.function_suite import (
    FUNCTION_OPTIMIZERS,
    format_function_table,
    plot_regret,
    strategy_label,
    summarise_functions,
)
from optimizer.benchmark_functions import FUNCTIONS, available_functions, get_function
from optimizer.confirmation import ConfirmationPhase, check_confirm

if TYPE_CHECKING:  # the cell models (pydantic) are imported where a unit is needed
    from cell.tasks import Task


@dataclass(frozen=True)
class BenchRun:
    """One run of the bench: a strategy on a space with a seed; its last ``confirm`` trials re-measure its best candidates."""

    optimizer: str
    space: str
    seed: int
    trials: int
    confirm: int = 0

    @property
    def label(self) -> str:
        """The strategy as the tables and ``runs.jsonl`` name it: ``NAME --confirm K`` with a confirmation phase."""
        return strategy_label(self.optimizer, self.confirm)


def make_run_strategy(run: BenchRun, space: Any) -> Any:
    """The run's strategy over ``space``, wrapped in its confirmation phase when it has one."""
    from optimizer.registry import make_strategy

    opt = make_strategy(run.optimizer, space, seed=run.seed)
    return ConfirmationPhase(opt, run.trials, run.confirm) if run.confirm else opt


def _airplane_objective(space_name: str) -> Callable[[np.ndarray, np.random.Generator | None], float]:
    from cell.sim.airplane_throw import fly_design
    from optimizer.spaces.airplane import airplane_fold_parameters

    def reward(z: np.ndarray, rng: np.random.Generator | None) -> float:
        return float(fly_design(airplane_fold_parameters(space_name, z), rng).distance_m)

    return reward


def _gripper_objective(space_name: str) -> Callable[[np.ndarray, np.random.Generator | None], float]:
    from cell.sim.gripper import pull_test
    from optimizer.spaces import get_space

    space = get_space(space_name)

    def reward(z: np.ndarray, rng: np.random.Generator | None) -> float:
        result = pull_test(space.as_dict(z), GRIPPER_OBJECT_CM, rng)
        return float(result.measured_grip_force_n if rng is not None else result.true_grip_force_n)

    return reward


GRIPPER_OBJECT_CM = 5.0  #: the paper's object for the comparison of strategies (Fig. 5, bottom)

OBJECTIVES: dict[str, Callable[[str], Callable[[np.ndarray, np.random.Generator | None], float]]] = {
    "airplane5": _airplane_objective,
    "airplane3": _airplane_objective,
    "gripper4": _gripper_objective,
}

#: How many simulated re-measurements give a chosen design's expected reward (:func:`expected_reward`).
REMEASUREMENTS = 128


def expected_reward(space_name: str, design: Mapping[str, float], seed: int) -> float:
    """The mean reward of ``design`` over :data:`REMEASUREMENTS` fresh trials of the simulated cell.

    Why: a design's noiseless reward is what it gives exactly as designed, but the cell never
    builds it exactly (the gripper's cuts and placement scatter, the airplane's throw varies), so
    a design on the edge of a cliff in the landscape can have a high noiseless reward and a far
    lower one as built; the mean of many re-measurements is what a lab would get from building
    the chosen design again, the sense in which one answer is more likely to be good than
    another. The trials draw their noise from the streams ``[seed, 0xE7BD, k]``, apart from the
    run's own (``[seed, 0xBE7C, trial]``), so the figure never reuses a throw that chose the
    design. The standard error of the mean is the reward's scatter over 11: on the portfolio's
    answers (scatter 0.06-0.08 N on the gripper, 0.2-0.9 m on airplane5) under 0.01 N and 0.08 m.
    """
    from optimizer.spaces import get_space

    z = get_space(space_name).from_mapping(design)
    objective = OBJECTIVES[space_name](space_name)
    return float(
        np.mean([objective(z, np.random.default_rng([seed, 0xE7BD, k])) for k in range(REMEASUREMENTS)])
    )


def _add_expected_rewards(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` with the expected rewards of its best observed design and of its answer.

    Where the answer is the best observed design (the paper's rule, every strategy without a
    model) its figure is that design's: the same design and seed give the same trials.
    """
    space, seed = record["space"], record["seed"]
    best = expected_reward(space, record["best_design"], seed)
    same = record["answer_design"] == record["best_design"]
    answer = best if same else expected_reward(space, record["answer_design"], seed)
    return {**record, "best_expected": best, "answer_expected": answer}


def _ask_and_tell(
    optimizer: Any, trials: int, reward_of: Callable[[np.ndarray, int], float]
) -> tuple[list[float], list[list[float]], list[float]]:
    """``trials`` asks and tells; the rewards, the designs and each ask's think time (s)."""
    rewards: list[float] = []
    designs: list[list[float]] = []
    think: list[float] = []
    for trial in range(trials):
        start = time.perf_counter()
        z = optimizer.ask()
        think.append(time.perf_counter() - start)
        reward = reward_of(z, trial)
        optimizer.tell(z, reward)
        rewards.append(reward)
        designs.append([float(v) for v in z])
    return rewards, designs, think


def _record(
    run: BenchRun, space: Any, rewards: list[float], designs: list[list[float]], think: list[float]
) -> dict[str, Any]:
    """The fields every run's record has (the caller adds the best design's noiseless reward)."""
    best = int(np.argmax(rewards))
    return {
        **asdict(run),
        "optimizer": run.label,
        "rewards": rewards,
        "best_so_far": np.maximum.accumulate(rewards).tolist(),
        "best_trial": best + 1,
        "best_design": space.as_dict(np.array(designs[best])),
        "think_s": think,
    }


def run_one(run: BenchRun) -> dict[str, Any]:
    """Execute one bench run (in a worker process, or in this one) and return its record."""
    import torch

    torch.set_num_threads(1)
    if run.space in FUNCTIONS:
        return _run_function(run)
    from optimizer.spaces import get_space

    space = get_space(run.space)
    objective = OBJECTIVES[run.space](run.space)
    opt = make_run_strategy(run, space)
    rewards, designs, think = _ask_and_tell(
        opt, run.trials, lambda z, trial: objective(z, np.random.default_rng([run.seed, 0xBE7C, trial]))
    )
    record = _record(run, space, rewards, designs, think)
    record["best_noiseless"] = objective(np.array(designs[record["best_trial"] - 1]), None)
    answer = _answer(opt, space)
    record["answer_design"] = space.as_dict(answer)
    record["answer_noiseless"] = objective(answer, None)
    return _add_expected_rewards(record)


def _answer(opt: Any, space: Any) -> np.ndarray:
    """The design the strategy answers with at the end of the run (:meth:`Optimizer.answer`)."""
    answer = opt.answer()
    assert answer is not None, "a run of at least one trial has an answer"
    return np.asarray(answer[0], dtype=float)


def _run_function(run: BenchRun) -> dict[str, Any]:
    """A run on a test function: the cell record's fields, plus each trial's regret and the answer's.

    The reward told is ``-f(z)``, with the problem's noise on a noisy one (drawn from a stream of
    the seed and the trial, as the cell suite's). ``regrets`` are each design's noiseless regret;
    ``regret_so_far`` is the regret of the run's answer after each evaluation, its best observed
    design (the paper's rule), which on a noisy problem need not be the best design it evaluated.
    """
    function = get_function(run.space)
    space = function.space()
    opt = make_run_strategy(run, space)
    rewards, designs, think = _ask_and_tell(
        opt,
        run.trials,
        lambda z, trial: function.observe(z, np.random.default_rng([run.seed, 0xF0C7, trial])),
    )
    regrets = [function.regret(np.array(z)) for z in designs]
    answer = np.maximum.accumulate(rewards)
    chosen = [int(np.flatnonzero(np.asarray(rewards[: k + 1]) == answer[k])[0]) for k in range(len(rewards))]
    record = _record(run, space, rewards, designs, think)
    answer = _answer(opt, space)
    return {
        **record,
        "suite": "functions",
        "best_noiseless": -function.value(np.array(designs[record["best_trial"] - 1])),
        "f_star": function.f_star,
        "regrets": regrets,
        "regret_so_far": [regrets[k] for k in chosen],
        "answer_design": space.as_dict(answer),
        "answer_regret": function.regret(answer),
    }


def _quantiles(curves: list[list[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.array(curves)
    return np.percentile(a, 25, axis=0), np.median(a, axis=0), np.percentile(a, 75, axis=0)


def _task_of(space: str) -> Task:
    """The task whose design space ``space`` is (its reward's name and unit label the tables and plots)."""
    from cell.tasks import TASKS, task_of_space

    task = task_of_space(space)
    if task is None:
        known = ", ".join(name for t in TASKS.values() for name in t.spaces)
        raise ValueError(f"{space!r} is the design space of no task (known: {known})")
    return task


def summarise(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (space, strategy): median and IQR of the best-so-far at the last trial, and more."""
    rows = []
    for space in sorted({r["space"] for r in records}, reverse=True):
        for name in dict.fromkeys(r["optimizer"] for r in records):
            group = [r for r in records if r["space"] == space and r["optimizer"] == name]
            if not group:
                continue
            final = np.array([r["best_so_far"][-1] for r in group])
            true = np.array([r["best_noiseless"] for r in group])
            answered = [r["answer_noiseless"] for r in group if r.get("answer_noiseless") is not None]
            best_expected = [r["best_expected"] for r in group if r.get("best_expected") is not None]
            answer_expected = [r["answer_expected"] for r in group if r.get("answer_expected") is not None]
            think = np.array([t for r in group for t in r["think_s"]])
            rows.append(
                {
                    "space": space,
                    "optimizer": name,
                    "seeds": len(group),
                    "trials": group[0]["trials"],
                    "median": float(np.median(final)),
                    "q25": float(np.percentile(final, 25)),
                    "q75": float(np.percentile(final, 75)),
                    "noiseless_median": float(np.median(true)),
                    "answer_noiseless_median": float(np.median(answered)) if answered else None,
                    "answer_noiseless_mean": float(np.mean(answered)) if answered else None,
                    # None unless every run has it (records from before the field was added lack it)
                    "best_expected_median": (
                        float(np.median(best_expected)) if len(best_expected) == len(group) else None
                    ),
                    "answer_expected_median": (
                        float(np.median(answer_expected)) if len(answer_expected) == len(group) else None
                    ),
                    "think_median_s": float(np.median(think)),
                    "unit": _task_of(space).reward_unit,
                }
            )
    return rows


def format_table(rows: list[dict[str, Any]], command: str) -> str:
    """The markdown table of :func:`summarise`'s rows, with the command that produced it."""
    lines = [
        f"`{command}`",
        "",
        "| space | strategy | seeds | best at last trial, median [IQR] | noiseless reward of that design, median "
        "| noiseless reward of the strategy's answer, median (mean) "
        f"| expected reward (mean of {REMEASUREMENTS} re-measurements) of the best observed design / of the answer, "
        "medians | think per ask, median (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        answer = (
            f"{r['answer_noiseless_median']:.2f} ({r['answer_noiseless_mean']:.2f}) {r['unit']}"
            if r.get("answer_noiseless_median") is not None
            else "-"
        )
        expected = (
            f"{r['best_expected_median']:.2f} / {r['answer_expected_median']:.2f} {r['unit']}"
            if r.get("best_expected_median") is not None and r.get("answer_expected_median") is not None
            else "-"
        )
        lines.append(
            f"| {r['space']} | {r['optimizer']} | {r['seeds']} | {r['median']:.2f} [{r['q25']:.2f}, {r['q75']:.2f}] {r['unit']} "
            f"| {r['noiseless_median']:.2f} {r['unit']} | {answer} | {expected} | {r['think_median_s']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def plot(records: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """fig5.png (strategies per space) and fig6.png (3 against 5 parameters per strategy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spaces = sorted({r["space"] for r in records}, reverse=True)
    names = list(dict.fromkeys(r["optimizer"] for r in records))
    colours = {n: f"C{i}" for i, n in enumerate(names)}
    written = []

    fig, axes = plt.subplots(1, len(spaces), figsize=(6 * len(spaces), 4.2), squeeze=False)
    for ax, space in zip(axes[0], spaces, strict=True):
        for name in names:
            curves = [r["best_so_far"] for r in records if r["space"] == space and r["optimizer"] == name]
            if not curves:
                continue
            lo, mid, hi = _quantiles(curves)
            x = np.arange(1, len(mid) + 1)
            ax.plot(x, mid, color=colours[name], label=f"{name} (n={len(curves)})")
            ax.fill_between(x, lo, hi, color=colours[name], alpha=0.2)
        task = _task_of(space)
        ax.set(title=space, xlabel="trial", ylabel=f"best {task.reward_name} so far ({task.reward_unit})")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle("Best-so-far reward: median and interquartile band across seeds")
    fig.tight_layout()
    path = out_dir / "fig5.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)

    if {"airplane3", "airplane5"} <= set(spaces):
        fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.6), squeeze=False, sharey=True)
        for ax, name in zip(axes[0], names, strict=True):
            for space, style in (("airplane3", "--"), ("airplane5", "-")):
                curves = [r["best_so_far"] for r in records if r["space"] == space and r["optimizer"] == name]
                if not curves:
                    continue
                lo, mid, hi = _quantiles(curves)
                x = np.arange(1, len(mid) + 1)
                ax.plot(x, mid, style, color=colours[name], label=f"{space[-1]} parameters")
                ax.fill_between(x, lo, hi, color=colours[name], alpha=0.15)
            ax.set(title=name, xlabel="trial")
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right")
        airplane = _task_of("airplane5")
        axes[0][0].set_ylabel(f"best {airplane.reward_name} so far ({airplane.reward_unit})")
        fig.suptitle("3 against 5 design parameters")
        fig.tight_layout()
        path = out_dir / "fig6.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


# -- the functions suite ------------------------------------------------------------------------

# -- suites -------------------------------------------------------------------------------------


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


def _execute(todo: Sequence[BenchRun], workers: int) -> Iterator[dict[str, Any]]:
    """The records of ``todo`` as runs finish: in spawned processes, or here one by one if ``workers`` is 1.

    In this process a run sets torch to one thread, as a worker does, so the results are the
    same; the caller's thread count is put back afterwards.
    """
    if workers == 1:
        import torch

        threads = torch.get_num_threads()
        try:
            for run in todo:
                yield run_one(run)
        finally:
            torch.set_num_threads(threads)
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_exit_with_parent, initargs=(os.getpid(),)
    )
    try:
        futures = [pool.submit(run_one, run) for run in todo]
        for future in as_completed(futures):
            yield future.result()
    except BaseException:
        # Ctrl-C, a failed run, a consumer that stopped reading: the runs not started are dropped
        # and this process does not wait for the running ones; their workers end with it
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


PARENT_POLL_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """In a bench worker: end this process as soon as the bench process that started it is gone.

    A bench killed by a signal (SIGTERM, SIGKILL, a closed terminal) cannot stop its workers, and
    a worker would otherwise finish its run, and take the next, for nobody.
    """

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


RAY_LOCAL = "local"  #: ``--ray`` without an address: a Ray instance started here with ``workers`` CPUs


def _execute_on_ray(todo: Sequence[BenchRun], address: str, workers: int) -> Iterator[dict[str, Any]]:
    """The records of ``todo`` as Ray tasks finish, one CPU each, on ``address`` or a local Ray.

    A run is :func:`run_one` as in a pool worker (one torch thread, every draw from its seed), so
    its record is the same wherever it ran. On a cluster every node needs paperbot installed (the
    tasks import it); a Ray this call started is shut down afterwards, one already running is kept.
    """
    try:
        import ray
    except ImportError:
        raise ValueError(
            "bench --ray needs Ray, which is not installed: pip install 'paperbot[cluster]'"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address == RAY_LOCAL:
            ray.init(
                num_cpus=workers, _node_ip_address="127.0.0.1", **options
            )  # a local Ray stays on loopback
        else:
            try:
                ray.init(address=address, **options)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ValueError(f"bench --ray {address}: cannot connect to the Ray cluster: {exc}") from None
    try:
        task = ray.remote(num_cpus=1)(run_one)
        pending = [task.remote(run) for run in todo]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            yield ray.get(finished[0])
    finally:
        if started_here:
            ray.shutdown()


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
