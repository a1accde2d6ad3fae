"""Strategies by name: ``make_optimizer("random", space, seed=0)``.

``paperbot`` (the paper's method, the default), ``random``, ``grid`` and ``snes`` are the
paper's; ``ensemble`` and ``gp`` are additions. ``snes`` and ``gp`` need the optional ``baselines`` extra
(EvoTorch, BoTorch); their modules are imported only when asked for, and a missing library
raises :class:`MissingDependencyError` saying what to install.
"""

from __future__ import annotations

import importlib
import inspect
import json
from collections.abc import Callable, Iterable
from typing import Any

from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace
from optimizer.strategies.fixed import FixedDesign
from optimizer.strategies.grid import GridSearch
from optimizer.strategies.random_search import RandomSearch

INSTALL_HINT = "pip install 'paperbot[baselines]'"


class MissingDependencyError(ImportError):
    """A strategy's optional library is not installed."""


def _lazy(module: str, attribute: str, libraries: dict[str, str]) -> Callable[..., Optimizer]:
    """A factory that imports ``module`` on first use; ``libraries`` maps import names to PyPI names.

    The factory's ``load()`` gives the class itself (imported then), for :func:`strategy_options`.
    """

    def load() -> type[Optimizer]:
        try:
            return getattr(importlib.import_module(module), attribute)
        except ImportError as error:
            missing = (error.name or "").split(".")[0]
            if missing not in libraries:
                raise
            strategy = module.rsplit(".", 1)[-1]
            raise MissingDependencyError(
                f"optimizer {strategy!r} needs {libraries[missing]}, which is not installed: "
                f"{INSTALL_HINT} (or pip install {' '.join(sorted(set(libraries.values())))})"
            ) from error

    def factory(space: DesignSpace, seed: int = 0, **options: Any) -> Optimizer:
        return load()(space, seed=seed, **options)

    factory.__name__ = f"make_{attribute}"
    factory.__doc__ = f"Build ``{module}.{attribute}`` (imported on first use)."
    factory.load = load  # type: ignore[attr-defined]
    return factory


STRATEGIES: dict[str, Callable[..., Optimizer]] = {
    # imported on first use: torch is loaded only when a run needs the surrogate
    "paperbot": _lazy("optimizer.strategies.paperbot", "PaperBot", {}),
    # beyond the paper: uncertainty from an ensemble of small networks (no optional library)
    "ensemble": _lazy("optimizer.strategies.ensemble", "EnsembleBO", {}),
    "random": RandomSearch,
    "grid": GridSearch,
    "snes": _lazy("optimizer.strategies.snes", "SNES", {"evotorch": "evotorch"}),
    "fixed": FixedDesign,
    "gp": _lazy(
        "optimizer.strategies.gp",
        "GaussianProcessBO",
        {"botorch": "botorch", "gpytorch": "botorch", "linear_operator": "botorch"},
    ),
    "gp_noisy": _lazy(
        "optimizer.strategies.gp",
        "NoisyGaussianProcessBO",
        {"botorch": "botorch", "gpytorch": "botorch", "linear_operator": "botorch"},
    ),
    # the GP or the ensemble, per ask, by which has been predicting this run's trials better
    "portfolio": _lazy(
        "optimizer.strategies.portfolio",
        "PortfolioBO",
        {"botorch": "botorch", "gpytorch": "botorch", "linear_operator": "botorch"},
    ),
}


def _factory(name: str) -> Callable[..., Optimizer]:
    """The factory of strategy ``name``; ValueError listing the known names for an unknown one."""
    factory = STRATEGIES.get(name)
    if factory is None:
        raise ValueError(f"unknown optimizer {name!r}; available: {', '.join(STRATEGIES)}")
    return factory


def make_optimizer(name: str, space: DesignSpace, seed: int = 0, **options: Any) -> Optimizer:
    """Build the strategy called ``name`` over ``space``.

    Unknown names, and options the strategy does not have, raise ValueError listing the known
    ones; a bad value of a known option raises the strategy's own ValueError.
    """
    factory = _factory(name)
    known = strategy_options(name) if options else None  # nothing to check without options
    unknown = sorted(set(options) - set(known)) if known is not None else []
    if unknown:
        raise ValueError(
            f"optimizer {name!r} has no option {', '.join(map(repr, unknown))}; "
            f"its options: {', '.join(known) if known else 'none'}"
        )
    return factory(space, seed=seed, **options)


def strategy_options(name: str) -> list[str] | None:
    """The options of strategy ``name`` (its constructor's arguments after the space and the seed); None: any.

    Importing a lazy strategy's module to read them may raise :class:`MissingDependencyError`.
    """
    factory = _factory(name)
    cls = factory.load() if hasattr(factory, "load") else factory
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]  # without self
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return None
    return [p.name for p in parameters if p.name not in ("space", "seed") and p.kind is not p.VAR_POSITIONAL]


def parse_option(item: str) -> tuple[str, Any]:
    """One strategy option written ``KEY=VALUE``: VALUE read as JSON, or else kept as text.

    JSON first, so that ``patience=20`` is a number, ``patience=null`` None and
    ``gp={"num_restarts": 4}`` a dict; what is not JSON (``explore_when_stalled=thompson``) is the
    text itself. ValueError for an item without ``=`` or whose KEY is not a name.
    """
    key, equals, text = item.partition("=")
    key = key.strip()
    if not equals or not key.isidentifier():
        raise ValueError(f"{item!r}: expected KEY=VALUE, e.g. patience=20")
    try:
        return key, json.loads(text)
    except json.JSONDecodeError:
        return key, text


def parse_strategy_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """A strategy with options in one word, ``NAME`` or ``NAME:KEY=VALUE:KEY=VALUE``: the name and the options.

    Why: a benchmark compares variants of one strategy side by side, and its records are keyed
    by this word (``portfolio:explore_when_stalled=thompson``). Values cannot contain ``:``
    (so no JSON objects: give a member's options through the Python API); the options are
    checked when the strategy is built (:func:`make_strategy`).
    """
    name, *items = spec.split(":")
    return name.strip(), parse_options(items, f"strategy {spec!r}: option")


def parse_options(items: Iterable[str], where: str) -> dict[str, Any]:
    """``KEY=VALUE`` items (:func:`parse_option`) as a dict; ValueError naming ``where`` for a bad or repeated one."""
    options: dict[str, Any] = {}
    for item in items:
        try:
            key, value = parse_option(item)
        except ValueError as exc:
            raise ValueError(f"{where} {exc}") from None
        if key in options:
            raise ValueError(f"{where} {key}: given twice")
        options[key] = value
    return options


def make_strategy(spec: str, space: DesignSpace, seed: int = 0) -> Optimizer:
    """:func:`make_optimizer` from a strategy spec (:func:`parse_strategy_spec`)."""
    name, options = parse_strategy_spec(spec)
    return make_optimizer(name, space, seed=seed, **options)


def available_strategies() -> list[str]:
    """Names accepted by :func:`make_optimizer`: the paper's method first, then the baselines."""
    return list(STRATEGIES)
