"""Baselines (grid, SNES, GP) and the rules every strategy keeps: determinism, refusing bad input."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from optimizer import DesignError, DesignSpace, make_optimizer
from optimizer.registry import MissingDependencyError, available_strategies
from optimizer.strategies.grid import PAPER_COUNTS, GridSearch, default_counts

pytestmark = pytest.mark.slow(seconds=60)

HAS_EVOTORCH = importlib.util.find_spec("evotorch") is not None
HAS_BOTORCH = importlib.util.find_spec("botorch") is not None
needs_evotorch = pytest.mark.skipif(not HAS_EVOTORCH, reason="needs the 'baselines' extra (evotorch)")
needs_botorch = pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)")

# Cheap options per strategy for the shared rules (paperbot's surrogate kept tiny).
OPTIONS = {
    "paperbot": {"fit_iterations": 20, "hidden_width": 8, "n_starts": 2, "design_steps": 3, "epsilon": 0.3},
    "ensemble": {
        "fit_steps": 20,
        "width": 8,
        "raw_samples": 16,
        "restarts": 2,
        "local_starts": 2,
        "design_steps": 3,
        "n_initial": 3,
    },
    "gp": {"num_restarts": 2, "raw_samples": 32, "n_initial": 3},
    "gp_noisy": {"num_restarts": 2, "raw_samples": 32, "n_initial": 3, "mc_samples": 16},
}
NEEDS = {"snes": needs_evotorch, "gp": needs_botorch, "gp_noisy": needs_botorch}
# every optimizer (``fixed`` re-measures a given design and is tested on its own)
ALL = [
    pytest.param(name, marks=NEEDS[name]) if name in NEEDS else name
    for name in available_strategies()
    if name != "fixed"
]


class SumAtMost:
    """``z[0] + z[1] <= total`` inside a box with lower bounds 0 (projection onto the half-plane, then clip)."""

    def __init__(self, total: float) -> None:
        self.total = total

    def violation(self, z: np.ndarray) -> np.ndarray:
        return np.maximum(z[:, 0] + z[:, 1] - self.total, 0.0)

    def project(self, z: np.ndarray) -> np.ndarray:
        out = z.copy()
        excess = np.maximum(out[:, 0] + out[:, 1] - self.total, 0.0)
        out[:, 0] -= excess / 2
        out[:, 1] -= excess / 2
        out[:, :2] = np.maximum(out[:, :2], 0.0)
        over = np.maximum(out[:, 0] + out[:, 1] - self.total, 0.0)
        out[:, 0] -= np.where(out[:, 0] > 0, over, 0.0)
        out[:, 1] -= np.where(out[:, 0] <= 0, over, 0.0)
        return out


def box(dim: int) -> DesignSpace:
    return DesignSpace.box([f"p{i}" for i in range(dim)], [-10.0 * (i + 1) for i in range(dim)], [20.0] * dim)


def sphere(space: DesignSpace, z: np.ndarray) -> float:
    """Maximised at 70 % of each range, 0 there and negative elsewhere."""
    return float(-np.sum((space.to_unit(z) - 0.7) ** 2))


def run(opt, n: int, f=sphere) -> list[float]:
    rewards = []
    for _ in range(n):
        z = opt.ask()
        assert opt.space.is_feasible(z)
        rewards.append(f(opt.space, z))
        opt.tell(z, rewards[-1])
    return rewards


# -- rules every strategy keeps ------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_same_seed_and_observations_give_the_same_asks(name):
    def sequence(seed: int) -> Iterator[np.ndarray]:
        """The asks, made as they are drawn (another seed's run stops at its first differing ask)."""
        opt = make_optimizer(name, box(3), seed=seed, **OPTIONS.get(name, {}))
        for i in range(8):
            z = opt.ask()
            if i % 3 == 2:
                yield z
                z = opt.ask()  # a second ask before the tell (e.g. a failed trial)
            yield z
            opt.tell(z, sphere(opt.space, z))

    a, b = list(sequence(7)), list(sequence(7))
    assert len(a) == 10
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(a, sequence(8), strict=True))


