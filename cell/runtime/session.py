"""Start, resume and execute runs: the Python API under ``paperbot run`` and ``paperbot resume``.

Everything that can be wrong with the inputs (cell file, tree file, optimizer, design space,
trial count) is checked in :func:`plan_run` before the run directory is created or any device
is touched. A run's state lives in its directory (:mod:`cell.runtime.rundir`); a session
rebuilds the cell, the optimizer (by telling it every completed trial from the store, in order)
and the tree from it, so a new run and a resumed one take the same path.

Example::

    from cell.runtime.session import plan_run, execute
    run_dir = plan_run("airplane", trials=5, optimizer="random", seed=1, run_dir="runs/demo")
    outcome = execute(run_dir)
"""

from __future__ import annotations

import contextlib
import json
import math
import sqlite3
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import py_trees

from cell.config import GripperCellConfig, cell_config_from_record
from cell.devices.fault_rates import FaultRates
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.xarm_sdk_import import SdkLogRoute, sdk_log_fields
from cell.factory import build_cell
from cell.runtime.run_answer import ANSWER_FILE, describe_answer, save_answer
from cell.runtime.run_store import (
    join_study,
    open_run_store,
    strategy_seed,
    study_entry,
    study_settings,
)
from cell.runtime.rundir import RunDirectory, RunDirError, file_sha256, not_started
from cell.runtime.runner import Runner, RunOutcome
from cell.runtime.stop_request import STOP_REQUEST_FILE
from cell.runtime.ticklog import TickLog
from cell.tasks import DEFAULT_TASK, TASKS, load_cell_config, task_named, task_of_space
from optimizer import make_optimizer
from optimizer.base import Optimizer
from optimizer.confirmation import ConfirmationPhase
from optimizer.spaces import get_space
from optimizer.spaces.design_space import DesignSpace
from optimizer.stores.rules import StoreError, TrialRecord, TrialStoreBase
from optimizer.stores.sqlite import TrialStore
from skills.context import IMAGE_MODES, SkillContext
from skills.plugins import SkillPluginError
from trees.loader import TreeError, ValidatedTree, validate_tree
from trees.registry import resolve_tree_file, skill_nodes


class PlanError(ValueError):
    """A run that cannot start; the message says which input is wrong."""


class CellOpenError(RuntimeError):
    """A device of the cell could not be opened: nothing moved; the one-line reason names it."""


class TreeCheckError(ValueError):
    """A tree file with problems: every one of them, one ``file:line: message`` per line."""

    def __init__(self, problems: list[TreeError]) -> None:
        """Keep the problems; the text lists them all."""
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))


def default_run_dir(task: str) -> Path:
    """``runs/<task>-<date>-<time>`` under the current directory."""
    return Path("runs") / f"{task}-{time.strftime('%Y%m%d-%H%M%S')}"


def _task_of(tree_file: Path, able: frozenset[str], space: str | None) -> str:
    """The task a tree runs: its file's name (airplane.xml), else its --space's, else its skills'.

    ``able`` is the tasks whose cell can run every skill of the tree (:attr:`ValidatedTree.tasks`).
    Raises PlanError when the tree's skills need another task's cell than the one chosen.
    """
    of_space = task_of_space(space)
    if tree_file.stem in TASKS:
        task_name = tree_file.stem
    elif of_space is not None:
        task_name = of_space.name
    else:
        task_name = DEFAULT_TASK if DEFAULT_TASK in able or not able else sorted(able)[0]
    if task_name not in able:
        raise PlanError(
            f"{tree_file}: its skills need the {'/'.join(sorted(able))} cell, not the {task_name} task's"
            + (" (named by --space)" if of_space is not None and tree_file.stem not in TASKS else "")
        )
    return task_name


def validate_tree_file(tree_file: Path) -> ValidatedTree:
    """Read and check the tree file once: ``paperbot tree check``, and every run before it builds its tree.

    Returns the checked tree, which knows the cells that can run it and builds without reading
    the file again. Raises :class:`TreeCheckError` listing every problem (file:line each).
    """
    try:
        nodes = skill_nodes()
    except SkillPluginError as error:  # an installed plug-in that cannot be used: one line naming it
        raise PlanError(str(error)) from None
    try:
        tree = validate_tree(tree_file, nodes)
    except TreeError as error:  # unreadable, or not well-formed XML: nothing more to check
        raise TreeCheckError([error]) from None
    if tree.problems:
        raise TreeCheckError(tree.problems)
    return tree


