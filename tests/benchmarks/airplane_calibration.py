"""Calibration of the simulated airplane cell against the paper's scale (not collected by pytest).

Run from the repository root::

    python tests/benchmarks/airplane_calibration.py [--quick]

It prints: the distribution of distances of uniform random airplane5 designs; the median best of
100 random designs over 20 seeds; the best airplane5 and airplane3 designs found by a numpy
search with noise off, with their noiseless and mean noisy distances; how strongly the release
angle alone (and each fold parameter) goes with distance; and how far the best release takes a
random fold design. Targets (from the paper, Fig. 5 and 7, and the issue): random designs
mostly land near the start, best of 100 random about 3.5 m, the best design 6 m or more and
slightly asymmetric, airplane5 noticeably beyond airplane3, release angle the strongest single
factor, folds needed past about 3.5 m, a good design's throws scattered by a few tens of cm.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from cell.sim.airplane_batch import fly_designs  # noqa: E402
from cell.sim.airplane_folding import fold_plane  # noqa: E402
from cell.sim.airplane_throw import AirplaneCellConditions  # noqa: E402
from optimizer.spaces.airplane import airplane3, airplane5, airplane_fold_parameters  # noqa: E402
from optimizer.spaces.design_space import DesignSpace  # noqa: E402


def as_airplane5(space_name: str, z: np.ndarray) -> np.ndarray:
    """Rows of airplane5 values for designs of either space."""
    return np.array([list(airplane_fold_parameters(space_name, row).values()) for row in np.atleast_2d(z)])


def distances(
    space_name: str, z: np.ndarray, rng: np.random.Generator | None, c: AirplaneCellConditions
) -> np.ndarray:
    """Distances (m) of designs of ``space_name``; ``rng=None`` is noiseless."""
    return fly_designs(as_airplane5(space_name, z), rng, c).distance_m


def correlation_ratio(x: np.ndarray, y: np.ndarray, bins: int = 9) -> float:
    """Share of the spread of ``y`` explained by ``x`` alone (eta, binned), for non-monotone effects too."""
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    mean = y.mean()
    between = sum(
        np.sum(idx == b) * (y[idx == b].mean() - mean) ** 2 for b in range(bins) if np.any(idx == b)
    )
    return float(np.sqrt(between / np.sum((y - mean) ** 2)))


def search(
    space: DesignSpace,
    name: str,
    c: AirplaneCellConditions,
    rng: np.random.Generator,
    starts: np.ndarray | None = None,
    n_random: int = 4000,
    generations: int = 60,
    pop: int = 24,
) -> tuple[float, np.ndarray]:
    """Noiseless maximisation: uniform screening, then a projected (1+pop) evolution strategy per start."""
    screen = space.sample(rng, n_random)
    d = distances(name, screen, None, c)
    top = screen[np.argsort(-d)[:6]]
    if starts is not None:
        top = np.vstack([np.atleast_2d(starts), top])
    span = space.high - space.low
    best_f, best_z = -np.inf, top[0]
    for z in top:
        fz = float(distances(name, z, None, c)[0])
        step = 0.03
        for _ in range(generations):
            cand = space.project(z + step * span * rng.standard_normal((pop, space.dim)))
            fc = distances(name, cand, None, c)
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
    parser.add_argument(
        "--quick", action="store_true", help="smaller samples and a shorter search (about 2x faster)"
    )
    args = parser.parse_args()
    scale = 4 if args.quick else 1
    c = AirplaneCellConditions()
    s5, s3 = airplane5(), airplane3()
    t0 = time.perf_counter()

    rng = np.random.default_rng(2024)
    z = s5.sample(rng, 2000 // scale)
    d = distances("airplane5", z, rng, c)
    regimes = Counter(fold_plane(*row[:4]).regime for row in z)
    print("== random airplane5 designs (noisy), n =", len(z))
    print(
        "   distance percentiles 10/25/50/75/90/99: "
        + " ".join(f"{v:.2f}" for v in np.percentile(d, [10, 25, 50, 75, 90, 99]))
    )
    print(
        f"   share under 1.0 m: {np.mean(d < 1.0):.0%}, under 1.5 m: {np.mean(d < 1.5):.0%}, over 3.5 m: {np.mean(d > 3.5):.1%}"
    )
    print("   trim regimes:", dict(regimes))

    best100 = []
    for seed in range(20):
        r = np.random.default_rng(seed)
        best100.append(distances("airplane5", s5.sample(r, 100), r, c).max())
    print(
        f"== best of 100 random designs, 20 seeds: median {np.median(best100):.2f} m "
        f"(min {np.min(best100):.2f}, max {np.max(best100):.2f})"
    )

    print("== how much each parameter alone says about distance (random designs above)")
    for k, pname in enumerate(s5.names):
        print(
            f"   {pname:15s} Pearson r {np.corrcoef(z[:, k], d)[0, 1]:+.2f}   correlation ratio eta {correlation_ratio(z[:, k], d):.2f}"
        )
    folds = z[: 400 // scale].copy()
    releases = np.linspace(s5.low[4], s5.high[4], 19)
    best_release = np.zeros(len(folds))
    for r in releases:
        folds[:, 4] = r
        best_release = np.maximum(best_release, distances("airplane5", folds, None, c))
    print(
        "   random folds with their best release (noiseless): percentiles 50/90/99/max "
        + " ".join(f"{v:.2f}" for v in np.percentile(best_release, [50, 90, 99, 100]))
    )

    rng = np.random.default_rng(7)
    gens = 60 // (2 if args.quick else 1)
    f3, z3 = search(s3, "airplane3", c, rng, n_random=4000 // scale, generations=gens)
    f5, z5 = search(
        s5,
        "airplane5",
        c,
        rng,
        starts=as_airplane5("airplane3", z3),
        n_random=4000 // scale,
        generations=gens,
    )
    print(f"== best designs found (noise off search; noisy: {200 // scale} throws, each a fresh build)")
    for name, f, zb in (("airplane5", f5, z5), ("airplane3", f3, z3)):
        noisy = np.array(
            [distances(name, zb, np.random.default_rng(1000 + k), c)[0] for k in range(200 // scale)]
        )
        values = airplane_fold_parameters(name, zb)
        print(f"   {name}: " + ", ".join(f"{k}={v:.1f}" for k, v in values.items()))
        print(
            f"      noiseless {f:.2f} m; noisy mean {noisy.mean():.2f} m, sd {noisy.std():.2f} m, "
            f"10-90% {np.percentile(noisy, 10):.2f}-{np.percentile(noisy, 90):.2f} m"
        )
    print(
        f"   airplane5 asymmetry (left - right): {z5[0] - z5[2]:+.1f} mm, {z5[1] - z5[3]:+.1f} deg; "
        f"cell bias: right fold {c.right_fold_bias_mm:+.1f} mm, draught {c.cross_draught_mps:+.2f} m/s"
    )
    plane = fold_plane(z5[0] + c.left_fold_bias_mm, z5[1], z5[2] + c.right_fold_bias_mm, z5[3])
    print(
        f"   best plane as built: SM {plane.static_margin:.3f}, trim C_L {plane.trim_cl:.3f}, "
        f"L/D {plane.lift_to_drag:.2f}, AR_eff {plane.effective_aspect_ratio:.2f}, mass {plane.mass_kg * 1e3:.2f} g"
    )
    print(f"(took {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
