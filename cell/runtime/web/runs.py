"""The served runs and what a page shows of each, read as ``status``, ``log`` and ``report`` read them.

Nothing here writes to a run directory or takes its lock: the status is :func:`cell.runtime.status.run_status`,
the trials come from the store opened read-only, the tick log through :mod:`cell.runtime.ticklog_reader`'s
rules (a torn last line is skipped), the tree at the last tick is :func:`cell.runtime.tree_at_tick.tree_at`
(the rebuild of ``paperbot log --at-tick``). A run that cannot be read is shown with the reason, never an error.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cell.runtime.log_query import format_record
from cell.runtime.report_data import reason_group, tick_log_faults
from cell.runtime.run_store import open_run_store
from cell.runtime.rundir import RUN_FILE, STARTING_FILE, RunDirectory, RunDirError, RunStartingError
from cell.runtime.status import run_status, starting_status
from cell.runtime.tree_at_tick import NodeState, TickNotInLog, tree_at, tree_shape
from optimizer.stores.rules import StoreError
from trees.errors import TreeError

LOG = logging.getLogger(__name__)
TAIL_BYTES = 64 * 1024
"""How much of the tick log's end is read for its latest lines."""
LATEST_EVENTS = 40
"""How many of the tick log's latest lines a run's page shows."""
SAVED_FILES = (".png", ".jpg", ".jpeg", ".svg", ".csv", ".json", ".txt")
"""The kinds of a trial folder's saved files that its page links to."""


def _is_run(path: Path) -> bool:
    return (path / RUN_FILE).is_file() or (path / STARTING_FILE).is_file()


def find_runs(roots: list[Path]) -> dict[str, Path]:
    """Every served run by its name in the URLs: each root that is a run, and each run directly in a root.

    Read again on every request, so a run started after the dashboard shows up. Names are the
    directories' names; a name two roots share gets its parent's name in front.
    """
    found: list[Path] = []
    for root in roots:
        if _is_run(root):
            found.append(root)
        elif root.is_dir():
            found.extend(sorted(p for p in root.iterdir() if p.is_dir() and _is_run(p)))
    runs: dict[str, Path] = {}
    for path in found:
        name = path.name
        if name in runs and runs[name].resolve() != path.resolve():
            name = f"{path.parent.name}-{path.name}"
        runs.setdefault(name, path)
    return runs


def summary(path: Path) -> dict[str, Any]:
    """The runs list's row of one run: its status object with the last tick's age and the ETA added."""
    try:
        status = run_status(RunDirectory.open(path))
    except RunStartingError as exc:
        status = starting_status(exc)
    except (RunDirError, StoreError, sqlite3.Error, OSError, ValueError) as exc:
        return {"state": "unreadable", "reason": str(exc), "run_dir": str(path)}
    log = path / "ticks.jsonl"
    try:
        status["last_tick_age_s"] = round(time.time() - log.stat().st_mtime, 1)
    except OSError:
        status["last_tick_age_s"] = None
    status["eta_s"] = eta_s(status)
    status["faults_seen"] = dict(tick_log_faults(log))  # the whole run's, as the report counts them
    return status


def eta_s(status: dict[str, Any]) -> float | None:
    """Wall seconds left at the pace so far (trials recorded per wall second); None until one is recorded."""
    done = int(status.get("trials_completed") or 0) + int(status.get("trials_failed") or 0)
    planned = int(status.get("trials_planned") or 0)
    if status.get("state") != "running" or not done or not status.get("wall_s"):
        return None
    return round(float(status["wall_s"]) / done * max(0, planned - done), 1)


def tail_records(log: Path, n: int = LATEST_EVENTS) -> list[dict[str, Any]]:
    """The tick log's last ``n`` whole records (a line still being written is left for the next read)."""
    try:
        with log.open("rb") as f:
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - TAIL_BYTES))
            data = f.read()
    except OSError:
        return []
    lines = data.split(b"\n")
    lines = lines[1:-1] if size > TAIL_BYTES else lines[:-1]  # a partial first line; the last, unfinished
    records = []
    for raw in lines:
        try:
            record = json.loads(raw)
        except ValueError:
            continue
        if isinstance(record, dict):
            records.append(record)
    return records[-n:]


