"""Asks that know other cells' pending designs: refused when bad, unchanged when empty, spread when not.

Several cells on one design study each ask for a design before the others' are measured; passing
those as ``ask(pending=...)`` keeps two cells from building the same design. What is checked:

- a bad ``pending`` is refused with a message naming what is wrong, and the refused ask changes
  nothing (the next ask is the one an untouched optimizer makes);
- with ``pending=None`` or ``[]`` every strategy asks for exactly the designs ``ask()`` gives;
- ``gp``, ``gp_noisy``, ``ensemble`` and ``paperbot`` steer away from pending designs: farther
  than :data:`RESOLUTION` from them, while plain asks on the same data repeat a design;
- the Sobol start skips its points that are pending; ``random``, ``grid``, ``snes`` and ``fixed``
  ignore pending designs.

Settings are small (few observations, short fits) so the file runs in well under a minute.
"""

from __future__ import annotations

import copy
import functools
import importlib.util

import numpy as np
import pytest
import torch

from optimizer import DesignError, DesignSpace, Optimizer, make_optimizer
from optimizer.initial_design import initial_ask, sobol_design
from optimizer.registry import available_strategies
from optimizer.surrogate import load_weights

HAS_EVOTORCH = importlib.util.find_spec("evotorch") is not None
HAS_BOTORCH = importlib.util.find_spec("botorch") is not None
NEEDS = {
    "snes": pytest.mark.skipif(not HAS_EVOTORCH, reason="needs the 'baselines' extra (evotorch)"),
    "gp": pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)"),
    "gp_noisy": pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)"),
    "portfolio": pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)"),
}

# Two designs closer than this (Euclidean, unit cube) count as the same design. It is the
# ensemble's climbing step (0.02 of its region's width), below the paper's inverse-design step
# (0.05): a strategy's own search does not resolve designs closer than about one step, so a
# "different" design nearer than that is the same design built twice.
RESOLUTION = 0.02

SPACE = DesignSpace.box(["a_mm", "b_deg"], [0.0, -30.0], [100.0, 30.0], units=["mm", "deg"])
# Small fits: these tests are about what is done with pending designs, not the strategies' numbers.
OPTIONS: dict[str, dict[str, object]] = {
    "gp": {"num_restarts": 2, "raw_samples": 32, "n_initial": 2, "mc_samples": 32},
    "gp_noisy": {"num_restarts": 2, "raw_samples": 32, "n_initial": 2, "mc_samples": 32},
    "ensemble": {
        "fit_steps": 60,
        "members": 4,
        "width": 16,
        "raw_samples": 32,
        "restarts": 2,
        "local_starts": 2,
        "design_steps": 10,
        "n_initial": 2,
    },
    # epsilon 0: every ask after two observations is the greedy (inverse design) branch
    "paperbot": {"fit_iterations": 60, "hidden_width": 16, "n_starts": 4, "design_steps": 10, "epsilon": 0.0},
    "fixed": {"design": {"a_mm": 40.0, "b_deg": 5.0}},
}
OPTIONS["portfolio"] = {
    "gp": {key: OPTIONS["gp"][key] for key in ("num_restarts", "raw_samples", "mc_samples")},
    "ensemble": {key: value for key, value in OPTIONS["ensemble"].items() if key != "n_initial"},
}
ALL = [pytest.param(name, marks=NEEDS[name]) if name in NEEDS else name for name in available_strategies()]
MODEL_BASED = [
    pytest.param(name, marks=NEEDS[name]) if name in NEEDS else name for name in OPTIONS if name != "fixed"
]
IGNORING = [
    pytest.param(name, marks=NEEDS[name]) if name in NEEDS else name
    for name in ("random", "grid", "snes", "fixed")
]


def smooth(z: np.ndarray) -> float:
    """A smooth 2-D reward with one broad peak inside the box (maximisation)."""
    u = SPACE.to_unit(z)
    return float(np.sin(3 * u[0]) + np.cos(2 * u[1]) - np.sum((u - 0.6) ** 2))


def make(name: str, seed: int = 0) -> Optimizer:
    return make_optimizer(name, SPACE, seed=seed, **OPTIONS.get(name, {}))


