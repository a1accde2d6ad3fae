"""paperbot bench: the test functions on their shifted boxes, and both suites end to end (in-process)."""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys

import numpy as np
import pytest

from cell.runtime.bench import (
    bench,
    format_function_table,
    plot_regret,
    regret_checkpoints,
    summarise_functions,
)
from cell.runtime.cli import main
from optimizer.benchmark_functions import (
    FUNCTIONS,
    SHIFT,
    BenchmarkFunction,
    available_functions,
    get_function,
)
from optimizer.registry import MissingDependencyError

HAS_BOTORCH = importlib.util.find_spec("botorch") is not None
HAS_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None
needs_botorch = pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)")
needs_matplotlib = pytest.mark.skipif(not HAS_MATPLOTLIB, reason="the bench's figures need matplotlib")

NAMES = ["branin", "rosenbrock4", "shekel4", "styblinski_tang5", "griewank5"]
DIMS = {"branin": 2, "rosenbrock4": 4, "shekel4": 4, "styblinski_tang5": 5, "griewank5": 5}
#: the global optimum in the shifted box's unit cube, as the module docstring states it
UNIT_OPTIMUM = {
    "branin": [0.743, 0.352],
    "rosenbrock4": [0.6] * 4,
    "shekel4": [0.6] * 4,
    "styblinski_tang5": [0.41] * 5,
    "griewank5": [0.7] * 5,
}


def test_the_bench_knows_the_five_functions_by_name():
    assert available_functions() == NAMES
    with pytest.raises(ValueError, match="known functions: branin, rosenbrock4, shekel4"):
        get_function("ackley")


# -- the functions -------------------------------------------------------------------------------


@needs_botorch
@pytest.mark.parametrize("name", NAMES)
def test_space_optimum_reward_and_regret(name):
    import torch
    from botorch.test_functions import synthetic

    f = get_function(name)
    space = f.space()
    assert space.names == tuple(f"x{i + 1}" for i in range(DIMS[name])) and f.dim == DIMS[name]
    default = getattr(synthetic, f.botorch_class)(**f.options).bounds.double().numpy()
    span = default[1] - default[0]
    np.testing.assert_allclose(space.low, default[0] - SHIFT * span)
    np.testing.assert_allclose(space.high, default[1] - SHIFT * span)

    # f* is f at BoTorch's optimizer, float64; BoTorch's optimal_value is the same to its rounding
    assert f.f_star == pytest.approx(f.optimal_value, abs=2e-6)
    for x in f.optimizers:
        assert f.regret(x) == 0.0
        assert f.reward(x) == -f.value(x) == pytest.approx(-f.f_star, abs=0)

    rng = np.random.default_rng(0)
    points = space.low + rng.random((20, f.dim)) * (space.high - space.low)
    for z in [(space.low + space.high) / 2, *points]:
        value = f.value(z)
        expected = float(f.problem.evaluate_true(torch.tensor(z, dtype=torch.float64).unsqueeze(0))[0])
        assert value == expected
        assert f.reward(z) == -value
        assert f.regret(z) == pytest.approx(value - f.f_star) and f.regret(z) > 0


@needs_botorch
@pytest.mark.parametrize("name", NAMES)
def test_shift_keeps_the_optimum_inside_and_off_the_centre(name):
    f = get_function(name)
    low, high = f.low, f.high
    listed = f.problem.optimizers.double().numpy()  # every optimizer BoTorch lists
    inside = listed[np.all((listed >= low) & (listed <= high), axis=1)]
    assert len(inside) >= 1
    np.testing.assert_array_equal(inside, f.optimizers)
    unit = (inside - low) / (high - low)
    assert np.all(np.abs(unit - 0.5).max(axis=1) > 0.05)  # no optimum within 0.05 of the centre
    np.testing.assert_allclose(unit[0], UNIT_OPTIMUM[name], atol=0.005)
    if name == "branin":  # three global minima, the shift keeps (pi, 2.275) alone
        np.testing.assert_allclose(inside, [[np.pi, 2.275]])