@pytest.mark.parametrize("name", ALL)
def test_bad_tells_are_refused_and_change_nothing(name):
    def started():
        opt = make_optimizer(name, box(3), seed=3, **OPTIONS.get(name, {}))
        run(opt, 4)
        return opt

    opt, twin = started(), started()
    z = opt.ask()
    twin.ask()
    for design, reward, error in [
        (z, float("nan"), ValueError),
        (z, float("-inf"), ValueError),
        (z, "3", ValueError),
        (np.array([-500.0, 0.0, 0.0]), 1.0, DesignError),
        (np.array([0.0, 0.0]), 1.0, DesignError),
    ]:
        with pytest.raises(error):
            opt.tell(design, reward)
    assert opt.n_observations == twin.n_observations == 4
    np.testing.assert_array_equal(opt.designs, twin.designs)
    np.testing.assert_array_equal(opt.ask(), twin.ask())
    z, zt = opt.ask(), twin.ask()
    np.testing.assert_array_equal(z, zt)
    opt.tell(z, 1.0)
    twin.tell(zt, 1.0)
    np.testing.assert_array_equal(opt.ask(), twin.ask())


# Strategies that rely on ask()'s projection for the constraint: their own proposal is only kept in the box
# (gp: "the acquisition optimum is projected onto the feasible set ... as for every strategy").
PROJECTED_BY_ASK = {"gp", "gp_noisy"}
# paperbot greedy at every ask after the first two, with enough ascent steps to reach the constraint's edge
# (with OPTIONS' 3 steps and epsilon 0.3 an inverse design that forgot to project would stay inside it)
CONSTRAINED_OPTIONS = {**OPTIONS, "paperbot": {**OPTIONS["paperbot"], "design_steps": 20, "epsilon": 0.0}}


@pytest.mark.parametrize("name", ALL)
def test_a_strategys_own_proposals_are_feasible_in_a_constrained_space(name):
    """What the strategy proposes, before ask() projects it: ask()'s projection would hide an infeasible one."""
    space = DesignSpace(("x", "y", "w"), np.zeros(3), np.array([1.0, 1.0, 5.0]), constraint=SumAtMost(0.9))
    opt = make_optimizer(name, space, seed=1, **CONSTRAINED_OPTIONS.get(name, {}))
    proposed = []
    own_propose = opt._propose

    def recording_propose(rng):
        z = own_propose(rng)
        proposed.append(np.array(z, dtype=float, copy=True))
        return z

    opt._propose = recording_propose
    asked = []
    for _ in range(12):
        z = opt.ask()
        asked.append(z)
        opt.tell(z, float(z[0] + z[1] - 0.1 * z[2]))  # best on the constraint's edge, x + y = 0.9
    assert len(proposed) == len(asked) == 12
    for raw, z in zip(proposed, asked, strict=True):
        assert np.all(raw >= space.low) and np.all(raw <= space.high), (name, raw)
        if name in PROJECTED_BY_ASK:
            np.testing.assert_array_equal(z, space.project(raw))
        else:
            assert space.is_feasible(raw), (name, raw, space.violation(raw))
            np.testing.assert_allclose(z, raw, rtol=0.0, atol=1e-9)  # ask()'s projection changed nothing
    assert max(z[0] + z[1] for z in asked) > 0.6, "the asks never went near the constraint"


def test_missing_library_error_says_what_to_install(monkeypatch):
    for name, library, module in [
        ("snes", "evotorch", "optimizer.strategies.snes"),
        ("gp", "botorch", "optimizer.strategies.gp"),
    ]:
        for loaded in [m for m in sys.modules if m == library or m.startswith(library + ".")]:
            monkeypatch.delitem(sys.modules, loaded)
        monkeypatch.setitem(sys.modules, library, None)  # makes `import library` fail
        monkeypatch.delitem(sys.modules, module, raising=False)
        with pytest.raises(MissingDependencyError, match=r"pip install 'paperbot\[baselines\]'") as info:
            make_optimizer(name, box(2))
        assert library in str(info.value) and name in str(info.value)
        assert isinstance(info.value, ImportError)


# -- grid ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [3, 4, 5])
def test_grid_visits_exactly_the_papers_grid(dim):
    space = box(dim)
    opt = make_optimizer("grid", space, seed=0)
    counts = PAPER_COUNTS[dim]
    assert default_counts(dim) == counts
    size = int(np.prod(counts))
    assert opt.grid_size == size and size in (100, 108)
    asked = []
    for _ in range(size):
        z = opt.ask()
        assert opt.last_ask_info["branch"] == "grid"
        asked.append(z)
        opt.tell(z, 0.0)
    asked = np.array(asked)
    centres = [
        space.low[i] + (np.arange(k) + 0.5) / k * (space.high[i] - space.low[i]) for i, k in enumerate(counts)
    ]
    expected = np.array(list(itertools.product(*centres)))
    assert len(np.unique(asked, axis=0)) == size
    np.testing.assert_allclose(np.array(sorted(map(tuple, asked))), np.array(sorted(map(tuple, expected))))
    for i, k in enumerate(counts):
        assert len(np.unique(np.round(asked[:, i], 9))) == k
    opt.ask()
    assert opt.last_ask_info["branch"] == "random"  # beyond the grid