def observed(name: str, n: int = 6) -> Optimizer:
    """A strategy told ``n`` uniform designs of :func:`smooth` (past any start: its model decides)."""
    opt = make(name)
    for z in np.random.default_rng(11).uniform(SPACE.low, SPACE.high, size=(n, 2)):
        opt.tell(z, smooth(z))
    return opt


def unit_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(SPACE.to_unit(a) - SPACE.to_unit(b)))


def min_pairwise(designs: list[np.ndarray]) -> float:
    return min(unit_distance(a, b) for i, a in enumerate(designs) for b in designs[i + 1 :])


# -- checking pending designs --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pending", "message"),
    [
        ([[10.0, 0.0, 1.0]], r"pending has shape \(1, 3\), expected \(k, 2\)"),
        ([10.0, 0.0], r"shape \(2,\).*wrap a single design in a list"),
        (np.zeros((0, 3)), r"pending has shape \(0, 3\)"),
        (
            [[10.0, 0.0], [150.0, 0.0]],
            r"pending design 1: design parameter 'a_mm' = 150 mm is outside \[0, 100\]",
        ),
        ([[10.0, float("nan")]], r"pending design 0: design parameter 'b_deg' is nan"),
        ([[10.0, 0.0], [1.0]], r"pending must be numbers of shape \(k, 2\)"),
        ([{"a_mm": 1.0, "c": 2.0}], r"pending design 0: design names: unknown \['c'\], missing \['b_deg'\]"),
        ([{"a_mm": 1.0, "b_deg": 2.0}, [1.0, 2.0]], r"pending design 1: mix of mappings and arrays"),
        ({"a_mm": 1.0, "b_deg": 2.0}, r"got a dict; wrap a single design in a list"),
        ("designs", r"got a str"),
        (3.0, r"pending has shape \(\)"),
    ],
)
def test_bad_pending_is_refused_with_what_is_wrong_and_changes_nothing(pending, message):
    opt, twin = make("random", seed=3), make("random", seed=3)
    for o in (opt, twin):
        o.tell(np.array([50.0, 0.0]), 1.0)
    opt.ask()
    twin.ask()
    info = dict(opt.last_ask_info)
    with pytest.raises(ValueError, match=message):
        opt.ask(pending=pending)
    assert opt.asks_since_tell == 1 and opt.n_observations == 1 and opt.last_ask_info == info
    assert opt.pending.shape == (0, 2)
    np.testing.assert_array_equal(opt.ask(), twin.ask())  # the refused ask did not count


def test_an_outside_design_is_a_design_error():
    with pytest.raises(DesignError, match="pending design 0"):
        make("random").ask(pending=[[-1.0, 0.0]])


class Recording(Optimizer):
    """Records what :attr:`pending` holds while it proposes; can be told to fail."""

    name = "recording"

    def __init__(self, space: DesignSpace, fail: bool = False) -> None:
        super().__init__(space)
        self.fail = fail
        self.seen: list[np.ndarray] = []

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        self.seen.append(self.pending)
        if self.fail:
            raise RuntimeError("proposal failed")
        return self.space.sample(rng)


def test_pending_is_visible_while_proposing_read_only_and_cleared_after_even_on_failure():
    opt = Recording(SPACE)
    given = np.array([[10.0, 1.0], [20.0, 2.0]])
    opt.ask(pending=given)
    opt.ask(pending=[{"a_mm": 5.0, "b_deg": -3.0}])
    opt.ask()
    np.testing.assert_array_equal(opt.seen[0], given)
    np.testing.assert_array_equal(opt.seen[1], [[5.0, -3.0]])
    assert opt.seen[2].shape == (0, 2) and opt.pending.shape == (0, 2)
    with pytest.raises(ValueError, match="read-only"):
        opt.seen[0][0, 0] = 0.0
    given[0, 0] = 99.0  # the caller's array stays its own (and writable)
    assert opt.seen[0][0, 0] == 10.0
    failing = Recording(SPACE, fail=True)
    with pytest.raises(RuntimeError, match="proposal failed"):
        failing.ask(pending=given)
    assert failing.seen[0].shape == (2, 2) and failing.pending.shape == (0, 2)


