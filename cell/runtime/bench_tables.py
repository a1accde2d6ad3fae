"""The cell suite's results of ``paperbot bench``: a row per space and strategy, its table, its figures.

:func:`summarise` makes the rows (the median and interquartile range of the best-so-far at the
last trial, the noiseless and expected rewards of the chosen designs, the think time),
:func:`format_table` the ``table.md`` of them, :func:`plot` ``fig5.png`` and ``fig6.png``; the
functions suite's are :mod:`cell.runtime.function_suite`'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cell.runtime.bench_runs import REMEASUREMENTS

if TYPE_CHECKING:  # the cell models (pydantic) are imported where a unit is needed
    from cell.tasks import Task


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
