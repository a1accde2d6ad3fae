"""What ``paperbot bench --suite functions`` reports: regret per problem, normalised, and against the GP.

The runs are those of :func:`cell.runtime.bench.bench` on the test functions of
:mod:`optimizer.benchmark_functions`; each record holds every trial's simple regret and
``regret_so_far``, the regret of the design the run would answer with after each evaluation
(its best observed one: on a noisy problem that is not the best design it evaluated). This module
turns them into:

- per problem and strategy: the median and interquartile range of that regret over seeds at 30,
  60 and the last evaluation (:func:`regret_checkpoints`), the ratio of its median to the GP's,
  and the **normalised regret**: its median over random search's median on the same problem at
  the same evaluation (1 = no better than random, 0 = at the optimum; None without a random run);
- per strategy and checkpoint, over problems: the median normalised regret, the worst ratio to
  the GP, and **wins/ties/losses against the GP** (:func:`compare_to`: a tie is a median regret
  within a factor :data:`TIE_FACTOR` of the GP's, or both below :data:`SOLVED`), and the same per
  family;
- :func:`leave_one_family_out`: for choosing a setting among variants registered as strategies,
  the variant each family would get if the choice were made on the other families only, and its
  score on that family: a setting is never scored on the problems that chose it.

The runs use no budget: a strategy asks without knowing how many evaluations remain, so the
regret at 60 evaluations of a 100-evaluation run is what a 60-evaluation run would give.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from optimizer.benchmark_functions import FUNCTIONS, available_functions

REGRET_FLOOR = 1e-12  #: what a regret of exactly 0 is drawn as on the log scale
FUNCTION_OPTIMIZERS = ("paperbot", "ensemble", "gp", "snes", "random")  #: the functions suite's default
CHECKPOINTS = (30, 60)  #: evaluations reported besides the last
TIE_FACTOR = 1.1  #: median regrets within this factor of each other are a tie
SOLVED = 1e-6  #: median regrets both below this (times the function's 5-95 % range) are a tie: both solved


def strategy_label(optimizer: str, confirm: int = 0) -> str:
    """A strategy spec as the bench's records and tables name it: ``NAME --confirm K`` with a confirmation phase.

    The references a row is scored against (``random``, ``gp``) are those with the same phase, so
    a bench run with ``--confirm K`` compares like with like.
    """
    return f"{optimizer} --confirm {confirm}" if confirm else optimizer


def _reference(name: str, row: dict[str, Any]) -> str:
    """The label of reference strategy ``name`` with ``row``'s confirmation phase."""
    return strategy_label(name, int(row.get("confirm", 0)))


def regret_checkpoints(trials: int) -> list[int]:
    """Evaluations at which the tables report the regret: 30, 60 and the last (those below it)."""
    return [c for c in CHECKPOINTS if c < trials] + [trials]


