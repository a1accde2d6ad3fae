"""Many airplane5 designs flown at once: the vectorised throw the benchmarks use.

:func:`fly_designs` folds and plans each design's throw exactly as
:func:`cell.sim.airplane_throw.fly_design` does (the same noise draws, design after design) and
integrates all the flights together with :func:`cell.sim.glider.simulate_glides`, so that a
calibration over thousands of designs (``python tests/benchmarks/airplane_calibration.py``; its
check values are in :mod:`cell.sim.airplane_throw`) takes seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell.sim.airplane_folding import fold_plane
from cell.sim.airplane_throw import (
    AIRPLANE5_NAMES,
    FLIGHT_TIME_MAX_S,
    GLIDER_DT_S,
    AirplaneCellConditions,
    built_folds,
    plan_throw,
)
from cell.sim.glider import CURTAIN, TIMEOUT, WALL, StopLimits, simulate_glides


@dataclass(frozen=True)
class FlightBatch:
    """Outcomes of many throws (arrays of shape ``(n,)``), for benchmarks."""

    distance_m: np.ndarray
    lateral_m: np.ndarray
    hit_curtain: np.ndarray
    hit_wall: np.ndarray
    flight_time_s: np.ndarray


def fly_designs(
    designs: np.ndarray,
    rng: np.random.Generator | None,
    conditions: AirplaneCellConditions = AirplaneCellConditions(),
) -> FlightBatch:
    """Fly ``n`` airplane5 designs (rows in :data:`AIRPLANE5_NAMES` order) in one vectorised run.

    Same physics and the same noise draws, design after design, as calling :func:`fly_design`
    on each row with one generator; only the integration is shared.
    """
    z = np.atleast_2d(np.asarray(designs, dtype=float))
    c = conditions
    keys = ("m", "s", "cl1", "cd1", "cl2", "cd2", "v", "g", "h", "psi", "phi", "wx", "wy", "t1")
    cols: dict[str, list[float]] = {k: [] for k in keys}
    for row in z:
        plane = fold_plane(*built_folds(dict(zip(AIRPLANE5_NAMES, row, strict=True)), rng, c))
        p = plan_throw(plane, float(row[4]), rng, c)
        vals = (
            plane.mass_kg,
            plane.wing_area_m2,
            p.launch_cl,
            p.launch_cd,
            plane.trim_cl,
            plane.trim_cd,
            p.speed,
            p.gamma,
            p.height,
            p.heading,
            p.bank,
            p.wind_x,
            p.wind_y,
            p.launch_time,
        )
        for key, val in zip(keys, vals, strict=True):
            cols[key].append(val)
    a = {k: np.array(v, dtype=float) for k, v in cols.items()}
    limits = StopLimits(c.runway_half_width_m, c.runway_length_m, FLIGHT_TIME_MAX_S)
    first = simulate_glides(
        a["m"],
        a["s"],
        a["cl1"],
        a["cd1"],
        a["v"],
        a["g"],
        a["h"],
        bank=a["phi"],
        heading=a["psi"],
        wind_x=a["wx"],
        wind_y=a["wy"],
        t_stop=a["t1"],
        limits=limits,
        dt=GLIDER_DT_S,
    )
    go = first.reason == TIMEOUT
    second = simulate_glides(
        a["m"],
        a["s"],
        a["cl2"],
        a["cd2"],
        first.speed,
        first.gamma,
        np.where(go, first.height, 0.0),
        bank=a["phi"],
        heading=first.heading,
        wind_x=a["wx"],
        wind_y=a["wy"],
        x0=first.x,
        y0=first.y,
        t_stop=FLIGHT_TIME_MAX_S - first.time,
        limits=limits,
        dt=GLIDER_DT_S,
    )
    reason = np.where(go, second.reason, first.reason)
    x = np.where(go, second.x, first.x)
    wall = reason == WALL
    return FlightBatch(
        distance_m=np.where(wall, c.runway_length_m, np.clip(x, 0.0, c.runway_length_m)),
        lateral_m=np.clip(np.where(go, second.y, first.y), -c.runway_half_width_m, c.runway_half_width_m),
        hit_curtain=reason == CURTAIN,
        hit_wall=wall,
        flight_time_s=first.time + np.where(go, second.time, 0.0),
    )
