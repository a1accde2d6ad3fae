"""Start, resume and execute runs: the Python API under ``paperbot run`` and ``paperbot resume``.

Everything that can be wrong with the inputs (cell file, tree file, optimizer, design space,
trial count) is checked in :func:`plan_run` (:mod:`cell.runtime.run_plan`) before the run
directory is created or any device is touched. A run's state lives in its directory
(:mod:`cell.runtime.rundir`); a session rebuilds the cell, the optimizer (by telling it every
completed trial from the store, in order: :mod:`cell.runtime.optimizer_catch_up`) and the tree
from it, so a new run and a resumed one take the same path. :func:`plan_run` and the names a
run's caller needs with it are importable from here too.

Example::

    from cell.runtime.session import plan_run, execute
    run_dir = plan_run("airplane", trials=5, optimizer="random", seed=1, run_dir="runs/demo")
    outcome = execute(run_dir)
"""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import py_trees

from cell.config import cell_config_from_record
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.xarm_sdk_import import SdkLogRoute, sdk_log_fields
from cell.factory import build_cell
from cell.runtime.optimizer_catch_up import rebuild_optimizer
from cell.runtime.run_answer import ANSWER_FILE, describe_answer, save_answer
from cell.runtime.run_plan import (
    WEIGHTS_FILE,
    PlanError,
    TreeCheckError,
    default_run_dir,
    plan_run,
    validate_tree_file,
)
from cell.runtime.run_store import open_run_store, strategy_seed, study_entry
from cell.runtime.rundir import RunDirectory, RunDirError, file_sha256, not_started
from cell.runtime.runner import Runner, RunOutcome
from cell.runtime.stop_request import STOP_REQUEST_FILE
from cell.runtime.ticklog import TickLog
from optimizer.base import Optimizer
from optimizer.spaces import get_space
from optimizer.stores.rules import StoreError, TrialStoreBase
from optimizer.stores.sqlite import TrialStore
from skills.context import IMAGE_MODES, SkillContext

if TYPE_CHECKING:
    from cell.runtime.groot2_publisher import Groot2Publisher

__all__ = [
    "WEIGHTS_FILE",
    "WORKERS_CLOSE_S",
    "CellOpenError",
    "PlanError",
    "TreeCheckError",
    "default_run_dir",
    "execute",
    "plan_run",
    "rebuild_optimizer",
    "validate_tree_file",
]


class CellOpenError(RuntimeError):
    """A device of the cell could not be opened: nothing moved; the one-line reason names it."""


WORKERS_CLOSE_S = 60.0
"""How long the session's end waits for the store's and the files' queued work: longer than a
study's statement timeout and a reconnect; a worker still hung then is left to its daemon thread."""


def execute(
    run: RunDirectory | str | Path,
    on_tick: Callable[[SkillContext, int], None] | None = None,
    on_tree: Callable[[py_trees.behaviour.Behaviour], None] | None = None,
    groot2_port: int | None = None,
    groot2_host: str = "127.0.0.1",
) -> RunOutcome:
    """Run (or resume) the run in ``run`` until it completes, is stopped, or aborts.

    ``on_tick(context, tick)`` is called after every tick, ``on_tree(root)`` once with the tree
    before the first (progress displays use both; neither may change the run).

    ``groot2_port``: serve the tree and its live statuses to Groot2 on that port of ``groot2_host``
    (and publish on the next), for the session (:mod:`cell.runtime.groot2_publisher`); bound
    before the session is recorded, so an address in use (Groot2Error) changes nothing.

    What the xArm SDK logs during the session (its ``[SDK][ERROR]...`` lines, from its own
    threads) goes to the tick log as ``sdk_log`` events, not to the terminal
    (:class:`~cell.drivers.xarm_sdk_import.SdkLogRoute`); its handlers are back afterwards.

    The session holds the run's lock throughout (RunLockedError, naming the holder, if another
    process drives it), and refuses a run whose store is missing or damaged, or whose tree copy
    was changed, before anything is built.
    """
    run = run if isinstance(run, RunDirectory) else RunDirectory.open(run)
    kind = "run" if not run.read().get("sessions") else "resume"
    lock = run.lock(kind)
    try:
        with SdkLogRoute() as sdk_log, contextlib.ExitStack() as resources:

            def open_groot2(tree_file: Path) -> Groot2Publisher | None:
                """The session's publisher, closed on every way out of it (None: not asked for)."""
                if groot2_port is None:
                    return None
                from cell.runtime.btlog_export import btcpp_tree
                from cell.runtime.groot2_publisher import Groot2Publisher

                publisher = Groot2Publisher(btcpp_tree(tree_file), groot2_port, groot2_host)
                return resources.enter_context(publisher)

            return _execute_session(run, kind, on_tick, on_tree, sdk_log, open_groot2)
    finally:
        lock.release()


