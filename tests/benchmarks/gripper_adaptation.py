"""The paper's Table I on the simulated gripper cell: the 5 cm design on other objects, against adapted designs.

Runs, through the whole tree on the simulated cell (the same as the CLI commands it prints):

1. ``paperbot run gripper --trials 100 --object-size 5``: optimise for the 5 cm object;
2. for 1.5 and 8 cm: ``--optimizer fixed --design-from RUN_5`` re-measures the 5 cm design
   (``--repeats`` trials), the "Original" row;
3. for 1.5 and 8 cm: ``--adapt-from RUN_5 --trials 50`` adapts the surrogate to the new object,
   then ``fixed`` re-measures the adapted run's best design, the "Adapted" row.

Prints the table (mean +- sd of the re-measurements, newtons) in markdown.

    python tests/benchmarks/gripper_adaptation.py [--seed 0] [--repeats 10] [--out runs/table1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cell.runtime.session import execute, plan_run
from optimizer.stores.sqlite import TrialStore


def run(label: str, commands: list[str], **kwargs: object) -> Path:
    """Plan and execute one run; record the equivalent CLI command."""
    flags = {"object_size_cm": "--object-size"}
    args = " ".join(
        f"{flags.get(k, '--' + k.replace('_', '-'))} {v}"
        for k, v in kwargs.items()
        if k != "run_dir" and v is not None
    )
    commands.append(f"paperbot run gripper {args} --run-dir {kwargs['run_dir']}")
    outcome = execute(plan_run("gripper", **kwargs))  # type: ignore[arg-type]
    if outcome.state != "completed":
        raise SystemExit(f"{label}: {outcome.state}: {outcome.reason}")
    return Path(str(kwargs["run_dir"]))


def rewards(run_dir: Path) -> np.ndarray:
    store = TrialStore(run_dir / "trials.sqlite")
    try:
        return np.array([t.reward for t in store.trials("completed")], dtype=float)
    finally:
        store.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", default="runs/table1")
    args = parser.parse_args()
    out = Path(args.out)
    commands: list[str] = []
    five = run("5 cm", commands, trials=100, seed=args.seed, object_size_cm=5.0, run_dir=out / "design-5cm")
    table: dict[str, dict[float, str]] = {"Original (optimised for 5 cm)": {}, "Adapted (50 trials)": {}}
    for size in (1.5, 8.0):
        tag = f"{size:g}cm"
        original = run(
            f"5 cm design at {tag}",
            commands,
            trials=args.repeats,
            seed=args.seed + 1,
            optimizer="fixed",
            design_from=five,
            object_size_cm=size,
            run_dir=out / f"design-5cm-at-{tag}",
        )
        adapted = run(
            f"adapt to {tag}",
            commands,
            trials=50,
            seed=args.seed + 2,
            adapt_from=five,
            object_size_cm=size,
            run_dir=out / f"adapted-{tag}",
        )
        remeasured = run(
            f"adapted design at {tag}",
            commands,
            trials=args.repeats,
            seed=args.seed + 3,
            optimizer="fixed",
            design_from=adapted,
            object_size_cm=size,
            run_dir=out / f"adapted-{tag}-remeasured",
        )
        for row, run_dir in (
            ("Original (optimised for 5 cm)", original),
            ("Adapted (50 trials)", remeasured),
        ):
            r = rewards(run_dir)
            table[row][size] = f"{r.mean():.3f} +- {r.std(ddof=1):.3f}"
    best5 = rewards(five).max()
    print("Commands:")
    for command in commands:
        print(f"    {command}")
    print()
    print(f"Best of the 5 cm run at 5 cm: {best5:.3f} N")
    print()
    print(f"| grip force, N (mean +- sd of {args.repeats} trials) | small (1.5 cm) | large (8 cm) |")
    print("|---|---|---|")
    for row, cells in table.items():
        print(f"| {row} | {cells[1.5]} | {cells[8.0]} |")


if __name__ == "__main__":
    main()
