"""A portfolio of two models that switches by data: BoTorch's GP and the ensemble, whichever predicts better here.

Why: on the broad test-function suite neither model is best everywhere. The GP (``gp``) is far
ahead on low-dimensional many-minima landscapes and on noise; the ensemble with its trust region
(``ensemble``) is far ahead on curved valleys, the constrained problem and some higher-dimensional
ones (README "Results on test functions"). Which kind of landscape a lab's cell is cannot be known
before the run; how well each model has been predicting the trials of this run can.

What happens at each ask:

1. The first 2 d designs are the members' common scrambled Sobol start (both draw it from the
   same seed), asked through the GP.
2. Then the member whose predictions of this run's last ``window`` (8) measured designs were
   closer (mean absolute error, prequential: each prediction made before the reward was known)
   proposes the design, as it would alone, with the pending designs of other cells; the GP
   while fewer than ``window // 2`` have been scored, and on a tie. The other member fits the
   model its own ask would have fitted (:meth:`~optimizer.base.Optimizer.fit_for_ask`: the
   same random stream and data, without optimising its acquisition), and both predict the
   chosen design's reward. Every design asked is therefore the one it was when both members
   proposed at every ask and one proposal was dropped, at the cost of one proposal and one fit.
3. When the reward is told, both members learn it, and each member's prediction of that design
   (made at the ask) is scored against it.

The answer of a run (:meth:`answer`) is that of the member that predicts better now.

A run rebuilt from its trial store (a resume) tells both members every trial, so each is where
it was, but the prediction errors are not in the store: the rebuilt portfolio scores afresh from
its next ask, and asks the GP until ``window // 2`` trials are scored again. Unlike the other
strategies, a resumed portfolio run may therefore ask for other designs than one that never
stopped (it is still sound: every design is recorded before it is built).

Think time is one member's proposal and the other's fit (``python tests/benchmarks/think_time.py``
measures it with 100 observations of 5 parameters; README "Benchmarks"). ``last_ask_info`` says
which member was chosen (``member``), both members' recent errors (``recent_errors``), the
portfolio's own ``think_seconds`` and the chosen member's other info.

Which runs chose the settings: none. ``window`` = 8 and the GP as the default were set before any
measurement (a window of a few trials reacts within a tenth of a 100-trial run; the GP is the
baseline the strategy must not fall behind); the measurements that judge the strategy are the
broad suite's (README), none of which were used to choose anything here.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from optimizer.base import Optimizer
from optimizer.space import DesignSpace
from optimizer.strategies.ensemble import EnsembleBO
from optimizer.strategies.gp import GaussianProcessBO

MEMBERS = ("gp", "ensemble")


class PortfolioBO(Optimizer):
    """The GP or the ensemble, per ask, by which predicted this run's recent trials better (module docstring).

    Options: ``window`` (8), ``gp`` and ``ensemble`` (dicts of the members' own options).
    """

    name = "portfolio"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        window: int = 8,
        gp: dict[str, Any] | None = None,
        ensemble: dict[str, Any] | None = None,
    ) -> None:
        """Both members over ``space`` with the portfolio's seed."""
        super().__init__(space, seed)
        if window < 2:
            raise ValueError(f"portfolio: window must be at least 2, got {window}")
        self.window = int(window)
        self.members: dict[str, Optimizer] = {
            "gp": GaussianProcessBO(space, seed, **(gp or {})),
            "ensemble": EnsembleBO(space, seed, **(ensemble or {})),
        }
        self.n_initial = 2 * space.dim
        self.errors: dict[str, list[float]] = {name: [] for name in MEMBERS}
        self._predicted: dict[str, float] | None = None  # each member's prediction of the design asked

    def recent_errors(self) -> dict[str, float | None]:
        """Each member's mean absolute prediction error over the last ``window`` scored trials (None: none)."""
        return {
            name: float(np.mean(errors[-self.window :])) if errors else None
            for name, errors in self.errors.items()
        }

    def leader(self) -> str:
        """The member whose recent predictions were closer; the GP until enough are scored, and on ties."""
        scored = min(len(errors[-self.window :]) for errors in self.errors.values())
        if scored < self.window // 2:
            return "gp"
        errors = self.recent_errors()
        return "ensemble" if errors["ensemble"] < errors["gp"] else "gp"  # type: ignore[operator]

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        pending = self.pending if len(self.pending) else None
        if self.n_observations < self.n_initial:
            design = self.members["gp"].ask(pending)
            self.last_ask_info = {**self.members["gp"].last_ask_info, "member": "gp"}
            self._predicted = None
            return design
        start = time.perf_counter()
        chosen = self.leader()
        design = self.members[chosen].ask(pending)
        for name in MEMBERS:
            if name != chosen:
                self.members[name].fit_for_ask(pending)
        self._predicted = {name: self._prediction(name, design) for name in MEMBERS}
        self.last_ask_info = {
            **self.members[chosen].last_ask_info,
            "member": chosen,
            "recent_errors": self.recent_errors(),
            "think_seconds": time.perf_counter() - start,
        }
        return design

    def _prediction(self, name: str, design: np.ndarray) -> float:
        """Member ``name``'s predicted reward of ``design`` from the model it fitted for this ask."""
        return float(self.members[name].predict_reward(design.reshape(1, -1))[0])  # type: ignore[attr-defined]

    def _observe(self, z: np.ndarray, reward: float) -> None:
        for member in self.members.values():
            member.tell(z, reward)
        if self._predicted is not None:
            for name, predicted in self._predicted.items():
                self.errors[name].append(abs(predicted - reward))
        self._predicted = None

    def skip_asks(self, count: int) -> None:
        """Skip ``count`` asks here and in the members that asked them (both after the Sobol start)."""
        super().skip_asks(count)
        members = MEMBERS if self.n_observations >= self.n_initial else ("gp",)
        for name in members:
            self.members[name].skip_asks(count)

    def answer(self) -> tuple[np.ndarray, float] | None:
        """The answer of the member that predicts better now (the GP's until enough trials are scored)."""
        return self.members[self.leader()].answer()


__all__ = ["PortfolioBO"]
