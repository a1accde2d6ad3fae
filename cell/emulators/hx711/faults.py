"""What ``paperbot emulate hx711 --faults`` does to the emulated load-cell board, by sample or by chance.

A :class:`HX711FaultPlan` is parsed from a spec in the grammar of :mod:`cell.emulators.fault_spec`.
The board has no input to count, so ``@N`` counts its sample slots: the N-th sample it prints
(or would print, while it hangs: its clock runs on), 1-based from its start, through reboots.

- ``garbage@N``: line noise (the bytes of a reset) spoils sample N's line;
- ``silence:S@N``: the board hangs from sample N for S seconds, then prints on; ``silence@N``
  hangs it for good;
- ``reboot@N``: the board resets before sample N: garbage, its banner, its clock from the start;
- ``unplug@N``: the cable comes out before sample N (the host's port fails from then on);
- ``garbage=P``, ``silence:S=P``, ``reboot=P``: each sample draws the fault with probability P,
  from a stream seeded by ``seed``;
- ``split``: every line is written in two parts with a pause between (a slow USB bridge);
- ``rate:HZ``: the board samples at HZ instead of 80 (``rate:10``: its RATE pin is low).

The plan becomes the board's options (:meth:`HX711FaultPlan.firmware_options`): its rate, split
lines, and the ``script`` that plays the faults at their samples.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cell.emulators.fault_spec import ALWAYS, AT, CHANCE, FaultItem, FaultKind, describe_faults, parse_faults

RATE_HZ = 80.0  #: the board's rate with its RATE pin high, as the paper's fixture runs it


def _seconds(value: float) -> str | None:
    return None if value > 0 else "seconds must be positive"


def _rate(value: float) -> str | None:
    return None if value > 0 else "the rate must be positive"


KINDS: dict[str, FaultKind] = {
    "garbage": FaultKind(frozenset({AT, CHANCE})),
    "silence": FaultKind(frozenset({AT, CHANCE}), "seconds", value_optional=True, check=_seconds),
    "reboot": FaultKind(frozenset({AT, CHANCE})),
    "unplug": FaultKind(frozenset({AT})),
    "split": FaultKind(frozenset({ALWAYS})),
    "rate": FaultKind(frozenset({ALWAYS}), "hz", check=_rate),
}
"""The kinds ``paperbot emulate hx711 --faults`` takes, and their forms."""


@dataclass(frozen=True)
class HX711FaultPlan:
    """The faults of one emulated load-cell board; parse it with :meth:`parse`."""

    items: tuple[FaultItem, ...] = ()

    @classmethod
    def parse(cls, spec: str | None) -> HX711FaultPlan:
        """Parse ``"garbage@40,silence:1.5@200,rate:10"``; empty or None is no faults. A bad item: ValueError naming it."""
        return cls(parse_faults(spec, KINDS, "sample"))

    def describe(self) -> str:
        """The plan as a spec string (``"none"`` when empty)."""
        return describe_faults(self.items)

    @property
    def rate_hz(self) -> float:
        """The board's sample rate: 80 Hz, or the ``rate`` item's."""
        return next((item.value for item in self.items if item.kind == "rate" and item.value), RATE_HZ)

    def firmware_options(self, seed: int = 0) -> dict[str, Any]:
        """The keyword arguments of :class:`~cell.emulators.hx711.firmware.HX711Firmware` that play the plan."""
        return {
            "rate_hz": self.rate_hz,
            "split_lines": any(item.kind == "split" for item in self.items),
            "script": self.script(seed),
        }

    def script(self, seed: int = 0) -> Callable[[int], list[str]]:
        """The board's ``script``: for sample slot ``n``, the actions the faults take before it.

        Each probabilistic item draws once for every slot, whatever the outcome, so the faults
        depend only on ``seed`` and the slot count. A silence that ends schedules its ``resume``.
        """
        rng = random.Random(seed)
        planned: dict[int, list[str]] = {}
        for item in self.items:
            if item.at is not None:
                self._schedule(planned, item, item.at)
        chances = [item for item in self.items if item.probability is not None]

        def actions(slot: int) -> list[str]:
            for item in chances:
                if rng.random() < (item.probability or 0.0):
                    self._schedule(planned, item, slot)
            return planned.pop(slot, [])

        return actions

    def _schedule(self, planned: dict[int, list[str]], item: FaultItem, slot: int) -> None:
        planned.setdefault(slot, []).append(item.kind)
        if item.kind == "silence" and item.value is not None:
            resume_at = slot + max(1, round(item.value * self.rate_hz))
            planned.setdefault(resume_at, []).append("resume")
