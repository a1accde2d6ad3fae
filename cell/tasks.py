"""The tasks a cell runs (the paper airplane, the kirigami gripper), each described once.

A task is what differs between the two experiments outside the skills themselves: the schema of
its cell file, the built-in simulated cell (``--cell sim``), the design spaces its trials are
drawn from and the default one, the behaviour tree shipped for it, and what its reward measures,
in which unit. Everything above the cell file (the skills, the trees, the runtime) reads the
:class:`Task` record in :data:`TASKS` rather than keeping a table of its own keyed by task name,
so that the tables cannot drift apart and a new task is one new record::

    from cell.tasks import format_reward, task_named, task_of_space
    task = task_named("gripper")
    task.default_space             # "gripper4"
    task_of_space("airplane3")     # the airplane's record
    format_reward(task, 0.2451)    # "0.245 N"

This module sits above :mod:`cell.config` (it names its cell models) and :mod:`optimizer` (it
names its design spaces), and below the skills, trees and runtime that read it.
"""

from __future__ import annotations

import copy
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from cell.config import (
    AirplaneCellConfig,
    AnyCellConfig,
    CellConfigError,
    GripperCellConfig,
    load_cell_file,
    parse_cell,
)
from optimizer.spaces import SPACES

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The folder holding the ``cell``, ``trees``, ``skills`` and ``optimizer`` packages."""

TREES_DIR = PACKAGE_ROOT / "trees"
"""Where the task trees are shipped (package data of ``trees``; found by path, not by importing it)."""


class UnknownTaskError(ValueError):
    """A task name that no :class:`Task` has; the message lists the known tasks."""


def _declared_task(model: type) -> str:
    """The one task a cell model's ``task: Literal[...]`` field admits (what a cell file's ``task:`` says)."""
    values = typing.get_args(model.model_fields["task"].annotation)
    if len(values) != 1:
        raise TypeError(f"{model.__name__}.task must be a Literal of one task name, got {values}")
    return str(values[0])


@dataclass(frozen=True)
class Task:
    """One task: its cell file's schema, simulated cell, design spaces, packaged tree and reward.

    ``sim_cell`` is the built-in simulated cell as the mapping a cell file would hold (read-only:
    :meth:`sim_cell_data` gives a copy to change). ``spaces`` are the names (in
    :data:`optimizer.spaces.SPACES`) of the design spaces a run of this task may search,
    ``default_space`` the one a run searches without ``--space``. ``reward_name`` and
    ``reward_unit`` say what a trial's reward measures ("landing distance", "m"), for every
    place that prints or plots one.
    """

    name: str
    cell_model: type[AirplaneCellConfig] | type[GripperCellConfig]
    sim_cell: Mapping[str, Any] = field(hash=False, repr=False)
    spaces: tuple[str, ...]
    default_space: str
    tree_file: Path
    reward_name: str
    reward_unit: str

    def __post_init__(self) -> None:
        """Refuse a record that contradicts itself, its cell model or the optimizer's spaces."""
        if _declared_task(self.cell_model) != self.name:
            raise ValueError(
                f"task {self.name!r}: its cell model {self.cell_model.__name__} is for task "
                f"{_declared_task(self.cell_model)!r}"
            )
        if self.sim_cell.get("task") != self.name:
            raise ValueError(
                f"task {self.name!r}: its simulated cell says task {self.sim_cell.get('task')!r}"
            )
        unknown = [space for space in self.spaces if space not in SPACES]
        if unknown:
            raise ValueError(
                f"task {self.name!r}: unknown design spaces {unknown}; known: {', '.join(SPACES)}"
            )
        if self.default_space not in self.spaces:
            raise ValueError(
                f"task {self.name!r}: default space {self.default_space!r} is not one of {self.spaces}"
            )
        object.__setattr__(self, "sim_cell", MappingProxyType(dict(self.sim_cell)))

    def sim_cell_data(self) -> dict[str, Any]:
        """A fresh copy of :attr:`sim_cell`, safe to change (it is what ``parse_cell`` is given)."""
        return {key: copy.deepcopy(value) for key, value in self.sim_cell.items()}

    def sim_config(self) -> AnyCellConfig:
        """The built-in simulated cell of this task, validated (``--cell sim``)."""
        return parse_cell(self.sim_cell_data(), "sim")


