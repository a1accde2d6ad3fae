"""Design spaces: named, bounded parameters in physical units, with a feasible set and projection.

A :class:`DesignSpace` is what every strategy optimises over. Designs are numpy arrays in the
space's own units (mm, degrees, ...); a strategy that wants normalised inputs asks the space for
:meth:`DesignSpace.to_unit` / :meth:`DesignSpace.from_unit`.

The feasible set is the box ``low <= z <= high`` intersected with an optional
:class:`Constraint` (for example "the two folds do not cross"). :meth:`DesignSpace.project` maps
any design onto the nearest feasible one, so that a gradient step or an evolutionary sample that
leaves the set is corrected before anything is built. Safety rule: nothing reaches the cell that
:meth:`DesignSpace.validate` has not accepted.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class DesignError(ValueError):
    """A design that cannot be used: wrong shape, non-finite, or outside the feasible set."""


class Constraint(Protocol):
    """A feasible set inside the box, beyond the bounds themselves.

    Both methods take a batch of designs, shape ``(n, d)``, in the space's units.
    """

    def violation(self, z: np.ndarray) -> np.ndarray:
        """Return, for each design, how far it is from feasible (0 for a feasible design)."""
        ...

    def project(self, z: np.ndarray) -> np.ndarray:
        """Return the nearest feasible designs (inside the box given to the space)."""
        ...


@dataclass(frozen=True)
class DesignSpace:
    """A box of named parameters with units, optionally narrowed by a :class:`Constraint`."""

    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    units: tuple[str, ...] = ()
    constraint: Constraint | None = None
    description: str = ""
    tolerance: float = field(default=1e-6)

    def __post_init__(self) -> None:
        """Check the bounds and freeze the arrays."""
        low = np.asarray(self.low, dtype=float).reshape(-1)
        high = np.asarray(self.high, dtype=float).reshape(-1)
        if len(self.names) != low.size or low.size != high.size:
            raise ValueError(
                f"design space: {len(self.names)} names but {low.size} low and {high.size} high bounds"
            )
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"design space: duplicate parameter names in {list(self.names)}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
            raise ValueError("design space: bounds must be finite with low < high for every parameter")
        units = tuple(self.units) if self.units else ("",) * low.size
        if len(units) != low.size:
            raise ValueError("design space: one unit per parameter")
        low.setflags(write=False)
        high.setflags(write=False)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "units", units)

    @classmethod
    def box(
        cls,
        names: Sequence[str],
        low: Sequence[float],
        high: Sequence[float],
        units: Sequence[str] = (),
    ) -> DesignSpace:
        """A plain box: every design within the bounds is feasible."""
        return cls(tuple(names), np.asarray(low, float), np.asarray(high, float), tuple(units))

    @property
    def dim(self) -> int:
        """Number of parameters."""
        return len(self.names)

    # -- checking -----------------------------------------------------------------------------

    def _as_batch(self, z: np.ndarray | Sequence[float]) -> tuple[np.ndarray, bool]:
        arr = np.asarray(z, dtype=float)
        single = arr.ndim == 1
        arr = arr.reshape(1, -1) if single else arr
        if arr.ndim != 2 or arr.shape[1] != self.dim:
            raise DesignError(f"design has shape {np.shape(z)}, expected ({self.dim},) or (n, {self.dim})")
        return arr, single

    def violation(self, z: np.ndarray) -> np.ndarray:
        """Distance from feasibility of each design (box and constraint), 0 where feasible."""
        batch, single = self._as_batch(z)
        box = np.maximum(self.low - batch, 0.0) + np.maximum(batch - self.high, 0.0)
        total = box.sum(axis=1)
        if self.constraint is not None:
            total = total + self.constraint.violation(np.clip(batch, self.low, self.high))
        return total[0] if single else total

    def is_feasible(self, z: np.ndarray) -> np.ndarray | bool:
        """Whether each design lies in the feasible set (within ``tolerance``)."""
        v = self.violation(z)
        return bool(v <= self.tolerance) if np.ndim(v) == 0 else v <= self.tolerance

    def validate(self, z: np.ndarray | Sequence[float] | Mapping[str, float]) -> np.ndarray:
        """Return ``z`` as a float array if it is a usable design; else raise :class:`DesignError`.

        The error names the offending parameter, so a bad design from a file or a strategy is
        refused with a reason before anything moves.
        """
        arr = self.from_mapping(z) if isinstance(z, Mapping) else np.asarray(z, dtype=float)
        if arr.shape != (self.dim,):
            raise DesignError(f"design has shape {arr.shape}, expected ({self.dim},) for {list(self.names)}")
        for i, name in enumerate(self.names):
            if not np.isfinite(arr[i]):
                raise DesignError(f"design parameter '{name}' is {arr[i]}, not a finite number")
            if arr[i] < self.low[i] - self.tolerance or arr[i] > self.high[i] + self.tolerance:
                raise DesignError(
                    f"design parameter '{name}' = {arr[i]:g} {self.units[i]} is outside "
                    f"[{self.low[i]:g}, {self.high[i]:g}]"
                )
        if self.constraint is not None:
            v = float(self.constraint.violation(arr.reshape(1, -1))[0])
            if v > self.tolerance:
                raise DesignError(f"design {self.as_dict(arr)} is infeasible: {self.describe_violation(arr)}")
        return arr

    def describe_violation(self, z: np.ndarray) -> str:
        """A human sentence for why ``z`` is infeasible (the constraint may say more)."""
        describe = getattr(self.constraint, "describe", None)
        if callable(describe):
            return str(describe(np.asarray(z, float)))
        return f"constraint violated by {float(self.violation(z)):.3g}"

    # -- moving designs -----------------------------------------------------------------------

    def project(self, z: np.ndarray) -> np.ndarray:
        """Nearest feasible design(s): clip to the box, then apply the constraint's projection."""
        batch, single = self._as_batch(z)
        out = np.clip(batch, self.low, self.high)
        if self.constraint is not None:
            out = np.clip(self.constraint.project(out), self.low, self.high)
        return out[0] if single else out

    def sample(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """Uniform designs over the feasible set (rejection from the box, projection as last resort)."""
        count = 1 if n is None else n
        out = np.empty((0, self.dim))
        for _ in range(100):
            draw = rng.uniform(self.low, self.high, size=(max(count, 8) * 2, self.dim))
            if self.constraint is not None:
                draw = draw[self.constraint.violation(draw) <= self.tolerance]
            out = np.vstack([out, draw])
            if len(out) >= count:
                break
        if len(out) < count:  # a very thin feasible set: fall back to projecting box samples
            extra = self.project(rng.uniform(self.low, self.high, size=(count - len(out), self.dim)))
            out = np.vstack([out, extra])
        out = out[:count]
        return out[0] if n is None else out

    def to_unit(self, z: np.ndarray) -> np.ndarray:
        """Map designs from physical units to the unit cube (for networks and kernels)."""
        return (np.asarray(z, float) - self.low) / (self.high - self.low)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Map designs from the unit cube back to physical units."""
        return self.low + np.asarray(u, float) * (self.high - self.low)

    # -- naming -------------------------------------------------------------------------------

    def as_dict(self, z: np.ndarray) -> dict[str, float]:
        """``{name: value}`` for one design, e.g. for run records and status output."""
        arr = np.asarray(z, float).reshape(-1)
        return {name: float(v) for name, v in zip(self.names, arr, strict=True)}

    def from_mapping(self, values: Mapping[str, float]) -> np.ndarray:
        """Array from ``{name: value}``; every parameter must be named, and no other."""
        unknown = sorted(set(values) - set(self.names))
        missing = [n for n in self.names if n not in values]
        if unknown or missing:
            raise DesignError(
                f"design names: unknown {unknown}, missing {missing}; expected {list(self.names)}"
            )
        return np.array([float(values[n]) for n in self.names])