@dataclass
class RunView:
    """What a run's page shows: status, trials, the tree at the last tick, the latest lines, failures, files."""

    status: dict[str, Any]
    trials: list[dict[str, Any]]
    tree: NodeState | None
    tree_tick: int | None
    running: list[str]
    latest: list[str]
    faults: dict[str, int]
    failures: dict[str, int]
    files: dict[int, list[str]]
    figures: list[str]
    problem: str | None = None


def _trials(run: RunDirectory) -> tuple[list[dict[str, Any]], str | None]:
    if not run.store_file.exists() and not isinstance(run.read().get("study"), dict):
        return [], None
    try:
        store = open_run_store(run, readonly=True)
        try:
            records = store.trials()
        finally:
            store.close()
    except (StoreError, sqlite3.Error, OSError) as exc:
        return [], f"the trial store cannot be read: {exc}"
    return [
        {
            "trial": t.trial,
            "state": t.state,
            "reward": t.reward,
            "reason": t.reason,
            "attempts": t.attempts,
            "cell": t.cell,
            "design": t.design,
        }
        for t in records
    ], None


def _tree(run: RunDirectory, last_tick: int | None) -> tuple[NodeState | None, int | None, list[str]]:
    """The tree at the log's last tick with its running branch; the tree not yet ticked before any change."""
    if not run.tree_copy.is_file():
        return None, None, []
    if last_tick is not None:
        try:
            snapshot = tree_at(run.tree_copy, run.tick_log_file, tick=last_tick)
            return snapshot.root, snapshot.tick, [n.path for n in snapshot.running_path()]
        except (TickNotInLog, OSError, ValueError, KeyError, SyntaxError, TreeError):
            pass  # a tree that does not read (XML's ParseError is a SyntaxError), or a log it does not match
    try:
        return tree_shape(run.tree_copy), None, []
    except (OSError, ValueError, SyntaxError, TreeError):
        return None, None, []


def _saved_files(run: RunDirectory) -> dict[int, list[str]]:
    """Each trial folder's saved files, as paths relative to the run directory."""
    folder = run.path / "trials"
    files: dict[int, list[str]] = {}
    if not folder.is_dir():
        return files
    for trial_dir in sorted(folder.iterdir()):
        if not trial_dir.is_dir() or not trial_dir.name.isdigit():
            continue
        names = sorted(
            str(p.relative_to(run.path)) for p in trial_dir.rglob("*") if p.suffix.lower() in SAVED_FILES
        )
        if names:
            files[int(trial_dir.name)] = names
    return files


REPORT_FOLDER = "report"
"""Where ``paperbot report RUN_DIR --out RUN_DIR/report`` puts the report's figures, which the page shows."""


def _figures(run: RunDirectory) -> list[str]:
    """The report's figures in ``RUN_DIR/report`` (paths relative to the run directory), if it was written there."""
    folder = run.path / REPORT_FOLDER
    if not folder.is_dir():
        return []
    return sorted(str(p.relative_to(run.path)) for p in folder.glob("*.png") if p.is_file())


def view(path: Path) -> RunView:
    """Read everything a run's page shows, once (read-only); what cannot be read is said on the page, never raised.

    A reading that fails in a way :func:`_view` does not expect (a file half-written in a way no
    reader here knows) is logged with its traceback and shown as the run's problem: the page,
    and its stream, go on.
    """
    try:
        return _view(path)
    except Exception as exc:
        LOG.exception("reading %s", path)
        reason = f"the dashboard could not read it: {type(exc).__name__}: {exc}"
        status = {"state": "unreadable", "reason": reason, "run_dir": str(path)}
        return RunView(status, [], None, None, [], [], {}, {}, {}, [], problem=reason)


