"""paperbot bench: the test functions on their shifted boxes, and both suites end to end (in-process)."""

from __future__ import annotations

import importlib
import importlib.util
import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cell.runtime.bench import bench
from cell.runtime.bench_runs import OBJECTIVES, BenchRun, expected_reward, make_run_strategy
from cell.runtime.cli import main
from cell.runtime.function_suite import (
    aggregate,
    format_function_table,
    leave_one_family_out,
    plot_regret,
    regret_checkpoints,
    summarise_functions,
)
from optimizer.benchmark_functions import (
    FAMILIES,
    FUNCTIONS,
    NOISE_RELATIVE,
    SHIFT,
    TUNING_FUNCTIONS,
    BenchmarkFunction,
    available_functions,
    get_function,
)
from optimizer.registry import MissingDependencyError
from optimizer.spaces import get_space
from tests.helpers import WAIT_S, wait_until

pytestmark = pytest.mark.slow(seconds=35)

HAS_BOTORCH = importlib.util.find_spec("botorch") is not None
HAS_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None
needs_botorch = pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)")
needs_matplotlib = pytest.mark.skipif(not HAS_MATPLOTLIB, reason="the bench's figures need matplotlib")

NAMES = list(FUNCTIONS)
TUNED = ["branin", "rosenbrock4", "shekel4", "styblinski_tang5", "griewank5"]
DIMS = {"branin": 2, "rosenbrock4": 4, "shekel4": 4, "styblinski_tang5": 5, "griewank5": 5}
#: the global optimum in the shifted box's unit cube, for the five the strategies were first tuned on
UNIT_OPTIMUM = {
    "branin": [0.743, 0.352],
    "rosenbrock4": [0.6] * 4,
    "shekel4": [0.6] * 4,
    "styblinski_tang5": [0.41] * 5,
    "griewank5": [0.7] * 5,
}


def test_the_suite_spans_families_dimensions_noise_and_a_constraint():
    assert available_functions()[:5] == TUNED and list(TUNING_FUNCTIONS) == TUNED
    assert len(NAMES) >= 15
    assert {f.family for f in FUNCTIONS.values()} == set(FAMILIES)
    assert all(sum(f.family == family for f in FUNCTIONS.values()) >= 1 for family in FAMILIES)
    assert any(f.noisy for f in FUNCTIONS.values()) and any(f.ball for f in FUNCTIONS.values())
    with pytest.raises(ValueError, match="known functions: branin, rosenbrock4, shekel4"):
        get_function("ackley")


@needs_botorch
def test_every_problem_is_two_to_six_dimensional():
    assert all(2 <= f.dim <= 6 for f in FUNCTIONS.values())
    assert {f.dim for f in FUNCTIONS.values()} >= {2, 3, 4, 5, 6}


# -- the functions -------------------------------------------------------------------------------


