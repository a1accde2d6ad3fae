"""Ensemble Bayesian optimisation (the ``ensemble`` strategy): neural surrogates that know what they do not know.

Why: the paper's surrogate (:mod:`optimizer.strategies.paperbot`) is one network and has no
notion of uncertainty. Inverse design goes wherever it extrapolates highest (with ReLU, often a
corner of the box) and the only exploration is the epsilon share of uniform draws. This strategy
keeps the paper's idea, a neural network fitted to every trial and climbed by projected gradient
ascent, and adds what Bayesian optimisation needs: a spread that says where the data are thin,
and an acquisition that trades the predicted reward against that spread.

What happens at each ask:

1. The first ``n_initial`` = 2 d designs are a scrambled Sobol sequence (as for ``gp``).
2. A trust region (:mod:`optimizer.trust_region`, TuRBO-1's rules) centred on the best design so
   far says where to look; the ensemble is fitted on the designs within twice its half-width of
   the best one (at least 2 d + 2 of them), with inputs rescaled so that the region spans
   ``[-1, 1]``. While the region is wide this is a global search; as it shrinks after trials
   that did not improve, the same networks resolve ever finer detail near the best design.
3. Rewards are *warped* (:func:`warp_rewards`): the gap to the best reward so far is compressed
   logarithmically beyond its median, then standardised. A few very bad designs (a Rosenbrock
   valley wall, a plane that stalls) would otherwise set the scale, and the networks could not
   resolve differences among the good designs, which are the ones that matter.
4. ``members`` = 10 networks (2 hidden layers of 64 SiLU units: the paper's 4 x 512 ReLU network
   is far larger than 100 observations need, and a piecewise-linear fit has no curvature to
   locate an optimum by) are trained together in one batched pass
   (:mod:`optimizer.ensemble_surrogate`): full-batch AdamW, 500 steps, cosine learning rate
   0.01 -> 0.001. Each member adds a fixed random *prior network* (Osband et al. 2018), so the
   members agree where there are observations and disagree where there are none. The
   ensemble's mean and standard deviation are the prediction and its spread.
5. The acquisition is the upper confidence bound ``mean + beta * spread`` with ``beta`` = 1
   (:mod:`optimizer.acquisition`; ``acquisition="ei"`` selects LogEI instead).
6. Candidates: 512 uniform feasible designs in the region are scored; the best 32, and 32
   perturbations of the five best designs observed so far (scales 0.005-0.1 of the region's
   width, for refinement near an optimum), climb the acquisition together for 100 Adam steps
   (0.02 of the region's width), kept in the region after every step and projected onto the
   feasible set (after every step in a box, every 10th and the last where a constraint's
   projection is costly); the best final candidate is the design.

Pending designs (``ask(pending=...)``: other cells' designs, not yet measured) are a
*constant-liar* fantasy (Ginsbourger, Le Riche and Carraro 2010, "Kriging is well-suited to
parallelize optimization"): each joins the fit's data as if it had been measured, with a made-up
reward, the lie, so the ensemble's mean and spread there say "known, and not good" and the
acquisition looks elsewhere. The lie is the worst reward among the observations the fit uses
(CL-min): for maximisation the minimum lie is the one of Ginsbourger et al.'s that spreads a
batch most, while the kriging believer (the model's own mean as the lie) and an optimistic lie
leave more of the pull towards the pending design; spreading is the point here, since the cost
to avoid is two cells building the same design. The worst reward *of the fitted data* rather than of the whole run
keeps the lie inside the range the reward warping already spans, so it does not stretch the
scale the good designs are resolved on. Only pending designs in the data region around the best
design (within twice the region's half-length, or as far as the farthest fitted observation when
fewer were near) join the fit, since the search runs there and the others do not bear on it. The
trust region itself, the starts and the answer use measured observations only. During the Sobol
start, pending Sobol points are skipped (:func:`~optimizer.initial_design.initial_ask`). Without
pending designs every ask is what it was before.

Which measurements chose these settings: runs of 60 evaluations on the bench's test functions
(``paperbot bench --suite functions``), on seeds 100-103 (not the bench's seeds 0-9), medians of
the simple regret at 60 evaluations. For reference, ``gp`` reached on seeds 0-2: Branin 9.1e-4,
Rosenbrock-4 162, Shekel-4 7.74, Styblinski-Tang-5 36.0, Griewank-5 0.73.

- Without a trust region (the first version, all data fitted on the unit cube), the best of
  several variants reached Branin 4.7e-3 to 7.2e-3 (5-8 x worse than ``gp``): its designs
  crowded within 0.01 of the optimum but the networks could not model a bowl that small on the
  scale of the whole space. With the trust region: Branin 6.1e-6, Rosenbrock-4 2.6, Shekel-4
  6.5, Styblinski-Tang-5 35, Griewank-5 0.92 (UCB); with LogEI instead: 1.5e-5, 3.7, 6.7, 50,
  0.88. UCB with beta = 1 was as good or better on four of five, so it is the default.
- Reward warping (without the trust region, seeds 0-1): with plain standardisation
  Rosenbrock-4 reached 161, with the log-gap warping 23.6, Branin 0.045 against 0.008, no
  function worse beyond seed noise. A rank (copula) transform and a Yeo-Johnson power transform
  were rejected: each was much worse on at least one function (Styblinski-Tang 52 and 54
  against 12-37; Rosenbrock 3240 for the power transform).
- Network: width 32, or 1000 fit steps, changed nothing beyond seed noise; beta = 0.5 was worse
  than 1 on Branin and Griewank (without the trust region).

Determinism: every random draw (Sobol scramble, network initialisation, candidates) comes from
the ask's random stream (:class:`~optimizer.base.Optimizer`), and the fit runs on one thread with
float32 subnormals flushed (:func:`~optimizer.surrogate.fast_cpu_math`), so the same seed and
observations give the same design on any machine with the same PyTorch.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from optimizer.acquisition import log_expected_improvement, upper_confidence_bound
from optimizer.base import Optimizer
from optimizer.ensemble_surrogate import EnsembleFitSettings, StackedEnsemble
from optimizer.initial_design import sobol_design, strategy_initial_ask
from optimizer.spaces.design_space import DesignSpace
from optimizer.surrogate import fast_cpu_math
from optimizer.trust_region import TrustRegion

ACQUISITIONS = ("ucb", "ei")
LOCAL_SCALES = (0.005, 0.02, 0.05, 0.1)  # perturbations of the best designs, in unit coordinates
N_ELITE = 5  # how many of the best observed designs seed the local starts
# A space with a constraint (the airplane's folds) has a costly projection (1.5 of 2.3 s per ask
# on airplane5 when done after every step); between projections the climb stays in the region.
CONSTRAINT_PROJECTION_INTERVAL = 10


def _log_gap(rewards: np.ndarray) -> tuple[np.ndarray, float]:
    """``-log1p(gap / median gap)`` of each reward (``-gap`` if the median gap is 0), and that median."""
    r = np.asarray(rewards, dtype=float)
    gap = r.max() - r
    scale = float(np.median(gap))
    return (-np.log1p(gap / scale) if scale > 0 else -gap), scale


def warp_rewards(rewards: np.ndarray) -> np.ndarray:
    """Standardised ``-log1p(gap / median gap)``, ``gap`` = best reward minus each reward.

    Monotone (a better reward stays better), the best reward maps highest, near-best rewards keep
    their differences (``log1p`` is linear near 0) and the bad tail is compressed. Equal rewards
    map to 0.
    """
    t, _ = _log_gap(rewards)
    spread = float(t.std())
    return (t - t.mean()) / spread if spread > 0 else np.zeros_like(t)


def _unwarp(value: float, rewards: np.ndarray) -> float:
    """A warped value back in reward units (the inverse of :func:`warp_rewards` on ``rewards``).

    The warping compresses the bad tail logarithmically, so its inverse is exponential: a value far
    below every fitted one (a network extrapolating) maps to a gap beyond what a float holds, and
    comes back as ``-inf``, worse than any reward, instead of raising OverflowError.
    """
    t, scale = _log_gap(rewards)
    if not t.std() > 0:
        return float(rewards.max())
    raw = value * float(t.std()) + float(t.mean())
    if not scale > 0:
        return float(rewards.max() + raw)
    try:
        return float(rewards.max() - scale * math.expm1(-raw))
    except OverflowError:
        return -math.inf


class EnsembleBO(Optimizer):
    """Bayesian optimisation on an ensemble of small networks; see the module docstring.

    Options: ``n_initial`` (2 d), ``members`` (10), ``width`` (64), ``hidden_layers`` (2),
    ``fit_steps`` (500), ``learning_rate`` (0.01), ``final_learning_rate`` (0.001),
    ``weight_decay`` (1e-4), ``prior_scale`` (1.0), ``acquisition`` ("ucb" or "ei"), ``beta``
    (1.0, for UCB), ``raw_samples`` (512), ``restarts`` (32), ``local_starts`` (32),
    ``design_steps`` (100), ``design_step_size`` (0.02).

    After each ask ``last_ask_info`` holds ``branch`` ("initial" or "acquisition") and, for the
    latter, ``acquisition`` (its value), ``predicted_mean`` and ``predicted_spread`` (warped
    units), ``predicted_reward`` (reward units), ``fit_loss``, ``fit_observations``,
    ``region_length``, ``fit_seconds``, ``think_seconds`` and, when the ask had pending designs,
    ``pending_fitted`` (how many joined the fit with the lie, see the module docstring).
    """

    name = "ensemble"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        n_initial: int | None = None,
        members: int = 10,
        width: int = 64,
        hidden_layers: int = 2,
        fit_steps: int = 500,
        learning_rate: float = 0.01,
        final_learning_rate: float = 0.001,
        weight_decay: float = 1e-4,
        prior_scale: float = 1.0,
        acquisition: str = "ucb",
        beta: float = 1.0,
        raw_samples: int = 512,
        restarts: int = 32,
        local_starts: int = 32,
        design_steps: int = 100,
        design_step_size: float = 0.02,
        trust_region: bool = True,
    ) -> None:
        """Ensemble BO over ``space``; see the class docstring for the options."""
        super().__init__(space, seed)
        self.fit_settings = EnsembleFitSettings(
            members=int(members),
            width=int(width),
            hidden_layers=int(hidden_layers),
            prior_scale=float(prior_scale),
            steps=int(fit_steps),
            learning_rate=float(learning_rate),
            final_learning_rate=float(final_learning_rate),
            weight_decay=float(weight_decay),
        )
        if acquisition not in ACQUISITIONS:
            raise ValueError(f"ensemble: acquisition must be one of {ACQUISITIONS}, got {acquisition!r}")
        if beta < 0:
            raise ValueError(f"ensemble: beta must be >= 0, got {beta}")
        if (
            raw_samples < 1
            or restarts < 1
            or local_starts < 0
            or design_steps < 0
            or not design_step_size > 0
        ):
            raise ValueError(
                "ensemble: raw_samples >= 1, restarts >= 1, local_starts >= 0, design_steps >= 0 "
                "and design_step_size > 0 are required"
            )
        self.acquisition = acquisition
        self.beta = float(beta)
        self.raw_samples = int(raw_samples)
        self.restarts = int(restarts)
        self.local_starts = int(local_starts)
        self.design_steps = int(design_steps)
        self.design_step_size = float(design_step_size)
        self.n_initial = int(n_initial) if n_initial is not None else 2 * space.dim
        if self.n_initial < 1:
            raise ValueError("ensemble: n_initial must be >= 1")
        self.initial_designs = sobol_design(space, self.n_initial, self.seed)
        self.ensemble: StackedEnsemble | None = None  # the last fit, for inspection and tests
        self._fit_rewards = np.empty(0)  # the rewards (and lies) that fit was warped from
        self.region = TrustRegion(space.dim) if trust_region else None
        self._frame = (np.zeros(space.dim), np.ones(space.dim))  # unit-cube box mapped to [-1, 1]

    # -- the strategy -------------------------------------------------------------------------

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        initial = strategy_initial_ask(self, self.initial_designs, rng)
        if initial is not None:
            design, self.last_ask_info = initial
            return design
        start = time.perf_counter()
        ensemble, loss, chosen, lied, rewards, warped = self._fit_for_this_ask(rng)
        fitted = time.perf_counter()
        with fast_cpu_math(1):
            best = float(warped.max())
            starts = self._starts(ensemble, best, rng)
            u, value = self._climb(ensemble, best, starts)
            with torch.no_grad():
                members = ensemble(self._inputs(u.reshape(1, -1)))
        done = time.perf_counter()
        mean, spread = float(members.mean()), float(members.std())
        self.last_ask_info = {
            "branch": "acquisition",
            "acquisition": value,
            "predicted_mean": mean,
            "predicted_spread": spread,
            "predicted_reward": _unwarp(mean, rewards),
            "fit_loss": loss,
            "fit_observations": int(chosen.sum()),
            "region_length": self.region.length if self.region is not None else 1.0,
            "fit_seconds": fitted - start,
            "think_seconds": done - start,
        }
        if len(self.pending):
            self.last_ask_info["pending_fitted"] = len(lied)
        return self.space.from_unit(u)

    def _fit(self, rng: np.random.Generator) -> None:
        """The ensemble that :meth:`_propose` would fit from ``rng`` (same data, lies and frame), for prediction."""
        if strategy_initial_ask(self, self.initial_designs, rng) is None:
            self._fit_for_this_ask(rng)

    def _fit_for_this_ask(
        self, rng: np.random.Generator
    ) -> tuple[StackedEnsemble, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Fit this ask's ensemble: the networks' seed from ``rng``, the region's data and the pending designs' lies.

        Returns the ensemble, its training loss, the mask of the observations fitted, the pending
        designs that joined with their lies, and the fit's rewards raw and warped.
        """
        generator = torch.Generator().manual_seed(int(rng.integers(2**63 - 1)))
        chosen = self._choose_data()
        lied, lies = self._fantasies(chosen)
        designs = np.vstack([self.designs[chosen], lied])
        rewards = np.concatenate([self.rewards[chosen], lies])
        self._fit_rewards = rewards  # what the warping of this fit was made from (predict_reward)
        warped = warp_rewards(rewards)
        with fast_cpu_math(1):
            ensemble, loss = self.fit(designs, warped, generator)
        return ensemble, loss, chosen, lied, rewards, warped

    def _observe(self, z: np.ndarray, reward: float) -> None:
        if self.region is None:
            return
        if self.n_observations <= self.n_initial:
            self.region.observe_initial(reward)
        else:
            self.region.update(reward)

    def _choose_data(self) -> np.ndarray:
        """Which observations the ensemble is fitted on (a mask), and the frame of its inputs.

        Without a trust region: all of them, the frame is the unit cube. With one: the frame is
        the region around the best design, and the data are the designs within twice its
        half-length of the best (at least ``2 d + 2``, the nearest ones).
        """
        n = self.n_observations
        if self.region is None:
            self._frame = (np.zeros(self.space.dim), np.ones(self.space.dim))
            return np.ones(n, dtype=bool)
        centre = self.space.to_unit(self.designs)[int(np.argmax(self.rewards))]
        self._frame = self.region.bounds(centre)
        distance = self._region_distance(self.designs)
        chosen = distance <= 2.0
        needed = min(n, 2 * self.space.dim + 2)
        if chosen.sum() < needed:
            chosen[np.argsort(distance, kind="stable")[:needed]] = True
        return chosen

    def _region_distance(self, designs: np.ndarray) -> np.ndarray:
        """How far designs (physical units) lie from the best one, in the trust region's half-lengths (max norm)."""
        assert self.region is not None
        centre = self.space.to_unit(self.designs)[int(np.argmax(self.rewards))]
        return np.max(np.abs(self.space.to_unit(designs) - centre), axis=1) / (self.region.length / 2.0)

    def _fantasies(self, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pending designs that join the fit, ``(m, d)``, and their lie rewards ``(m,)`` (constant liar).

        The lie is the worst reward of the fitted observations (CL-min, see the module
        docstring). With a trust region, only pending designs within the fitted data's region
        join: twice the region's half-length from the best design, or as far as the farthest
        chosen observation when the nearest ``2 d + 2`` reached farther.
        """
        pending = self.pending
        if len(pending) and self.region is not None:
            reach = max(2.0, float(self._region_distance(self.designs)[chosen].max()))
            pending = pending[self._region_distance(pending) <= reach]
        lie = float(self.rewards[chosen].min())
        return np.array(pending, dtype=float).reshape(-1, self.space.dim), np.full(len(pending), lie)

    def _inputs(
        self, u: np.ndarray | torch.Tensor, frame: tuple[np.ndarray, np.ndarray] | None = None
    ) -> torch.Tensor:
        """Network inputs for unit-cube designs: ``frame`` (default the current one) mapped onto [-1, 1]."""
        low, high = (torch.as_tensor(b, dtype=torch.float32) for b in (frame or self._frame))
        return 2 * (torch.as_tensor(u, dtype=torch.float32) - low) / (high - low) - 1

    def fit(
        self, designs: np.ndarray, targets: np.ndarray, generator: torch.Generator
    ) -> tuple[StackedEnsemble, float]:
        """A fresh ensemble fitted to ``designs`` (physical units) and their ``targets`` (warped rewards)."""
        ensemble = StackedEnsemble(self.space.dim, self.fit_settings, generator)
        x = self._inputs(self.space.to_unit(designs))
        loss = ensemble.fit(x, torch.as_tensor(targets, dtype=torch.float32))
        self.ensemble = ensemble
        return ensemble, loss

    def score(self, ensemble: StackedEnsemble, u: torch.Tensor, best: float) -> torch.Tensor:
        """The acquisition of unit-cube designs ``u`` ``(n, d)`` (differentiable in ``u``)."""
        members = ensemble(self._inputs(u))
        mean, spread = members.mean(0), members.std(0)
        if self.acquisition == "ucb":
            return upper_confidence_bound(mean, spread, self.beta)
        return log_expected_improvement(mean, spread.clamp(min=1e-6), best)

    def _starts(self, ensemble: StackedEnsemble, best: float, rng: np.random.Generator) -> np.ndarray:
        """Unit-cube starts in the frame: the best-scoring uniform draws, perturbed best designs, the best."""
        low, high = self._frame
        raw = self._feasible(rng.uniform(low, high, size=(self.raw_samples, self.space.dim)))
        with torch.no_grad():
            scores = self.score(ensemble, torch.as_tensor(raw, dtype=torch.float32), best)
        top = raw[torch.topk(scores, min(self.restarts, len(raw))).indices.numpy()]
        observed = self.space.to_unit(self.designs)
        elite = observed[np.argsort(-self.rewards, kind="stable")[:N_ELITE]]
        pick = rng.integers(0, len(elite), self.local_starts)
        scale = rng.choice(LOCAL_SCALES, size=(self.local_starts, 1)) * (high - low)
        local = elite[pick] + scale * rng.standard_normal((self.local_starts, self.space.dim))
        return np.vstack([top, local, elite[:1]])

    def _feasible(self, u: np.ndarray) -> np.ndarray:
        """Clip unit-cube designs to the frame, then project them onto the feasible set."""
        low, high = self._frame
        return self.space.to_unit(self.space.project(self.space.from_unit(np.clip(u, low, high))))

    def _climb(self, ensemble: StackedEnsemble, best: float, starts: np.ndarray) -> tuple[np.ndarray, float]:
        """Projected Adam ascent of the acquisition from every start; the best final design and its value."""
        u = torch.tensor(self._feasible(starts), dtype=torch.float32, requires_grad=True)
        step = self.design_step_size * float(np.mean(self._frame[1] - self._frame[0]))
        optimiser = torch.optim.Adam([u], lr=step)
        low, high = (torch.as_tensor(b, dtype=torch.float32) for b in self._frame)
        for t in range(self.design_steps):
            optimiser.zero_grad(set_to_none=True)
            (-self.score(ensemble, u, best).sum()).backward()
            optimiser.step()
            with torch.no_grad():
                if self.space.constraint is None or (t + 1) % CONSTRAINT_PROJECTION_INTERVAL == 0:
                    u.copy_(torch.as_tensor(self._feasible(u.numpy().astype(float)), dtype=torch.float32))
                else:  # between projections onto the constraint, stay in the frame
                    u.copy_(torch.minimum(torch.maximum(u, low), high))
        final = self._feasible(u.detach().numpy().astype(float))  # exactly feasible, in float64
        with torch.no_grad():
            scores = self.score(ensemble, torch.as_tensor(final, dtype=torch.float32), best)
        i = int(torch.argmax(scores))
        return final[i], float(scores[i])

    def answer(self) -> tuple[np.ndarray, float] | None:
        """The observed design the ensemble, fitted on every observation, predicts best, and that prediction.

        The candidates are the observed designs whose reward is within two residual spreads of
        the best one (the fit's residuals, in warped units: the noise and what the networks
        cannot fit): a design whose reward stands clear of the rest stays the answer, while among
        designs the fit cannot tell apart the one whose neighbours did well beats a lucky throw.
        Before the initial designs are in, the best observed design. The fit is seeded from the
        strategy's seed and the number of observations, so the answer depends on those only.
        """
        if self.n_observations <= self.n_initial:
            return self.best()
        warped = warp_rewards(self.rewards)
        generator = torch.Generator().manual_seed(self.seed * 100_003 + self.n_observations)
        whole_space = (np.zeros(self.space.dim), np.ones(self.space.dim))
        with fast_cpu_math(1):
            ensemble = StackedEnsemble(self.space.dim, self.fit_settings, generator)
            x = self._inputs(self.space.to_unit(self.designs), whole_space)
            ensemble.fit(x, torch.as_tensor(warped, dtype=torch.float32))
            with torch.no_grad():
                mean = ensemble(x).mean(0).numpy().astype(float)
        noise = float(np.std(warped - mean))
        candidates = np.flatnonzero(warped >= warped.max() - 2.0 * noise)
        i = int(candidates[np.argmax(mean[candidates])])
        return self.designs[i].copy(), _unwarp(float(mean[i]), self.rewards)

    # -- inspection ---------------------------------------------------------------------------

    def predict_reward(self, designs: np.ndarray) -> np.ndarray:
        """The last fitted ensemble's mean at ``designs`` ``(n, d)``, in reward units (the fit's warping undone)."""
        mean, _ = self.predict(designs)
        return np.array([_unwarp(float(m), self._fit_rewards) for m in mean])

    def predict(self, designs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and spread of the last fitted ensemble at ``designs`` ``(n, d)``, in warped units."""
        if self.ensemble is None:
            raise RuntimeError("ensemble: nothing fitted yet (ask after the initial designs)")
        u = self.space.to_unit(np.asarray(designs, dtype=float).reshape(-1, self.space.dim))
        with torch.no_grad():
            members = self.ensemble(self._inputs(u))
        return members.mean(0).numpy().astype(float), members.std(0).numpy().astype(float)


__all__ = ["ACQUISITIONS", "EnsembleBO", "warp_rewards"]