def _write_sdk_log(tick_log: TickLog, sdk_log: SdkLogRoute | None, tick: int, trial: int | None) -> None:
    """What the SDK logged since the last call, as ``sdk_log`` events (on the tick's thread, the log's only writer)."""
    if sdk_log is None or not sdk_log.records:
        return
    for record in sdk_log.drain():
        tick_log.event("sdk_log", tick=tick, trial=trial, **sdk_log_fields(record))


def _execute_session(
    run: RunDirectory,
    kind: str,
    on_tick: Callable[[SkillContext, int], None] | None,
    on_tree: Callable[[py_trees.behaviour.Behaviour], None] | None = None,
    sdk_log: SdkLogRoute | None = None,
    open_groot2: Callable[[Path], Groot2Publisher | None] | None = None,
) -> RunOutcome:
    """One session of a run, under its lock; ``sdk_log`` holds what the xArm SDK logs meanwhile.

    ``open_groot2(tree_file)`` gives the publisher Groot2 watches the session through, or None.
    """
    run.check_store(clear_unborn=True)
    config = run.read()
    tree_file = (
        run.path / config["tree_file"]
    )  # its copy in the run directory (older runs: the path they named)
    if not tree_file.is_file():
        raise RunDirError(f"{tree_file}: the run's tree is missing; it cannot be resumed with another")
    if config.get("tree_sha256") and file_sha256(tree_file) != config["tree_sha256"]:
        raise RunDirError(
            f"{tree_file}: changed since the run started (sha256 differs): a run keeps its tree; "
            "start a new run for the edited tree"
        )
    tree = validate_tree_file(tree_file)
    groot2 = open_groot2(tree_file) if open_groot2 is not None else None  # bound before anything is recorded
    # everything run.json names is read and checked before the session is recorded: a refusal changes nothing
    cell_config = cell_config_from_record(config["cell"])
    images = config.get("images", "all")  # runs made before --images kept every image
    if images not in IMAGE_MODES:
        raise RunDirError(
            f"{run.run_file}: field 'images' must be one of {', '.join(IMAGE_MODES)}, got {images!r}"
        )
    space = get_space(config["space"])
    seed = int(config["seed"])
    store = _open_store(run)
    config = run.read()  # joining a study may have given the cell its number
    confirm = (int(config["trials_planned"]), int(config["confirm"])) if config.get("confirm") else None
    told: set[int] = set()
    optimizer = rebuild_optimizer(
        config["optimizer"],
        space,
        strategy_seed(config),
        store,
        config.get("optimizer_options"),
        confirm,
        told=told,
    )
    session = run.start_session(kind, str(tree_file), file_sha256(tree_file))
    cell = build_cell(cell_config, seed=seed * 1000 + session, run_seed=seed)
    if cell_config.simulated:
        own_events = [e for e in store.events() if e.get("cell") in (None, store.cell)]
        last_sim = max((e["sim_time"] or 0.0 for e in own_events), default=0.0)
        cell.clock.advance(last_sim)  # type: ignore[attr-defined]  # simulated time goes on across sessions
    context = SkillContext(
        cell=cell,
        optimizer=optimizer,
        space=space,
        space_name=config["space"],
        store=store,
        trials_planned=int(config["trials_planned"]),
        max_consecutive_failures=int(config.get("max_consecutive_failures", 5)),
        artifacts_dir=run.path / "trials",
        images=images,
        told=told,
    )
    kept = context.store_job(lambda _store: context.keep_measured_trial()).result()  # before any tick
    root = tree.build(context)
    tick_log = TickLog(run.tick_log_file, session)
    start_tick = _last_tick(run)
    tick_log.event(
        "run_started",
        kind=kind,
        tree_file=str(tree_file),
        trials_planned=context.trials_planned,
        clock="simulated" if cell_config.simulated else "wall",
        kept_measured_trial=kept,
    )
    try:
        cell.open()  # connects the real devices; a device that cannot be opened stops the run here
    except DeviceOpenError as exc:
        with contextlib.suppress(OSError):
            _write_sdk_log(tick_log, sdk_log, start_tick, None)
        tick_log.event("cell_not_opened", device=exc.device, address=exc.address, answer=exc.answer)
        tick_log.close()
        run.end_session(
            session, state="paused", reason=f"cell not opened: {exc}", ticks=0, last_tick=start_tick
        )
        context.thinker.shutdown(wait=False, cancel_futures=True)
        context.close_workers(timeout=WORKERS_CLOSE_S)
        store.close()
        raise CellOpenError(str(exc)) from None
    with contextlib.suppress(OSError):  # kept in write_error: the session ends failed, its cell closed
        _write_sdk_log(tick_log, sdk_log, start_tick, None)
    store.set_run_state("running")

    def after_tick(tick: int) -> None:
        _write_sdk_log(tick_log, sdk_log, tick, context.current_trial)
        if on_tick is not None:
            on_tick(context, tick)

    runner = Runner(
        root,
        context,
        tick_log,
        tick_period_s=1.0 / cell_config.tick_hz,
        start_tick=start_tick,
        on_tick=after_tick,
        sim_speed=config.get("sim_speed"),
        stop_request=run.path / STOP_REQUEST_FILE,
        groot2=groot2,
    )
    if on_tree is not None:
        on_tree(root)
    try:
        outcome = runner.run()
    finally:
        # a fit still running is waited for, so the weights saved below are those of one finished fit
        context.thinker.shutdown(wait=True, cancel_futures=True)
        # the store's queued changes are committed before the session's end is read from it
        hung = context.close_workers(timeout=WORKERS_CLOSE_S)
        if hung:
            tick_log.event("workers_hung", workers=hung, waited_s=WORKERS_CLOSE_S)
        close_problems = cell.close()  # on every way out: completed, paused, aborted, failed, exception
        if close_problems:
            tick_log.event("cell_close_problems", problems=close_problems)
        with contextlib.suppress(OSError):  # a failed write is kept in write_error; the way out goes on
            _write_sdk_log(tick_log, sdk_log, runner.tick, context.current_trial)
    # The end of the session is recorded step by step, each on its own: a full disk that stopped
    # the run may refuse these writes too, and the run's record must not be left half-written
    # because one of them failed. The store, written last before closing, says how it ended.
    problems: list[str] = []

    def record(what: str, step: Callable[[], Any]) -> Any:
        try:
            return step()
        except (OSError, sqlite3.Error, StoreError) as exc:
            problems.append(f"{what}: {exc}")
            return None

    saved = record("saving the surrogate", lambda: _save_weights(context.optimizer, run.path / WEIGHTS_FILE))
    answered = record(
        "saving the answer",
        lambda: save_answer(
            run.path / ANSWER_FILE,
            describe_answer(context.optimizer, space, [r.trial for r in store.trials("completed")]),
        ),
    )
    if tick_log.write_error is not None and outcome.state != "failed":
        outcome.state, outcome.reason = "failed", f"tick log: {tick_log.write_error}"
    record(
        "recording the session",
        lambda: run.end_session(
            session,
            state=outcome.state,
            reason=outcome.reason,
            ticks=outcome.ticks - start_tick,
            last_tick=outcome.ticks,
            wall_s=round(outcome.wall_s, 3),
            sim_s=round(outcome.sim_s, 3),
            tick_overhead_s=round(outcome.tick_overhead_s, 4),
            optimizer_wait_s=round(context.stats["optimizer_wait_s"], 3),
            faults=outcome.faults,
            faults_injected=dict(cell.fault_counts or {}),
            surrogate_weights=saved,
            answer=answered,
        ),
    )
    record("recording the run state", lambda: store.set_run_state(outcome.state, outcome.reason))
    with contextlib.suppress(OSError):  # what the SDK logged while the session was recorded
        _write_sdk_log(tick_log, sdk_log, runner.tick, None)
    tick_log.close()
    store.close()
    if problems:
        outcome.reason += "; not recorded: " + "; ".join(problems) + " (free space, then paperbot resume)"
        if outcome.state == "completed":  # every trial done, but the run's end is not on disk: not a success
            outcome.state = "failed"
    return outcome


