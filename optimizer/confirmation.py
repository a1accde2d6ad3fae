"""A confirmation phase: the last trials of a run re-measure its best candidates, and the run answers with the best mean.

Why: on a noisy cell the best single measurement is partly luck (a throw that caught a good
draft). A lab that wants the design most likely to be good can spend the last ``K`` trials of a
run (``paperbot run --confirm K``) measuring again the few designs the strategy thinks best,
and answer with the one whose repeated measurements average highest.

How: :class:`ConfirmationPhase` wraps any strategy. While fewer than ``trials - K`` rewards are
in, it asks the strategy. When the ``(trials - K)``-th reward arrives it fixes its candidates:
the strategy's own answer (:meth:`~optimizer.base.Optimizer.answer`), then the best observed
designs by reward, distinct, ``ceil(K / 2)`` of them at most (so that each is measured about
twice more), and from then on it asks for them in turn. Every reward is still told to the
strategy. Its answer, once the phase has begun, is the candidate with the best mean of all its
measurements (the one before the phase included); before, the strategy's. Everything it decides
follows from the observations told and the asks skipped, so a run rebuilt from its trial store
asks for the same designs as one that never stopped.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from optimizer.base import Optimizer


def check_confirm(trials: int, confirm: int) -> None:
    """ValueError unless ``confirm`` leaves at least one of ``trials`` trials to search with (and is 1 or more)."""
    if confirm < 1:
        raise ValueError(f"confirm must be 1 or more trials, got {confirm}")
    if confirm >= trials:
        raise ValueError(
            f"--confirm {confirm} leaves no trial to search with in a {trials}-trial run "
            f"(at most {trials - 1})"
        )


class ConfirmationPhase:
    """A strategy whose last ``confirm`` trials of ``trials`` re-measure its best candidates.

    It offers the strategy's interface (``ask``, ``tell``, ``skip_asks``, ``answer``, ``best``,
    ``designs``, ``rewards``...); anything else is the wrapped strategy's (``inner``).
    """

    def __init__(self, inner: Optimizer, trials: int, confirm: int) -> None:
        """Wrap ``inner`` for a run of ``trials`` trials whose last ``confirm`` confirm its best."""
        check_confirm(trials, confirm)
        self.inner = inner
        self.trials = int(trials)
        self.confirm = int(confirm)
        self.search_trials = self.trials - self.confirm
        self.candidates: np.ndarray | None = None  #: ``(m, d)``, fixed when the phase begins
        self.last_ask_info: dict[str, Any] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def confirming(self) -> bool:
        """Whether the search is over and the asks re-measure the candidates."""
        return self.candidates is not None

    def ask(self, pending: Any = None) -> np.ndarray:
        """The strategy's design while it searches (told ``pending``, other cells' unmeasured designs); then the candidates in turn.

        Confirming re-measures chosen designs on purpose, so ``pending`` does not change them.
        """
        if self.candidates is None:
            design = self.inner.ask(pending=pending)
            self.last_ask_info = dict(self.inner.last_ask_info)
            return design
        index = self.inner.n_observations - self.search_trials + self.inner.asks_since_tell
        self.inner.skip_asks(1)  # counted as an ask made: a failed confirmation moves to the next
        candidate = int(index % len(self.candidates))
        self.last_ask_info = {"branch": "confirmation", "candidate": candidate, "of": len(self.candidates)}
        return self.candidates[candidate].copy()

    def tell(self, z: np.ndarray, reward: float) -> None:
        """Tell the strategy; the ``(trials - confirm)``-th reward fixes the candidates."""
        self.inner.tell(z, reward)
        if self.candidates is None and self.inner.n_observations >= self.search_trials:
            self.candidates = self._choose_candidates()

    def skip_asks(self, count: int) -> None:
        """As :meth:`Optimizer.skip_asks` (a failed trial's ask, in either phase)."""
        self.inner.skip_asks(count)

    def _choose_candidates(self) -> np.ndarray:
        wanted = max(1, math.ceil(self.confirm / 2))
        chosen: list[np.ndarray] = []
        answer = self.inner.answer()
        if answer is not None:
            chosen.append(np.asarray(answer[0], dtype=float))
        for i in np.argsort(-self.inner.rewards, kind="stable"):
            if len(chosen) >= wanted:
                break
            design = self.inner.designs[i]
            if not any(np.array_equal(design, c) for c in chosen):
                chosen.append(design.copy())
        return np.array(chosen[:wanted])

    def measurements(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each candidate and every reward measured for it (none before the phase begins)."""
        if self.candidates is None:
            return []
        designs, rewards = self.inner.designs, self.inner.rewards
        return [(c.copy(), rewards[np.all(designs == c, axis=1)]) for c in self.candidates]

    def answer(self) -> tuple[np.ndarray, float] | None:
        """The candidate with the best mean of its measurements, and that mean; before the phase, the strategy's."""
        if self.candidates is None:
            return self.inner.answer()
        means = [(float(r.mean()), i) for i, (_, r) in enumerate(self.measurements()) if len(r)]
        best_mean, i = max(means, key=lambda m: (m[0], -m[1]))
        return self.candidates[i].copy(), best_mean

    def best(self) -> tuple[np.ndarray, float] | None:
        """The best single observation (the paper's answer), as the strategy has it."""
        return self.inner.best()

    @property
    def designs(self) -> np.ndarray:
        """Told designs, ``(n, d)``."""
        return self.inner.designs

    @property
    def rewards(self) -> np.ndarray:
        """Told rewards, ``(n,)``."""
        return self.inner.rewards

    @property
    def n_observations(self) -> int:
        """How many rewards have been told."""
        return self.inner.n_observations


__all__ = ["ConfirmationPhase", "check_confirm"]
