"""Gaussian-process Bayesian optimisation through BoTorch: an addition beside the paper's baselines.

What: the standard BoTorch loop, refitted before every ask. A ``SingleTaskGP`` (BoTorch's
default kernel and priors) on the observations, with inputs mapped to the unit cube
(``space.to_unit``) and outcomes standardised (``Standardize`` outcome transform), fitted by
maximising the exact marginal likelihood (``fit_gpytorch_mll``); the next design maximises
``LogExpectedImprovement`` over the unit cube with ``optimize_acqf``. ``gp_noisy``
(:class:`NoisyGaussianProcessBO`) is the same with ``qLogNoisyExpectedImprovement``, for
observations with noise. The paper does not use a GP; DESIGN.md lists it as an addition, never a
replacement for the paper's method.

Settings, and where they come from:

- the first ``n_initial`` = 2 * d designs are a scrambled Sobol sequence seeded by the
  optimizer's seed (a common BoTorch starting design); after that, every ask fits and optimises.
- ``optimize_acqf`` runs ``num_restarts`` = 10 L-BFGS-B restarts chosen from ``raw_samples`` =
  512 Sobol points, the values of BoTorch's tutorials. Measured on the cell's 2-core CPU with
  100 observations of 5 parameters, a think (GP fit and acquisition) took 0.2-0.6 s, and 4/256
  or 16/1024 took about as long, so these modest values stay well under the ~1 s budget
  (``last_ask_info["think_seconds"]`` reports each one).
- the acquisition optimum is projected onto the feasible set (the box is exact; a constraint is
  applied by projection, as for every strategy).
- each ask runs under ``torch.random.fork_rng`` seeded from the ask's random stream, and the
  acquisition's raw samples take a seed from it too, so the same seed and observations give the
  same design, without touching PyTorch's global random state.

Pending designs (``ask(pending=...)``, other cells' designs not yet measured) go to BoTorch as
``X_pending`` (unit cube, float64): the acquisition is then the joint improvement of the new
design together with the pending ones, integrated over the GP's posterior, so a design that
would only repeat a pending one gains next to nothing. BoTorch's analytic
``LogExpectedImprovement`` takes no ``X_pending``, so with pending designs ``gp`` uses its Monte
Carlo form ``qLogExpectedImprovement`` (same incumbent, ``mc_samples`` = 128 quasi-Monte Carlo
samples from a ``SobolQMCNormalSampler`` seeded from the ask's stream); ``gp_noisy`` adds them to
its ``qLogNoisyExpectedImprovement``. Once the GP has converged the improvement left is near zero
everywhere and the joint improvement no longer keeps a candidate off a pending design, so the
design asked is the best restart at least ``PENDING_SEPARATION`` (0.02 of the unit cube) from
every pending design (:func:`_apart_from_pending`). Without pending designs both ask exactly as
before. During the Sobol start, pending Sobol points are skipped
(:func:`~optimizer.initial_design.initial_ask`).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import torch
from botorch.acquisition import (
    LogExpectedImprovement,
    qLogExpectedImprovement,
    qLogNoisyExpectedImprovement,
)
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from botorch.sampling import SobolQMCNormalSampler
from botorch.utils.sampling import draw_sobol_samples
from gpytorch.mlls import ExactMarginalLogLikelihood
from linear_operator.utils.warnings import NumericalWarning
from scipy.stats import qmc

from optimizer.base import SAME_DESIGN_DISTANCE, Optimizer
from optimizer.initial_design import sobol_design, strategy_initial_ask
from optimizer.spaces.design_space import DesignSpace

NUM_RESTARTS = 10
RAW_SAMPLES = 512
MC_SAMPLES = 128  #: quasi-Monte Carlo samples of the q-acquisitions: BoTorch's default for them
#: A design nearer than this to a design another cell is building (distance in the unit cube) repeats
#: it: the acquisition's best candidate at least this far from every pending design is asked. One
#: gp cell alone samples its later designs 0.019-0.026 apart on airplane5 (the resolution printed by
#: tests/benchmarks/study_cells.py), so a pending design is kept at least about that far: the
#: strategies' common resolution (optimizer.base.SAME_DESIGN_DISTANCE).
PENDING_SEPARATION = SAME_DESIGN_DISTANCE
#: Candidates of a Thompson-sampled design (:meth:`GaussianProcessBO.thompson_design`): a joint
#: posterior draw over 1024 points costs a 1024 x 1024 Cholesky factor, tens of milliseconds.
THOMPSON_CANDIDATES = 1024


class GaussianProcessBO(Optimizer):
    """GP-EI: Sobol initial designs, then the maximiser of LogEI under a refitted ``SingleTaskGP``.

    Options: ``n_initial`` (2 * d), ``num_restarts`` (10), ``raw_samples`` (512),
    ``mc_samples`` (128, for ``qLogExpectedImprovement`` when an ask has pending designs).
    ``last_ask_info`` holds ``branch`` ("initial" or "acquisition"), and for the latter the
    acquisition value, the GP's predicted mean, ``fit_seconds``, ``think_seconds`` and, when
    the ask had pending designs, ``pending`` (how many the acquisition took).
    """

    name = "gp"
    acquisition_name = "log_ei"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        n_initial: int | None = None,
        num_restarts: int = NUM_RESTARTS,
        raw_samples: int = RAW_SAMPLES,
        mc_samples: int = MC_SAMPLES,
    ) -> None:
        """GP-EI over ``space``; see the module docstring for where each default comes from."""
        super().__init__(space, seed)
        self.n_initial = int(n_initial) if n_initial is not None else 2 * space.dim
        if self.n_initial < 1 or num_restarts < 1 or raw_samples < num_restarts:
            raise ValueError(
                "gp: n_initial >= 1, num_restarts >= 1 and raw_samples >= num_restarts are required"
            )
        if mc_samples < 1:
            raise ValueError(f"{self.name}: mc_samples >= 1 is required")
        self.num_restarts = int(num_restarts)
        self.raw_samples = int(raw_samples)
        self.mc_samples = int(mc_samples)
        self.initial_designs = sobol_design(space, self.n_initial, self.seed)
        self.model: SingleTaskGP | None = None  # the GP fitted for the last ask (predict_reward)

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        initial = strategy_initial_ask(self, self.initial_designs, rng)
        if initial is not None:
            design, self.last_ask_info = initial
            return design
        start = time.perf_counter()
        seed = int(rng.integers(2**31))
        x, y = self._training_data()
        pending = (
            torch.tensor(self.space.to_unit(self.pending), dtype=torch.float64) if len(self.pending) else None
        )
        bounds = torch.stack([torch.zeros(self.space.dim), torch.ones(self.space.dim)]).to(torch.float64)
        with _seeded(seed):
            model = _fitted_gp(x, y)
            self.model = model
            fitted = time.perf_counter()
            acquisition = self._acquisition(model, x, y, pending, seed)
            candidate, value = optimize_acqf(
                acquisition,
                bounds=bounds,
                q=1,
                num_restarts=self.num_restarts,
                raw_samples=self.raw_samples,
                options={"seed": seed},
                return_best_only=pending is None,
            )
            if pending is not None:
                candidate, value = _apart_from_pending(
                    acquisition, candidate, value, pending, self.raw_samples, seed, self._feasible_unit
                )
            with torch.no_grad():
                mean = float(model.posterior(candidate).mean.reshape(-1)[0])
        done = time.perf_counter()
        self.last_ask_info = {
            "branch": "acquisition",
            self.acquisition_name: float(value),
            "predicted_reward": mean,
            "fit_seconds": fitted - start,
            "think_seconds": done - start,
        }
        if pending is not None:
            self.last_ask_info["pending"] = len(pending)
        return self.space.from_unit(candidate.detach().numpy().reshape(-1))

    def _fit(self, rng: np.random.Generator) -> None:
        """The GP that :meth:`_propose` would fit from ``rng`` (same seed, same data), for :meth:`predict_reward`."""
        if strategy_initial_ask(self, self.initial_designs, rng) is not None:
            return
        seed = int(rng.integers(2**31))
        x, y = self._training_data()
        with _seeded(seed):
            self.model = _fitted_gp(x, y)

    def _training_data(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The observations as the GP takes them: designs in the unit cube ``(n, d)``, rewards ``(n, 1)``."""
        x = torch.tensor(self.space.to_unit(self.designs), dtype=torch.float64)
        y = torch.tensor(self.rewards, dtype=torch.float64).unsqueeze(-1)
        return x, y

    def _acquisition(
        self, model: SingleTaskGP, x: torch.Tensor, y: torch.Tensor, pending: torch.Tensor | None, seed: int
    ) -> object:
        """LogEI against the best observed reward (a noiseless incumbent); its q-form with pending designs.

        The analytic LogEI has no ``X_pending``, so with pending designs (unit cube) the Monte
        Carlo ``qLogExpectedImprovement`` with the same incumbent takes them, its samples from a
        ``SobolQMCNormalSampler`` seeded by the ask's ``seed``.
        """
        if pending is None:
            return LogExpectedImprovement(model, best_f=y.max())
        sampler = SobolQMCNormalSampler(sample_shape=torch.Size([self.mc_samples]), seed=seed)
        return qLogExpectedImprovement(model, best_f=y.max(), sampler=sampler, X_pending=pending)

    def _feasible_unit(self, u: torch.Tensor) -> torch.Tensor:
        """Unit-cube designs ``(n, d)`` moved where :meth:`ask` will put them: projected onto the feasible set."""
        projected = self.space.project(self.space.from_unit(u.detach().numpy().reshape(-1, self.space.dim)))
        return torch.tensor(self.space.to_unit(projected), dtype=u.dtype).reshape(u.shape[0], -1)

    def thompson_design(self, rng: np.random.Generator, candidates: int = THOMPSON_CANDIDATES) -> np.ndarray:
        """The best of ``candidates`` scrambled Sobol designs under one draw from the posterior of the GP fitted for the last ask.

        Thompson sampling: a design is chosen with the probability that the GP gives it of
        being the best, so where the GP is sure it stays near the best designs and where it
        knows little (a region never sampled) it goes there. The candidates are projected onto
        the feasible set before the draw; the Sobol scramble and the draw are seeded from
        ``rng``. Used by the portfolio's exploring asks (:mod:`optimizer.strategies.portfolio`).
        """
        if self.model is None:
            raise RuntimeError(f"{self.name}: nothing fitted yet (ask after the initial designs)")
        seed = int(rng.integers(2**31))
        unit = qmc.Sobol(self.space.dim, seed=seed).random(candidates)
        designs = self.space.project(self.space.from_unit(unit))
        x = torch.tensor(self.space.to_unit(designs), dtype=torch.float64)
        with _seeded(seed), torch.no_grad(), warnings.catch_warnings():
            # candidates beside observed designs make the joint covariance near-singular: the
            # jitter linear_operator adds for it (and says so) is what a draw needs
            warnings.filterwarnings("ignore", category=NumericalWarning)
            draw = self.model.posterior(x).rsample(torch.Size([1])).reshape(-1)
        return designs[int(torch.argmax(draw))]

    def predict_reward(self, designs: np.ndarray) -> np.ndarray:
        """The posterior mean reward at ``designs`` ``(n, d)`` of the GP fitted for the last ask."""
        if self.model is None:
            raise RuntimeError(f"{self.name}: nothing fitted yet (ask after the initial designs)")
        u = torch.tensor(self.space.to_unit(np.asarray(designs, dtype=float).reshape(-1, self.space.dim)))
        with torch.no_grad():
            return self.model.posterior(u.to(torch.float64)).mean.reshape(-1).numpy().astype(float)

    def answer(self) -> tuple[np.ndarray, float] | None:
        """The observed design with the best posterior mean of a GP fitted on every observation, and that mean.

        Before the GP has enough data (the initial designs), the best observed design. The fit
        is seeded from the strategy's seed and the number of observations, so the answer
        depends on the observations only.
        """
        if self.n_observations <= self.n_initial:
            return self.best()
        x, y = self._training_data()
        with _seeded(self.seed * 100_003 + self.n_observations):
            model = _fitted_gp(x, y)
            with torch.no_grad():
                mean = model.posterior(x).mean.reshape(-1).numpy()
        i = int(np.argmax(mean))
        return self.designs[i].copy(), float(mean[i])