def _open_store(run: RunDirectory) -> TrialStoreBase:
    """The run's store, opened for writing; a disk that will not have it (full, read-only) is one line.

    A study (one line if it cannot be reached or joined) is joined again by the same cell, which
    checks the name is still this run's and records the cell's number in run.json.
    """
    if study_entry(run.read()) is not None:
        return open_run_store(run)
    try:
        return TrialStore(run.store_file)
    except sqlite3.OperationalError as exc:
        raise not_started(run.store_file, "cannot be opened for writing", exc) from None


def _save_weights(optimizer: Optimizer, path: Path) -> str | None:
    """Save a surrogate strategy's final weights (what ``--adapt-from`` starts from); None if it has none."""
    save = getattr(optimizer, "save_weights", None)
    if not callable(save) or optimizer.n_observations < 2:
        return None
    save(path)
    return str(path)


def _last_tick(run: RunDirectory) -> int:
    """Tick numbers go on across sessions: the last one a previous session recorded (0 if none)."""
    sessions: list[dict[str, Any]] = run.read().get("sessions", [])
    ticks = [s.get("last_tick", 0) for s in sessions]
    if run.tick_log_file.exists():
        ticks.append(_last_logged_tick(run.tick_log_file))
    return max(ticks, default=0)


def _last_logged_tick(path: Path) -> int:
    import json

    last = 0
    with path.open("rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - 65536))
        for raw in f.read().splitlines():
            try:
                last = max(last, int(json.loads(raw).get("tick", 0) or 0))
            except (ValueError, AttributeError):
                continue  # a torn last line after a kill
    return last
