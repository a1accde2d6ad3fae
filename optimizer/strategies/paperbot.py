"""The paper's optimizer (the default ``paperbot`` strategy): epsilon-greedy inverse design.

What (Algorithm 1 and "Design Optimization" of the paper): at each trial, with probability
``epsilon`` the design is a uniform draw from the feasible set; otherwise the neural surrogate
``f_theta`` (:mod:`optimizer.surrogate`: 4 Linear layers, width 512, ReLU, re-initialised, 1000
AdamW steps on minibatches of 8, lr 0.01, weight decay 0.1, Huber loss) is fitted to every
observation so far, and the design is found by gradient ascent on ``f_theta`` from random
starts, projected back onto the feasible set after every step. The answer of a run is the best
observed trial (:meth:`~optimizer.base.Optimizer.best`).

Choices the paper leaves open, and where each setting comes from:

- ``epsilon`` defaults to 0.1. The paper does not state its value. De Ath et al. (2021), "Greed
  is good: exploration and exploitation trade-offs in Bayesian optimisation" (ACM TELO), found
  epsilon-greedy with epsilon = 0.1 a strong default across their benchmarks, with pure greed
  often close. Our own check, on the simulated airplane (``airplane5``, 100 trials, seeds
  0-3, best distance of the run): epsilon 0 reached 6.6, 6.8, 7.4 and 3.8 m, epsilon 0.1 3.8,
  3.8, 6.9 and 4.2 m, epsilon 0.3 (seeds 0-1) 3.7 and 4.0 m. Runs either break out of the
  ~4 m region or not, and four seeds cannot separate 0 from 0.1, so the default stays the
  published 0.1, which also keeps the paper's exploration branch; pass ``epsilon`` to change it.
- Inputs are mapped to the unit cube (``space.to_unit``) and rewards standardised (mean 0,
  standard deviation 1; 1 if all rewards are equal) before the fit, so that one learning rate
  and one step size serve designs in millimetres and degrees and rewards in metres or newtons.
  Designs are in physical units everywhere outside this module.
- Inverse design runs ``n_starts`` = 32 starts at once (uniform feasible draws), ``design_steps``
  = 50 steps of ``u <- project(u + design_step_size * df/du)`` with step size 0.05 in unit
  coordinates (per standardised reward unit), and keeps the start whose final design has the
  best predicted reward. Algorithm 1 shows a single start; the text says "a set of initial
  design parameters", so several are run in one batch. Measured on a 5-parameter test function
  with 100 observations (3 fits): 32 starts x 50 steps of 0.05 reached the same predicted
  optimum as 64 x 100 (1.88 standardised units either way) in 0.04 s instead of 0.13 s, while a
  step of 0.01 had not converged after 50 steps (1.82).
- Fewer than 2 observations: uniform draws (nothing to fit or standardise yet).
- The surrogate's fresh initialisation (Algorithm 1's ``theta_0``) is PyTorch's default
  ``nn.Linear`` one; its generator is seeded from the ask's random stream, so the same seed and
  the same observations give the same design (see :class:`~optimizer.base.Optimizer`).

Pending designs (``ask(pending=...)``, other cells' designs not yet measured; not in the paper,
which runs one cell) are a *constant-liar* fantasy (Ginsbourger, Le Riche and Carraro 2010,
"Kriging is well-suited to parallelize optimization"): on the greedy branch each joins the
surrogate's training data with the worst observed reward as its reward (CL-min), so the fitted
surrogate is low there and inverse design climbs elsewhere. For maximisation the minimum lie is
the one Ginsbourger et al. found to spread a batch most; the kriging believer (the model's own
prediction as the lie) would need a fit first, and a point at the value the network already
predicts leaves the fit, and so the climb, about where they were. The worst observed
reward is inside the range the standardisation already spans (the mean and spread are taken over
the fit's data, lies included). Everything else is the paper's method unchanged: the epsilon
branch and the uniform draws before two observations ignore pending designs (they are already
spread), and with no pending designs every ask is what it was before.

Adaptation ("Adaptation of Kirigami Gripper to Different Objects"): ``warm_start`` (a path
written by :meth:`PaperBot.save_weights`, or a state dict) makes every fit start from those
weights instead of a fresh initialisation; the 1000 iterations, the optimizer and the data are
unchanged. :meth:`PaperBot.save_weights` writes the surrogate fitted to all observations of the
run (the "pre-trained weights from previous experiments").
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from optimizer.base import Optimizer
from optimizer.spaces.design_space import DesignSpace
from optimizer.surrogate import (
    BATCH_SIZE,
    FIT_ITERATIONS,
    FIT_THREADS,
    HIDDEN_WIDTH,
    LEARNING_RATE,
    N_LAYERS,
    WEIGHT_DECAY,
    FitResult,
    FitSettings,
    MLPSurrogate,
    fast_cpu_math,
    load_weights,
)

DEFAULT_EPSILON = 0.1
N_STARTS = 32
DESIGN_STEPS = 50
DESIGN_STEP_SIZE = 0.05
MIN_OBSERVATIONS = 2
_SAVE_STREAM = 0x5AFE  # the random stream of save_weights' fit, apart from the asks'


@dataclass(frozen=True)
class InverseDesignResult:
    """Outcome of one inverse design: the chosen design and what the surrogate predicts for it."""

    design: np.ndarray
    predicted: float  # in the surrogate's (standardised) units
    final_designs: np.ndarray = field(repr=False)  # every start's last iterate, physical units
    final_predictions: np.ndarray = field(repr=False)
    path: np.ndarray | None = field(default=None, repr=False)  # (steps + 1, n_starts, d) if recorded


def inverse_design(
    surrogate: MLPSurrogate,
    space: DesignSpace,
    starts: np.ndarray,
    steps: int = DESIGN_STEPS,
    step_size: float = DESIGN_STEP_SIZE,
    record_path: bool = False,
) -> InverseDesignResult:
    """Projected gradient ascent on ``surrogate`` from every row of ``starts`` (physical units).

    The surrogate takes unit-cube inputs; each step moves ``u`` by ``step_size`` times the
    gradient there, maps back to physical units, projects onto the feasible set and maps to the
    unit cube again. Iterates are kept in float64 so that each one is exactly a projected point.
    """
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 2 or starts.shape[1] != space.dim or len(starts) == 0:
        raise ValueError(f"inverse design: starts must have shape (n, {space.dim}), got {starts.shape}")
    if steps < 0 or not step_size > 0:
        raise ValueError("inverse design: steps >= 0 and step_size > 0 are required")
    z = space.project(starts)
    path = [z.copy()] if record_path else None
    u = space.to_unit(z)
    for _ in range(steps):
        _, grad = surrogate.value_and_input_gradient(torch.from_numpy(u.astype(np.float32)))
        z = space.project(space.from_unit(u + step_size * grad.numpy().astype(float)))
        u = space.to_unit(z)
        if path is not None:
            path.append(z.copy())
    predictions = surrogate.predict(torch.from_numpy(u.astype(np.float32))).numpy().astype(float)
    best = int(np.argmax(predictions))
    return InverseDesignResult(
        design=z[best].copy(),
        predicted=float(predictions[best]),
        final_designs=z,
        final_predictions=predictions,
        path=np.stack(path) if path is not None else None,
    )


class PaperBot(Optimizer):
    """Epsilon-greedy inverse design on a neural surrogate, as in the paper (Algorithm 1).

    Options (defaults are the paper's where it gives them): ``epsilon`` (0.1, see the module),
    ``fit_iterations`` (1000), ``batch_size`` (8), ``learning_rate`` (0.01), ``weight_decay``
    (0.1), ``hidden_width`` (512), ``n_layers`` (4 Linear layers), ``n_starts`` (32),
    ``design_steps`` (50), ``design_step_size`` (0.05, unit-cube coordinates), ``num_threads``
    (intra-op threads while thinking, 1; ``None`` keeps PyTorch's setting) and ``warm_start``
    (path or state dict of surrogate weights; None for a fresh initialisation at every fit).

    After each ask, ``last_ask_info`` holds ``branch`` ("random" or "greedy"), ``reason``,
    ``predicted_reward`` (reward units), ``fit_loss`` (Huber loss on standardised rewards, last
    tenth of training), ``fit_seconds``, ``design_seconds``, ``think_seconds`` and, when the
    greedy ask had pending designs, ``pending_fitted`` (how many joined the fit with the lie).
    """

    name = "paperbot"

    def __init__(
        self,
        space: DesignSpace,
        seed: int = 0,
        *,
        epsilon: float = DEFAULT_EPSILON,
        fit_iterations: int = FIT_ITERATIONS,
        batch_size: int = BATCH_SIZE,
        learning_rate: float = LEARNING_RATE,
        weight_decay: float = WEIGHT_DECAY,
        hidden_width: int = HIDDEN_WIDTH,
        n_layers: int = N_LAYERS,
        n_starts: int = N_STARTS,
        design_steps: int = DESIGN_STEPS,
        design_step_size: float = DESIGN_STEP_SIZE,
        num_threads: int | None = FIT_THREADS,
        warm_start: str | os.PathLike[str] | Mapping[str, torch.Tensor] | None = None,
    ) -> None:
        """The paper's strategy over ``space``; see the class docstring for the options."""
        super().__init__(space, seed)
        if not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError(f"paperbot: epsilon must lie in [0, 1], got {epsilon}")
        if n_starts < 1 or design_steps < 0 or not design_step_size > 0:
            raise ValueError(
                "paperbot: n_starts >= 1, design_steps >= 0 and design_step_size > 0 are required"
            )
        if num_threads is not None and num_threads < 1:
            raise ValueError("paperbot: num_threads must be >= 1 or None")
        self.epsilon = float(epsilon)
        self.fit_settings = FitSettings(
            iterations=int(fit_iterations),
            batch_size=int(batch_size),
            learning_rate=float(learning_rate),
            weight_decay=float(weight_decay),
        )
        self.n_starts = int(n_starts)
        self.design_steps = int(design_steps)
        self.design_step_size = float(design_step_size)
        self.num_threads = num_threads
        self.surrogate = MLPSurrogate(space.dim, hidden_width=int(hidden_width), n_layers=int(n_layers))
        self.warm_start: dict[str, torch.Tensor] | None = None
        if warm_start is not None:
            state = load_weights(warm_start)
            self.surrogate.load_state_dict(state)  # refuses weights of another shape, with the key
            self.warm_start = state
        self._fitted_on: int | None = None  # observations behind the surrogate's current weights
        self._fitted_with_lies = False  # whether those weights also fitted pending designs' lies
        self._reward_mean = 0.0
        self._reward_scale = 1.0

    # -- the strategy -------------------------------------------------------------------------

    def _propose(self, rng: np.random.Generator) -> np.ndarray:
        start = time.perf_counter()
        if self.n_observations < MIN_OBSERVATIONS:
            self.last_ask_info = self._random_info(f"fewer than {MIN_OBSERVATIONS} observations", start)
            return self.space.sample(rng)
        if rng.random() < self.epsilon:
            self.last_ask_info = self._random_info(f"exploration (epsilon = {self.epsilon:g})", start)
            return self.space.sample(rng)
        torch_seed = int(rng.integers(0, 2**63 - 1))
        starts = self.space.sample(rng, self.n_starts)
        with fast_cpu_math(self.num_threads):
            fit = self._fit(torch_seed, self.pending)
            fitted = time.perf_counter()
            result = inverse_design(
                self.surrogate, self.space, starts, steps=self.design_steps, step_size=self.design_step_size
            )
        done = time.perf_counter()
        self.last_ask_info = {
            "branch": "greedy",
            "reason": "inverse design on the surrogate",
            "predicted_reward": result.predicted * self._reward_scale + self._reward_mean,
            "fit_loss": fit.final_loss,
            "fit_initial_loss": fit.initial_loss,
            "fit_seconds": fitted - start,
            "design_seconds": done - fitted,
            "think_seconds": done - start,
            "warm_start": self.warm_start is not None,
        }
        if len(self.pending):
            self.last_ask_info["pending_fitted"] = len(self.pending)
        return result.design

    def _random_info(self, reason: str, start: float) -> dict[str, Any]:
        return {
            "branch": "random",
            "reason": reason,
            "predicted_reward": None,
            "fit_loss": None,
            "think_seconds": time.perf_counter() - start,
        }

    def _fit(self, torch_seed: int, pending: np.ndarray | None = None) -> FitResult:
        """Fit the surrogate to every observation, from the warm start or a fresh initialisation.

        ``pending`` designs join the data with the worst observed reward (the constant liar, see
        the module docstring); None or empty fits the observations alone, as the paper does.
        """
        generator = torch.Generator().manual_seed(torch_seed)
        if self.warm_start is not None:
            self.surrogate.load_state_dict(self.warm_start)
        else:
            self.surrogate.reset(generator)
        designs, rewards = self.designs, self.rewards
        lied = pending is not None and len(pending) > 0
        if lied:
            designs = np.vstack([designs, pending])
            rewards = np.concatenate([rewards, np.full(len(pending), float(rewards.min()))])
        mean = float(rewards.mean())
        scale = float(rewards.std())
        scale = scale if scale > 0 else 1.0
        x = torch.from_numpy(self.space.to_unit(designs).astype(np.float32))
        y = torch.from_numpy(((rewards - mean) / scale).astype(np.float32))
        result = self.surrogate.fit(x, y, generator, self.fit_settings)
        self._reward_mean, self._reward_scale = mean, scale
        self._fitted_on = self.n_observations
        self._fitted_with_lies = lied
        return result

    # -- the surrogate, for reports and adaptation ---------------------------------------------

    def fit_surrogate(self) -> FitResult:
        """Fit the surrogate to all observations now (its own random stream; asks are unaffected)."""
        if self.n_observations < MIN_OBSERVATIONS:
            raise RuntimeError(f"paperbot: fitting needs at least {MIN_OBSERVATIONS} observations")
        rng = np.random.default_rng([self.seed, self.n_observations, _SAVE_STREAM])
        with fast_cpu_math(self.num_threads):
            return self._fit(int(rng.integers(0, 2**63 - 1)))

    def predict(self, designs: np.ndarray) -> np.ndarray:
        """The last fitted surrogate's predicted rewards (reward units) for designs ``(n, d)`` or ``(d,)``.

        The last fit is the last greedy ask's (pending designs' lies included, if it had any) or
        :meth:`fit_surrogate`'s.
        """
        if self._fitted_on is None:
            raise RuntimeError("paperbot: no surrogate has been fitted yet (call fit_surrogate)")
        z = np.asarray(designs, dtype=float)
        batch = z.reshape(-1, self.space.dim)
        u = torch.from_numpy(self.space.to_unit(batch).astype(np.float32))
        pred = self.surrogate.predict(u).numpy().astype(float) * self._reward_scale + self._reward_mean
        return pred if z.ndim == 2 else pred.reshape(())

    def save_weights(self, path: str | os.PathLike[str]) -> None:
        """Write the surrogate fitted to all observations (fitting it first if needed) for ``warm_start``.

        Weights an ask fitted with pending designs' lies are refitted first: the saved surrogate
        has seen measurements only.
        """
        if self._fitted_on != self.n_observations or self._fitted_with_lies:
            self.fit_surrogate()
        self.surrogate.save(path)


__all__ = ["DEFAULT_EPSILON", "InverseDesignResult", "PaperBot", "inverse_design"]