def _apart_from_pending(
    acquisition: object,
    candidates: torch.Tensor,
    values: torch.Tensor,
    pending: torch.Tensor,
    raw_samples: int,
    seed: int,
    feasible: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The best of the restarts' ``candidates`` at least :data:`PENDING_SEPARATION` from every pending design.

    Distances are those of the designs as they will be asked: ``feasible`` (unit cube to unit
    cube) moves each candidate onto the feasible set first, as the ask's projection will, since a
    constraint's boundary may bring a candidate back beside a pending design.

    Once the GP has converged, the improvement left is near zero everywhere and the joint
    improvement with ``X_pending`` no longer tells a design beside a pending one from any other,
    so the acquisition's optimum may repeat a design another cell is building. When every
    restart ended that close, the best of ``raw_samples`` Sobol points far enough is taken; when
    none is (a space crowded with pending designs), the acquisition's own optimum.
    """
    flat = candidates.reshape(-1, candidates.shape[-1])
    if feasible is not None:
        flat = feasible(flat)
    vals = values.reshape(-1)
    far = torch.cdist(flat, pending).min(dim=1).values >= PENDING_SEPARATION
    if bool(far.any()):
        best = int(torch.argmax(torch.where(far, vals, torch.full_like(vals, -torch.inf))))
        return flat[best : best + 1], vals[best]
    points = draw_sobol_samples(
        bounds=torch.stack([torch.zeros(flat.shape[-1]), torch.ones(flat.shape[-1])]).to(flat),
        n=raw_samples,
        q=1,
        seed=seed,
    )
    if feasible is not None:
        points = feasible(points.reshape(-1, flat.shape[-1])).unsqueeze(1)
    with torch.no_grad():
        point_values = acquisition(points).reshape(-1)  # type: ignore[operator]
    points = points.reshape(-1, flat.shape[-1])
    far = torch.cdist(points, pending).min(dim=1).values >= PENDING_SEPARATION
    if bool(far.any()):
        best = int(torch.argmax(torch.where(far, point_values, torch.full_like(point_values, -torch.inf))))
        return points[best : best + 1], point_values[best]
    best = int(torch.argmax(vals))
    return flat[best : best + 1], vals[best]


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """PyTorch's random state seeded with ``seed`` for the block and restored after it; BoTorch's fit warnings off.

    Repeated designs and a near-noiseless GP make BoTorch warn; the fit copes with them.
    """
    with torch.random.fork_rng(), warnings.catch_warnings():
        torch.manual_seed(seed)
        warnings.filterwarnings("ignore", category=UserWarning, module=r"(botorch|gpytorch|linear_operator)")
        yield


def _fitted_gp(x: torch.Tensor, y: torch.Tensor) -> SingleTaskGP:
    """A ``SingleTaskGP`` (standardised outcomes) fitted by maximising its exact marginal likelihood."""
    model = SingleTaskGP(x, y, outcome_transform=Standardize(m=1))
    fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
    return model


class NoisyGaussianProcessBO(GaussianProcessBO):
    """GP with BoTorch's noisy expected improvement: the incumbent is uncertain, as on a noisy cell.

    The same model, initial design and optimisation as :class:`GaussianProcessBO`; the acquisition
    is ``qLogNoisyExpectedImprovement`` with the observed designs as ``X_baseline``, which
    integrates over the GP's belief of which observed design is best instead of trusting the
    best noisy reward (a lucky throw would otherwise set the bar too high). Its quasi-Monte Carlo
    samples (``mc_samples``, 128) are drawn under the ask's seeded random state, so the same seed
    and observations give the same design. Pending designs join it as ``X_pending``.
    """

    name = "gp_noisy"
    acquisition_name = "log_nei"

    def _acquisition(
        self, model: SingleTaskGP, x: torch.Tensor, y: torch.Tensor, pending: torch.Tensor | None, seed: int
    ) -> object:
        """The noisy expected improvement over the observed designs (pruned to those that may be the best).

        Pending designs (unit cube) are BoTorch's ``X_pending``: the improvement is incremental
        over the observed and the pending designs together. The sampler's seed comes from the
        ask's seeded PyTorch state, as it did before pending designs existed.
        """
        sampler = SobolQMCNormalSampler(sample_shape=torch.Size([self.mc_samples]))
        return qLogNoisyExpectedImprovement(
            model, X_baseline=x, sampler=sampler, prune_baseline=True, X_pending=pending
        )


__all__ = [
    "MC_SAMPLES",
    "NUM_RESTARTS",
    "RAW_SAMPLES",
    "THOMPSON_CANDIDATES",
    "GaussianProcessBO",
    "NoisyGaussianProcessBO",
]
