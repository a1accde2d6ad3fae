"""Synthetic test functions for ``paperbot bench --suite functions``: known optimum, simple regret.

The simulated cell cannot say how far a strategy is from the best design; a test function with a
known global minimum ``f*`` can. The functions are BoTorch's
(:mod:`botorch.test_functions.synthetic`, evaluated in float64 with ``evaluate_true``), not ours:

=====================  ===================================  ===================================
name                   BoTorch function                     optimum in the unit cube (shifted)
=====================  ===================================  ===================================
``branin``             ``Branin()`` (2-D)                   (pi, 2.275) -> (0.743, 0.352)
``rosenbrock4``        ``Rosenbrock(dim=4)``                0.6 in every coordinate
``shekel4``            ``Shekel()`` (4-D, m = 10)           0.6 in every coordinate
``styblinski_tang5``   ``StyblinskiTang(dim=5)``            ~0.41 in every coordinate
``griewank5``          ``Griewank(dim=5)``                  0.7 in every coordinate
=====================  ===================================  ===================================

The box: BoTorch's default box of each function shifted by -20 % of its range in every
dimension, ``[low - 0.2 (high - low), high - 0.2 (high - low)]``. One rule for all, chosen
because a default box can hold its optimum at or near the centre (Griewank's exactly, Shekel's
and Rosenbrock's 0.1 from it in every coordinate), where a strategy that starts in the middle of
the space is flattered. The shift adds 0.2 to every unit-cube coordinate of the optimum: no
optimum ends within 0.05 of the centre in every coordinate, and one global optimum of each
stays inside (Branin has three; the shift keeps (pi, 2.275) and moves the other two out).

A design is scored for a maximising strategy as ``reward = -f(x)``. The simple regret of a
design is ``f(x) - f*`` (>= 0, 0 at the optimum), computed from the noiseless value (the
functions are noiseless). ``f*`` is ``f`` at BoTorch's listed optimizer inside the box, in float64:
BoTorch's ``optimal_value`` is the same number rounded to about 7 digits (within 2e-6 of it),
too coarse for regret on a log scale (Branin's would never go below 3.6e-7, Shekel's would go
negative). Shekel's listed optimizer is itself rounded, and its true minimum is ~1e-9 lower, so
regret is floored at 0: a design that close to the optimum counts as solved.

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
from optimizer.space import DesignSpace

SHIFT = 0.2  #: the box is BoTorch's default box moved by -SHIFT of its range in every dimension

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
    _problem: Any = field(default=None, init=False, repr=False, compare=False)
    _f_star: float | None = field(default=None, init=False, repr=False, compare=False)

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
        """The shifted box as a design space, parameters ``x1`` .. ``xd``."""
        return DesignSpace.box([f"x{i + 1}" for i in range(self.dim)], self.low, self.high)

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
        """BoTorch's listed global minimisers that lie in the shifted box, shape ``(k, d)``."""
        points = self.problem.optimizers.double().numpy()
        inside = np.all((points >= self.low) & (points <= self.high), axis=1)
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


FUNCTIONS: dict[str, BenchmarkFunction] = {
    f.name: f
    for f in (
        BenchmarkFunction("branin", "Branin"),
        BenchmarkFunction("rosenbrock4", "Rosenbrock", {"dim": 4}),
        BenchmarkFunction("shekel4", "Shekel", {"m": 10}),
        BenchmarkFunction("styblinski_tang5", "StyblinskiTang", {"dim": 5}),
        BenchmarkFunction("griewank5", "Griewank", {"dim": 5}),
    )
}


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
