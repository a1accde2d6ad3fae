"""The optimizer interface every strategy implements: ``ask`` for a design, ``tell`` its reward.

Maximisation; designs are numpy arrays in the space's own units. The rules that keep a run
sound live here, once, for every strategy:

- ``ask`` returns a design that :meth:`~optimizer.spaces.design_space.DesignSpace.validate` accepts (a
  strategy's raw proposal is projected onto the feasible set first);
- ``tell`` refuses a non-finite reward, a design of the wrong shape or outside the space, with a
  clear error, and leaves the optimizer's state unchanged when it refuses;
- the random draws of the ``k``-th ask after ``n`` observations come from a stream derived from
  ``(seed, n, k)``, so a run resumed from its trial store asks for the same designs as a run
  that never stopped;
- ``ask(pending=...)`` takes the designs other cells of the same study have been given and not
  yet measured, so that several cells do not build the same design. They are checked like told
  designs before anything changes, and a strategy sees them as :attr:`Optimizer.pending` while
  it proposes (not as observations; the random stream of the ask does not depend on them). With
  no pending designs every strategy asks for exactly what it asked for before pending existed.
- two designs nearer than a strategy's :attr:`Optimizer.same_design_distance` (unit cube) are the
  same design to it: a cell of a study whose design repeats one another cell is building asks
  again with that one pending (:meth:`Optimizer.repeats`, checked in the proposal's own store
  transaction); after :data:`MAX_PROPOSAL_ASKS` asks that all repeat one, the design is a uniform
  draw apart from every pending one (:meth:`Optimizer.random_design_apart`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from optimizer.spaces.design_space import DesignError, DesignSpace

SAME_DESIGN_DISTANCE = 0.02
"""Designs nearer than this in the unit cube are one design to the model-based strategies: about
the spacing of one cell's own later designs on airplane5 (0.019-0.026 for ``gp``, printed by
tests/benchmarks/study_cells.py), below which a second cell would only measure the first's again."""

MAX_PROPOSAL_ASKS = 3
"""How many asks a proposal makes before it takes a uniform draw apart from the pending designs."""

RANDOM_APART_DRAWS = 1000
"""Uniform draws :meth:`Optimizer.random_design_apart` tries before it takes the farthest one."""