def _median_regret(records: list[dict[str, Any]], space: str, name: str, at: int) -> float | None:
    values = [r["regret_so_far"][at - 1] for r in records if r["space"] == space and r["optimizer"] == name]
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def summarise_functions(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (function, strategy): family, seeds, regret quantiles, normalised regret, ratio to gp.

    ``regret[c]`` holds the median and IQR over seeds at evaluation ``c``; ``normalised[c]`` the
    median over random's median (None without random, or when random's is 0); ``ratio_to_gp``
    the median at the last evaluation over gp's (None without gp, or when gp's is 0); random and
    gp with the row's confirmation phase (``confirm``, :func:`strategy_label`).
    """
    rows = []
    functions = [f for f in available_functions() if any(r["space"] == f for r in records)]
    for function in functions:
        names = dict.fromkeys(r["optimizer"] for r in records if r["space"] == function)
        for name in names:
            group = [r for r in records if r["space"] == function and r["optimizer"] == name]
            trials = min(r["trials"] for r in group)
            confirm = int(group[0].get("confirm", 0))
            regret, normalised = {}, {}
            for c in regret_checkpoints(trials):
                at = np.array([r["regret_so_far"][c - 1] for r in group])
                regret[c] = {
                    "median": float(np.median(at)),
                    "q25": float(np.percentile(at, 25)),
                    "q75": float(np.percentile(at, 75)),
                }
                random = _median_regret(records, function, strategy_label("random", confirm), c)
                normalised[c] = regret[c]["median"] / random if random else None
            think = np.array([t for r in group for t in r["think_s"]])
            answered = [r["answer_regret"] for r in group if r.get("answer_regret") is not None]
            rows.append(
                {
                    "space": function,
                    "family": FUNCTIONS[function].family,
                    "optimizer": name,
                    "confirm": confirm,
                    "seeds": len(group),
                    "trials": trials,
                    "regret": regret,
                    "normalised": normalised,
                    "answer_regret_median": float(np.median(answered)) if answered else None,
                    "think_median_s": float(np.median(think)),
                }
            )
    for row in rows:
        reference = _reference("gp", row)
        gp = next((g for g in rows if g["space"] == row["space"] and g["optimizer"] == reference), None)
        last = row["trials"]
        gp_median = gp["regret"][last]["median"] if gp is not None and last in gp["regret"] else 0.0
        row["ratio_to_gp"] = row["regret"][last]["median"] / gp_median if gp_median > 0 else None
    return rows


def compare_to(row: dict[str, Any], other: dict[str, Any], at: int) -> str:
    """``"win"``, ``"tie"`` or ``"loss"`` of ``row``'s median regret at ``at`` against ``other``'s (same problem)."""
    mine, theirs = row["regret"][at]["median"], other["regret"][at]["median"]
    scale = FUNCTIONS[row["space"]].spread if row["space"] in FUNCTIONS else 1.0
    if mine <= SOLVED * scale and theirs <= SOLVED * scale:
        return "tie"
    if mine * TIE_FACTOR < theirs:
        return "win"
    if mine > theirs * TIE_FACTOR:
        return "loss"
    return "tie"


def aggregate(rows: list[dict[str, Any]], families: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Per strategy and checkpoint, over the problems (of ``families``, if given): the suite's scores.

    ``median_normalised`` over problems with a random run; ``wins``/``ties``/``losses`` and
    ``worst_ratio`` (its largest median regret over gp's) over problems with a gp run (both with
    the strategy's confirmation phase); ``is_gp`` says the strategy is that gp itself.
    """
    chosen = [r for r in rows if families is None or r["family"] in families]
    out = []
    for name in dict.fromkeys(r["optimizer"] for r in chosen):
        mine = [r for r in chosen if r["optimizer"] == name]
        for c in sorted({c for r in mine for c in r["regret"]}):
            at_c = [r for r in mine if c in r["regret"]]
            normalised = [r["normalised"][c] for r in at_c if r["normalised"].get(c) is not None]
            outcome = {"win": 0, "tie": 0, "loss": 0}
            ratios = []
            for r in at_c:
                reference = _reference("gp", r)
                gp = next(
                    (g for g in chosen if g["space"] == r["space"] and g["optimizer"] == reference), None
                )
                if gp is None or c not in gp["regret"] or name == reference:
                    continue
                outcome[compare_to(r, gp, c)] += 1
                if gp["regret"][c]["median"] > 0:
                    ratios.append(r["regret"][c]["median"] / gp["regret"][c]["median"])
            out.append(
                {
                    "optimizer": name,
                    "at": c,
                    "problems": len(at_c),
                    "median_normalised": float(np.median(normalised)) if normalised else None,
                    "wins": outcome["win"],
                    "ties": outcome["tie"],
                    "losses": outcome["loss"],
                    "worst_ratio": max(ratios) if ratios else None,
                    "is_gp": name == _reference("gp", mine[0]),
                }
            )
    return out


