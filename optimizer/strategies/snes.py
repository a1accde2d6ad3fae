"""SNES through EvoTorch, the paper's evolutionary baseline, driven one trial at a time.

What: separable natural evolution strategies (Schaul, Glasmachers and Schmidhuber 2011) with
EvoTorch's own search distribution for SNES (``evotorch.distributions.ExpSeparableGaussian``,
the ``DISTRIBUTION_TYPE`` of ``evotorch.algorithms.SNES``) and its gradient and update rules
(``compute_gradients`` with "nes" fitness shaping, ``update_parameters``). EvoTorch's
``SNES.step()`` samples and evaluates a whole population in one call, which a robot cell that
builds one design per trial cannot do, so this class drives the distribution in ask/tell style:
a generation's population is sampled once, handed out one design per ask, and the distribution
is updated when all of its rewards have been told.

Settings, and where they come from:

- population 5, and the paper's 100-trial budget is 20 generations of it ("We ran the algorithm
  with a population size of 5 for 20 iterations"); asked for more, the strategy keeps going.
- learning rates are EvoTorch's SNES defaults: 1.0 for the centre and
  ``0.2 * (3 + ln d) / sqrt(d)`` for the standard deviation.
- the search runs in unit-cube coordinates (``space.to_unit``); the centre starts at the box
  centre and the standard deviation at ``stdev_init`` = 0.25 of each parameter's range (the
  paper does not say; with 0.25 about 95 % of first-generation values fall inside the range).
- samples outside the feasible set are projected (``space.project``) before they are built;
  the distribution's gradient uses the samples as drawn, with the reward of their projection,
  so the estimator sees draws from the distribution it updates.
- the k-th population is drawn from a generator seeded by (seed, k); with the rewards told so
  far that fixes every design, so the same seed and observations give the same asks, and a run
  rebuilt from its trial store continues the same search.
- pending designs (``ask(pending=...)``, other cells' unmeasured ones) are accepted and
  ignored: a generation's population is the schedule, handed out member by member, and steering
  away from pending designs would bias the distribution's gradient estimate.
- a told design is matched to the first not-yet-told member of the current population whose
  built design it equals; a told design that matches none (one this strategy did not propose)
  joins the generation as a sample at its own position.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from evotorch.distributions import ExpSeparableGaussian

from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace

POPSIZE = 5
GENERATIONS = 20  # the paper's budget: 5 x 20 = 100 trials
STDEV_INIT = 0.25  # fraction of each parameter's range
CENTER_LEARNING_RATE = 1.0  # EvoTorch SNES default
RANKING = "nes"  # EvoTorch SNES default fitness shaping
_POPULATION_STREAM = 0x5E5  # random stream of populations, apart from the asks'


def snes_stdev_learning_rate(dim: int) -> float:
    """EvoTorch's (and Schaul et al.'s) default SNES learning rate for the standard deviation."""
    return 0.2 * (3.0 + math.log(dim)) / math.sqrt(dim)


class SNES(Optimizer):
    """SNES with EvoTorch's distribution, ``popsize`` designs per generation, updated per generation.

    Options: ``popsize`` (5), ``stdev_init`` (0.25 of the range), ``center_learning_rate`` (1.0),
    ``stdev_learning_rate`` (EvoTorch's default for the dimension). ``self.distribution`` is the
    current ``ExpSeparableGaussian`` (unit-cube coordinates), ``self.generation`` its index.
    """

    name = "snes"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        popsize: int = POPSIZE,
        stdev_init: float = STDEV_INIT,
        center_learning_rate: float = CENTER_LEARNING_RATE,
        stdev_learning_rate: float | None = None,
    ) -> None:
        """SNES over ``space``; see the module docstring for where each default comes from."""
        super().__init__(space, seed)
        if popsize < 2:
            raise ValueError(f"snes: popsize must be >= 2, got {popsize}")
        if not (stdev_init > 0 and center_learning_rate > 0):
            raise ValueError("snes: stdev_init and center_learning_rate must be > 0")
        self.popsize = int(popsize)
        self.learning_rates = {
            "mu": float(center_learning_rate),
            "sigma": float(stdev_learning_rate)
            if stdev_learning_rate is not None
            else snes_stdev_learning_rate(space.dim),
        }
        self.distribution = ExpSeparableGaussian(
            {
                "mu": torch.full((space.dim,), 0.5, dtype=torch.float64),
                "sigma": torch.full((space.dim,), float(stdev_init), dtype=torch.float64),
            },
            dtype=torch.float64,
        )
        self.generation = 0
        self._population: np.ndarray | None = None  # raw samples of this generation, unit coordinates
        self._samples: list[np.ndarray] = []  # told samples of this generation (unit coordinates)
        self._fitnesses: list[float] = []
        self._used: list[int] = []  # population members already told

    def _current_population(self) -> np.ndarray:
        if self._population is None:
            generator = torch.Generator().manual_seed(
                int(np.random.default_rng([self.seed, self.generation, _POPULATION_STREAM]).integers(2**62))
            )
            self._population = self.distribution.sample(self.popsize, generator=generator).numpy().copy()
        return self._population

    def _built(self, unit: np.ndarray) -> np.ndarray:
        """The design actually built for raw samples in unit coordinates (projected, physical units)."""
        return self.space.project(self.space.from_unit(unit))

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        population = self._current_population()
        free = [i for i in range(self.popsize) if i not in self._used]
        k = self._asks_since_tell - 1
        if k < len(free):
            index = free[k]
            sample = population[index]
        else:  # more asks outstanding than members left: an extra draw from the distribution
            index = None
            generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
            sample = self.distribution.sample(1, generator=generator).numpy()[0]
        self.last_ask_info = {
            "branch": "population",
            "generation": self.generation,
            "member": index,
            "center": self.space.from_unit(self.distribution.mu.numpy()).tolist(),
            "stdev_fraction": self.distribution.sigma.numpy().tolist(),
        }
        return self._built(sample)

    def _observe(self, z: np.ndarray, reward: float) -> None:
        population = self._current_population()
        built = self._built(population)
        sample, member = self.space.to_unit(z), None
        for i in range(self.popsize):
            if i not in self._used and np.allclose(
                built[i], z, rtol=0.0, atol=1e-6 * max(1.0, float(np.abs(z).max()))
            ):
                sample, member = population[i], i
                break
        samples = [*self._samples, np.asarray(sample, dtype=float)]
        fitnesses = [*self._fitnesses, float(reward)]
        used = self._used + ([member] if member is not None else [])
        if len(samples) < self.popsize:
            self._samples, self._fitnesses, self._used = samples, fitnesses, used
            return
        gradients = self.distribution.compute_gradients(
            torch.tensor(np.array(samples), dtype=torch.float64),
            torch.tensor(fitnesses, dtype=torch.float64),
            objective_sense="max",
            ranking_method=RANKING,
        )
        updated = self.distribution.update_parameters(gradients, learning_rates=self.learning_rates)
        if not (torch.isfinite(updated.mu).all() and torch.isfinite(updated.sigma).all()):
            raise ValueError("snes: the distribution update produced non-finite parameters")
        self.distribution = updated
        self.generation += 1
        self._population, self._samples, self._fitnesses, self._used = None, [], [], []


__all__ = ["GENERATIONS", "POPSIZE", "SNES", "snes_stdev_learning_rate"]
