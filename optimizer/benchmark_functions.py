"""Synthetic test functions for ``paperbot bench --suite functions``: known optimum, simple regret.

The simulated cell cannot say how far a strategy is from the best design; a test function with a
known global minimum ``f*`` can. The functions are BoTorch's
(:mod:`botorch.test_functions.synthetic`, evaluated in float64 with ``evaluate_true``), not ours,
grouped in families of landscape, so that a setting can be chosen on some families and scored on
another (leave-one-family-out, :func:`cell.runtime.function_suite.leave_one_family_out`):

==============  ===========================================================================
family          functions (dimension)
==============  ===========================================================================
``bowl``        ``powell4`` (4), ``three_hump_camel`` (2): one smooth basin
``valley``      ``rosenbrock4`` (4), ``rosenbrock2`` (2), ``dixon_price4`` (4), ``bukin`` (2):
                a curved valley, or a narrow ridge, to follow
``multimodal``  ``branin`` (2), ``styblinski_tang5`` (5), ``griewank5`` (5), ``ackley4`` (4),
                ``rastrigin3`` (3), ``levy5`` (5), ``six_hump_camel`` (2): many local minima
``narrow``      ``shekel4`` (4), ``hartmann6`` (6), ``drop_wave`` (2): narrow basins
``plateau``     ``michalewicz2`` (2): wide flat regions around steep, narrow minima
``noisy``       ``hartmann6_noisy`` (6), ``branin_noisy`` (2), ``levy4_noisy`` (4): additive noise (below)
``constrained`` ``hartmann6_ball`` (6): the optimum inside the ball ``|x| <= 1`` (BoTorch's
                ``ConstrainedHartmann`` constraint, an input constraint the space projects onto)
==============  ===========================================================================

The first five (``branin``, ``rosenbrock4``, ``shekel4``, ``styblinski_tang5``, ``griewank5``)
are :data:`TUNING_FUNCTIONS`: the functions the ``ensemble`` strategy's settings were chosen on
before the suite grew. Results on them flatter it; the rest of the suite was not used to choose
anything until leave-one-family-out.

The box: BoTorch's default box of each function shifted by -20 % of its range in every
dimension, ``[low - 0.2 (high - low), high - 0.2 (high - low)]``. One rule for all, chosen
because a default box can hold its optimum at or near the centre (Griewank's exactly, Shekel's
and Rosenbrock's 0.1 from it in every coordinate), where a strategy that starts in the middle of
the space is flattered. The shift adds 0.2 to every unit-cube coordinate of the optimum, and one
global optimum of each function stays inside, and nothing in the shifted box lies below it (a
function whose listed optima all leave the box, or that falls lower outside its default box, as
Holder's table and Eggholder do, is not in the suite: the tests check both).

A design is scored for a maximising strategy as ``reward = -f(x)`` (plus noise on a noisy
problem). The simple regret of a design is ``f(x) - f*`` (>= 0, 0 at the optimum), always from
the noiseless value. ``f*`` is ``f`` at BoTorch's listed optimizers inside the box (and the
constraint), in float64: BoTorch's ``optimal_value`` is the same number rounded (to 4 to 7
digits), too coarse for regret on a log scale. A listed optimizer may itself be rounded (Shekel's
true minimum is ~1e-9 lower), so regret is floored at 0: a design that close counts as solved.

Noise: the simulated airplane cell's throw noise is 3.3 % of the spread of its rewards (the
median over random airplane5 designs of the standard deviation of 20 throws of one design,
0.050 m, over the 5 % to 95 % range of the noiseless distances of 200 random designs, 1.51 m;
the gripper's is 1.3 %). A noisy problem adds Gaussian noise of :data:`NOISE_RELATIVE` times the
5 %-95 % range of ``f`` over 4096 uniform random designs in its box.

BoTorch is optional (the ``baselines`` extra): this module imports without it, and using a
function without it raises :class:`~optimizer.registry.MissingDependencyError` saying what to
install.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from optimizer.registry import INSTALL_HINT, MissingDependencyError
from optimizer.spaces.design_space import DesignSpace

SHIFT = 0.2  #: the box is BoTorch's default box moved by -SHIFT of its range in every dimension
NOISE_RELATIVE = (
    0.033  #: a noisy problem's noise sd over the 5-95 % range of f (the airplane cell's throw noise)
)
FAMILIES = ("bowl", "valley", "multimodal", "narrow", "plateau", "noisy", "constrained")

_BOTORCH_LIBRARIES = {"botorch", "gpytorch", "linear_operator"}


def _synthetic() -> ModuleType:
    """``botorch.test_functions.synthetic``, or a MissingDependencyError saying what to install."""
    try:
        return importlib.import_module("botorch.test_functions.synthetic")
    except ImportError as error:
        if (error.name or "").split(".")[0] not in _BOTORCH_LIBRARIES:
            raise
        raise MissingDependencyError(
            f"the bench's test functions need botorch, which is not installed: {INSTALL_HINT} "
            "(or pip install botorch)"
        ) from error


@dataclass
class BenchmarkFunction:
    """One BoTorch test function on its shifted box: space, reward, ``f*`` and simple regret.

    The BoTorch problem is built on first use (so listing the functions needs no BoTorch).
    """

    name: str  #: the bench's name, e.g. ``"rosenbrock4"``
    botorch_class: str  #: the class in :mod:`botorch.test_functions.synthetic`
    options: Mapping[str, Any] = field(default_factory=dict)  #: its constructor's options (dim, m)
    family: str = "multimodal"  #: one of :data:`FAMILIES`
    noisy: bool = False  #: observations carry additive noise (module docstring)
    ball: bool = False  #: designs are constrained to ``|x| <= 1`` (the ``constrained`` family)
    _problem: Any = field(default=None, init=False, repr=False, compare=False)
    _f_star: float | None = field(default=None, init=False, repr=False, compare=False)
    _spread: float | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def problem(self) -> Any:
        """The BoTorch problem, float64, with the shifted box as its bounds."""
        if self._problem is None:
            import torch

            cls = getattr(_synthetic(), self.botorch_class)
            default = cls(**self.options).bounds.double()
            span = default[1] - default[0]
            low, high = default[0] - SHIFT * span, default[1] - SHIFT * span
            bounds = [(float(lo), float(hi)) for lo, hi in zip(low, high, strict=True)]
            self._problem = cls(**self.options, bounds=bounds, dtype=torch.float64)
        return self._problem

    @property
    def dim(self) -> int:
        """Number of parameters."""
        return int(self.problem.dim)

    @property
    def low(self) -> np.ndarray:
        """Lower bounds of the shifted box."""
        return self.problem.bounds[0].numpy().copy()

    @property
    def high(self) -> np.ndarray:
        """Upper bounds of the shifted box."""
        return self.problem.bounds[1].numpy().copy()

    def space(self) -> DesignSpace:
        """The shifted box (and the ball, if constrained) as a design space, parameters ``x1`` .. ``xd``."""
        names = tuple(f"x{i + 1}" for i in range(self.dim))
        if not self.ball:
            return DesignSpace.box(names, self.low, self.high)
        return DesignSpace(names, self.low, self.high, constraint=BallConstraint(self.low, self.high))

    @property
    def spread(self) -> float:
        """The 5 %-95 % range of ``f`` over 4096 uniform random designs in the box (seeded): the problem's scale."""
        if self._spread is None:
            import torch

            rng = np.random.default_rng(0x5EED)
            x = self.low + rng.random((4096, self.dim)) * (self.high - self.low)
            f = self.problem.evaluate_true(torch.as_tensor(x, dtype=torch.float64)).numpy()
            self._spread = float(np.percentile(f, 95) - np.percentile(f, 5))
        return self._spread

    @property
    def noise_sd(self) -> float:
        """The noise's standard deviation: :data:`NOISE_RELATIVE` of :attr:`spread` (0 if noiseless)."""
        return NOISE_RELATIVE * self.spread if self.noisy else 0.0

    def observe(self, z: np.ndarray | Sequence[float], rng: np.random.Generator) -> float:
        """What a maximising strategy is told of a design: ``-f(z)``, with noise on a noisy problem."""
        value = self.value(z)
        return -(value + self.noise_sd * float(rng.standard_normal())) if self.noisy else -value

    def value(self, z: np.ndarray | Sequence[float]) -> float:
        """The noiseless ``f(z)`` in float64; ``z`` is clipped to the box (a design space accepts 1e-6 outside)."""
        import torch

        x = np.clip(np.asarray(z, dtype=float).reshape(self.dim), self.low, self.high)
        return float(self.problem.evaluate_true(torch.as_tensor(x, dtype=torch.float64).unsqueeze(0))[0])

    def reward(self, z: np.ndarray | Sequence[float]) -> float:
        """What a maximising strategy is told: ``-f(z)``."""
        return -self.value(z)

    @property
    def optimal_value(self) -> float:
        """BoTorch's ``optimal_value`` (rounded to about 7 digits); see :attr:`f_star`."""
        return float(self.problem.optimal_value)

    @property
    def optimizers(self) -> np.ndarray:
        """BoTorch's listed global minimisers in the shifted box (and the ball, if constrained), shape ``(k, d)``."""
        points = self.problem.optimizers.double().numpy()
        inside = np.all((points >= self.low) & (points <= self.high), axis=1)
        if self.ball:
            inside &= np.linalg.norm(points, axis=1) <= 1.0
        return points[inside]

    @property
    def f_star(self) -> float:
        """The global minimum: ``f`` at BoTorch's optimizer in the box, float64 (module docstring)."""
        if self._f_star is None:
            self._f_star = min(self.value(x) for x in self.optimizers)
        return self._f_star

    def regret_of_value(self, f: float) -> float:
        """Simple regret of a design whose noiseless value is ``f``: ``f - f*``, floored at 0."""
        return max(float(f) - self.f_star, 0.0)

    def regret(self, z: np.ndarray | Sequence[float]) -> float:
        """Simple regret of design ``z``: ``f(z) - f*`` (>= 0, 0 at the optimum)."""
        return self.regret_of_value(self.value(z))