def _bad_option(
    optimizer: str, space: DesignSpace, seed: int, options: Mapping[str, Any], error: Exception
) -> str:
    """The line that refuses ``--optimizer-option`` values: which option, and the strategy's reason.

    A strategy's own message does not always name the option (``int("x")`` says only what it
    could not read), so each option is tried alone to find the one it refused.
    """
    for key, value in options.items():
        try:
            make_optimizer(optimizer, space, seed=seed, **{key: value})
        except ValueError as exc:
            return f"--optimizer-option {key}={json.dumps(value)}: {exc}"
        except TypeError as exc:  # e.g. text where a number is compared: Python's reason alone says little
            kind = type(value).__name__
            return f"--optimizer-option {key}={json.dumps(value)}: a {kind} is not a value this option takes ({exc})"
    return f"--optimizer-option: {error}"


def plan_run(
    task: str,
    *,
    cell: str = "sim",
    trials: int = 100,
    optimizer: str = "paperbot",
    optimizer_options: Mapping[str, Any] | None = None,
    seed: int = 0,
    space: str | None = None,
    faults: str | None = None,
    run_dir: str | Path | None = None,
    max_consecutive_failures: int = 5,
    sim_speed: float | None = None,
    adapt_from: str | Path | None = None,
    object_size_cm: float | None = None,
    design_from: str | Path | None = None,
    confirm: int | None = None,
    study: str | None = None,
    cell_name: str | None = None,
    images: str = "all",
) -> RunDirectory:
    """Validate a run's inputs and create its directory; nothing moves yet.

    ``optimizer_options`` are the strategy's own options (``--optimizer-option``), kept in
    run.json so that a resume builds the same strategy; an unknown one or a bad value is refused
    here, naming it.

    ``confirm`` K spends the last K of the ``trials`` re-measuring the best candidates
    (:mod:`optimizer.confirmation`); the run then answers with the best mean.

    ``images`` is what camera images each trial keeps (:data:`skills.context.IMAGE_MODES`: ``all``,
    ``masks``, ``failed``), kept in run.json so that a resume keeps it too.

    ``study`` (a PostgreSQL URL) keeps the trials in a study that several cells share
    (:mod:`cell.runtime.run_store`) instead of the run directory's own SQLite file; the run
    joins it as ``cell_name`` (default: the run directory's name), and ``trials`` is the
    study's total. The study must have the run's task, space and total if other cells joined it.
    """
    if trials < 1:
        raise PlanError(f"--trials must be at least 1, got {trials}")
    if confirm is not None and not 1 <= confirm < trials:
        raise PlanError(
            f"--confirm must be at least 1 and leave a trial to search with: 1 to {trials - 1} "
            f"for {trials} trials, got {confirm}"
        )
    if sim_speed is not None and not (math.isfinite(sim_speed) and sim_speed > 0):
        raise PlanError(f"--sim-speed must be a positive number, got {sim_speed}")
    if seed < 0:
        raise PlanError(f"--seed must be 0 or more, got {seed}")
    if images not in IMAGE_MODES:
        raise PlanError(f"--images must be one of {', '.join(IMAGE_MODES)}, got {images!r}")
    if max_consecutive_failures < 1:
        raise PlanError(f"--max-failures must be at least 1, got {max_consecutive_failures}")
    tree_file = resolve_tree_file(task).resolve()
    tree = validate_tree_file(tree_file)
    task_name = _task_of(tree_file, tree.tasks, space)
    cell_config = load_cell_config(cell, task_name)
    if cell_config.task != task_name:
        raise PlanError(f"{cell}: the cell of the {cell_config.task} task cannot run the {task_name} task")
    if object_size_cm is not None:
        if not isinstance(cell_config, GripperCellConfig):
            raise PlanError("--object-size is for the gripper task (the object on the load cells)")
        if not 0.0 < object_size_cm <= 20.0:
            raise PlanError(f"--object-size must be in (0, 20] cm, got {object_size_cm}")
        cell_config = cell_config.model_copy(update={"object_size_cm": float(object_size_cm)})
    if faults is not None:
        real = cell_config.real_devices
        if real:
            raise PlanError(
                f"--faults injects faults into simulated devices; {cell} has real ones ({', '.join(real)}): "
                "inject them at the emulators instead (paperbot emulate xarm|grbl|hx711 --faults ...)"
            )
        try:
            cell_config = cell_config.model_copy(update={"faults": FaultRates.parse_shorthand(faults)})
        except ValueError as exc:
            raise PlanError(str(exc)) from None
    space_name = space or task_named(task_name).default_space
    owner = task_of_space(space_name)
    if owner is not None and owner.name != task_name:
        raise PlanError(f"--space {space_name} is not a space of the {task_name} task")
    design_space = get_space(space_name)
    options: dict[str, Any] = dict(optimizer_options or {})
    for key, flag in (("warm_start", "--adapt-from"), ("design", "--design-from")):
        if key in options:
            raise PlanError(f"--optimizer-option {key}: set it with {flag}")
    if adapt_from is not None:
        options["warm_start"] = str(_saved_weights(adapt_from, optimizer))
    if design_from is not None:
        if optimizer != "fixed":
            raise PlanError(
                f"--design-from re-measures one design: use it with --optimizer fixed, not {optimizer}"
            )
        options["design"] = _best_design(design_from, space_name)
    elif optimizer == "fixed":
        raise PlanError(
            "--optimizer fixed needs --design-from RUN_DIR (the run whose best design to re-measure)"
        )
    try:  # refuses a bad strategy or option now, not mid-run
        make_optimizer(optimizer, design_space, seed=seed, **options)
    except (ValueError, TypeError) as exc:
        if not optimizer_options:
            raise
        raise PlanError(_bad_option(optimizer, design_space, seed, optimizer_options, exc)) from None
    path = Path(run_dir) if run_dir is not None else default_run_dir(task_name)
    if study is None and cell_name is not None:
        raise PlanError("--cell-name names this cell in a shared study: give --study too")
    study_record = None
    if study is not None:
        if confirm is not None:
            raise PlanError("--confirm re-measures one cell's answer: not with --study (the cells share one)")
        cell_name = cell_name if cell_name is not None else path.resolve().name
        settings = study_settings({"task": task_name, "space": space_name, "trials_planned": trials})
        try:  # may this run join the study? checked before anything is made
            name, number = join_study(study, cell_name, settings, str(path.resolve()), dry_run=True)
        except StoreError as exc:
            raise PlanError(str(exc)) from None
        study_record = {"url": study, "name": name, "cell": cell_name, "number": number}
    config = {
        "task": task_name,
        "tree_file": str(tree_file),
        "tree_sha256": file_sha256(tree_file),
        "cell_spec": str(cell),
        "cell": cell_config.model_dump(mode="json"),
        "cell_kind": cell_config.cell_kind,
        "optimizer": optimizer,
        "seed": int(seed),
        "space": space_name,
        "trials_planned": int(trials),
        "max_consecutive_failures": int(max_consecutive_failures),
        "sim_speed": sim_speed,
        "optimizer_options": options,
        "confirm": int(confirm) if confirm is not None else None,
        "adapt_from": str(Path(adapt_from).resolve()) if adapt_from is not None else None,
        "images": images,
    }
    if study_record is not None:
        config["study"] = study_record
    run = RunDirectory.create(path, config, tree=tree_file)
    if study_record is None:
        TrialStore.create(run.store_file)
    # a study is joined when the run's first session opens it (cell.runtime.run_store.open_run_store)
    return run


