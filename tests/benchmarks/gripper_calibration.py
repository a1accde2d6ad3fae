"""Calibration of the simulated kirigami pull test against the paper's scale (not collected by pytest).

Run from the repository root::

    python tests/benchmarks/gripper_calibration.py [--quick]

It prints: the force distribution of uniform random gripper4 designs on the 5 cm object (measured,
with the cell's noise); the median over seeds of the best of 100 random designs; the best design
for each object size (1.5, 5 and 8 cm), found by a numpy search with noise off (uniform screening,
then a projected evolution strategy), and each of them measured on all three sizes (mean and
standard deviation over noisy trials): the paper's Table I. Targets (paper, Fig. 5 and Table I):
the 5 cm design 0.93 N at 5 cm, 0.302 N at 1.5 cm and 0.055 N at 8 cm; adapted designs 0.442 N
at 1.5 cm and 1.131 N at 8 cm; best of 100 random at 5 cm about 0.68 N; the best design must
change with the object's size.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from cell.sim.gripper import MEMBER_NAMES, GripperCellConditions, peak_forces, pull_tests  # noqa: E402
from optimizer.spaces.design_space import DesignSpace  # noqa: E402
from optimizer.spaces.gripper import gripper4  # noqa: E402

SIZES_CM = (1.5, 5.0, 8.0)


def search(
    space: DesignSpace,
    size_cm: float,
    c: GripperCellConditions,
    rng: np.random.Generator,
    n_random: int = 20000,
    starts: int = 8,
    generations: int = 80,
    pop: int = 32,
) -> tuple[float, np.ndarray]:
    """Noiseless maximisation: uniform screening, then a projected (1+pop) evolution strategy per start."""
    screen = space.sample(rng, n_random)
    f = peak_forces(screen, size_cm, c)
    top = screen[np.argsort(-f)[:starts]]
    span = space.high - space.low
    best_f, best_z = -np.inf, top[0]
    for z in top:
        fz = float(peak_forces(z, size_cm, c)[0])
        step = 0.05
        for _ in range(generations):
            cand = space.project(z + step * span * rng.standard_normal((pop, space.dim)))
            fc = peak_forces(cand, size_cm, c)
            k = int(np.argmax(fc))
            if fc[k] >= fz:
                z, fz = cand[k], float(fc[k])
                step = min(step * 1.3, 0.2)
            else:
                step = max(step * 0.7, 1e-4)
        if fz > best_f:
            best_f, best_z = fz, z
    return best_f, best_z


def main() -> None:
    """Print the calibration figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller samples and a shorter search")
    args = parser.parse_args()
    scale = 4 if args.quick else 1
    c = GripperCellConditions()
    space = gripper4()
    t0 = time.perf_counter()

    rng = np.random.default_rng(2024)
    z = space.sample(rng, 4000 // scale)
    measured = pull_tests(z, 5.0, rng, c).measured_grip_force_n
    print(f"== random gripper4 designs at 5 cm (measured, noisy), n = {len(z)}")
    print(
        "   force percentiles 10/25/50/75/90/99 (N): "
        + " ".join(f"{v:.3f}" for v in np.percentile(measured, [10, 25, 50, 75, 90, 99]))
    )
    print(
        f"   share under 0.05 N: {np.mean(measured < 0.05):.0%}, over 0.3 N: {np.mean(measured > 0.3):.1%}, "
        f"over 0.6 N: {np.mean(measured > 0.6):.1%}"
    )
    best100 = []
    for seed in range(40 // scale):
        r = np.random.default_rng(seed)
        best100.append(pull_tests(space.sample(r, 100), 5.0, r, c).measured_grip_force_n.max())
    print(
        f"== best of 100 random designs at 5 cm, {len(best100)} seeds: median {np.median(best100):.3f} N "
        f"(min {np.min(best100):.3f}, max {np.max(best100):.3f})"
    )

    best: dict[float, np.ndarray] = {}
    for size in SIZES_CM:
        f, zb = search(space, size, c, np.random.default_rng(7), n_random=20000 // scale)
        best[size] = zb
        member = MEMBER_NAMES[int(pull_tests(zb, size, None, c).buckling_member[0])]
        print(
            f"== best design for {size:g} cm (noiseless search): {f:.3f} N, buckling: {member}; "
            + ", ".join(f"{n} {v:.1f}" for n, v in space.as_dict(zb).items())
        )

    trials = 40 // scale
    print(f"== Table I: each best design measured on each object, mean +- sd over {trials} noisy trials (N)")
    print("   design for     " + "".join(f"{s:>8g} cm     " for s in SIZES_CM))
    for size in SIZES_CM:
        cells = []
        for target in SIZES_CM:
            r = np.random.default_rng(int(100 * size + target))
            m = pull_tests(np.repeat(best[size][None], trials, axis=0), target, r, c).measured_grip_force_n
            cells.append(f"{m.mean():6.3f} +- {m.std():.3f}")
        print(f"   {size:>6g} cm    " + "  ".join(cells))
    noiseless = {s: [float(peak_forces(best[s], t, c)[0]) for t in SIZES_CM] for s in SIZES_CM}
    print(
        "   noiseless: "
        + "; ".join(f"{s:g} cm design " + "/".join(f"{v:.3f}" for v in noiseless[s]) for s in SIZES_CM)
    )
    print(f"(took {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