def test_the_module_imports_without_botorch_and_says_what_to_install(monkeypatch):
    for loaded in [m for m in sys.modules if m == "botorch" or m.startswith("botorch.")]:
        monkeypatch.delitem(sys.modules, loaded)
    monkeypatch.setitem(sys.modules, "botorch", None)  # makes `import botorch` fail
    monkeypatch.delitem(sys.modules, "optimizer.benchmark_functions")
    module = importlib.import_module("optimizer.benchmark_functions")
    assert module.available_functions() == NAMES
    with pytest.raises(MissingDependencyError, match=r"botorch.*pip install 'paperbot\[baselines\]'"):
        module.BenchmarkFunction("branin", "Branin").space()


# -- summaries of the functions suite ---------------------------------------------------------------


def test_regret_checkpoints_are_30_and_the_last():
    assert regret_checkpoints(60) == [30, 60]
    assert regret_checkpoints(31) == [30, 31]
    assert regret_checkpoints(30) == [30]
    assert regret_checkpoints(12) == [12]


def _record(optimizer, space, seed, regret_so_far):
    trials = len(regret_so_far)
    return {
        "optimizer": optimizer,
        "space": space,
        "seed": seed,
        "trials": trials,
        "regret_so_far": regret_so_far,
        "think_s": [0.01] * trials,
    }


@needs_matplotlib
def test_table_has_regret_at_30_and_the_last_and_the_ratio_to_gp(tmp_path):
    curve = np.geomspace(10.0, 1e-3, 35)
    records = [
        *(_record("gp", "shekel4", s, (curve * (s + 1)).tolist()) for s in range(3)),  # median at 35: 2e-3
        *(_record("random", "shekel4", s, (curve * 10 * (s + 1)).tolist()) for s in range(3)),
        _record("random", "branin", 0, [1.0] * 34 + [0.0]),  # no gp here; a regret of exactly 0
    ]
    rows = summarise_functions(records)
    assert [(r["space"], r["optimizer"]) for r in rows] == [
        ("branin", "random"),
        ("shekel4", "gp"),
        ("shekel4", "random"),
    ]
    gp, random = rows[1], rows[2]
    assert list(gp["regret"]) == [30, 35] and gp["seeds"] == 3
    assert gp["regret"][35]["median"] == pytest.approx(2e-3)
    assert gp["regret"][30]["q25"] == pytest.approx(np.percentile([curve[29] * k for k in (1, 2, 3)], 25))
    assert gp["ratio_to_gp"] == pytest.approx(1.0) and random["ratio_to_gp"] == pytest.approx(10.0)
    assert rows[0]["ratio_to_gp"] is None and rows[0]["regret"][35]["median"] == 0.0
    table = format_function_table(rows, "paperbot bench --suite functions")
    assert "regret at 30 evaluations, median [IQR]" in table and "regret at 35 evaluations" in table
    assert "| shekel4 | random | 3 | " in table and "| 10 |" in table
    assert "| branin | random | 1 | 1 [1, 1] | 0 [0, 0] | - | 0.010 |" in table
    assert [p.name for p in plot_regret(records, tmp_path)] == ["regret.png"]


# -- the bench end to end ----------------------------------------------------------------------------