WEIGHTS_FILE = "surrogate.pt"
WORKERS_CLOSE_S = 60.0
"""How long the session's end waits for the store's and the files' queued work: longer than a
study's statement timeout and a reconnect; a worker still hung then is left to its daemon thread."""


def _saved_weights(run_dir: str | Path, optimizer: str) -> Path:
    """The surrogate weights a previous run saved, for ``--adapt-from``; PlanError if there are none."""
    if optimizer != "paperbot":
        raise PlanError(
            f"--adapt-from starts the paperbot surrogate from saved weights; not for --optimizer {optimizer}"
        )
    source = RunDirectory.open(run_dir)
    weights = source.path / WEIGHTS_FILE
    if not weights.is_file():
        raise PlanError(
            f"{source.path}: no saved surrogate weights ({WEIGHTS_FILE}); only paperbot runs save them"
        )
    return weights.resolve()


def _best_design(run_dir: str | Path, space_name: str) -> dict[str, float]:
    """The best completed trial's design of another run, for ``--design-from``."""
    source = RunDirectory.open(run_dir)
    if source.read()["space"] != space_name:
        raise PlanError(f"{source.path}: its designs are {source.read()['space']}, not {space_name}")
    store = TrialStore(source.store_file, readonly=True)
    try:
        best = store.best()
    finally:
        store.close()
    if best is None:
        raise PlanError(f"{source.path}: no completed trial to take a design from")
    return dict(best.design)


