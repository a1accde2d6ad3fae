"""What ``paperbot status`` reports: a run's state, counts and best trial, read from its directory.

The JSON form is an interface other tools rely on (DESIGN.md)::

    {"task": str, "optimizer": str, "seed": int,
     "state": "starting|running|paused|completed|aborted|failed",
     "trials_planned": int, "trials_completed": int, "trials_failed": int,
     "best": {"trial": int, "reward": float, "design": {name: value}} | null,
     "reward_unit": "m" | "N" | null, ...}

``reward_unit`` is the unit of every reward in it (its task's, :mod:`cell.tasks`; null for a task
this package does not know). ``clock`` says whether the cell ran on simulated time or the wall
clock; ``started_at`` and ``last_tick_at`` are local wall times (ISO 8601), ``wall_s`` the wall
time its sessions took (a session still running counts until now).
Status only reads: it opens the store read-only and never takes the run's lock.

A run in a study that several cells share (``paperbot run --study``) counts the study's trials
and best; its state and trial in progress are its cell's own, and ``study`` names the study,
this run's cell, every cell's counts and the study's ``wall_s`` (from its first event, any
cell's, to its latest, or to now while this cell runs; null for a run with its own store).

A run that ``paperbot run`` is still creating (checking its tree, cell and optimizer, before
run.json exists) has the state ``starting``: the same keys, those not known yet null or zero
(:func:`starting_status`).

A run whose process died without recording an end (``kill -9``, power loss) still says
``running`` in its store; ``stale`` is then true: no process holds its lock (on this host, at
once), or, where that cannot be told, nothing has ticked for a minute.
"""

from __future__ import annotations

import socket
import time
from datetime import datetime
from typing import Any

from cell.runtime.run_answer import format_answer, read_answer
from cell.runtime.run_store import open_run_store, study_entry
from cell.runtime.rundir import (
    RunDirectory,
    RunStartingError,
    lock_held,
    lock_holder_alive,
    read_lock_holder,
)

STALE_AFTER_S = 60.0


def _store_readings(
    run: RunDirectory, unborn: bool, study: dict[str, Any] | None
) -> tuple[dict[str, int], Any, Any, Any, Any, Any]:
    """(counts, best, run state, trial in progress, the study's cells, its event span) from the store, read-only.

    Nothing if it was never created; the cells and the span only for a run in a shared study (else None).
    """
    if unborn:  # killed between run.json and the store's tables: nothing recorded yet
        return {"completed": 0, "failed": 0}, None, None, None, None, None
    store = open_run_store(run, readonly=True)
    try:
        cells = store.cells() if study is not None else None  # type: ignore[attr-defined]
        span = store.event_span() if study is not None else None
        return store.counts(), store.best(), store.run_state(), store.in_progress(), cells, span
    finally:
        store.close()


def _sessions_wall_s(sessions: list[dict[str, Any]], running: bool, last_tick_wall: float | None) -> float:
    """The wall time the run's sessions took: each ended one's own, the one still open until now.

    A session records its wall time when it ends; one without an end is still running (counted
    until now) or was killed (counted until its last tick).
    """
    total = 0.0
    for session in sessions:
        if "wall_s" in session:
            total += float(session["wall_s"])
        elif "started" in session:
            until = time.time() if running else last_tick_wall
            if until is not None:
                total += max(0.0, until - float(session["started"]))
    return total


def _study_wall_s(span: tuple[float, float] | None, running: bool) -> float | None:
    """The study's wall time: from its first event (any cell's) to its latest, or to now while this cell runs."""
    if span is None:
        return None
    first, last = span
    return max(0.0, (time.time() if running else last) - first)


def run_status(run: RunDirectory) -> dict[str, Any]:
    """The status object of ``run``."""
    config = run.read()
    unborn = run.check_store()
    entry = study_entry(config)
    counts, best, state, current, cells, span = _store_readings(run, unborn, entry)
    sessions = config.get("sessions", [])
    last = sessions[-1] if sessions else {}
    first = sessions[0] if sessions else {}
    last_tick_wall = run.tick_log_file.stat().st_mtime if run.tick_log_file.exists() else None
    log_age = time.time() - last_tick_wall if last_tick_wall is not None else None
    stale = bool(state and state[0] == "running" and _gone(run, log_age))
    running = bool(state and state[0] == "running" and not stale)
    return {
        "task": config["task"],
        "optimizer": config["optimizer"],
        "seed": int(config["seed"]),
        "state": state[0] if state else "paused",
        "reason": state[1] if state else "not started",
        "trials_planned": int(config["trials_planned"]),
        "trials_completed": counts["completed"],
        "trials_failed": counts["failed"],
        "trial_in_progress": (
            {"trial": current.trial, "state": current.state, "attempts": current.attempts}
            if current
            else None
        ),
        "best": (
            {"trial": best.trial, "reward": float(best.reward), "design": best.design}
            if best is not None and best.reward is not None
            else None
        ),
        "reward_unit": _reward_unit(config["task"]),
        "answer": read_answer(run.path),
        "space": config["space"],
        "run_dir": str(run.path),
        "sessions": len(sessions),
        "optimizer_wait_s": sum(s.get("optimizer_wait_s", 0.0) for s in sessions),
        "faults": last.get("faults", {}),
        "clock": "simulated" if _simulated(config["cell"]) else "wall",
        "cell_kind": _cell_kind(config["cell"]),
        "started_at": _iso(first.get("started")),
        "last_tick_at": _iso(last_tick_wall),
        "wall_s": round(_sessions_wall_s(sessions, running, last_tick_wall), 3),
        "stale": stale,
        "study": (
            {
                "name": entry["name"],
                "cell": entry["cell"],
                "cells": cells,
                "wall_s": _rounded(_study_wall_s(span, running)),
            }
            if entry is not None
            else None
        ),
    }


