"""The gripper4 design space: names, bounds, the edge-margin constraint and its exact projection."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

import optimizer.spaces.gripper as gripper_space_module
from cell.sheet.gripper_cuts import cut_segments
from optimizer.spaces.design_space import DesignError
from optimizer.spaces.gripper import (
    CUT_REACH_MM,
    EDGE_MARGIN_MM,
    GRIPPER4_NAMES,
    HALF_DIAGONAL_MM,
    gripper4,
)


def normalised_distance(space, a, b):
    return np.sqrt(np.sum(((np.asarray(a) - np.asarray(b)) / (space.high - space.low)) ** 2, axis=-1))


def edge_distance(x, y):
    """Distance of a point of the diamond frame from the nearest edge of the sheet (mm)."""
    return (HALF_DIAGONAL_MM - abs(x) - abs(y)) / math.sqrt(2.0)


def test_names_units_and_bounds():
    space = gripper4()
    assert (
        space.names
        == GRIPPER4_NAMES
        == (
            "side_cut_offset_mm",
            "central_cut_length_mm",
            "side_cut_length_mm",
            "central_gap_mm",
        )
    )
    assert space.units == ("mm",) * 4
    assert list(space.low) == [3.0, 5.0, 10.0, 3.0]
    assert list(space.high) == [40.0, 45.0, 90.0, 60.0]
    assert HALF_DIAGONAL_MM == pytest.approx(53.8815, abs=1e-4)
    assert CUT_REACH_MM == pytest.approx(HALF_DIAGONAL_MM - 3.0 * math.sqrt(2.0))


def test_cut_geometry_and_margin():
    design = {
        "side_cut_offset_mm": 10.0,
        "central_cut_length_mm": 20.0,
        "side_cut_length_mm": 40.0,
        "central_gap_mm": 8.0,
    }
    cuts = cut_segments(design)
    assert cuts["central_upper"] == ((0.0, 4.0), (0.0, 24.0))
    assert cuts["central_lower"] == ((0.0, -24.0), (0.0, -4.0))
    assert cuts["side_left"] == ((-10.0, -20.0), (-10.0, 20.0))
    assert cuts["side_right"] == ((10.0, -20.0), (10.0, 20.0))
    # every cut is parallel to the cross diagonal (constant x) and the cuts keep apart
    for (x0, _), (x1, _) in cuts.values():
        assert x0 == x1
    # on the margin: the farthest cut ends are exactly EDGE_MARGIN_MM from the edge
    space = gripper4()
    edge = space.project(np.array([30.0, 45.0, 90.0, 60.0]))
    segs = cut_segments(edge)
    ends = [p for seg in segs.values() for p in seg]
    assert min(edge_distance(x, y) for x, y in ends) == pytest.approx(EDGE_MARGIN_MM, abs=1e-6)


def test_violation_by_hand():
    space = gripper4()
    c = space.constraint
    ok = np.array([[10.0, 20.0, 40.0, 8.0]])
    assert c.violation(ok)[0] == 0.0
    assert space.is_feasible(ok[0])
    # central: 60/2 + 45 = 75 > 49.64 by 25.36 (in |x| + |y|), i.e. 25.36 / sqrt(2) mm past the margin;
    # side: 40 + 90/2 = 85 > 49.64 by 35.36
    bad = np.array([[40.0, 45.0, 90.0, 60.0]])
    expected = ((75.0 - CUT_REACH_MM) + (85.0 - CUT_REACH_MM)) / math.sqrt(2.0)
    assert c.violation(bad)[0] == pytest.approx(expected)
    text = space.describe_violation(bad[0])
    assert "central cuts" in text and "side cuts" in text and "3 mm margin" in text
    assert c.describe(ok[0]) == "the cuts are feasible"
    with pytest.raises(DesignError, match="side_cut_offset_mm \\+ side_cut_length_mm / 2"):
        space.validate(
            {
                "side_cut_offset_mm": 30.0,
                "central_cut_length_mm": 20.0,
                "side_cut_length_mm": 60.0,
                "central_gap_mm": 8.0,
            }
        )
    with pytest.raises(DesignError, match="central_gap_mm"):
        space.validate(
            {
                "side_cut_offset_mm": 30.0,
                "central_cut_length_mm": 20.0,
                "side_cut_length_mm": 30.0,
                "central_gap_mm": 1.0,
            }
        )


def test_projection_is_feasible_idempotent_and_keeps_feasible_designs():
    space = gripper4()
    rng = np.random.default_rng(0)
    raw = rng.uniform(space.low - 10.0, space.high + 10.0, size=(2000, 4))
    p = space.project(raw)
    assert np.all(space.violation(p) <= space.tolerance)
    assert np.all(p >= space.low) and np.all(p <= space.high)
    assert np.array_equal(space.project(p), p)  # idempotent
    feasible = space.sample(rng, 500)
    assert np.array_equal(space.project(feasible), feasible)
    one = space.project(np.array([40.0, 45.0, 90.0, 60.0]))
    assert one.shape == (4,) and space.is_feasible(one)


def test_projection_is_the_nearest_feasible_design_by_brute_force():
    """Each constraint couples one pair, so brute force on a fine grid of that pair is exhaustive."""
    space = gripper4()
    rng = np.random.default_rng(1)
    lo, hi = space.low, space.high
    n = 801
    grids = {}
    for i, j, a, b in ((3, 1, 0.5, 1.0), (0, 2, 1.0, 0.5)):
        gi, gj = np.meshgrid(np.linspace(lo[i], hi[i], n), np.linspace(lo[j], hi[j], n), indexing="ij")
        keep = a * gi + b * gj <= CUT_REACH_MM
        grids[(i, j)] = np.stack([gi[keep], gj[keep]], axis=1)
    designs = rng.uniform(lo, hi, size=(40, 4))
    designs = designs[~space.is_feasible(designs)]
    assert len(designs) >= 10
    cell = np.sqrt(2.0) / (n - 1)  # the grid's spacing in the normalised metric, times sqrt(2)
    for z in designs:
        p = space.project(z)
        for (i, j), pts in grids.items():
            w = 1.0 / (hi[[i, j]] - lo[[i, j]])
            brute = np.sqrt(np.sum(((pts - z[[i, j]]) * w) ** 2, axis=1)).min()
            exact = np.sqrt(np.sum(((p[[i, j]] - z[[i, j]]) * w) ** 2))
            assert exact <= brute + 1e-12
            assert exact >= brute - cell
    # a hand case: only the side cuts are too long; (d, Ls) = (40, 90) goes to the line d + Ls/2 = B
    z = np.array([40.0, 10.0, 90.0, 10.0])
    p = space.project(z)
    assert p[1] == 10.0 and p[3] == 10.0
    assert p[0] + p[2] / 2.0 == pytest.approx(CUT_REACH_MM, abs=1e-8)
    # the normalised step is along (a_d / w_d, a_Ls / w_Ls) = (1 * 37^2, 0.5 * 80^2) until a bound
    step = np.array([37.0**2, 0.5 * 80.0**2])
    lam = (z[0] + z[2] / 2.0 - CUT_REACH_MM) / (step[0] + 0.5 * step[1])
    assert p[[0, 2]] == pytest.approx(z[[0, 2]] - lam * step, abs=1e-6)


def test_sampling_and_unit_cube():
    space = gripper4()
    z = space.sample(np.random.default_rng(2), 300)
    assert np.all(space.is_feasible(z))
    assert space.from_unit(space.to_unit(z)) == pytest.approx(z)


def test_space_module_is_numpy_only():
    tree = ast.parse(Path(gripper_space_module.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert "cell" not in imported
    assert imported <= {"__future__", "math", "collections", "numpy", "optimizer"}
