"""What ``paperbot emulate grbl --faults`` does to the emulated GRBL, by line number or by chance.

A :class:`GrblFaultPlan` is parsed from a spec in the grammar of :mod:`cell.emulators.fault_spec`
and becomes :class:`~cell.emulators.grbl.firmware.GrblFirmware`'s own misbehaviour options, so
the faults are the firmware's, played exactly where they are asked for. Lines are counted from 1,
the non-empty lines GRBL received (the wake-up's empty lines do not count):

- ``error:CODE@N``: line N is answered ``error:CODE`` (any of GRBL 1.1h's codes) instead of run;
- ``alarm:CODE@N``: ``ALARM:CODE`` on line N: 1 a hard limit its move trips, 2 a soft limit
  (both lock GRBL until a soft reset), 4 or 5 a failed probe;
- ``slow:S@N``: line N's ``ok`` comes S seconds late, the machine in ``Run`` (a full planner);
- ``silent@N``: from line N on, GRBL says nothing at all (a hung controller);
- ``unplug@N``: the cable comes out as line N arrives (the host's port fails from then on);
- ``error:CODE=P``, ``alarm:CODE=P``, ``slow:S=P``: each line draws the fault with probability P,
  from a stream seeded by ``seed`` (the draws are made for the first :data:`DRAWN_LINES` lines);
- ``locked``: GRBL boots in its alarm lock (``[MSG:'$H'|'$X' to unlock]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cell.emulators.fault_spec import ALWAYS, AT, CHANCE, FaultItem, FaultKind, describe_faults, parse_faults

#: The ``error:N`` codes GRBL 1.1h answers (report.h: STATUS_* 1-17 and 20-38), kept here and not
#: taken from the driver's table, so that the emulator never learns GRBL from the code it tests.
ERROR_CODES = frozenset([*range(1, 18), *range(20, 39)])
#: Lines a probabilistic fault is drawn for, in advance (a gripper cut is a few dozen lines).
DRAWN_LINES = 1_000_000
#: The alarms a line can raise (GrblFirmware's ``alarms``): hard limit, soft limit, probe fails.
LINE_ALARMS = (1, 2, 4, 5)


def _error_code(value: float) -> str | None:
    if value in ERROR_CODES:
        return None
    return f"GRBL 1.1h has no error:{value:g}; its codes are {_ranges(sorted(ERROR_CODES))}"


def _ranges(codes: list[int]) -> str:
    """``[1, 2, 3, 5]`` as ``"1-3, 5"``."""
    runs: list[list[int]] = []
    for code in codes:
        if runs and code == runs[-1][-1] + 1:
            runs[-1].append(code)
        else:
            runs.append([code])
    return ", ".join(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]) for run in runs)


def _alarm_code(value: float) -> str | None:
    if value in LINE_ALARMS:
        return None
    return f"ALARM:{value:g} does not come from a line: 1 (hard limit), 2 (soft limit), 4 or 5 (probe)"


def _seconds(value: float) -> str | None:
    return None if value > 0 else "seconds must be positive"


KINDS: dict[str, FaultKind] = {
    "error": FaultKind(frozenset({AT, CHANCE}), "code", check=_error_code),
    "alarm": FaultKind(frozenset({AT, CHANCE}), "code", check=_alarm_code),
    "slow": FaultKind(frozenset({AT, CHANCE}), "seconds", check=_seconds),
    "silent": FaultKind(frozenset({AT})),
    "unplug": FaultKind(frozenset({AT})),
    "locked": FaultKind(frozenset({ALWAYS})),
}
"""The kinds ``paperbot emulate grbl --faults`` takes, and their forms."""

_OPTION = {"error": "errors", "alarm": "alarms", "slow": "slow_lines"}  # per-line kinds: firmware option


@dataclass(frozen=True)
class GrblFaultPlan:
    """The faults of one emulated GRBL; parse it with :meth:`parse`, apply it with :meth:`firmware_options`."""

    items: tuple[FaultItem, ...] = ()

    @classmethod
    def parse(cls, spec: str | None) -> GrblFaultPlan:
        """Parse ``"error:33@12,slow:2@5,locked"``; empty or None is no faults. A bad item: ValueError naming it."""
        return cls(parse_faults(spec, KINDS, "line"))

    def describe(self) -> str:
        """The plan as a spec string (``"none"`` when empty)."""
        return describe_faults(self.items)

    def firmware_options(self, seed: int = 0) -> dict[str, Any]:
        """The keyword arguments of :class:`~cell.emulators.grbl.firmware.GrblFirmware` that play the plan.

        A line gets one fault: an ``@`` item's, else the first drawn of the probabilistic items
        in the spec's order (each item draws for every line, so the draws depend only on ``seed``).
        """
        per_line: dict[str, dict[int, float]] = {option: {} for option in _OPTION.values()}
        taken: set[int] = set()
        options: dict[str, Any] = {}
        for item in self.items:
            if item.at is None:
                continue
            taken.add(item.at)
            if item.kind in _OPTION:
                per_line[_OPTION[item.kind]][item.at] = item.value
            elif item.kind == "silent":
                options["silent_from_line"] = item.at
            else:
                options["unplug_from_line"] = item.at
        rng = np.random.default_rng(seed)
        for item in self.items:
            if item.probability is None:
                continue
            drawn = np.flatnonzero(rng.random(DRAWN_LINES) < item.probability) + 1
            for line in (int(n) for n in drawn if n not in taken):
                taken.add(line)
                per_line[_OPTION[item.kind]][line] = item.value
        options["errors"] = {line: int(code) for line, code in per_line["errors"].items()}
        options["alarms"] = {line: int(code) for line, code in per_line["alarms"].items()}
        options["slow_lines"] = per_line["slow_lines"]
        options["start_in_alarm"] = any(item.kind == "locked" for item in self.items)
        return options