class BallConstraint:
    """Designs inside the unit ball ``|x| <= 1`` (BoTorch's ``ConstrainedHartmann`` constraint), within a box.

    The box must hold the origin, so that scaling a design towards it, then clipping to the box,
    lands inside both: the projection used by strategies that propose outside.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        """The ball within the box ``[low, high]`` (which holds the origin)."""
        if not (np.all(low <= 0.0) and np.all(high >= 0.0)):
            raise ValueError("the unit-ball constraint needs a box that holds the origin")
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)

    def violation(self, z: np.ndarray) -> np.ndarray:
        """How far each design lies outside the ball (0 inside)."""
        return np.maximum(np.linalg.norm(np.atleast_2d(z), axis=1) - 1.0, 0.0)

    def project(self, z: np.ndarray) -> np.ndarray:
        """The nearest point of the ball along the ray to the origin, clipped to the box."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        norm = np.linalg.norm(z, axis=1, keepdims=True)
        scaled = np.where(norm > 1.0, z / np.maximum(norm, 1e-300), z)
        return np.clip(scaled, self.low, self.high)


FUNCTIONS: dict[str, BenchmarkFunction] = {
    f.name: f
    for f in (
        # the five the ensemble's settings were chosen on (TUNING_FUNCTIONS)
        BenchmarkFunction("branin", "Branin", family="multimodal"),
        BenchmarkFunction("rosenbrock4", "Rosenbrock", {"dim": 4}, family="valley"),
        BenchmarkFunction("shekel4", "Shekel", {"m": 10}, family="narrow"),
        BenchmarkFunction("styblinski_tang5", "StyblinskiTang", {"dim": 5}, family="multimodal"),
        BenchmarkFunction("griewank5", "Griewank", {"dim": 5}, family="multimodal"),
        # the rest of the suite
        BenchmarkFunction("powell4", "Powell", {"dim": 4}, family="bowl"),
        BenchmarkFunction("three_hump_camel", "ThreeHumpCamel", family="bowl"),
        BenchmarkFunction("rosenbrock2", "Rosenbrock", {"dim": 2}, family="valley"),
        BenchmarkFunction("dixon_price4", "DixonPrice", {"dim": 4}, family="valley"),
        BenchmarkFunction("bukin", "Bukin", family="valley"),
        BenchmarkFunction("ackley4", "Ackley", {"dim": 4}, family="multimodal"),
        BenchmarkFunction("rastrigin3", "Rastrigin", {"dim": 3}, family="multimodal"),
        BenchmarkFunction("levy5", "Levy", {"dim": 5}, family="multimodal"),
        BenchmarkFunction("six_hump_camel", "SixHumpCamel", family="multimodal"),
        BenchmarkFunction("drop_wave", "DropWave", family="narrow"),
        BenchmarkFunction("hartmann6", "Hartmann", {"dim": 6}, family="narrow"),
        BenchmarkFunction("michalewicz2", "Michalewicz", {"dim": 2}, family="plateau"),
        BenchmarkFunction("hartmann6_noisy", "Hartmann", {"dim": 6}, family="noisy", noisy=True),
        BenchmarkFunction("branin_noisy", "Branin", family="noisy", noisy=True),
        BenchmarkFunction("levy4_noisy", "Levy", {"dim": 4}, family="noisy", noisy=True),
        BenchmarkFunction("hartmann6_ball", "Hartmann", {"dim": 6}, family="constrained", ball=True),
    )
}

TUNING_FUNCTIONS = ("branin", "rosenbrock4", "shekel4", "styblinski_tang5", "griewank5")
"""The functions ``ensemble``'s settings were chosen on, before the suite grew (module docstring)."""


def available_functions() -> list[str]:
    """Names :func:`get_function` knows, in the bench's order."""
    return list(FUNCTIONS)


def get_function(name: str) -> BenchmarkFunction:
    """The test function called ``name``; ``ValueError`` naming the known functions otherwise."""
    try:
        return FUNCTIONS[name]
    except KeyError:
        raise ValueError(
            f"unknown test function {name!r}; known functions: {', '.join(available_functions())}"
        ) from None
