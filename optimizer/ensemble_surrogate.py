"""An ensemble of small MLPs stored as stacked weights, trained together in one batched pass.

What: ``members`` networks ``f_k(u) = g_k(u) + prior_scale * p_k(u)`` on inputs in ``[-1, 1]^d``,
where ``g_k`` is trained and ``p_k`` is a fixed, randomly initialised network of the same shape
(a *randomised prior function*, Osband, Aslanides and Cassirer, NeurIPS 2018). Each ``g_k`` is
fitted to the same data from its own initialisation, so the members agree where there are
observations and keep their priors' disagreement where there are none: the spread of the
ensemble is a measure of how little the data say about a design.

How it is fast on a small CPU: every layer of all members is one batched matrix product
(``baddbmm`` over a ``(members, n, width)`` stack), the backward pass of the mean-squared error
is written out (no autograd graph), all parameters live in one flat tensor so that the AdamW
update is a single fused kernel call per step (the same kernel :mod:`optimizer.surrogate` uses),
and the fit is full-batch (every observation at every step: with at most a few hundred
observations that costs no more than a minibatch, and it removes minibatch noise from the fit).
Predictions with input gradients (for the acquisition's ascent) use autograd on the same
weights, which is simpler and costs little at that size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.nn import functional

_FUSED_ADAMW = getattr(torch, "_fused_adamw_", None)


@dataclass(frozen=True)
class EnsembleFitSettings:
    """The networks' shape and how they are trained."""

    members: int = 10
    width: int = 64
    hidden_layers: int = 2
    prior_scale: float = 1.0
    steps: int = 500
    learning_rate: float = 0.01
    final_learning_rate: float = 0.001
    weight_decay: float = 1e-4

    def __post_init__(self) -> None:
        """Refuse settings that cannot work."""
        if self.members < 2 or self.width < 1 or self.hidden_layers < 1 or self.steps < 1:
            raise ValueError(
                "ensemble: members >= 2, width >= 1, hidden_layers >= 1 and steps >= 1 are required"
            )
        if not (self.learning_rate > 0 and 0 < self.final_learning_rate <= self.learning_rate):
            raise ValueError("ensemble: 0 < final_learning_rate <= learning_rate is required")
        if self.prior_scale < 0 or self.weight_decay < 0:
            raise ValueError("ensemble: prior_scale and weight_decay must be >= 0")