def rebuild_optimizer(
    name: str,
    space: DesignSpace,
    seed: int,
    store: TrialStoreBase,
    options: dict[str, Any] | None = None,
    confirm: tuple[int, int] | None = None,
    told: set[int] | None = None,
) -> Optimizer | ConfirmationPhase:
    """A fresh strategy told every completed trial, in trial order (its state after those trials).

    ``confirm`` (planned trials, K) wraps it in the run's confirmation phase; ``told``, if given,
    receives the numbers of the trials it was told (what the session's context starts from).

    The trials that failed after the last completed one, and the trial a stop caught in progress,
    were asked for too: the rebuilt strategy skips those asks, so its next design (after the
    caught trial, which re-runs its recorded design) is the one an uninterrupted run would have
    asked for. In a study several cells share, it is told every cell's completed trials, and
    skips the asks of this store's cell only (with the re-asks of a proposal whose tries repeated
    another cell's design, ``proposal_tries``). Before each of this cell's own trials is told, the
    strategy is given back what its ask reported (:meth:`~optimizer.base.Optimizer.recall_ask`).
    """
    strategy = make_optimizer(name, space, seed=seed, **(options or {}))
    opt = ConfirmationPhase(strategy, *confirm) if confirm else strategy
    completed = store.trials("completed")
    own_completed = store.own(completed)
    own = {record.trial for record in own_completed}
    for record in completed:
        design = np.asarray(space.from_mapping(record.design))
        if record.trial in own:  # what this cell's ask of it reported (the portfolio's predictions)
            opt.recall_ask(design, record.proposal)
        opt.tell(design, float(record.reward))
    if told is not None:
        told.update(record.trial for record in completed)
    last = own_completed[-1].trial if own_completed else 0
    caught = store.in_progress()
    caught_since = caught is not None and caught.trial > last

    def asks(record: TrialRecord) -> int:
        """The asks ``record``'s proposal made: one, and one more per try refused as a repeat."""
        return 1 + len(record.proposal.get("proposal_tries", []))

    asked_since = sum(asks(record) for record in store.own(store.trials("failed")) if record.trial > last)
    opt.skip_asks(asked_since + (asks(caught) if caught_since else 0))
    if caught_since:  # re-run and told in this session, as its ask reported
        opt.recall_ask(np.asarray(space.from_mapping(caught.design)), caught.proposal)
    return opt


def execute(
    run: RunDirectory | str | Path,
    on_tick: Callable[[SkillContext, int], None] | None = None,
    on_tree: Callable[[py_trees.behaviour.Behaviour], None] | None = None,
) -> RunOutcome:
    """Run (or resume) the run in ``run`` until it completes, is stopped, or aborts.

    ``on_tick(context, tick)`` is called after every tick, ``on_tree(root)`` once with the tree
    before the first (progress displays use both; neither may change the run).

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
        with SdkLogRoute() as sdk_log:
            return _execute_session(run, kind, on_tick, on_tree, sdk_log)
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
) -> RunOutcome:
    """One session of a run, under its lock; ``sdk_log`` holds what the xArm SDK logs meanwhile."""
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