@needs_botorch
@needs_matplotlib
def test_functions_suite_end_to_end_and_resume(tmp_path):
    seen = []
    kwargs = dict(
        optimizers=["random", "gp"],
        spaces=["branin", "rosenbrock4"],
        seeds=[0, 1],
        trials=6,
        workers=1,
        out_dir=tmp_path,
        command="test",
        suite="functions",
    )
    rows = bench(**kwargs, on_done=lambda record, n, total: seen.append((n, total)))
    assert seen == [(n, 8) for n in range(1, 9)]
    assert [(r["space"], r["optimizer"], r["seeds"]) for r in rows] == [
        ("branin", "random", 2),
        ("branin", "gp", 2),
        ("rosenbrock4", "random", 2),
        ("rosenbrock4", "gp", 2),
    ]
    assert {p.name for p in tmp_path.iterdir()} == {"runs.jsonl", "curves.json", "table.md", "regret.png"}
    table = (tmp_path / "table.md").read_text()
    assert (
        "| function | strategy | seeds | regret at 6 evaluations, median [IQR] | ratio to gp at 6 |" in table
    )
    for r in rows:
        assert f"| {r['space']} | {r['optimizer']} | 2 | " in table
    assert all(r["ratio_to_gp"] == pytest.approx(1.0) for r in rows if r["optimizer"] == "gp")

    runs = json.loads((tmp_path / "curves.json").read_text())["runs"]
    assert len(runs) == 8
    for record in runs:
        f = get_function(record["space"])
        regrets = [max(-reward - f.f_star, 0.0) for reward in record["rewards"]]
        assert record["regrets"] == pytest.approx(regrets, rel=1e-12, abs=1e-12)
        curve = np.array(record["regret_so_far"])
        assert np.all(np.diff(curve) <= 0) and np.all(curve >= 0)
        np.testing.assert_allclose(curve, np.minimum.accumulate(regrets), rtol=1e-12, atol=1e-12)
        best = np.array(list(record["best_design"].values()))
        assert curve[-1] == f.regret(best) and record["best_noiseless"] == f.reward(best)
        assert record["suite"] == "functions" and record["f_star"] == f.f_star

    size = (tmp_path / "runs.jsonl").stat().st_size
    again = bench(**kwargs, on_done=lambda record, n, total: seen.append(n))
    assert again == rows and len(seen) == 8  # nothing ran the second time
    assert (tmp_path / "runs.jsonl").stat().st_size == size


@needs_botorch
@needs_matplotlib
def test_cli_functions_suite(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["bench", "--suite", "functions", "--optimizers", "random", "--spaces", "branin"]
    assert main([*argv, "--seeds", "1", "--trials", "5", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "| branin | random | 1 | " in printed and "regret at 5 evaluations" in printed
    assert (out / "regret.png").exists()
    record = json.loads((out / "runs.jsonl").read_text())
    assert (record["space"], record["trials"], len(record["regret_so_far"])) == ("branin", 5, 5)


def test_unknown_function_or_wrong_suite_is_refused_with_the_known_names(tmp_path, capsys):
    argv = [*"--optimizers random --seeds 1 --trials 2 --workers 1 --out".split(), str(tmp_path)]
    assert main(["bench", "--suite", "functions", "--spaces", "ackley", *argv]) == 2
    error = capsys.readouterr().err
    assert "'ackley'" in error and "branin, rosenbrock4, shekel4, styblinski_tang5, griewank5" in error
    assert main(["bench", "--spaces", "branin", *argv]) == 2  # a function under the cell suite
    assert "is in --suite functions" in capsys.readouterr().err
    with pytest.raises(ValueError, match="available: branin, rosenbrock4"):
        bench(["random"], ["airplane3"], [0], 2, 1, tmp_path, "test", suite="functions")
    assert not (tmp_path / "runs.jsonl").exists()


@needs_matplotlib
def test_cell_suite_keeps_its_records_and_outputs(tmp_path):
    rows = bench(["random"], ["airplane3"], [0], 3, 1, tmp_path, "test")
    assert [(r["space"], r["optimizer"], r["seeds"], r["trials"], r["unit"]) for r in rows] == [
        ("airplane3", "random", 1, 3, "m")
    ]
    assert {p.name for p in tmp_path.iterdir()} == {"runs.jsonl", "curves.json", "table.md", "fig5.png"}
    record = json.loads((tmp_path / "runs.jsonl").read_text())
    assert set(record) == {
        "optimizer",
        "space",
        "seed",
        "trials",
        "rewards",
        "best_so_far",
        "best_trial",
        "best_design",
        "best_noiseless",
        "think_s",
    }
    assert record["best_so_far"] == np.maximum.accumulate(record["rewards"]).tolist()
    assert "| airplane3 | random | 1 | " in (tmp_path / "table.md").read_text()


def test_benchmark_function_is_built_lazily():
    # listing the functions builds no BoTorch problem
    assert all(isinstance(f, BenchmarkFunction) for f in FUNCTIONS.values())
    assert BenchmarkFunction("branin", "Branin")._problem is None