@needs_botorch
@pytest.mark.parametrize("name", NAMES)
def test_space_optimum_reward_and_regret(name):
    import torch
    from botorch.test_functions import synthetic

    f = get_function(name)
    space = f.space()
    assert space.names == tuple(f"x{i + 1}" for i in range(f.dim)) and f.dim == DIMS.get(name, f.dim)
    default = getattr(synthetic, f.botorch_class)(**f.options).bounds.double().numpy()
    span = default[1] - default[0]
    np.testing.assert_allclose(space.low, default[0] - SHIFT * span)
    np.testing.assert_allclose(space.high, default[1] - SHIFT * span)

    # f* is f at BoTorch's optimizer, float64; BoTorch's optimal_value is the same to its rounding
    assert f.f_star == pytest.approx(f.optimal_value, abs=1e-4 * max(1.0, abs(f.f_star)))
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
    if f.ball:
        inside = inside[np.linalg.norm(inside, axis=1) <= 1.0]
    # nothing in the shifted box lies below f* (a function can fall lower outside its default box):
    # the 4096 points in one batch of the problem f.value evaluates (one at a time, clipped to the box,
    # where these lie), and f.value itself at the lowest of them
    import torch

    x = low + np.random.default_rng(2).random((4096, f.dim)) * (high - low)
    x = x[f.space().is_feasible(x)]
    values = f.problem.evaluate_true(torch.as_tensor(x, dtype=torch.float64)).numpy()
    lowest = int(np.argmin(values))
    assert f.value(x[lowest]) == pytest.approx(values[lowest], rel=1e-12, abs=1e-12)
    assert values.min() >= f.f_star - 1e-9 * max(1.0, abs(f.f_star))
    np.testing.assert_array_equal(inside, f.optimizers)
    unit = (inside - low) / (high - low)
    assert np.all(np.abs(unit - 0.5).max(axis=1) > 0.05)  # no optimum within 0.05 of the centre
    if name in UNIT_OPTIMUM:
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
    for seed, record in enumerate(records[:3]):
        record["answer_regret"] = [4e-3, 1e-3, 5e-3][seed]  # the strategy's own answer's, at the end
    rows = summarise_functions(records)
    assert [(r["space"], r["optimizer"]) for r in rows] == [
        ("branin", "random"),
        ("shekel4", "gp"),
        ("shekel4", "random"),
    ]
    gp, random = rows[1], rows[2]
    assert list(gp["regret"]) == [30, 35] and gp["seeds"] == 3 and gp["family"] == "narrow"
    assert gp["regret"][35]["median"] == pytest.approx(2e-3)
    assert gp["regret"][30]["q25"] == pytest.approx(np.percentile([curve[29] * k for k in (1, 2, 3)], 25))
    assert gp["ratio_to_gp"] == pytest.approx(1.0) and random["ratio_to_gp"] == pytest.approx(10.0)
    assert rows[0]["ratio_to_gp"] is None and rows[0]["regret"][35]["median"] == 0.0
    assert gp["normalised"][35] == pytest.approx(0.1) and random["normalised"][35] == pytest.approx(1.0)
    assert rows[0]["normalised"][35] is None  # random's own median regret is 0: nothing to normalise by
    table = format_function_table(rows, "paperbot bench --suite functions")
    assert "regret at 30, median [IQR]" in table and "regret at 35, median [IQR]" in table
    assert "| shekel4 | narrow | random | 3 | " in table and "| 1 | 10 |" in table
    assert "| branin | multimodal | random | 1 | 1 [1, 1] | 0 [0, 0] | - | - | - | 0.010 |" in table
    assert gp["answer_regret_median"] == pytest.approx(4e-3) and random["answer_regret_median"] is None
    assert "| 0.1 | 1 | 0.004 | 0.010 |" in table  # gp's row: normalised, ratio, its answer's regret
    assert "| gp | 35 | 1 | 0.1 | - | - |" in table  # median normalised over the problems with random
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
        "| function | family | strategy | seeds | regret at 6, median [IQR] | normalised at 6 | ratio to gp at 6 |"
        in table
    )
    for r in rows:
        assert f"| {r['space']} | {r['family']} | {r['optimizer']} | 2 | " in table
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
    assert "| branin | multimodal | random | 1 | " in printed and "regret at 5, median" in printed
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
        "confirm",
        "rewards",
        "best_so_far",
        "best_trial",
        "best_design",
        "best_noiseless",
        "think_s",
        "answer_design",
        "answer_noiseless",
        "best_expected",
        "answer_expected",
    }
    # random search answers with its best observed design: the paper's rule
    assert (
        record["answer_design"] == record["best_design"]
        and record["answer_noiseless"] == record["best_noiseless"]
        and record["answer_expected"] == record["best_expected"]
    )
    assert record["best_expected"] == expected_reward("airplane3", record["best_design"], 0)
    assert record["best_so_far"] == np.maximum.accumulate(record["rewards"]).tolist()
    table = (tmp_path / "table.md").read_text()
    assert "| airplane3 | random | 1 | " in table
    noiseless = f"{record['best_noiseless']:.2f} m"
    answer = f"{record['answer_noiseless']:.2f} ({record['answer_noiseless']:.2f}) m"
    expected = f"{record['best_expected']:.2f} / {record['answer_expected']:.2f} m"
    assert f"| {noiseless} | {answer} | {expected} |" in table


def test_a_strategy_with_options_is_benched_beside_the_plain_one_as_a_strategy_of_its_own(tmp_path):
    lexicographic = 'grid:order="lexicographic"'
    rows = bench(["grid", lexicographic], ["airplane3"], [0], 4, 1, tmp_path, "test")
    assert [r["optimizer"] for r in rows] == ["grid", lexicographic]
    records = {r["optimizer"]: r for r in map(json.loads, (tmp_path / "runs.jsonl").read_text().splitlines())}
    # the option reached the strategy: the grid visits its points in another order
    assert records["grid"]["best_so_far"] != records[lexicographic]["best_so_far"]
    assert f"| airplane3 | {lexicographic} | 1 |" in (tmp_path / "table.md").read_text()
    with pytest.raises(ValueError, match="optimizer 'grid' has no option 'patience'"):
        bench(["grid:patience=3"], ["airplane3"], [0], 4, 1, tmp_path / "bad", "test")
    assert not (tmp_path / "bad").exists()