# -- no pending designs: every strategy as before ------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_no_pending_designs_ask_exactly_as_before(name):
    """``pending=None`` and ``pending=[]`` give bit-for-bit the designs of ``ask()``.

    The sequence covers a start's ask, asks after observations (the model's, for model-based
    strategies: two observations end their start) and a second ask before a tell.
    """

    def sequence(ask) -> list[np.ndarray]:
        opt = make(name, seed=5)
        out = [ask(opt)]
        for z in np.random.default_rng(2).uniform(SPACE.low, SPACE.high, size=(2, 2)):
            opt.tell(z, smooth(z))
        out.append(ask(opt))
        opt.tell(out[-1], smooth(out[-1]))
        out.append(ask(opt))  # asked again before a tell: the next stream of the same round
        return out

    plain = sequence(lambda opt: opt.ask())
    for other in (sequence(lambda opt: opt.ask(pending=None)), sequence(lambda opt: opt.ask(pending=[]))):
        for a, b in zip(plain, other, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", IGNORING)
def test_strategies_with_their_own_schedule_ignore_pending_designs(name):
    plain, given = observed(name, 3), observed(name, 3)
    for _ in range(3):
        z = plain.ask()
        np.testing.assert_array_equal(given.ask(pending=[z, [1.0, 1.0]]), z)


# -- pending designs spread the asks of the model-based strategies --------------------------------

K = 4  # asks in a round, as if K cells asked one after another


@functools.cache
def round_of_asks(name: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``K`` plain asks on the same observations, and ``K`` asks each given all earlier ones as pending.

    Both rounds start with the same first design ``z1`` (no pending designs yet); the second
    ask of the pending round is ``ask(pending=[z1])``.
    """
    opt = observed(name)
    z1 = opt.ask()
    spread = copy.deepcopy(opt)
    plain = [z1] + [opt.ask() for _ in range(K - 1)]
    pending = [z1]
    for _ in range(K - 1):
        pending.append(spread.ask(pending=pending))
    return plain, pending


@pytest.mark.parametrize("name", MODEL_BASED)
def test_an_ask_given_the_last_design_as_pending_asks_for_another(name):
    _, (z1, z2, *_) = round_of_asks(name)
    assert not np.array_equal(z1, z2)
    assert unit_distance(z1, z2) > RESOLUTION, f"{name}: {z2} is within {RESOLUTION} of the pending {z1}"


@pytest.mark.parametrize("name", MODEL_BASED)
def test_a_round_of_asks_with_pending_designs_is_spread_and_without_repeats(name):
    plain, pending = round_of_asks(name)
    assert min_pairwise(pending) > RESOLUTION, f"{name}: {np.round(pending, 3).tolist()}"
    if name != "paperbot":  # deterministic models: on the same data they want the same design
        assert min_pairwise(plain) < RESOLUTION, f"{name}: {np.round(plain, 3).tolist()}"


def test_the_ensemble_fits_the_pending_designs_in_its_data_region_only():
    opt = make("ensemble")
    for z in np.random.default_rng(5).uniform(SPACE.low, SPACE.high, size=(30, 2)):
        opt.tell(z, -float(np.sum((SPACE.to_unit(z) - 0.6) ** 2)))
    opt.region.length = 0.1
    best = opt.best()[0]
    near = SPACE.from_unit(np.clip(SPACE.to_unit(best) + 0.02, 0.0, 1.0))
    far = SPACE.from_unit(np.clip(SPACE.to_unit(best) - 0.5, 0.0, 1.0))
    opt.ask(pending=[near, far])
    assert opt.last_ask_info["pending_fitted"] == 1


def test_paperbot_saves_weights_fitted_on_measurements_only(tmp_path):
    opt, twin = observed("paperbot", 4), observed("paperbot", 4)
    opt.ask(pending=[[10.0, 10.0]])
    assert opt.last_ask_info["pending_fitted"] == 1
    opt.save_weights(tmp_path / "a.pt")
    twin.save_weights(tmp_path / "b.pt")
    a, b = load_weights(tmp_path / "a.pt"), load_weights(tmp_path / "b.pt")
    assert all(torch.equal(a[key], b[key]) for key in a)


# -- the Sobol start -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", [pytest.param("gp", marks=NEEDS["gp"]), "ensemble"])
def test_the_sobol_start_skips_its_pending_points(name):
    opt = make_optimizer(name, SPACE, seed=4, **{**OPTIONS[name], "n_initial": 4})
    points = opt.initial_designs
    np.testing.assert_array_equal(opt.ask(), points[0])
    np.testing.assert_array_equal(opt.ask(pending=[points[1]]), points[2])  # second ask: point 1 pending
    assert opt.last_ask_info == {"branch": "initial", "index": 2, "skipped_pending": 1}
    fresh = make_optimizer(name, SPACE, seed=4, **{**OPTIONS[name], "n_initial": 4})
    np.testing.assert_array_equal(fresh.ask(pending=[points[0], [1.0, 1.0], points[1]]), points[2])
    fresh = make_optimizer(name, SPACE, seed=4, **{**OPTIONS[name], "n_initial": 4})
    np.testing.assert_array_equal(fresh.ask(pending=[points[0] + 1e-9]), points[0])  # exact equality only


def test_when_every_remaining_sobol_point_is_pending_the_start_draws_uniformly():
    points = sobol_design(SPACE, 3, seed=1)
    rng = np.random.default_rng(0)
    design, info = initial_ask(points, 1, 1, SPACE, rng, pending=points[1:])
    assert info == {"branch": "initial", "index": 1, "skipped_pending": 2}
    np.testing.assert_array_equal(design, SPACE.sample(np.random.default_rng(0)))
    assert initial_ask(points, 3, 3, SPACE, rng, pending=points) is None  # the start is over


@pytest.mark.skipif(not HAS_BOTORCH, reason="needs the 'baselines' extra (botorch)")
def test_a_converged_gp_does_not_ask_for_a_design_beside_a_pending_one():
    from optimizer.strategies.gp import PENDING_SEPARATION, _apart_from_pending

    pending = torch.tensor([[0.5, 0.5]], dtype=torch.float64)

    def acquisition(x: torch.Tensor) -> torch.Tensor:  # highest at the pending design, like a spent EI
        return -((x.reshape(-1, 2) - pending) ** 2).sum(-1)

    # the best restart is 0.001 from the pending design: the best one far enough is asked instead
    restarts = torch.tensor([[[0.501, 0.5]], [[0.6, 0.5]], [[0.9, 0.9]]], dtype=torch.float64)
    values = acquisition(restarts)
    chosen, value = _apart_from_pending(acquisition, restarts, values, pending, 64, seed=0)
    assert chosen.tolist() == [[0.6, 0.5]] and float(value) == pytest.approx(-0.01)
    # every restart beside it: the best Sobol point far enough, and no nearer than the separation
    beside = torch.tensor([[[0.501, 0.5]], [[0.5, 0.499]]], dtype=torch.float64)
    chosen, _ = _apart_from_pending(acquisition, beside, acquisition(beside), pending, 256, seed=0)
    distance = float(torch.linalg.norm(chosen - pending))
    assert PENDING_SEPARATION <= distance < 0.1


# -- the resolution a proposal is checked with (optimizer.base, skills.trial.ProposeDesign) -------------


def test_repeats_names_the_nearest_design_closer_than_the_resolution():
    opt = make_optimizer("random", SPACE, seed=0)
    assert opt.same_design_distance == RESOLUTION
    others = np.array([[50.0, 0.0], [10.0, 10.0], [50.5, 0.3]])  # a_mm over 100, b_deg over 60
    found = opt.repeats(np.array([50.4, 0.0]), others)
    assert found is not None and found[0] == 0  # the nearer of the two within 0.02 (0.0051 for the third)
    assert found[1] == pytest.approx(0.4 / 100.0)
    assert opt.repeats(np.array([52.5, 0.0]), others) is None  # 0.025 from the nearest: another design
    assert opt.repeats(np.array([50.0, 0.0]), np.empty((0, 2))) is None
    assert (
        make_optimizer("fixed", SPACE, design={"a_mm": 50.0, "b_deg": 0.0}).repeats(
            np.array([50.0, 0.0]), others
        )
        is None
    )  # re-measuring one design is the fixed strategy's point: never a repeat


def test_random_design_apart_is_a_reproducible_draw_apart_from_every_pending_one():
    pending = np.array([[x, b] for x in np.linspace(0.0, 100.0, 11) for b in (-30.0, 0.0, 30.0)])
    first, second = (make_optimizer("gp" if HAS_BOTORCH else "random", SPACE, seed=4) for _ in range(2))
    design = first.random_design_apart(pending)
    assert first.repeats(design, pending) is None
    assert first.asks_since_tell == 1 and first.last_ask_info["branch"] == "random"
    assert np.array_equal(design, second.random_design_apart(pending))  # the ask's own stream
