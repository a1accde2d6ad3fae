"""One run of ``paperbot bench``: a strategy's asks and tells on a design space, and the run's record.

A run (:class:`BenchRun`) is a strategy on a cell space (against the simulated throw or pull
test, :data:`OBJECTIVES`) or on a test function (:mod:`optimizer.benchmark_functions`), with a
seed from which every draw of noise is derived; :func:`run_one` executes it wherever it is sent
(:mod:`cell.runtime.bench_pools`) and returns the same record there. A cell record also holds the
expected reward of its chosen designs (:func:`expected_reward`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from cell.runtime.function_suite import strategy_label
from optimizer.benchmark_functions import FUNCTIONS, get_function
from optimizer.confirmation import ConfirmationPhase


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