def test_a_confirmed_bench_re_measures_the_best_candidates_and_answers_with_the_best_mean(tmp_path):
    rows = bench(["random"], ["airplane3"], [0], 10, 1, tmp_path, "test", confirm=4)
    assert [r["optimizer"] for r in rows] == ["random --confirm 4"]
    record = json.loads((tmp_path / "runs.jsonl").read_text())
    assert (record["optimizer"], record["confirm"]) == ("random --confirm 4", 4)
    # the same run again, by hand, to see its designs (a record keeps the best and the answer only)
    space = get_space("airplane3")
    objective = OBJECTIVES["airplane3"]("airplane3")
    opt = make_run_strategy(BenchRun("random", "airplane3", 0, 10, 4), space)
    designs, rewards = [], []
    for trial in range(10):
        z = opt.ask()
        rewards.append(objective(z, np.random.default_rng([0, 0xBE7C, trial])))
        opt.tell(z, rewards[-1])
        designs.append(tuple(float(v) for v in z))
    assert rewards == record["rewards"]
    searched, confirming = designs[:6], designs[6:]
    # the 4 confirming trials measure again 2 of the searched designs, twice each, in turn
    assert len(set(confirming)) == 2 and all(d in searched for d in confirming)
    assert confirming[:2] == confirming[2:]
    # the answer is the candidate whose measurements (its first one included) average best
    means = {
        d: np.mean([r for e, r in zip(designs, rewards, strict=True) if e == d]) for d in set(confirming)
    }
    assert record["answer_design"] == space.as_dict(np.array(max(means, key=means.get)))
    assert "| airplane3 | random --confirm 4 | 1 |" in (tmp_path / "table.md").read_text()
    # the same folder keeps the plain strategy's runs apart, and a resume runs nothing again
    rows = bench(["random"], ["airplane3"], [0], 10, 1, tmp_path, "test")
    assert [r["optimizer"] for r in rows] == ["random"]
    bench(["random"], ["airplane3"], [0], 10, 1, tmp_path, "test", confirm=4)
    assert len((tmp_path / "runs.jsonl").read_text().splitlines()) == 2
    with pytest.raises(ValueError, match="--confirm 10 leaves no trial to search with in a 10-trial run"):
        bench(["random"], ["airplane3"], [0], 10, 1, tmp_path / "bad", "test", confirm=10)
    assert not (tmp_path / "bad").exists()


@needs_botorch
def test_a_confirmed_functions_bench_scores_against_random_and_gp_with_the_same_phase(tmp_path):
    rows = bench(["random", "gp"], ["branin"], [0, 1], 8, 1, tmp_path, "test", suite="functions", confirm=2)
    by_name = {r["optimizer"]: r for r in rows}
    assert set(by_name) == {"random --confirm 2", "gp --confirm 2"}
    assert by_name["random --confirm 2"]["normalised"][8] == pytest.approx(1.0)
    assert by_name["gp --confirm 2"]["ratio_to_gp"] == pytest.approx(1.0)
    scores = {a["optimizer"]: a for a in aggregate(rows) if a["at"] == 8}
    assert scores["gp --confirm 2"]["is_gp"] and not scores["random --confirm 2"]["is_gp"]
    random = scores["random --confirm 2"]
    assert random["wins"] + random["ties"] + random["losses"] == 1 and random["worst_ratio"] is not None
    table = (tmp_path / "table.md").read_text()
    assert "| gp --confirm 2 | 8 | 1 | " in table and "| random --confirm 2 | 8 | 1 | 1 | " in table


def test_expected_reward_is_what_the_design_gives_as_built_not_as_drawn():
    # Two gripper designs found by sampling the space: the first sits on the edge of a cliff in
    # the landscape, so the build's scatter (cuts, placement) often takes it over the edge; the
    # second is on a broad ridge. Their noiseless rewards rank them one way, as built the other.
    on_the_edge = {
        "side_cut_offset_mm": 37.6,
        "central_cut_length_mm": 26.9,
        "side_cut_length_mm": 17.4,
        "central_gap_mm": 34.7,
    }
    on_a_ridge = {
        "side_cut_offset_mm": 34.9,
        "central_cut_length_mm": 41.3,
        "side_cut_length_mm": 29.4,
        "central_gap_mm": 3.0,
    }
    space = get_space("gripper4")
    noiseless = {
        name: OBJECTIVES["gripper4"]("gripper4")(space.from_mapping(d), None)
        for name, d in (("edge", on_the_edge), ("ridge", on_a_ridge))
    }
    expected = {
        name: expected_reward("gripper4", d, 0) for name, d in (("edge", on_the_edge), ("ridge", on_a_ridge))
    }
    assert noiseless["edge"] > noiseless["ridge"] + 0.1  # 0.91 against 0.79 N
    assert expected["edge"] < expected["ridge"] - 0.1  # 0.56 against 0.77 N
    assert expected["ridge"] == pytest.approx(noiseless["ridge"], abs=0.05)
    # its own noise streams: the same seed gives the same figure, another seed another draw
    assert (
        expected_reward("gripper4", on_a_ridge, 0)
        == expected["ridge"]
        != expected_reward("gripper4", on_a_ridge, 1)
    )


