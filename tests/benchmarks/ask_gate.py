"""Run one ``paperbot`` cell whose asks are held open until every other cell of the study is asking too.

``study_cells.py --overlap gated`` starts its cells through this script instead of
``python -m cell.runtime.cli``, so that the cells' asks overlap for certain, across real
processes: each ask, once its design is computed and before the cell proposes it, waits at a
barrier shared through a directory until every other cell that has not finished is waiting
there as well; they are released together, so each has computed its design with the same
knowledge of the others' and none has yet proposed it (the case the proposal's own check in the
store must catch). The barrier is the benchmark's, not the product's: it wraps the optimizer the
session builds and then runs the CLI unchanged.

    python tests/benchmarks/ask_gate.py GATE_DIR CELL_NAME CELLS -- run airplane --study URL ...

``GATE_DIR/gate.json`` holds the barrier (its generation, the cells waiting, those finished;
changed under ``fcntl.flock`` on ``GATE_DIR/gate.lock``); every release is appended to
``GATE_DIR/releases.jsonl`` (the cells released together), which the benchmark reads to count
the asks that were held together. A cell marks itself finished when it exits, so the others'
last asks are not held for a cell that will not ask again. A wait longer than ``HOLD_CEILING_S``
proceeds alone (recorded as such): a barrier bug costs a slow run, never a hang.
"""

from __future__ import annotations

import atexit
import fcntl
import json
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

HOLD_CEILING_S = 600.0
POLL_S = 0.005


class AskGate:
    """A barrier across processes, in a directory: :meth:`hold` returns once every live cell holds an ask."""

    def __init__(self, directory: Path, cell: str, cells: list[str]) -> None:
        self.directory, self.cell, self.cells = directory, cell, set(cells)
        self.state_path = directory / "gate.json"
        self.lock_path = directory / "gate.lock"
        self.releases_path = directory / "releases.jsonl"

    @contextmanager
    def _locked_state(self) -> Iterator[dict[str, Any]]:
        with open(self.lock_path, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                state = (
                    json.loads(self.state_path.read_text())
                    if self.state_path.exists()
                    else {"generation": 0, "waiting": [], "finished": []}
                )
                yield state
                scratch = self.state_path.with_suffix(".tmp")
                scratch.write_text(json.dumps(state))
                os.replace(scratch, self.state_path)  # the cells polling it read a whole state
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def _release_if_all_here(self, state: dict[str, Any]) -> None:
        """Open the barrier when every cell is waiting or finished (called under the lock)."""
        if state["waiting"] and self.cells <= set(state["waiting"]) | set(state["finished"]):
            with open(self.releases_path, "a") as log:
                log.write(json.dumps({"generation": state["generation"], "cells": state["waiting"]}) + "\n")
            state["generation"] += 1
            state["waiting"] = []

    def hold(self) -> None:
        """Wait here until every other live cell is waiting too (or :data:`HOLD_CEILING_S` passed)."""
        with self._locked_state() as state:
            generation = state["generation"]
            state["waiting"].append(self.cell)
            self._release_if_all_here(state)
        deadline = time.monotonic() + HOLD_CEILING_S
        while time.monotonic() < deadline:
            if json.loads(self.state_path.read_text())["generation"] != generation:
                return
            time.sleep(POLL_S)
        with self._locked_state() as state:  # proceed alone, and say so
            if self.cell in state["waiting"]:
                state["waiting"].remove(self.cell)
            with open(self.releases_path, "a") as log:
                log.write(json.dumps({"generation": None, "cells": [self.cell], "timed_out": True}) + "\n")

    def finish(self) -> None:
        """This cell asks no more: stop holding the others for it."""
        with self._locked_state() as state:
            state["finished"].append(self.cell)
            self._release_if_all_here(state)


def install(gate: AskGate) -> None:
    """Make every optimizer the session builds hold each computed design at ``gate`` before returning it."""
    import cell.runtime.optimizer_catch_up as catch_up  # where the session makes its optimizer

    make_optimizer = catch_up.make_optimizer

    def gated_make_optimizer(*args: Any, **kwargs: Any) -> Any:
        optimizer = make_optimizer(*args, **kwargs)
        ask = optimizer.ask

        def held_ask(pending: Any = None) -> Any:
            design = ask(pending=pending)
            gate.hold()
            return design

        optimizer.ask = held_ask
        return optimizer

    catch_up.make_optimizer = gated_make_optimizer
    atexit.register(gate.finish)


def main() -> int:
    """Install the gate named on the command line, then run the CLI with the arguments after ``--``."""
    if len(sys.argv) < 5 or sys.argv[4] != "--":
        raise SystemExit(__doc__.split("\n\n")[1])
    directory, cell, cells = Path(sys.argv[1]), sys.argv[2], sys.argv[3].split(",")
    directory.mkdir(parents=True, exist_ok=True)
    install(AskGate(directory, cell, cells))
    from cell.runtime.cli import main as cli_main

    return cli_main(sys.argv[5:])


if __name__ == "__main__":
    sys.exit(main())
