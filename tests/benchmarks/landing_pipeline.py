"""The camera pipeline's error and time per landing, on rendered frames of simulated throws.

Folds and throws ``--landings`` random designs of the airplane5 space with the simulated
physics (noise included), renders each landed plane (its folded planform, at the physics'
landing point, at a random rest heading) in the two cameras' frames, and measures it with the
pipeline of :mod:`cell.vision.landing` against the background of the empty runway. Prints the
error against the true landing point (median, 95th percentile and worst, along and across the
runway), the misses, and the time per measurement split into rendering (the simulation's own
cost) and the pipeline (what a real camera's frames cost too). Then the same number of scenes
with a person in view, each of which must be a miss.

    python tests/benchmarks/landing_pipeline.py [--landings 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from cell.sim.airplane_folding import fold_plane
from cell.sim.airplane_throw import AirplaneCellConditions, built_folds, throw_plane
from cell.sim.runway_render import PAPER_GREY, RunwayObject, SimCamera, person_outline, plane_outline
from cell.vision.landing import CameraMiss, build_view_model, merge_views
from cell.vision.runway import standard_layout
from optimizer.spaces import get_space


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--landings", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    layout = standard_layout()
    cameras = [SimCamera(view, layout, rng) for view in layout.views]
    started = time.perf_counter()
    models = [build_view_model(c.view, [c.render([], rng) for _ in range(3)], layout) for c in cameras]
    calibrate_s = time.perf_counter() - started
    for model in models:
        print(
            f"camera {model.view.name}: {model.markers_seen} markers, corners re-projected within "
            f"{model.reprojection_mm:.1f} mm RMS, threshold {model.threshold:.0f} grey levels"
        )
    print(f"background and calibration of both cameras: {1e3 * calibrate_s:.0f} ms")

    space = get_space("airplane5")
    conditions = AirplaneCellConditions()
    errors_x, errors_y, render_s, pipeline_s, misses = [], [], [], [], []
    for _ in range(args.landings):
        z = space.low + rng.random(space.dim) * (space.high - space.low)
        design = space.as_dict(space.project(z))
        plane = fold_plane(*built_folds(design, rng, conditions))
        flight = throw_plane(plane, design["release_deg"], rng, conditions)
        heading = math.atan2(flight.lateral_m, max(flight.distance_m, 0.1)) + rng.normal(
            0.0, math.radians(25)
        )
        scene = [
            RunwayObject(
                plane_outline(plane.planform_mm, flight.distance_m, flight.lateral_m, heading), PAPER_GREY
            )
        ]
        t0 = time.perf_counter()
        frames = {c.view.name: c.render(scene, rng) for c in cameras}
        t1 = time.perf_counter()
        try:
            landing = merge_views(models, frames)
        except CameraMiss as exc:
            misses.append(f"x={flight.distance_m:.2f} y={flight.lateral_m:+.2f}: {exc}")
            continue
        finally:
            pipeline_s.append(time.perf_counter() - t1)
            render_s.append(t1 - t0)
        errors_x.append(landing.x_m - flight.distance_m)
        errors_y.append(landing.y_m - flight.lateral_m)

    ex, ey = np.abs(errors_x) * 1e3, np.abs(errors_y) * 1e3
    both = np.hypot(errors_x, errors_y) * 1e3
    print(f"\n{args.landings} landings, {len(misses)} misses")
    print(f"{'error (mm)':<22} {'median':>7} {'p95':>7} {'worst':>7}")
    for label, values in (("along the runway", ex), ("across the runway", ey), ("distance", both)):
        print(f"{label:<22} {np.median(values):>7.1f} {np.percentile(values, 95):>7.1f} {values.max():>7.1f}")
    print(f"mean signed error along the runway: {1e3 * statistics.fmean(errors_x):+.2f} mm")
    print(
        f"time per measurement: pipeline {1e3 * statistics.median(pipeline_s):.1f} ms "
        f"(two 960x440 frames), rendering them {1e3 * statistics.median(render_s):.1f} ms"
    )
    for miss in misses[:5]:
        print(f"  miss: {miss}")

    refused = 0
    for _ in range(args.landings):
        x = float(rng.uniform(0.3, 8.7))
        scene = [RunwayObject(plane_outline(fold_plane(60, 40, 60, 40).planform_mm, x, 0.0, 0.0), PAPER_GREY)]
        scene += person_outline(
            float(np.clip(x + rng.uniform(-1, 1), 0.3, 8.7)), float(rng.uniform(-0.5, 0.5)), 0.0
        )
        try:
            merge_views(models, {c.view.name: c.render(scene, rng) for c in cameras})
        except CameraMiss:
            refused += 1
    print(f"\na person in view: {refused} of {args.landings} scenes refused as a camera miss")


if __name__ == "__main__":
    main()