STATUS_KEYS = (
    "task", "optimizer", "seed", "state", "reason", "trials_planned", "trials_completed", "trials_failed",
    "trial_in_progress", "best", "reward_unit", "answer", "space", "run_dir", "sessions", "optimizer_wait_s",
    "faults", "clock", "cell_kind", "started_at", "last_tick_at", "wall_s", "stale", "study",
)  # fmt: skip
"""The keys of every status object, in the order :func:`run_status` writes them."""


def starting_status(starting: RunStartingError) -> dict[str, Any]:
    """The status object of a run being created: state ``starting``, every key of :func:`run_status`.

    Nothing is known yet but the directory and when its process began; the counts are zero and the
    rest null (``faults`` empty), so a tool that reads the object reads it as it reads any other.
    """
    status: dict[str, Any] = dict.fromkeys(STATUS_KEYS)
    status.update(
        state="starting",
        reason=f"process {starting.holder.get('pid', '?')} is checking the tree, the cell and the optimizer",
        trials_completed=0,
        trials_failed=0,
        run_dir=str(starting.path),
        sessions=0,
        optimizer_wait_s=0.0,
        faults={},
        started_at=_iso(starting.holder.get("since")),
        wall_s=0.0,
        stale=False,
    )
    return status


def _rounded(seconds: float | None) -> float | None:
    return round(seconds, 3) if seconds is not None else None


def _gone(run: RunDirectory, log_age: float | None) -> bool:
    """Whether a run that says ``running`` has lost its process.

    No process of this host holds its lock (:func:`~cell.runtime.rundir.lock_held`: at once, also
    when the holder's record was lost or its pid was taken by another process), or its lock's
    holder is dead, or, where neither can be told (another host), nothing has ticked for
    :data:`STALE_AFTER_S`.
    """
    holder = read_lock_holder(run.path)
    if holder is None or holder.get("host") == socket.gethostname():
        held = lock_held(run.path)  # the lock itself: a holder record lost to a full disk, or a reused pid
        if held is not None:
            return not held
    alive = lock_holder_alive(run.path)
    if alive is not None:
        return not alive
    return log_age is not None and log_age > STALE_AFTER_S


def _iso(epoch: float | None) -> str | None:
    """Local wall time as ISO 8601 with its offset (None stays None)."""
    if epoch is None:
        return None
    return datetime.fromtimestamp(epoch).astimezone().isoformat(timespec="seconds")


def _reward_unit(task: str) -> str | None:
    """The unit of ``task``'s reward (:class:`cell.tasks.Task`), None for a task this package does not know."""
    from cell.tasks import TASKS  # the cell models (pydantic): only when a status is asked for

    return TASKS[task].reward_unit if task in TASKS else None


def format_status(status: dict[str, Any]) -> str:
    """The human form of :func:`run_status`; rewards carry their task's unit (``best ... 6.456 m``)."""
    from cell.tasks import format_reward  # as in _reward_unit

    lines = [
        f"run        {status['run_dir']}",
        f"task       {status['task']} ({status['space']}), optimizer {status['optimizer']}, seed {status['seed']}",
        f"state      {status['state']}"
        + (f" ({status['reason']})" if status.get("reason") else "")
        + ("  [no recent ticks: the process is gone; resume it]" if status["stale"] else ""),
        f"trials     {status['trials_completed']}/{status['trials_planned']} completed, "
        f"{status['trials_failed']} failed",
    ]
    study = status.get("study")
    if study:
        wall = f", {study['wall_s']:.0f} s of wall time so far" if study.get("wall_s") is not None else ""
        lines.append(f"study      {study['name']}, as cell {study['cell']} (trials are the study's){wall}")
        for cell in study["cells"] or []:
            running = cell["trial_in_progress"]
            lines.append(
                f"  cell     {cell['cell']}: {cell['completed']} completed, {cell['failed']} failed"
                + (f", trial {running} in progress" if running else "")
                + f"  ({cell['host']}:{cell['run_dir']})"
            )
    if status["trial_in_progress"]:
        t = status["trial_in_progress"]
        lines.append(f"in progress trial {t['trial']} ({t['state']}, {t['attempts']} attempts)")
    best = status["best"]
    if best:
        design = ", ".join(f"{k}={v:.2f}" for k, v in best["design"].items())
        lines.append(
            f"best       trial {best['trial']}: {format_reward(status['task'], best['reward'])}  ({design})"
        )
    else:
        lines.append("best       none yet")
    if status.get("answer"):
        lines.extend(format_answer(status["answer"], status["task"]))
    lines.append(f"optimizer  cell waited {status['optimizer_wait_s']:.1f} s for designs")
    if status.get("started_at"):
        lines.append(
            f"time       started {status['started_at']}, last tick {status['last_tick_at'] or '-'}, "
            f"{status['wall_s']:.0f} s of wall time ({status['clock']} clock)"
        )
    return "\n".join(lines)


def _cell_kind(cell: dict[str, Any]) -> str:
    """``simulated``, ``real`` or ``mixed``: the run's cell by its devices (its run.json record)."""
    from cell.config import cell_config_from_record

    return cell_config_from_record(cell).cell_kind


def _simulated(cell: dict[str, Any]) -> bool:
    """Whether the run's cell (its run.json record, validated) is all simulated: it runs on the simulated clock."""
    from cell.config import cell_config_from_record  # pydantic: only when a status is asked for

    return cell_config_from_record(cell).simulated
