"""Acquisition functions: how much a design is worth trying, from a predicted mean and spread.

Both take tensors of the surrogate's mean and spread (standard deviation) for a batch of
designs, in the surrogate's own (transformed, standardised) reward units, and are
differentiable, so that candidates can climb them by gradient ascent. Higher is better. At equal
means both prefer the design with the larger spread: an unexplored design is worth more than a
well-known one that is predicted to be as good.

- :func:`upper_confidence_bound`: ``mean + beta * spread`` (Srinivas et al., ICML 2010).
- :func:`log_expected_improvement`: the logarithm of the expected improvement over ``best``
  under a normal predictive distribution, computed so that it stays finite and informative far
  below ``best`` (the point of LogEI, Ament et al., NeurIPS 2023), where plain EI underflows to
  zero and its gradient vanishes.
"""

from __future__ import annotations

import math

import torch

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_SQRT_HALF_PI = math.sqrt(math.pi / 2)


def upper_confidence_bound(mean: torch.Tensor, spread: torch.Tensor, beta: float) -> torch.Tensor:
    """``mean + beta * spread``; ``beta >= 0`` sets how much an unknown region is worth."""
    if beta < 0:
        raise ValueError(f"upper confidence bound: beta must be >= 0, got {beta}")
    return mean + beta * spread


def log_h(z: torch.Tensor) -> torch.Tensor:
    """``log(phi(z) + z * Phi(z))``, the log of expected improvement at unit spread, for any ``z``.

    For ``z < 0`` it is ``log phi(z) + log1p(z * Phi(z) / phi(z))`` with the ratio written as
    ``sqrt(pi / 2) * erfcx(-z / sqrt(2))``, which neither underflows nor cancels badly in float64.
    """
    z = z.to(torch.float64)
    positive = z.clamp(min=0.0)
    direct = torch.log(
        torch.exp(-0.5 * positive * positive - _LOG_SQRT_2PI) + positive * torch.special.ndtr(positive)
    )
    negative = z.clamp(max=0.0)
    ratio = _SQRT_HALF_PI * torch.special.erfcx(-negative / math.sqrt(2))
    # z * ratio -> -1 + 1/z^2 for very negative z; keep it from rounding to -1
    tail = (
        -0.5 * negative * negative - _LOG_SQRT_2PI + torch.log1p((negative * ratio).clamp(min=-1.0 + 1e-15))
    )
    return torch.where(z >= 0, direct, tail)


def log_expected_improvement(mean: torch.Tensor, spread: torch.Tensor, best: float) -> torch.Tensor:
    """``log E[max(Y - best, 0)]`` for ``Y ~ Normal(mean, spread^2)``; spread must be > 0."""
    spread = spread.to(torch.float64).clamp(min=1e-12)
    z = (mean.to(torch.float64) - best) / spread
    return log_h(z) + torch.log(spread)


__all__ = ["log_expected_improvement", "log_h", "upper_confidence_bound"]