@needs_matplotlib
def test_a_resumed_cell_bench_measures_the_expected_rewards_its_older_records_lack(tmp_path, capsys):
    bench(["random"], ["gripper4"], [0, 1], 4, 1, tmp_path, "test")
    done = tmp_path / "runs.jsonl"
    measured = [json.loads(line) for line in done.read_text().splitlines()]
    # records as an older version wrote them (no expected rewards), and an interrupted append
    older = [{k: v for k, v in r.items() if k not in ("best_expected", "answer_expected")} for r in measured]
    done.write_text(json.dumps(older[0]) + "\n" + json.dumps(older[1])[:40])
    capsys.readouterr()
    rows = bench(["random"], ["gripper4"], [0, 1], 4, 1, tmp_path, "test")
    assert "measuring the expected rewards of 1 earlier records" in capsys.readouterr().err
    records = {}
    for line in done.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        records[record["seed"]] = record  # the last line of a run wins, as for a resume

    def timeless(record: dict) -> dict:
        return {k: v for k, v in record.items() if k != "think_s"}  # think times differ run to run

    # seed 0 measured from its stored designs, seed 1 (torn) run again: the same records
    assert {s: timeless(r) for s, r in records.items()} == {r["seed"]: timeless(r) for r in measured}
    assert records[0]["think_s"] == measured[0]["think_s"]
    assert rows[0]["answer_expected_median"] == pytest.approx(
        np.median([r["answer_expected"] for r in measured])
    )
    # and the next resume runs nothing and appends nothing
    size = done.stat().st_size
    bench(["random"], ["gripper4"], [0, 1], 4, 1, tmp_path, "test")
    assert done.stat().st_size == size


def test_benchmark_function_is_built_lazily():
    # listing the functions builds no BoTorch problem
    assert all(isinstance(f, BenchmarkFunction) for f in FUNCTIONS.values())
    assert BenchmarkFunction("branin", "Branin")._problem is None


# -- noise, the constraint, and the suite's scores ---------------------------------------------------


@needs_botorch
def test_a_noisy_problem_adds_noise_at_the_cells_relative_level_and_regret_stays_noiseless():
    f = get_function("hartmann6_noisy")
    assert f.noise_sd == pytest.approx(NOISE_RELATIVE * f.spread) and f.noise_sd > 0
    z = (f.low + f.high) / 2
    told = np.array([f.observe(z, np.random.default_rng([3, k])) for k in range(4000)])
    assert np.mean(told) == pytest.approx(-f.value(z), abs=4 * f.noise_sd / np.sqrt(4000))
    assert np.std(told) == pytest.approx(f.noise_sd, rel=0.05)
    assert get_function("hartmann6").observe(z, np.random.default_rng(0)) == -get_function("hartmann6").value(
        z
    )


@needs_botorch
def test_the_constrained_problem_projects_into_the_ball_and_keeps_its_optimum_feasible():
    f = get_function("hartmann6_ball")
    space = f.space()
    rng = np.random.default_rng(1)
    z = space.low + rng.random((500, f.dim)) * (space.high - space.low)
    outside = np.linalg.norm(z, axis=1) > 1.0
    assert outside.any() and (~outside).any()
    assert not np.any(space.is_feasible(z[outside]))
    projected = space.project(z)
    assert np.all(np.linalg.norm(projected, axis=1) <= 1.0 + 1e-9)
    assert np.all((projected >= space.low - 1e-12) & (projected <= space.high + 1e-12))
    np.testing.assert_array_equal(projected[~outside], z[~outside])  # feasible designs stay where they are
    assert np.all(space.is_feasible(f.optimizers)) and f.regret(f.optimizers[0]) == 0.0


