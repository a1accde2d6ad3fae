"""A portfolio of two models that switches by data: BoTorch's GP and the ensemble, whichever predicts better here.

Why: on the broad test-function suite neither model is best everywhere. The GP (``gp``) is far
ahead on low-dimensional many-minima landscapes and on noise; the ensemble with its trust region
(``ensemble``) is far ahead on curved valleys, the constrained problem and some higher-dimensional
ones (README "Results on test functions"). Which kind of landscape a lab's cell is cannot be known
before the run; how well each model has been predicting the trials of this run can.

What happens at each ask:

1. The first 2 d designs are the members' common scrambled Sobol start (both draw it from the
   same seed), asked through the GP.
2. Then the member that has been predicting this run better proposes the design, as it would
   alone, with the pending designs of other cells, and the other member fits the model its own
   ask would have fitted (:meth:`~optimizer.base.Optimizer.fit_for_ask`: the same random stream
   and data, without optimising its acquisition); both predict the chosen design's reward. Every
   design asked is therefore the one it was when both members proposed at every ask and one
   proposal was dropped, at the cost of one proposal and one fit. Who proposes (:meth:`leader`):

   - the GP, the baseline the strategy must not fall behind, unless the evidence says otherwise:
     while fewer than ``window // 2`` trials are scored, and whenever the ensemble's advantage is
     not clear. Over the last ``window`` (8) scored trials (prequential: each prediction made
     before the reward was known) the differences of the two members' absolute errors, GP's
     minus the ensemble's, are paired by trial; the ensemble leads only when their mean exceeds
     ``margin`` (1) standard errors of that mean. On a noisy problem both errors are mostly the
     noise of the reward, the differences scatter around zero and the GP keeps the ask; where
     the ensemble models the landscape better (curved valleys, bowls) its errors are smaller
     trial after trial and it leads;
   - the GP, on every other ask, while the ensemble leads but the run's best reward has not
     improved for ``patience`` (10) trials (a stall): a trust region that has settled in a poor
     basin predicts its own neighbourhood well and would otherwise keep the lead, while the
     GP's global search looks elsewhere (a new best ends it);
   - with ``explore_when_stalled`` (default None: not at all), a stall's asks go by turns to the
     GP, the member the first rule chose, and an exploring design, whichever member leads:
     ``"thompson"``, the best of 1024 scrambled Sobol designs under one draw from the GP's
     posterior (:meth:`~optimizer.strategies.gp.GaussianProcessBO.thompson_design`; both members
     fit and predict it as for a member's proposal and are scored on it; other cells' pending
     designs are not steered away from, each cell's draw is its own), or ``"random"``, a
     uniformly random feasible design (nothing fitted, nothing scored). Why: a model that has
     settled in a poor basin keeps proposing there whichever model it is; a Thompson draw goes
     where the GP cannot rule out something better, near the best designs where the GP is sure
     of them and into the regions it has not seen where it is not. Measured on the simulated
     cell (README "Results on the simulated cell"): on the gripper, where most designs grip
     nothing and runs that settled early on a middling design did not leave it, it lifts the
     answer; on airplane5, whose noise makes a run "stall" after a lucky throw, it costs.

   ``margin=0, patience=None`` is the rule of the first version (whoever's mean error was lower).
3. When the reward is told, both members learn it, and each member's prediction of that design
   (made at the ask) is scored against it.

The answer of a run (:meth:`answer`) is that of the member that predicts better now (the first
rule above, without the stall).

Each ask's info (``last_ask_info["predicted"]``, both members' predictions of the design asked)
is what the trial store records with the trial's proposal, and a run rebuilt from its store (a
resume) gives it back through :meth:`recall_ask` before telling each of its own completed trials:
the rebuilt portfolio has the same prediction errors, so it asks what a run that never stopped
would have. A trial's predictions are scored only when that design is the one told, so rewards
of other cells' trials (in a study) never score this cell's predictions.

Think time is one member's proposal and the other's fit, or both fits and a Thompson draw
(``python tests/benchmarks/think_time.py`` measures each with 100 observations of 5 parameters;
README "Benchmarks"). ``last_ask_info`` says
which member was chosen (``member``), both members' recent errors (``recent_errors``), the
portfolio's own ``think_seconds`` and the chosen member's other info.

Which runs chose the settings: none. ``window`` = 8 and the GP as the default were set before any
measurement (a window of a few trials reacts within a tenth of a 100-trial run; the GP is the
baseline the strategy must not fall behind). ``margin`` = 1 standard error and ``patience`` = 10
trials (a tenth of a 100-trial run, about twice the ensemble's own trust-region failure count)
were set before measuring them, from what the 3-seed suite had shown of the first version
(``paperbot bench --suite functions --optimizers random,gp,ensemble,portfolio --seeds 3 --trials
100``: its losses to the GP were noisy Levy-4, where the lead switched with the noise, and
Shekel-4, where the ensemble held a poor basin), not tuned on any problem's score. The exploring
asks (one in three of a stall; Thompson draws over 1024 candidates) were set before any
measurement of them, from the simulated cell's gripper, which is not in the suite (``paperbot
bench --optimizers portfolio --spaces gripper4 --seeds 10 --trials 100``: the runs that settled
early in a poor basin never left it), and measured on the gripper and airplane5 with both
explorers; the Thompson explorer then on all 21 problems (``paperbot bench --suite functions
--optimizers random,gp,portfolio,portfolio:explore_when_stalled=thompson --seeds 10 --trials 100``),
by a rule written when 4 problems' runs were in: it was not made the default because its worst
ratio to the GP at 60 evaluations (noisy Levy-4, 2.9x) is larger than the portfolio's without it
(1.3x), and it is at least as good as the GP on 17 of 21 problems where without it 20 and 19 are.
The default is judged on all 21 problems by ``paperbot bench --suite functions --optimizers
random,gp,portfolio --seeds 10 --trials 100`` (README "Results on test functions").
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace
from optimizer.strategies.ensemble import EnsembleBO
from optimizer.strategies.gp import GaussianProcessBO

MEMBERS = ("gp", "ensemble")
#: What a stall's exploring ask proposes: nothing (no exploring asks), a uniformly random feasible
#: design, or the best of Sobol designs under a draw from the GP's posterior (module docstring).
EXPLORERS = (None, "random", "thompson")


class PortfolioBO(Optimizer):
    """The GP or the ensemble, per ask, by which predicted this run's recent trials better (module docstring).

    Options: ``window`` (8), ``margin`` (1.0, standard errors), ``patience`` (10 trials; None: never
    stalled), ``explore_when_stalled`` (None, ``"thompson"`` or ``"random"``: what every third ask
    of a stall proposes, module docstring), ``gp`` and ``ensemble`` (dicts of the members' own options).
    """

    name = "portfolio"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        window: int = 8,
        margin: float = 1.0,
        patience: int | None = 10,
        explore_when_stalled: str | None = None,
        gp: dict[str, Any] | None = None,
        ensemble: dict[str, Any] | None = None,
    ) -> None:
        """Both members over ``space`` with the portfolio's seed."""
        super().__init__(space, seed)
        if window < 2:
            raise ValueError(f"portfolio: window must be at least 2, got {window}")
        if not margin >= 0:
            raise ValueError(f"portfolio: margin must be >= 0 standard errors, got {margin}")
        if patience is not None and patience < 1:
            raise ValueError(f"portfolio: patience must be at least 1 trial (or None), got {patience}")
        self.window = int(window)
        self.margin = float(margin)
        self.patience = None if patience is None else int(patience)
        if explore_when_stalled not in EXPLORERS:
            raise ValueError(
                f"portfolio: explore_when_stalled must be one of {', '.join(map(str, EXPLORERS))}, "
                f"got {explore_when_stalled!r}"
            )
        self.explore_when_stalled = explore_when_stalled
        self.members: dict[str, Optimizer] = {
            "gp": GaussianProcessBO(space, seed, **(gp or {})),
            "ensemble": EnsembleBO(space, seed, **(ensemble or {})),
        }
        self.n_initial = 2 * space.dim
        self.errors: dict[str, list[float]] = {name: [] for name in MEMBERS}
        self._predicted: dict[str, float] | None = None  # each member's prediction of the design asked
        self._predicted_design: np.ndarray | None = None  # that design

    def recent_errors(self) -> dict[str, float | None]:
        """Each member's mean absolute prediction error over the last ``window`` scored trials (None: none)."""
        return {
            name: float(np.mean(errors[-self.window :])) if errors else None
            for name, errors in self.errors.items()
        }

    def more_accurate(self) -> str:
        """The member whose recent predictions were clearly closer (module docstring); the GP unless the ensemble's were."""
        gp_errors = np.asarray(self.errors["gp"][-self.window :], dtype=float)
        ensemble_errors = np.asarray(self.errors["ensemble"][-self.window :], dtype=float)
        scored = min(len(gp_errors), len(ensemble_errors))
        if scored < self.window // 2:
            return "gp"
        differences = gp_errors[-scored:] - ensemble_errors[-scored:]  # > 0: the ensemble was closer
        with np.errstate(invalid="ignore"):  # inf - inf: both infinite on one trial
            mean = float(np.mean(differences))
        if not np.all(np.isfinite(differences)):
            # an infinite error (a prediction of -inf) loses; both infinite on one trial: no evidence
            return "ensemble" if mean == np.inf else "gp"
        standard_error = float(np.std(differences, ddof=1)) / np.sqrt(scored) if scored > 1 else 0.0
        return "ensemble" if mean > 0 and mean > self.margin * standard_error else "gp"

    def trials_since_improvement(self) -> int:
        """How many trials have been told since the run's best reward last rose (0 with none told)."""
        rewards = self.rewards
        if len(rewards) == 0:
            return 0
        return len(rewards) - 1 - int(np.argmax(rewards))

    def leader(self) -> str:
        """Who proposes the next design: :meth:`more_accurate`, or by turns while the run is stalled (module docstring).

        ``"gp"``, ``"ensemble"``, or (``explore_when_stalled``) ``"random"`` or ``"thompson"``.
        """
        chosen = self.more_accurate()
        if self.patience is None:
            return chosen
        stalled_for = self.trials_since_improvement() - self.patience
        if stalled_for < 0:
            return chosen
        if self.explore_when_stalled is None:
            return "gp" if stalled_for % 2 == 0 else chosen
        return ("gp", chosen, self.explore_when_stalled)[stalled_for % 3]

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        pending = self.pending if len(self.pending) else None
        if self.n_observations < self.n_initial:
            design = self.members["gp"].ask(pending)
            self.last_ask_info = {**self.members["gp"].last_ask_info, "member": "gp"}
            self._predicted = self._predicted_design = None
            return design
        start = time.perf_counter()
        chosen = self.leader()
        if chosen == "random":
            return self._random_design(rng, start)
        if chosen == "thompson":
            for member in self.members.values():
                member.fit_for_ask(pending)
            design = self.members["gp"].thompson_design(rng)  # type: ignore[attr-defined]
        else:
            design = self.members[chosen].ask(pending)
            for name in MEMBERS:
                if name != chosen:
                    self.members[name].fit_for_ask(pending)
        self._predicted = {name: self._prediction(name, design) for name in MEMBERS}
        self._predicted_design = np.array(design, dtype=float)
        own_info = self.members[chosen].last_ask_info if chosen in self.members else {}
        self.last_ask_info = {**own_info, **self._ask_info(chosen, start), "predicted": dict(self._predicted)}
        return design

    def _ask_info(self, chosen: str, start: float) -> dict[str, Any]:
        """What every ask after the Sobol start reports: who proposed, the recent errors, the stall, the think time."""
        return {
            "member": chosen,
            "recent_errors": self.recent_errors(),
            "trials_since_improvement": self.trials_since_improvement(),
            "think_seconds": time.perf_counter() - start,
        }

    def _random_design(self, rng: np.random.Generator, start: float) -> np.ndarray:
        """A uniformly random feasible design from this ask's stream; each member counts the ask as made.

        Neither member fits or predicts (nothing is scored at its tell): the ask costs nothing.
        Counting it in the members keeps their random streams where a rebuilt run's are
        (:meth:`skip_asks` gives every skipped ask to both).
        """
        design = self.space.sample(rng)
        for member in self.members.values():
            member.skip_asks(1)
        self._predicted = self._predicted_design = None
        self.last_ask_info = self._ask_info("random", start)
        return design

    def _prediction(self, name: str, design: np.ndarray) -> float:
        """Member ``name``'s predicted reward of ``design`` from the model it fitted for this ask."""
        return float(self.members[name].predict_reward(design.reshape(1, -1))[0])  # type: ignore[attr-defined]

    def _observe(self, z: np.ndarray, reward: float) -> None:
        for member in self.members.values():
            member.tell(z, reward)
        if self._predicted is not None and np.array_equal(z, self._predicted_design):
            for name, predicted in self._predicted.items():
                self.errors[name].append(abs(predicted - reward))
            self._predicted = self._predicted_design = None

    def recall_ask(self, design: np.ndarray, info: Mapping[str, Any]) -> None:
        """Restore both members' predictions of ``design`` that its ask recorded (``info["predicted"]``), to score at its tell."""
        predicted = info.get("predicted")
        if isinstance(predicted, Mapping) and all(name in predicted for name in MEMBERS):
            self._predicted = {name: float(predicted[name]) for name in MEMBERS}
            self._predicted_design = np.array(design, dtype=float)

    def skip_asks(self, count: int) -> None:
        """Skip ``count`` asks here and in the members that asked them (both after the Sobol start)."""
        super().skip_asks(count)
        members = MEMBERS if self.n_observations >= self.n_initial else ("gp",)
        for name in members:
            self.members[name].skip_asks(count)

    def answer(self) -> tuple[np.ndarray, float] | None:
        """The answer of the member that predicts better now (the GP's until enough trials are scored)."""
        return self.members[self.more_accurate()].answer()


__all__ = ["PortfolioBO"]