class StackedEnsemble:
    """``members`` MLPs (SiLU between layers, scalar output) with stacked weights and fixed priors."""

    def __init__(self, in_dim: int, settings: EnsembleFitSettings, generator: torch.Generator) -> None:
        """Members initialised like ``nn.Linear`` (uniform in +-1/sqrt(fan_in)), from ``generator``."""
        self.settings = settings
        self.in_dim = int(in_dim)
        k, width = settings.members, settings.width
        sizes = [self.in_dim] + [width] * settings.hidden_layers + [1]
        self.shapes = list(zip(sizes[:-1], sizes[1:], strict=True))
        count = sum(k * (i * o + o) for i, o in self.shapes)
        self.flat = torch.empty(count)
        self.weights, self.biases = self._views(self.flat)
        self.prior_flat = torch.empty(count)
        self.prior_weights, self.prior_biases = self._views(self.prior_flat)
        for weights, biases in ((self.weights, self.biases), (self.prior_weights, self.prior_biases)):
            for w, b in zip(weights, biases, strict=True):
                bound = 1.0 / math.sqrt(w.shape[1])
                w.uniform_(-bound, bound, generator=generator)
                b.uniform_(-bound, bound, generator=generator)

    def _views(self, flat: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        k = self.settings.members
        weights, biases, offset = [], [], 0
        for fan_in, fan_out in self.shapes:
            weights.append(flat[offset : offset + k * fan_in * fan_out].view(k, fan_in, fan_out))
            offset += k * fan_in * fan_out
            biases.append(flat[offset : offset + k * fan_out].view(k, 1, fan_out))
            offset += k * fan_out
        return weights, biases

    @staticmethod
    def _forward(weights: list[torch.Tensor], biases: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        h = x
        last = len(weights) - 1
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = functional.silu(h)
        return h.squeeze(-1)

    def _stack(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float32)
        if x.ndim != 2 or x.shape[1] != self.in_dim:
            raise ValueError(f"ensemble input has shape {tuple(x.shape)}, expected (n, {self.in_dim})")
        return x.unsqueeze(0).expand(self.settings.members, -1, -1)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Every member's prediction for inputs ``(n, in_dim)`` in ``[-1, 1]``: shape ``(members, n)``.

        Differentiable with respect to ``x`` (not the weights), for the acquisition's ascent.
        """
        xs = self._stack(x)
        out = self._forward(self.weights, self.biases, xs)
        if self.settings.prior_scale > 0:
            out = out + self.settings.prior_scale * self._forward(self.prior_weights, self.prior_biases, xs)
        return out

    def fit(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Train every member on all of ``(x, y)`` (mean-squared error); returns the final mean loss.

        AdamW with a cosine learning rate from ``learning_rate`` down to ``final_learning_rate``:
        the high start moves the members far from their initialisation quickly, the low end lets
        them settle on the data (measured: the low end halves the training error on Branin).
        """
        s = self.settings
        xs = self._stack(x).contiguous()
        y = torch.as_tensor(y, dtype=torch.float32).reshape(-1)
        n = xs.shape[1]
        if y.shape[0] != n or n < 1:
            raise ValueError(f"ensemble fit: {n} inputs and {y.shape[0]} targets")
        if not (torch.isfinite(xs).all() and torch.isfinite(y).all()):
            raise ValueError("ensemble fit: inputs and targets must be finite")
        with torch.no_grad():
            target = y.expand(s.members, n)
            if s.prior_scale > 0:
                target = target - s.prior_scale * self._forward(self.prior_weights, self.prior_biases, xs)
            target = target.unsqueeze(-1).contiguous()
            grad_flat = torch.zeros_like(self.flat)
            grad_w, grad_b = self._views(grad_flat)
            exp_avg = torch.zeros_like(self.flat)
            exp_avg_sq = torch.zeros_like(self.flat)
            counts = torch.arange(1, s.steps + 1, dtype=torch.float32).unbind(0)
            fallback = None
            if _FUSED_ADAMW is None:
                self.flat.grad = grad_flat
                fallback = torch.optim.AdamW([self.flat], lr=s.learning_rate, weight_decay=s.weight_decay)
            layers = len(self.weights)
            pre: list[torch.Tensor] = [torch.empty(0)] * layers
            act: list[torch.Tensor] = [xs] + [torch.empty(0)] * layers
            scale = 2.0 / n
            loss = torch.tensor(float("nan"))
            try:
                for t in range(s.steps):
                    h = xs
                    for i in range(layers):
                        z = torch.baddbmm(self.biases[i], h, self.weights[i])
                        if i < layers - 1:
                            pre[i] = z
                            h = functional.silu(z)
                            act[i + 1] = h
                        else:
                            h = z
                    residual = h - target
                    g = residual * scale
                    for i in range(layers - 1, -1, -1):
                        torch.bmm(act[i].transpose(1, 2), g, out=grad_w[i])
                        torch.sum(g, 1, keepdim=True, out=grad_b[i])
                        if i > 0:
                            g = torch.bmm(g, self.weights[i].transpose(1, 2))
                            g = torch.ops.aten.silu_backward(g, pre[i - 1])
                    progress = t / max(1, s.steps - 1)
                    lr = s.final_learning_rate + 0.5 * (s.learning_rate - s.final_learning_rate) * (
                        1 + math.cos(math.pi * progress)
                    )
                    if fallback is not None:
                        for group in fallback.param_groups:
                            group["lr"] = lr
                        fallback.step()
                    else:
                        _FUSED_ADAMW(
                            [self.flat],
                            [grad_flat],
                            [exp_avg],
                            [exp_avg_sq],
                            [],
                            [counts[t]],
                            lr=lr,
                            beta1=0.9,
                            beta2=0.999,
                            weight_decay=s.weight_decay,
                            eps=1e-8,
                            amsgrad=False,
                            maximize=False,
                        )
                    if t == s.steps - 1:
                        loss = (residual * residual).mean()
            finally:
                self.flat.grad = None
        return float(loss)


__all__ = ["EnsembleFitSettings", "StackedEnsemble"]