def test_grid_order_options_and_edges():
    space = box(3)
    lex = GridSearch(space, order="lexicographic", points="edges")
    first = lex.ask()
    np.testing.assert_allclose(first, space.low)
    lex.tell(first, 0.0)
    second = lex.ask()
    np.testing.assert_allclose(second[:2], space.low[:2])
    assert second[2] == pytest.approx(space.low[2] + (space.high[2] - space.low[2]) / 3)
    a, b, c = (GridSearch(space, seed=s).points for s in (1, 1, 2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    with pytest.raises(ValueError):
        GridSearch(space, counts=(2, 2))


def test_grid_revisits_a_point_that_was_never_told():
    opt = GridSearch(box(3), seed=4)
    skipped = opt.ask()  # a failed trial: asked, never told
    nxt = opt.ask()
    assert not np.array_equal(skipped, nxt)
    opt.tell(nxt, 1.0)
    np.testing.assert_array_equal(opt.ask(), skipped)


def test_grid_projects_infeasible_points_and_visits_each_design_once():
    space = DesignSpace(("x", "y", "w"), np.zeros(3), np.ones(3), constraint=SumAtMost(1.0))
    opt = GridSearch(space, seed=0)
    assert np.all(space.is_feasible(opt.points))
    assert opt.grid_size < 100
    assert len(np.unique(np.round(opt.points, 9), axis=0)) == opt.grid_size


# -- SNES ----------------------------------------------------------------------------------------


@needs_evotorch
def test_snes_is_the_papers_setting_and_improves():
    space = box(3)
    opt = make_optimizer("snes", space, seed=0)
    assert opt.popsize == 5
    start = opt.distribution.mu.numpy().copy()
    np.testing.assert_allclose(space.from_unit(start), (space.low + space.high) / 2)
    rewards = np.array(run(opt, 100)).reshape(20, 5)
    assert opt.generation == 20
    assert rewards[-5:].mean() > rewards[:5].mean()
    assert sphere(space, space.from_unit(opt.distribution.mu.numpy())) > sphere(space, space.from_unit(start))


@needs_evotorch
def test_snes_updates_only_when_the_population_is_told():
    opt = make_optimizer("snes", box(2), seed=1)
    mu = opt.distribution.mu.clone()
    run(opt, 4)
    assert opt.generation == 0 and np.array_equal(opt.distribution.mu.numpy(), mu.numpy())
    run(opt, 1)
    assert opt.generation == 1 and not np.array_equal(opt.distribution.mu.numpy(), mu.numpy())


# -- GP ------------------------------------------------------------------------------------------


@needs_botorch
def test_gp_improves_on_its_initial_design():
    space = box(2)
    opt = make_optimizer("gp", space, seed=0)
    assert opt.n_initial == 4
    rewards = run(opt, 12)
    assert [opt.last_ask_info["branch"]] == ["acquisition"]
    assert max(rewards[4:]) > max(rewards[:4])
    assert max(rewards) > -0.02


@needs_botorch
def test_gp_noisy_asks_by_noisy_expected_improvement_and_finds_the_peak_through_the_noise():
    space = box(2)
    opt = make_optimizer("gp_noisy", space, seed=0, **OPTIONS["gp_noisy"])
    rng = np.random.default_rng(5)
    peak = np.array([0.7, 0.3])  # in the unit square of the space

    def distance(z: np.ndarray) -> np.ndarray:
        return np.sum((space.to_unit(np.atleast_2d(z)) - peak) ** 2, axis=1)

    for _ in range(16):
        z = opt.ask()
        opt.tell(z, -float(distance(z)[0]) + 0.02 * float(rng.standard_normal()))
    assert opt.last_ask_info["branch"] == "acquisition" and "log_nei" in opt.last_ask_info
    far = distance(opt.designs)
    # the model's asks went to the peak through the noise: the last six far closer than the Sobol start
    assert np.median(far[-6:]) < 0.25 * np.median(far[: opt.n_initial])


@needs_botorch
@pytest.mark.parametrize("name", ["gp", "gp_noisy"])
def test_the_gps_answer_is_the_observed_design_with_the_best_posterior_mean(name):
    space = box(1)
    opt = make_optimizer(name, space, seed=0, **OPTIONS[name])
    assert opt.answer() is None
    xs = np.linspace(space.low[0], space.high[0], 9)
    for k, x in enumerate(xs[:3]):  # the initial designs: no model yet, the best observed answers
        opt.tell(np.array([x]), float(k))
    assert np.array_equal(opt.answer()[0], opt.best()[0]) and opt.answer()[1] == opt.best()[1]
    rng = np.random.default_rng(2)
    for x in xs[3:]:
        opt.tell(
            np.array([x]), -float(((x - xs[4]) / (xs[-1] - xs[0])) ** 2) + 0.05 * float(rng.standard_normal())
        )
    design, predicted = opt.answer()
    i = int(np.flatnonzero(np.all(opt.designs == design, axis=1))[0])  # one of the observed designs
    # its predicted mean is the GP's: near what was observed there, and the answer is repeatable
    assert abs(predicted - opt.rewards[i]) < 1.0
    again = opt.answer()
    assert np.array_equal(again[0], design) and again[1] == predicted


@needs_botorch
def test_a_gp_sure_of_its_optimum_draws_thompson_designs_beside_it_and_one_that_knows_little_anywhere():
    space = box(2)
    optimum = np.array([0.3, 0.7])  # in the unit square of the space

    def reward(z: np.ndarray) -> float:
        return -float(np.sum((space.to_unit(z) - optimum) ** 2))

    sure = make_optimizer("gp", space, seed=0, **OPTIONS["gp"])
    for u in np.random.default_rng(0).uniform(0, 1, size=(30, 2)):
        sure.tell(space.from_unit(u), reward(space.from_unit(u)))
    sure.fit_for_ask()
    draws = space.to_unit(np.array([sure.thompson_design(np.random.default_rng(k)) for k in range(10)]))
    assert np.all(np.linalg.norm(draws - optimum, axis=1) < 0.15)
    assert (
        sure.thompson_design(np.random.default_rng(3)).tolist()
        == sure.thompson_design(np.random.default_rng(3)).tolist()
    )
    unsure = make_optimizer("gp", space, seed=0, **OPTIONS["gp"])
    for u in [[0.1, 0.1], [0.12, 0.1], [0.1, 0.12], [0.12, 0.12]]:  # four designs in one corner
        unsure.tell(space.from_unit(np.array(u)), reward(space.from_unit(np.array(u))))
    unsure.fit_for_ask()
    draws = space.to_unit(np.array([unsure.thompson_design(np.random.default_rng(k)) for k in range(10)]))
    assert np.mean(np.linalg.norm(draws - 0.11, axis=1) > 0.3) >= 0.5  # most draws far from what it saw
    with pytest.raises(RuntimeError, match="nothing fitted"):
        make_optimizer("gp", space, seed=0).thompson_design(np.random.default_rng(0))


def test_a_strategy_spec_gives_the_name_and_options_read_as_json_or_else_as_text():
    from optimizer.registry import make_strategy, parse_strategy_spec

    assert parse_strategy_spec("gp") == ("gp", {})
    assert parse_strategy_spec("portfolio:explore_when_stalled=thompson:patience=20:margin=0.5") == (
        "portfolio",
        {"explore_when_stalled": "thompson", "patience": 20, "margin": 0.5},
    )
    assert parse_strategy_spec("portfolio:patience=null") == ("portfolio", {"patience": None})
    for bad, reason in [("grid:order", "expected KEY=VALUE"), ("grid:a=1:a=2", "option a: given twice")]:
        with pytest.raises(ValueError, match=reason):
            parse_strategy_spec(bad)
    assert make_strategy('grid:order="lexicographic"', box(2)).order == "lexicographic"
    with pytest.raises(ValueError, match="optimizer 'random' has no option 'order'; its options: none"):
        make_strategy("random:order=1", box(2))


def test_the_default_answer_is_the_best_observed_design():
    opt = make_optimizer("random", box(2), seed=1)
    for reward in (0.2, 0.9, 0.4):
        opt.tell(opt.ask(), reward)
    design, reward = opt.answer()
    assert reward == 0.9 and np.array_equal(design, opt.best()[0])


def test_fixed_asks_for_its_design_every_time_and_refuses_a_bad_one():
    from optimizer import DesignSpace, make_optimizer
    from optimizer.spaces.design_space import DesignError

    space = DesignSpace.box(["a", "b"], [0.0, 0.0], [1.0, 2.0])
    opt = make_optimizer("fixed", space, seed=0, design={"a": 0.25, "b": 1.5})
    for reward in (1.0, 2.0):
        z = opt.ask()
        assert z.tolist() == [0.25, 1.5]
        opt.tell(z, reward)
    with pytest.raises(DesignError, match="'b' = 3"):
        make_optimizer("fixed", space, design={"a": 0.5, "b": 3.0})
    with pytest.raises(ValueError, match="needs a design"):
        make_optimizer("fixed", space)