def _view(path: Path) -> RunView:
    status = summary(path)
    empty = RunView(status, [], None, None, [], [], {}, {}, {}, [])
    if status["state"] in ("unreadable", "starting"):
        return empty
    try:
        run = RunDirectory.open(path)
        trials, problem = _trials(run)
    except (RunDirError, OSError, ValueError) as exc:
        empty.problem = str(exc)
        return empty
    tail = tail_records(run.tick_log_file)
    ticks = [r["tick"] for r in tail if isinstance(r.get("tick"), int)]
    tree, tree_tick, running = _tree(run, max(ticks) if ticks else None)
    failures = Counter(reason_group(t["reason"]) for t in trials if t["state"] == "failed")
    return RunView(
        status=status,
        trials=trials,
        tree=tree,
        tree_tick=tree_tick,
        running=running,
        latest=[format_record(r) for r in tail],
        faults=status.get("faults_seen") or {},
        failures=dict(failures),
        files=_saved_files(run),
        figures=_figures(run),
        problem=problem,
    )


SHOWN_LOG_LINES = 500
"""The most lines a log query's page shows (its last ones); the count says how many matched."""


def query_number(key: str, text: str | None) -> int | None:
    """A query's number (None when not given); ValueError naming ``key`` otherwise."""
    if text is None or not text.strip():
        return None
    if not text.strip().lstrip("-").isdigit():
        raise ValueError(f"{key}: {text!r} is not a number")
    return int(text)


def log_lines(path: Path, query: dict[str, str]) -> tuple[list[str], int]:
    """The tick log's lines that ``paperbot log`` would print with these filters: (the last shown, how many matched).

    ``query``: ``trial``, ``tick``, ``session`` (numbers), ``node`` (a glob or part of a path),
    ``status`` (a comma list) and ``failures`` (``1``: FAILURE changes but the trial loop's normal
    end, as ``--failures``). Raises ValueError (LogQueryError) naming a filter it cannot read.
    """
    from cell.runtime.log_query import LogFilter, TrialLoopEnd, parse_statuses
    from cell.runtime.ticklog_reader import read_tick_log

    def number(key: str) -> int | None:
        return query_number(key, query.get(key))

    failures = query.get("failures") in ("1", "on", "true")
    status_text = query.get("status", "").strip() or ("FAILURE" if failures else None)
    trial, tick = number("trial"), number("tick")
    wanted = LogFilter(
        trial=trial,
        tick=tick,
        statuses=parse_statuses(status_text),
        node=query.get("node", "").strip() or None,
        session=number("session"),
    )
    loop_end = TrialLoopEnd() if failures else None
    shown: list[str] = []
    matched = 0
    for record in read_tick_log(path / "ticks.jsonl", trial=trial, tick=tick):
        if not wanted.shows(record) or (loop_end is not None and loop_end(record)):
            continue
        matched += 1
        shown.append(format_record(record))
        if len(shown) > SHOWN_LOG_LINES:
            del shown[0]
    return shown, matched


def tree_then(path: Path, tick: int | None, trial: int | None) -> tuple[NodeState, int, list[str], str]:
    """The tree at ``tick``, or when ``trial`` ended (``paperbot log --at-tick N`` / ``--trial N --tree``).

    Returns (root, tick, running branch, what it is); raises TickNotInLog (a sentence) where the log has no such moment.
    """
    run = RunDirectory.open(path)
    snapshot = tree_at(run.tree_copy, run.tick_log_file, tick=tick, trial=None if tick is not None else trial)
    trial_text = f"trial {snapshot.trial}" if snapshot.trial is not None else "between trials"
    return (
        snapshot.root,
        snapshot.tick,
        [n.path for n in snapshot.running_path()],
        f"tick {snapshot.tick}, session {snapshot.session}, {trial_text}",
    )
