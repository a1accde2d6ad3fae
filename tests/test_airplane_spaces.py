"""The airplane design spaces: names, bounds, the fold constraint and its projection, the registry."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import optimizer.spaces as spaces_module
import optimizer.spaces.airplane as airplane_spaces_module
from cell.sheet.airplane_folds import corner_target
from optimizer.spaces import available_spaces, get_space
from optimizer.spaces.airplane import (
    AIRPLANE3_NAMES,
    AIRPLANE5_NAMES,
    airplane3,
    airplane5,
    airplane_fold_parameters,
    corner_reach_mm,
)
from optimizer.spaces.design_space import DesignError


def normalised_distance(space, a, b):
    return np.sqrt(np.sum(((np.asarray(a) - np.asarray(b)) / (space.high - space.low)) ** 2, axis=-1))


def test_airplane5_names_units_and_bounds():
    space = airplane5()
    assert (
        space.names
        == AIRPLANE5_NAMES
        == ("left_fold_mm", "left_fold_deg", "right_fold_mm", "right_fold_deg", "release_deg")
    )
    assert space.units == ("mm", "deg", "mm", "deg", "deg")
    assert list(space.low) == [20.0, 0.0, 20.0, 0.0, 0.0]
    assert list(space.high) == [150.0, 70.0, 150.0, 70.0, 90.0]


def test_airplane3_is_the_mirrored_space():
    space = airplane3()
    assert space.names == AIRPLANE3_NAMES == ("fold_mm", "fold_deg", "release_deg")
    assert list(space.high) == [108.0, 70.0, 90.0]
    values = airplane_fold_parameters("airplane3", [80.0, 40.0, 60.0])
    assert values == {
        "left_fold_mm": 80.0,
        "left_fold_deg": 40.0,
        "right_fold_mm": 80.0,
        "right_fold_deg": 40.0,
        "release_deg": 60.0,
    }
    assert airplane_fold_parameters("airplane5", [1, 2, 3, 4, 5]) == dict(
        zip(AIRPLANE5_NAMES, [1.0, 2, 3, 4, 5], strict=True)
    )
    with pytest.raises(ValueError, match="known: airplane5, airplane3"):
        airplane_fold_parameters("gripper", [1, 2, 3])
    with pytest.raises(ValueError, match="3 values"):
        airplane_fold_parameters("airplane3", [1, 2, 3, 4, 5])


def test_corner_reach_agrees_with_the_folding_geometry():
    for fold_mm, fold_deg in [(108.0, 45.0), (60.0, 10.0), (130.0, 60.0)]:
        x, _ = corner_target("left", fold_mm, fold_deg)
        assert x == pytest.approx(float(corner_reach_mm(fold_mm, fold_deg)), abs=1e-9)
        x, _ = corner_target("right", fold_mm, fold_deg)
        assert 216.0 - x == pytest.approx(float(corner_reach_mm(fold_mm, fold_deg)), abs=1e-9)


def test_feasibility_of_typical_designs():
    space = airplane5()
    assert space.is_feasible([108.0, 45.0, 108.0, 45.0, 60.0])  # the classic dart: on the boundary
    assert space.is_feasible([140.0, 60.0, 60.0, 30.0, 60.0])  # starts past the centre, corner stays home
    assert not space.is_feasible([130.0, 60.0, 100.0, 60.0, 60.0])  # creases cross at the nose
    assert not space.is_feasible([80.0, 10.0, 40.0, 30.0, 60.0])  # left corner lands past the centre line


def test_validate_rejects_crossing_folds_with_a_reason():
    space = airplane5()
    with pytest.raises(DesignError, match="creases cross: they start 130 mm and 100 mm"):
        space.validate([130.0, 60.0, 100.0, 60.0, 45.0])
    with pytest.raises(DesignError, match="folded left corner .* past the centre line"):
        space.validate(
            {
                "left_fold_mm": 80.0,
                "left_fold_deg": 10.0,
                "right_fold_mm": 40.0,
                "right_fold_deg": 30.0,
                "release_deg": 45.0,
            }
        )
    assert space.constraint.describe(np.array([100.0, 50.0, 100.0, 50.0, 10.0])) == "the folds are feasible"


@pytest.mark.parametrize("name", ["airplane5", "airplane3"])
def test_projection_is_feasible_idempotent_and_leaves_feasible_designs_alone(name):
    space = get_space(name)
    rng = np.random.default_rng(0)
    z = rng.uniform(
        space.low - 0.1 * (space.high - space.low),
        space.high + 0.1 * (space.high - space.low),
        size=(300, space.dim),
    )
    p = space.project(z)
    assert np.all(space.is_feasible(p))
    assert np.all(space.violation(p) == 0.0)
    assert np.array_equal(space.project(p), p)
    inside = np.all((z >= space.low) & (z <= space.high), axis=1) & (space.violation(z) == 0.0)
    assert inside.any() and np.array_equal(p[inside], z[inside])
    assert np.array_equal(p[:, -1], np.clip(z[:, -1], space.low[-1], space.high[-1]))  # release: box only
    single = space.project(z[0])
    assert single.shape == (space.dim,) and np.array_equal(single, p[0])


def test_airplane3_projection_is_the_nearest_point_of_a_dense_grid():
    space = airplane3()
    a, t = np.meshgrid(np.linspace(20.0, 108.0, 881), np.linspace(0.0, 70.0, 701), indexing="ij")
    grid = np.column_stack([a.ravel(), t.ravel(), np.zeros(a.size)])
    grid = grid[space.violation(grid) == 0.0]
    rng = np.random.default_rng(1)
    z = rng.uniform(space.low, space.high, size=(200, 3))
    z = z[~space.is_feasible(z)][:20]
    z[:, 2] = 0.0
    p = space.project(z)
    for zi, pi in zip(z, p, strict=True):
        brute = normalised_distance(space, grid, zi).min()
        assert normalised_distance(space, pi, zi) <= brute + 1e-12


def test_airplane5_projection_beats_a_brute_force_search():
    space = airplane5()
    rng = np.random.default_rng(2)
    cloud = rng.uniform(space.low, space.high, size=(200_000, 5))
    cloud[:, 4] = 0.0
    cloud = cloud[space.violation(cloud) == 0.0]
    z = rng.uniform(space.low, space.high, size=(100, 5))
    z = z[~space.is_feasible(z)][:12]
    z[:, 4] = 0.0
    p = space.project(z)
    for zi, pi in zip(z, p, strict=True):
        d = normalised_distance(space, cloud, zi)
        best = cloud[np.argmin(d)]
        # polish the best sample with a local random search inside the feasible set
        best_d = d.min()
        for scale in (0.02, 0.005, 0.001):
            steps = best + scale * (space.high - space.low) * rng.standard_normal((4000, 5))
            steps[:, 4] = 0.0
            steps = steps[space.is_feasible(steps)]
            if len(steps):
                ds = normalised_distance(space, steps, zi)
                if ds.min() < best_d:
                    best, best_d = steps[np.argmin(ds)], ds.min()
        assert normalised_distance(space, pi, zi) <= best_d + 1e-9


def test_projection_of_crossing_folds_uses_up_the_nose_edge():
    space = airplane5()
    p = space.project([140.0, 65.0, 140.0, 65.0, 30.0])
    assert p[0] + p[2] == pytest.approx(216.0, abs=1e-6)
    assert p[0] == pytest.approx(p[2], abs=1e-6)  # symmetric start, symmetric answer


def test_samples_are_feasible():
    for name in available_spaces():
        space = get_space(name)
        assert np.all(space.is_feasible(space.sample(np.random.default_rng(3), 200)))


def test_registry_names_the_known_spaces():
    assert available_spaces() == ["airplane3", "airplane5", "gripper4"]
    assert get_space("airplane5").dim == 5 and get_space("airplane3").dim == 3
    with pytest.raises(
        ValueError, match=r"unknown design space 'airplane4'; known spaces: airplane3, airplane5, gripper4"
    ):
        get_space("airplane4")


def test_the_spaces_do_not_import_the_cell():
    for module in (airplane_spaces_module, spaces_module):
        tree = ast.parse(Path(module.__file__).read_text())
        imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        imported += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert not [m for m in imported if m == "cell" or m.startswith("cell.")], module.__name__
        assert {m.split(".")[0] for m in imported} <= {
            "__future__",
            "collections",
            "math",
            "numpy",
            "optimizer",
        }