TASKS: dict[str, Task] = {
    task.name: task
    for task in (
        Task(
            name="airplane",
            cell_model=AirplaneCellConfig,
            sim_cell={
                "name": "sim",
                "task": "airplane",
                "devices": {
                    "folder": {"type": "sim_arm", "tool": "gripper", "park": [200.0, 250.0, 300.0]},
                    "presser": {"type": "sim_arm", "tool": "presser", "park": [450.0, 250.0, 300.0]},
                    "feeder": {"type": "sim_feeder"},
                    "holders": {"type": "sim_holder_rack"},
                    "cameras": {"type": "sim_cameras"},
                },
            },
            spaces=("airplane5", "airplane3"),
            default_space="airplane5",
            tree_file=TREES_DIR / "airplane.xml",
            reward_name="landing distance",
            reward_unit="m",
        ),
        Task(
            name="gripper",
            cell_model=GripperCellConfig,
            sim_cell={
                "name": "sim",
                "task": "gripper",
                "devices": {
                    "left_arm": {"type": "sim_arm", "tool": "gripper", "park": [250.0, 150.0, 250.0]},
                    "right_arm": {"type": "sim_arm", "tool": "gripper", "park": [650.0, 150.0, 250.0]},
                    "cutter": {"type": "sim_cutter"},
                    "load_cells": {"type": "sim_load_cells"},
                },
            },
            spaces=("gripper4",),
            default_space="gripper4",
            tree_file=TREES_DIR / "gripper.xml",
            reward_name="grip force",
            reward_unit="N",
        ),
    )
}
"""Every task, by name, in the order error messages list them."""

_modelled = [_declared_task(model) for model in typing.get_args(AnyCellConfig)]
if sorted(_modelled) != sorted(TASKS):
    raise RuntimeError(f"cell.config models the tasks {_modelled}, cell.tasks describes {list(TASKS)}")

DEFAULT_TASK: str = next(
    name for name, task in TASKS.items() if not task.cell_model.model_fields["task"].is_required()
)
"""The task of a cell file that names none: the one whose cell model gives ``task`` a default."""


def task_named(name: str) -> Task:
    """The task called ``name``; :class:`UnknownTaskError` listing the known tasks otherwise."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}") from None


def task_of_space(space: str | None) -> Task | None:
    """The task whose design spaces include ``space``; None for a space of no task (or no space)."""
    return next((task for task in TASKS.values() if space in task.spaces), None)


def format_reward(task: Task | str | None, value: float) -> str:
    """A reward as printed everywhere, with the task's unit: ``"6.456 m"``, ``"0.245 N"``.

    ``task`` is a record or a task name (as run.json stores it); a task this package does not
    know (a run directory from elsewhere) prints the bare number.
    """
    record = task if isinstance(task, Task) else TASKS.get(task) if isinstance(task, str) else None
    text = f"{value:.3f}"
    return f"{text} {record.reward_unit}" if record is not None and record.reward_unit else text


def load_cell_config(spec: str | Path, task: str = DEFAULT_TASK) -> AnyCellConfig:
    """``"sim"`` for the built-in simulated cell of ``task``, else the path of a cell YAML file.

    A cell file names its own task (``task:``); ``task`` picks only the simulated one.
    """
    if str(spec) == "sim":
        if task not in TASKS:
            raise CellConfigError(f"no simulated cell for task {task!r}; known: {', '.join(TASKS)}")
        return TASKS[task].sim_config()
    return load_cell_file(spec)


__all__ = [
    "DEFAULT_TASK",
    "TASKS",
    "Task",
    "UnknownTaskError",
    "format_reward",
    "load_cell_config",
    "task_named",
    "task_of_space",
]