def leave_one_family_out(
    rows: list[dict[str, Any]], candidates: Sequence[str], at: int
) -> list[dict[str, Any]]:
    """For each family, the candidate chosen on the other families and its score on this one.

    The choice is the lowest median normalised regret at evaluation ``at`` over the problems of
    every other family; the score is its median normalised regret on the family left out.
    """
    families = sorted({r["family"] for r in rows})
    out = []
    for family in families:
        others = [f for f in families if f != family]
        scores = {
            a["optimizer"]: a["median_normalised"]
            for a in aggregate([r for r in rows if r["optimizer"] in candidates], others)
            if a["at"] == at and a["median_normalised"] is not None
        }
        if not scores:
            continue
        chosen = min(scores, key=lambda name: scores[name])
        held_out = [
            a["median_normalised"]
            for a in aggregate([r for r in rows if r["optimizer"] == chosen], [family])
            if a["at"] == at
        ]
        out.append(
            {"family": family, "chosen": chosen, "on_others": scores[chosen], "on_family": held_out[0]}
        )
    return out


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def format_function_table(rows: list[dict[str, Any]], command: str) -> str:
    """The markdown tables: the suite's scores per strategy and family, then every problem's row."""
    checkpoints = regret_checkpoints(min(r["trials"] for r in rows)) if rows else []
    last = checkpoints[-1] if checkpoints else 0
    lines = [
        f"`{command}`",
        "",
        "Simple regret: f(the run's answer, its best observed design) - f*, lower is better (0 at the "
        "optimum). Normalised: a strategy's median regret over random search's (1 = random, 0 = the "
        f"optimum). Against gp: a win or loss is a median regret more than {TIE_FACTOR:g}x better or worse "
        "(random and gp with the strategy's --confirm K, if it has one).",
        "",
        "| strategy | evaluations | problems | median normalised regret | wins / ties / losses vs gp | worst ratio to gp |",
        "|---|---|---|---|---|---|",
    ]
    for a in aggregate(rows):
        wtl = "-" if a["is_gp"] else f"{a['wins']} / {a['ties']} / {a['losses']}"
        lines.append(
            f"| {a['optimizer']} | {a['at']} | {a['problems']} | {_number(a['median_normalised'])} | {wtl} | "
            f"{_number(a['worst_ratio'])} |"
        )
    families = sorted({r["family"] for r in rows})
    if len(families) > 1:
        lines += ["", f"Median normalised regret at {last} evaluations, per family:", ""]
        names = list(dict.fromkeys(r["optimizer"] for r in rows))
        lines.append("| strategy | " + " | ".join(families) + " |")
        lines.append("|---|" + "---|" * len(families))
        for name in names:
            cells = []
            for family in families:
                found = [
                    a["median_normalised"]
                    for a in aggregate([r for r in rows if r["optimizer"] == name], [family])
                    if a["at"] == last
                ]
                cells.append(_number(found[0] if found else None))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    regret_columns = " | ".join(f"regret at {c}, median [IQR]" for c in checkpoints)
    lines += [
        "",
        f"| function | family | strategy | seeds | {regret_columns} | normalised at {last} | ratio to gp at {last} "
        f"| regret of the strategy's own answer at {last}, median | think per ask, median (s) |",
        "|---|---|---|---|" + "---|" * len(checkpoints) + "---|---|---|---|",
    ]
    for r in rows:
        cells = " | ".join(
            f"{q['median']:.3g} [{q['q25']:.3g}, {q['q75']:.3g}]"
            for c, q in r["regret"].items()
            if c in checkpoints
        )
        lines.append(
            f"| {r['space']} | {r['family']} | {r['optimizer']} | {r['seeds']} | {cells} | "
            f"{_number(r['normalised'].get(last))} | {_number(r['ratio_to_gp'])} | "
            f"{_number(r.get('answer_regret_median'))} | {r['think_median_s']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def _quantiles(curves: list[list[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    length = min(len(c) for c in curves)
    a = np.array([c[:length] for c in curves])
    return np.percentile(a, 25, axis=0), np.median(a, axis=0), np.percentile(a, 75, axis=0)


def plot_regret(records: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """regret.png: median best-so-far regret against evaluation, log scale, IQR band, one panel per function."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    functions = [f for f in available_functions() if any(r["space"] == f for r in records)]
    names = list(dict.fromkeys(r["optimizer"] for r in records))
    colours = {n: f"C{i}" for i, n in enumerate(names)}
    columns = min(4, len(functions))
    rows = -(-len(functions) // columns)
    fig = Figure(figsize=(4.6 * columns, 3.5 * rows))
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, columns, squeeze=False)
    for ax in axes.flat[len(functions) :]:
        ax.set_visible(False)
    for ax, function in zip(axes.flat, functions, strict=False):
        for name in names:
            curves = [
                r["regret_so_far"] for r in records if r["space"] == function and r["optimizer"] == name
            ]
            if not curves:
                continue
            lo, mid, hi = (np.maximum(q, REGRET_FLOOR) for q in _quantiles(curves))
            x = np.arange(1, len(mid) + 1)
            ax.plot(x, mid, color=colours[name], label=f"{name} (n={len(curves)})")
            ax.fill_between(x, lo, hi, color=colours[name], alpha=0.2)
        ax.set_yscale("log")
        family = FUNCTIONS[function].family
        ax.set(title=f"{function} ({family})", xlabel="evaluation", ylabel="regret of the answer")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="upper right", fontsize="x-small")
    fig.suptitle(
        f"Simple regret of each run's answer (best observed design): median and interquartile band "
        f"across seeds (0 drawn at {REGRET_FLOOR:g})"
    )
    fig.tight_layout()
    path = out_dir / "regret.png"
    fig.savefig(path, dpi=110)
    return [path]
