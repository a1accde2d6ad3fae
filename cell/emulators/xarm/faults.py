"""Which motion commands the emulated xArm spoils, and how.

A :class:`FaultPlan` is parsed from a short spec such as ``"collision@3,stall=0.05"``:

- ``KIND@N``: the fault strikes the N-th motion command the controller receives (1-based,
  counting motion frames: MOVE_LINE, MOVE_JOINT and their blended/relative/home variants);
- ``KIND=P``: each motion command draws the fault with probability P from a random stream
  seeded by the emulator's ``seed``, so a run is reproducible.

Kinds: ``collision`` (controller error 31, the arm stops where it is), ``stall`` (the motion never
completes: state stays moving, the pose stops changing), ``drop`` (the controller drops its client
connections mid-motion) and ``estop`` (the emergency stop button is pressed mid-motion).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

FAULT_KINDS: tuple[str, ...] = ("collision", "stall", "drop", "estop")

#: Where along a motion (fraction of its duration) a planned fault strikes.
DEFAULT_AT_FRACTION = 0.5


def check_kind(kind: str) -> str:
    """``kind`` if it is a known fault kind, else ValueError naming it and the known ones."""
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault kind {kind!r}; known: {', '.join(FAULT_KINDS)}")
    return kind


@dataclass(frozen=True)
class FaultPlan:
    """Faults by motion-command number and by probability; immutable, parse it with :meth:`parse`."""

    at_command: tuple[tuple[int, str], ...] = ()
    probabilities: tuple[tuple[str, float], ...] = ()

    @classmethod
    def parse(cls, spec: str | None) -> FaultPlan:
        """Parse ``"KIND@N,KIND=P,..."``; an empty or None spec is no faults. Bad item: ValueError naming it."""
        at: dict[int, str] = {}
        probs: list[tuple[str, float]] = []
        for raw in (spec or "").split(","):
            item = raw.strip()
            if not item:
                continue
            if "@" in item:
                kind, _, number = item.partition("@")
                try:
                    check_kind(kind.strip())
                    n = int(number.strip())
                except ValueError as exc:
                    raise ValueError(f"bad fault item {item!r}: {exc}") from None
                if n < 1:
                    raise ValueError(f"bad fault item {item!r}: command numbers start at 1")
                if n in at:
                    raise ValueError(f"bad fault item {item!r}: motion command {n} already gets {at[n]!r}")
                at[n] = kind.strip()
            elif "=" in item:
                kind, _, value = item.partition("=")
                try:
                    check_kind(kind.strip())
                    p = float(value.strip())
                except ValueError as exc:
                    raise ValueError(f"bad fault item {item!r}: {exc}") from None
                if not 0.0 <= p <= 1.0:
                    raise ValueError(f"bad fault item {item!r}: probability must be within [0, 1]")
                probs.append((kind.strip(), p))
            else:
                raise ValueError(f"bad fault item {item!r}: expected KIND@N or KIND=P")
        return cls(tuple(sorted(at.items())), tuple(probs))

    def __bool__(self) -> bool:
        """True when the plan can produce any fault."""
        return bool(self.at_command) or any(p > 0 for _, p in self.probabilities)

    def fault_for(self, command_number: int, rng: random.Random) -> str | None:
        """The fault kind for the ``command_number``-th motion command, or None.

        Every probabilistic item draws once per command (whatever the outcome) so the stream,
        and with it the whole run, depends only on the seed and the command count.
        """
        drawn = [kind for kind, p in self.probabilities if rng.random() < p]
        for n, kind in self.at_command:
            if n == command_number:
                return kind
        return drawn[0] if drawn else None

    def describe(self) -> str:
        """The plan as a spec string (``"none"`` when empty)."""
        items = [f"{kind}@{n}" for n, kind in self.at_command] + [
            f"{kind}={p:g}" for kind, p in self.probabilities
        ]
        return ",".join(items) if items else "none"
