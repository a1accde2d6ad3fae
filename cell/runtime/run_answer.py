"""A run's answer, ``answer.json``: the design the run recommends, by which rule, beside the best single trial.

The paper's answer of a run is its best observed trial. On a noisy cell that trial is partly luck,
so each session ends by asking the strategy for its own answer
(:meth:`optimizer.base.Optimizer.answer`): the observed design its model predicts best (``gp``,
``gp_noisy``, ``ensemble``), the best mean of repeated measurements after a confirmation phase
(``--confirm K``, :mod:`optimizer.confirmation`), or the best observed trial (the paper's rule, the
default). ``paperbot status`` and ``paperbot report`` show it; the file is written atomically, and
a run without one (stopped before its first trial, or from an older paperbot) shows the best trial
alone::

    {"after_trials": 60, "strategy": "gp", "rule": "model",
     "design": {...}, "expected_reward": 6.91, "trial": 41,
     "best_observed": {"trial": 52, "reward": 7.20, "design": {...}},
     "measurements": [{"design": {...}, "rewards": [...], "mean": ...}, ...]}

``trial`` is the first trial that built the answer's design; ``measurements`` is there only after
a confirmation phase.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cell.runtime.rundir import write_json_atomic

if TYPE_CHECKING:  # status and report read answers without numpy or the optimizer: imported where used
    import numpy as np

    from optimizer.base import Optimizer
    from optimizer.confirmation import ConfirmationPhase
    from optimizer.spaces.design_space import DesignSpace

ANSWER_FILE = "answer.json"

RULES = {
    "model": "the observed design the strategy's model predicts best",
    "confirmed": "the best mean of repeated measurements (confirmation phase)",
    "best observed": "the best single trial (the paper's rule)",
}


def _first_trial(designs: np.ndarray, design: np.ndarray, trials: list[int]) -> int | None:
    import numpy as np

    same = np.flatnonzero(np.all(designs == design, axis=1))
    return trials[int(same[0])] if len(same) else None


def describe_answer(
    optimizer: Optimizer | ConfirmationPhase, space: DesignSpace, trials: list[int]
) -> dict[str, Any] | None:
    """What ``answer.json`` holds for ``optimizer`` now; ``trials`` numbers its observations in order.

    None before any trial is told.
    """
    import numpy as np

    from optimizer.confirmation import ConfirmationPhase

    answer, best = optimizer.answer(), optimizer.best()
    if answer is None or best is None:
        return None
    design, expected = np.asarray(answer[0], dtype=float), float(answer[1])
    designs = optimizer.designs
    if isinstance(optimizer, ConfirmationPhase) and optimizer.confirming:
        rule = "confirmed"
    elif np.array_equal(design, best[0]) and expected == best[1]:
        rule = "best observed"
    else:
        rule = "model"
    described: dict[str, Any] = {
        "after_trials": int(optimizer.n_observations),
        "strategy": getattr(optimizer, "name", type(optimizer).__name__),
        "rule": rule,
        "design": space.as_dict(design),
        "expected_reward": expected,
        "trial": _first_trial(designs, design, trials),
        "best_observed": {
            "trial": _first_trial(designs, np.asarray(best[0]), trials),
            "reward": float(best[1]),
            "design": space.as_dict(np.asarray(best[0])),
        },
    }
    if isinstance(optimizer, ConfirmationPhase) and optimizer.confirming:
        described["measurements"] = [
            {
                "design": space.as_dict(c),
                "rewards": [float(r) for r in rewards],
                "mean": float(np.mean(rewards)),
            }
            for c, rewards in optimizer.measurements()
            if len(rewards)
        ]
    return described


def save_answer(path: Path, described: dict[str, Any] | None) -> str | None:
    """Write ``described`` to ``path`` atomically (nothing when there is no answer yet); the path or None."""
    if described is None:
        return None
    write_json_atomic(path, described)
    return str(path)


def read_answer(run_dir: Path) -> dict[str, Any] | None:
    """The run's ``answer.json``, or None when it has none yet (or one that cannot be read)."""
    try:
        answer = json.loads((Path(run_dir) / ANSWER_FILE).read_text())
    except (OSError, ValueError):
        return None
    return answer if isinstance(answer, dict) and "design" in answer else None


def format_answer(answer: dict[str, Any], task: str | None = None) -> list[str]:
    """The answer as status and report print it: the design, its rule and the best single trial.

    ``task`` (the run's) gives the expected reward and the means their unit (:func:`cell.tasks.format_reward`).
    """
    from cell.tasks import format_reward  # the cell models (pydantic): only when an answer is printed

    design = ", ".join(f"{k}={v:.2f}" for k, v in answer["design"].items())
    lines = [
        f"answer     {design}  expected {format_reward(task, answer['expected_reward'])}"
        + (f"  (trial {answer['trial']})" if answer.get("trial") is not None else ""),
        f"           by {RULES.get(answer['rule'], answer['rule'])}, after {answer['after_trials']} trials",
    ]
    for m in answer.get("measurements", []):
        unit = format_reward(task, 0.0).removeprefix("0.000")  # " m", " N" or "" for an unknown task
        shown = ", ".join(f"{r:.3f}" for r in m["rewards"]) + unit
        values = ", ".join(f"{v:.2f}" for v in m["design"].values())
        lines.append(
            f"           ({values}): mean {format_reward(task, m['mean'])} of {len(m['rewards'])} [{shown}]"
        )
    return lines
