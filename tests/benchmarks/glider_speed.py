"""How long one simulated glide takes, against one design of a batch, measured in this process.

The bench and the simulated cell fly many planes; a single flight (cell.sim.glider.simulate_glide,
what one trial of the simulated cell integrates) should stay a few milliseconds, and the batched
run of the bench (cell.sim.airplane_batch.fly_designs) cheaper per design. Prints the median of
``--repeats`` single flights of the Stengel dart, the median time per design of a batch of
``--batch`` airplane5 designs, and their ratio::

    python tests/benchmarks/glider_speed.py --repeats 50 --batch 200
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cell.sim.airplane_batch import fly_designs
from cell.sim.glider import GliderParams, GlideState, equilibrium_glide, simulate_glide
from optimizer.spaces import get_space

CL_BEST = 0.2205  #: the dart's best glide lift coefficient (tests/test_glider.py)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--batch", type=int, default=200)
    args = parser.parse_args()
    dart = GliderParams()
    speed, gamma = equilibrium_glide(dart, CL_BEST)
    single = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        simulate_glide(dart, GlideState(speed, gamma, 2.0), CL_BEST)
        single.append(time.perf_counter() - start)
    space = get_space("airplane5")
    designs = space.sample(np.random.default_rng(0), args.batch)
    batched = []
    for _ in range(5):
        start = time.perf_counter()
        fly_designs(designs, None)
        batched.append((time.perf_counter() - start) / args.batch)
    one, per = statistics.median(single), statistics.median(batched)
    print(f"single flight: {one * 1e3:.3f} ms (median of {args.repeats})")
    print(f"batched:       {per * 1e3:.3f} ms per design (median of 5 batches of {args.batch})")
    print(f"ratio single / batched per design: {one / per:.1f}x")


if __name__ == "__main__":
    main()