class Optimizer(ABC):
    """Base class of strategies; subclasses implement :meth:`_propose` and may override :meth:`_observe`."""

    name: str = "base"
    same_design_distance: float = SAME_DESIGN_DISTANCE
    """Designs nearer than this (unit cube) are the same design to this strategy (0: never the same)."""

    def __init__(self, space: DesignSpace, seed: int = 0) -> None:
        """A strategy over ``space`` with random draws derived from ``seed``."""
        self.space = space
        self.seed = int(seed)
        self._designs: list[np.ndarray] = []
        self._rewards: list[float] = []
        self._asks_since_tell = 0
        self.last_ask_info: dict[str, Any] = {}
        self._pending = _read_only(np.empty((0, space.dim)))

    # -- public API -----------------------------------------------------------------------------

    def ask(self, pending: ArrayLike | Sequence[Mapping[str, float]] | None = None) -> np.ndarray:
        """The next design to build, feasible and in the space's units, shape ``(d,)``.

        ``pending``: designs ``(k, d)`` in the space's units (or a sequence of designs, arrays or
        ``{name: value}`` mappings) that other cells are building and have not told yet; None or
        empty for none. Each strategy's docstring says what it does with them (the model-based
        ones steer away from them; the others ignore them). A bad pending design raises
        ValueError (:class:`DesignError` for one outside the space) before the ask counts, so a
        refused ask changes nothing.
        """
        designs = self._checked_pending(pending)
        rng = self._ask_stream()
        self._asks_since_tell += 1
        self.last_ask_info = {}
        self._pending = designs
        try:
            raw = np.asarray(self._propose(rng), dtype=float).reshape(self.space.dim)
        finally:
            self._pending = _read_only(np.empty((0, self.space.dim)))
        return self.space.validate(self.space.project(raw))

    def fit_for_ask(self, pending: ArrayLike | Sequence[Mapping[str, float]] | None = None) -> None:
        """Fit the model that the next :meth:`ask` would fit, and count that ask as made, proposing nothing.

        For a portfolio that asks one of its members and has the others predict that member's
        design (:mod:`optimizer.strategies.portfolio`): each model is fitted from the random
        stream and the pending designs its own ask would have used, so its predictions, and
        every later design of the strategy, are those of a run in which it asked, at the cost
        of the fit alone (not of the acquisition's optimisation). A strategy without a model to
        fit (the default :meth:`_fit`) only counts the ask. ``last_ask_info`` is left as it was.
        """
        designs = self._checked_pending(pending)
        rng = self._ask_stream()
        self._asks_since_tell += 1
        self._pending = designs
        try:
            self._fit(rng)
        finally:
            self._pending = _read_only(np.empty((0, self.space.dim)))

    def repeats(self, design: ArrayLike, others: ArrayLike) -> tuple[int, float] | None:
        """The nearest of ``others`` (designs ``(k, d)``, space units) that ``design`` repeats, and how near.

        Returns ``(index, distance)`` (distance in the unit cube) for the nearest design closer
        than :attr:`same_design_distance`, or None when ``design`` repeats none of them.
        """
        others = np.asarray(others, dtype=float).reshape(-1, self.space.dim)
        if self.same_design_distance <= 0.0 or not len(others):
            return None
        unit = self.space.to_unit(np.asarray(design, dtype=float).reshape(self.space.dim))
        distances = np.linalg.norm(self.space.to_unit(others) - unit, axis=1)
        nearest = int(np.argmin(distances))
        return (
            (nearest, float(distances[nearest])) if distances[nearest] < self.same_design_distance else None
        )

    def random_design_apart(self, pending: ArrayLike) -> np.ndarray:
        """A uniform feasible draw that repeats none of ``pending``; counted as an ask.

        What a proposal takes once :data:`MAX_PROPOSAL_ASKS` asks all repeated a design another
        cell is building. The draws come from the ask's own stream, so the design is reproducible
        from ``(seed, n, k)`` and the pending designs; if none of :data:`RANDOM_APART_DRAWS` draws
        is apart from them all (a space crowded with pending designs), the farthest is taken.
        """
        designs = self._checked_pending(pending)
        rng = self._ask_stream()
        self._asks_since_tell += 1
        unit_pending = self.space.to_unit(designs) if len(designs) else np.empty((0, self.space.dim))
        farthest, farthest_distance = None, -1.0
        for _ in range(RANDOM_APART_DRAWS):
            draw = self.space.validate(self.space.project(np.asarray(self.space.sample(rng), dtype=float)))
            if not len(unit_pending):
                farthest = draw
                break
            distance = float(np.min(np.linalg.norm(unit_pending - self.space.to_unit(draw), axis=1)))
            if distance > farthest_distance:
                farthest, farthest_distance = draw, distance
            if distance >= self.same_design_distance:
                break
        assert farthest is not None
        self.last_ask_info = {
            "branch": "random",
            "reason": f"{MAX_PROPOSAL_ASKS} asks each repeated a design another cell is building",
        }
        return farthest

    def tell(self, z: np.ndarray, reward: float) -> None:
        """Record that design ``z`` earned ``reward``; raises ValueError on bad input, changing nothing."""
        if isinstance(reward, bool) or not isinstance(reward, (int, float, np.floating, np.integer)):
            raise ValueError(f"reward must be a number, got {type(reward).__name__}")
        if not math.isfinite(float(reward)):
            raise ValueError(f"reward must be finite, got {reward}")
        design = self.space.validate(np.asarray(z, dtype=float))
        self._designs.append(design.copy())
        self._rewards.append(float(reward))
        self._asks_since_tell = 0
        try:
            self._observe(design, float(reward))
        except Exception:
            self._designs.pop()
            self._rewards.pop()
            raise

    def recall_ask(self, design: np.ndarray, info: Mapping[str, Any]) -> None:  # noqa: B027 - optional hook
        """Take back what the ask of ``design`` reported (its ``last_ask_info`` as the trial store kept it).

        A run rebuilt from its store calls this for each of its own completed trials just before
        telling it. Most strategies' state follows from the told data alone, and the default
        ignores it; a strategy whose choices depend on what its asks said (the portfolio's
        members' predictions, scored against the rewards) restores that here, so that a resumed
        run asks what an uninterrupted one would have.
        """

    def skip_asks(self, count: int) -> None:
        """Account for ``count`` asks made since the last tell whose designs were never told.

        A trial that failed was asked for but never told; a run rebuilt from its store calls this
        with the number of failed trials after the last completed one (and one more for a trial
        a stop caught in progress, whose design it re-runs), so its next ask draws from
        the stream an uninterrupted run would have used (and does not repeat a failed design).
        """
        if count < 0:
            raise ValueError(f"count must be 0 or more, got {count}")
        self._asks_since_tell += int(count)

    @property
    def asks_since_tell(self) -> int:
        """Asks made (and asks skipped) since the last tell: which ask of this round comes next."""
        return self._asks_since_tell

    @property
    def pending(self) -> np.ndarray:
        """The pending designs of the ask in progress, ``(k, d)``, read-only; empty outside an ask.

        Set by :meth:`ask` for the duration of :meth:`_propose` (whose signature predates it),
        cleared afterwards, also when the proposal raises, so no ask sees another's pending.
        """
        return self._pending

    @property
    def designs(self) -> np.ndarray:
        """Told designs, shape ``(n, d)``."""
        return np.array(self._designs).reshape(-1, self.space.dim)

    @property
    def rewards(self) -> np.ndarray:
        """Told rewards, shape ``(n,)``."""
        return np.array(self._rewards, dtype=float)

    @property
    def n_observations(self) -> int:
        """How many rewards have been told."""
        return len(self._rewards)

    def best(self) -> tuple[np.ndarray, float] | None:
        """The best observed design and its reward (the paper's answer of a run), or None."""
        if not self._rewards:
            return None
        i = int(np.argmax(self._rewards))
        return self._designs[i].copy(), self._rewards[i]

    def answer(self) -> tuple[np.ndarray, float] | None:
        """The design this strategy would answer with now, and the reward it expects of it (None before any tell).

        The paper's rule, and the default: the best observed design and its observed reward. A
        model-based strategy may answer instead with the observed design its model predicts
        best, since on a noisy cell the best observation is partly a lucky one.
        """
        return self.best()

    def _checked_pending(self, pending: ArrayLike | Sequence[Mapping[str, float]] | None) -> np.ndarray:
        """``pending`` as a read-only float array ``(k, d)`` of valid designs; ValueError naming what is wrong.

        Checked as :meth:`tell` checks a design (shape, then :meth:`DesignSpace.validate`), with
        the index of the offending design, so a caller can tell which cell's design was bad.
        """
        dim = self.space.dim
        if pending is None:
            return _read_only(np.empty((0, dim)))
        if isinstance(pending, (str, bytes, Mapping)):
            raise ValueError(
                f"pending must be a sequence of designs, shape (k, {dim}), got a {type(pending).__name__}"
                + ("; wrap a single design in a list" if isinstance(pending, Mapping) else "")
            )
        items: Any = pending
        if not isinstance(pending, np.ndarray):
            try:
                items = list(pending)
            except TypeError:
                items = pending  # a number: refused below by its shape
        if isinstance(items, list) and any(isinstance(item, Mapping) for item in items):
            rows = []
            for i, item in enumerate(items):
                if not isinstance(item, Mapping):
                    raise ValueError(f"pending design {i}: mix of mappings and arrays; use one kind")
                try:
                    rows.append(self.space.from_mapping(item))
                except DesignError as error:
                    raise DesignError(f"pending design {i}: {error}") from error
            array = np.array(rows, dtype=float).reshape(-1, dim)
        else:
            try:
                array = np.array(items, dtype=float)
            except (TypeError, ValueError) as error:
                raise ValueError(f"pending must be numbers of shape (k, {dim}): {error}") from error
            if array.size == 0 and array.shape in ((0,), (0, dim)):
                return _read_only(np.empty((0, dim)))
            if array.ndim != 2 or array.shape[1] != dim:
                raise ValueError(
                    f"pending has shape {array.shape}, expected (k, {dim}) for {list(self.space.names)}"
                    + ("; wrap a single design in a list" if array.shape == (dim,) else "")
                )
        for i, design in enumerate(array):
            try:
                self.space.validate(design)
            except DesignError as error:
                raise DesignError(f"pending design {i}: {error}") from error
        return _read_only(array)

    # -- for subclasses -------------------------------------------------------------------------

    @abstractmethod
    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        """Propose a design (it will be projected and validated by :meth:`ask`)."""

    def _fit(self, rng: np.random.Generator) -> None:  # noqa: B027 - optional hook
        """Fit what :meth:`_propose` would fit from ``rng``, and stop there (default: nothing to fit).

        A model-based strategy draws from ``rng`` exactly as its :meth:`_propose` does up to its
        fit, so that :meth:`fit_for_ask` leaves it where an ask would have.
        """

    def _observe(self, z: np.ndarray, reward: float) -> None:  # noqa: B027 - optional hook
        """React to a new observation (default: nothing beyond storing it)."""

    def _ask_stream(self) -> np.random.Generator:
        """The random stream of the next ask: derived from ``(seed, observations, asks since the last tell)``."""
        return np.random.default_rng([self.seed, len(self._rewards), self._asks_since_tell])


def _read_only(array: np.ndarray) -> np.ndarray:
    """``array`` marked read-only, so that a strategy cannot change the caller's pending designs."""
    array.setflags(write=False)
    return array


__all__ = ["DesignError", "Optimizer"]
