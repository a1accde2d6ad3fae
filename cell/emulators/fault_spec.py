"""The ``--faults`` spec of the firmware emulators: ``KIND[:VALUE]`` at a count, by chance, or always.

``paperbot emulate grbl`` and ``paperbot emulate hx711`` take their faults in one grammar, the
xArm emulator's (``collision@12,drop=0.01``) with a value where a fault needs one:

- ``KIND[:VALUE]@N``: at the N-th line received (GRBL) or sample printed (HX711), 1-based;
- ``KIND[:VALUE]=P``: each line or sample draws the fault with probability P;
- ``KIND[:VALUE]``: for the whole run (a board that boots locked, one that samples at 10 Hz).

``VALUE`` is a number: a GRBL error or alarm code, seconds, a sample rate. Each emulator names
its kinds as :class:`FaultKind` (which forms a kind takes, and what its value means) and reads
the parsed :class:`FaultItem` tuple its own way (:mod:`cell.emulators.grbl.faults`,
:mod:`cell.emulators.hx711.faults`). A bad item is a ValueError naming it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

AT, CHANCE, ALWAYS = "at", "chance", "always"  #: the three forms: KIND@N, KIND=P, KIND


@dataclass(frozen=True)
class FaultKind:
    """One kind of fault an emulator can play: its forms and its value."""

    forms: frozenset[str]  #: which of AT, CHANCE and ALWAYS it takes
    value: str | None = None  #: what VALUE means ("code", "seconds"), None if it takes none
    value_optional: bool = False  #: VALUE may be left out
    check: Callable[[float], str | None] | None = None  #: a problem with a value, or None


@dataclass(frozen=True)
class FaultItem:
    """One parsed item: a kind, its value, and when it strikes (``at``, ``probability`` or neither)."""

    kind: str
    value: float | None = None
    at: int | None = None
    probability: float | None = None

    def __str__(self) -> str:
        """The item as it is written in a spec."""
        text = self.kind if self.value is None else f"{self.kind}:{self.value:g}"
        if self.at is not None:
            return f"{text}@{self.at}"
        return text if self.probability is None else f"{text}={self.probability:g}"


def parse_faults(spec: str | None, kinds: Mapping[str, FaultKind], counted: str) -> tuple[FaultItem, ...]:
    """Parse a comma-separated spec into items, in the spec's order; empty or None is no faults.

    ``counted`` names what ``@N`` counts ("line", "sample") for the messages. Two ``@`` items at
    one count, or one kind given twice for the whole run, are refused: which would win is unclear.
    """
    items: list[FaultItem] = []
    taken: dict[int, FaultItem] = {}
    for raw in (spec or "").split(","):
        text = raw.strip()
        if not text:
            continue
        try:
            item = _parse_item(text, kinds, counted)
        except ValueError as exc:
            raise ValueError(f"bad fault item {text!r}: {exc}") from None
        if item.at is not None:
            if item.at in taken:
                raise ValueError(
                    f"bad fault item {text!r}: {counted} {item.at} already gets {taken[item.at]}"
                )
            taken[item.at] = item
        elif item.probability is None and any(i.kind == item.kind and _always(i) for i in items):
            raise ValueError(f"bad fault item {text!r}: {item.kind} is given twice")
        items.append(item)
    return tuple(items)


def describe_faults(items: tuple[FaultItem, ...]) -> str:
    """The items as a spec string (``"none"`` when there are none)."""
    return ",".join(str(item) for item in items) or "none"


def _always(item: FaultItem) -> bool:
    return item.at is None and item.probability is None


def _parse_item(text: str, kinds: Mapping[str, FaultKind], counted: str) -> FaultItem:
    at = probability = None
    if "@" in text:
        text, _, number = text.partition("@")
        at = _integer(number, f"{counted} number")
        if at < 1:
            raise ValueError(f"{counted}s are counted from 1")
    elif "=" in text:
        text, _, chance = text.partition("=")
        probability = _number(chance, "probability")
        if not 0.0 <= probability <= 1.0:
            raise ValueError("a probability is within [0, 1]")
    name, colon, raw_value = (part.strip() for part in text.partition(":"))
    kind = kinds.get(name)
    if kind is None:
        raise ValueError(f"unknown fault kind {name!r}; known: {', '.join(kinds)}")
    form = AT if at is not None else CHANCE if probability is not None else ALWAYS
    if form not in kind.forms:
        shapes = {AT: f"{name}@N", CHANCE: f"{name}=P", ALWAYS: name}
        raise ValueError(
            f"{name} is written {' or '.join(shapes[f] for f in (AT, CHANCE, ALWAYS) if f in kind.forms)}"
        )
    value = None
    if colon:
        if kind.value is None:
            raise ValueError(f"{name} takes no value")
        value = _number(raw_value, kind.value)
        problem = kind.check(value) if kind.check is not None else None
        if problem:
            raise ValueError(problem)
    elif kind.value is not None and not kind.value_optional:
        raise ValueError(f"{name} needs its {kind.value}: {name}:{kind.value.upper()}")
    return FaultItem(name, value, at, probability)


def _number(text: str, what: str) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise ValueError(f"{what} {text.strip()!r} is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{what} {text.strip()!r} is not a finite number")
    return value


def _integer(text: str, what: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise ValueError(f"{what} {text.strip()!r} is not a whole number") from None
