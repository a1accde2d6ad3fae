"""What telling the optimizer the trials it has not been told costs before each ask, as the store grows.

Before every ask a cell reads the store for completed trials its optimizer was not told
(:meth:`skills.context.SkillContext.catch_up`: other cells' trials in a study, a tell a lost
connection interrupted). It used to read and decode every completed trial each time, so a
resumed run of thousands of trials paid for all of them at each ask; it now reads the completed
trials' numbers and decodes only the new ones. This script fills a SQLite trial store with
``--trials`` completed airplane5 trials and times, at several store sizes, in the same process:

- ``decode all``: the former read, ``store.trials("completed")`` filtered by the told set;
- ``numbers, then new``: ``store.completed_not_in(told)``, what catch_up does now;

each with everything told (the usual case: nothing new) and prints milliseconds per call and the
ratio between them.

    python tests/benchmarks/catch_up_cost.py [--trials 2276] [--repeats 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from optimizer.spaces import get_space  # noqa: E402
from optimizer.stores.sqlite import TrialStore  # noqa: E402


def fill(store: TrialStore, trials: int, seed: int = 0) -> None:
    """``trials`` completed trials of random airplane5 designs, each with a measurement."""
    space = get_space("airplane5")
    rng = np.random.default_rng(seed)
    for _ in range(trials):
        design = space.as_dict(space.sample(rng))
        trial = store.propose(design, {"branch": "random"})
        store.begin_attempt(trial)
        reward = float(rng.random() * 8.0)
        store.mark_measured(trial, reward, {"x_m": reward, "landing_px": [312, 140]})
        store.complete(trial)


def per_call_ms(call, repeats: int) -> float:
    """The median wall time of ``call()`` over ``repeats`` calls, in milliseconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def main() -> None:
    """Fill the store step by step and print the two reads' costs at each size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2276)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    sizes = sorted({s for s in (100, 500, 1000, args.trials) if s <= args.trials})
    with tempfile.TemporaryDirectory() as tmp:
        store = TrialStore(Path(tmp) / "trials.sqlite")
        print(f"{'completed trials':>16} {'decode all ms':>14} {'numbers, then new ms':>21} {'ratio':>7}")
        stored = 0
        for size in sizes:
            fill(store, size - stored, seed=size)
            stored = size
            told = store.completed_numbers()

            def decode_all(told: set[int] = told) -> list:
                return [r for r in store.trials("completed") if r.trial not in told]

            def numbers_then_new(told: set[int] = told) -> list:
                return store.completed_not_in(told)

            assert decode_all() == numbers_then_new() == []
            old = per_call_ms(decode_all, args.repeats)
            new = per_call_ms(numbers_then_new, args.repeats)
            print(f"{size:>16} {old:>14.3f} {new:>21.3f} {old / new:>7.1f}")
        store.close()


if __name__ == "__main__":
    main()
