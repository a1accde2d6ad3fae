"""Plan a run: check every input of ``paperbot run`` and create its directory, before anything moves.

Everything that can be wrong with the inputs (cell file, tree file, optimizer, design space,
trial count) is checked in :func:`plan_run` before the run directory is created or any device
is touched; a refusal is one :class:`PlanError` naming the input. :func:`validate_tree_file` is
the one check of a tree file, for ``paperbot tree check`` and every session alike. The run
itself is :func:`cell.runtime.session.execute`'s.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cell.config import GripperCellConfig
from cell.devices.fault_rates import FaultRates
from cell.runtime.run_store import join_study, study_settings
from cell.runtime.rundir import RunDirectory, file_sha256
from cell.tasks import DEFAULT_TASK, TASKS, load_cell_config, task_named, task_of_space
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.spaces.design_space import DesignSpace
from optimizer.stores.rules import StoreError
from optimizer.stores.sqlite import TrialStore
from skills.context import IMAGE_MODES
from skills.plugins import SkillPluginError
from trees.loader import TreeError, ValidatedTree, validate_tree
from trees.registry import resolve_tree_file, skill_nodes


class PlanError(ValueError):
    """A run that cannot start; the message says which input is wrong."""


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
"""The surrogate's final weights in a run directory: a session saves them, ``--adapt-from`` starts from them."""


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