@needs_botorch
def test_on_a_noisy_problem_the_regret_curve_is_the_answers_not_the_best_evaluated(tmp_path):
    bench(["random"], ["branin_noisy"], [0, 1, 2], 40, 1, tmp_path, "test", suite="functions")
    f = get_function("branin_noisy")
    differs = 0
    for line in (tmp_path / "runs.jsonl").read_text().splitlines():
        record = json.loads(line)
        rewards, regrets = np.array(record["rewards"]), np.array(record["regrets"])
        for k in range(len(rewards)):
            answer = int(np.argmax(rewards[: k + 1]))  # the best observed design so far
            assert record["regret_so_far"][k] == regrets[answer]
        assert np.all(np.array(record["regret_so_far"]) >= np.minimum.accumulate(regrets))
        differs += int(np.any(np.array(record["regret_so_far"]) > np.minimum.accumulate(regrets)))
        assert not np.allclose(
            -rewards, regrets + f.f_star
        )  # what was told carried noise; the regrets do not
    assert differs >= 1  # the noise made some run answer with a design worse than its best evaluated


def _scored(optimizer, space, medians):
    """A row as summarise_functions makes it, with these median regrets at 60 and 100."""
    return {
        "space": space,
        "family": FUNCTIONS[space].family,
        "optimizer": optimizer,
        "seeds": 10,
        "trials": 100,
        "regret": {c: {"median": m, "q25": m, "q75": m} for c, m in zip((60, 100), medians, strict=True)},
        "normalised": {},
        "think_median_s": 0.1,
    }


def test_wins_ties_losses_against_gp_and_the_worst_ratio():
    rows = [
        _scored("gp", "branin", (1.0, 1.0)),
        _scored("gp", "powell4", (1.0, 1.0)),
        _scored("gp", "shekel4", (1.0, 0.0)),
        _scored("mine", "branin", (0.5, 0.5)),  # a win
        _scored("mine", "powell4", (1.05, 3.0)),  # a tie at 60, a loss at 100 (3x)
        _scored("mine", "shekel4", (2.0, 0.0)),  # a loss at 60; both solved at 100: a tie
    ]
    scores = {(a["optimizer"], a["at"]): a for a in aggregate(rows)}
    assert (scores["mine", 60]["wins"], scores["mine", 60]["ties"], scores["mine", 60]["losses"]) == (1, 1, 1)
    assert (scores["mine", 100]["wins"], scores["mine", 100]["ties"], scores["mine", 100]["losses"]) == (
        1,
        1,
        1,
    )
    assert (
        scores["mine", 60]["worst_ratio"] == pytest.approx(2.0) and scores["mine", 100]["worst_ratio"] == 3.0
    )


def test_leave_one_family_out_never_scores_a_choice_on_the_problems_that_made_it():
    rows = []
    # "a" is better on bowls and valleys, "b" on multimodal problems; random is the yardstick
    for space, family_a, family_b in (("powell4", 0.1, 0.5), ("rosenbrock4", 0.1, 0.5), ("branin", 0.9, 0.2)):
        for name, value in (("a", family_a), ("b", family_b), ("random", 1.0)):
            row = _scored(name, space, (value, value))
            row["normalised"] = {60: value, 100: value}
            rows.append(row)
    chosen = {c["family"]: c for c in leave_one_family_out(rows, ["a", "b"], 100)}
    # left out, the multimodal family gets the choice of the bowl and the valley: "a", which is poor there
    assert chosen["multimodal"]["chosen"] == "a" and chosen["multimodal"]["on_family"] == 0.9
    # left out, the bowl gets the choice of the valley and the multimodal problem: "b" (median 0.35 to 0.5)
    assert chosen["bowl"]["chosen"] == "b" and chosen["bowl"]["on_others"] == pytest.approx(0.35)
    assert chosen["bowl"]["on_family"] == 0.5 and chosen["valley"]["chosen"] == "b"


def _children_running_spawn_workers(parent: int) -> list[int]:
    """The pids of ``parent``'s children that are multiprocessing spawn workers (read from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie waiting to be reaped does not)."""
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def test_a_bench_killed_by_a_signal_leaves_no_worker_running(tmp_path):
    args = ["bench", "--suite", "functions", "--optimizers", "random", "--spaces", "branin"]
    args += ["--seeds", "40", "--trials", "3000", "--workers", "2", "--out", str(tmp_path / "out")]
    proc = subprocess.Popen([sys.executable, "-m", "cell.runtime.cli", *args], cwd=tmp_path)

    def both_workers() -> list[int]:
        assert proc.poll() is None, "the bench ended before it was killed"
        found = _children_running_spawn_workers(proc.pid)
        return found if len(found) == 2 else []

    workers = wait_until(both_workers, "the bench's two workers to start", timeout_s=120.0)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=WAIT_S)
    wait_until(lambda: not any(_alive(pid) for pid in workers), "the bench's workers to end with it")
