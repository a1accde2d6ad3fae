"""The task record (cell/tasks.py): one place for what differs between the airplane and the gripper."""

from __future__ import annotations

from dataclasses import replace

import pytest

from cell.config import AirplaneCellConfig, CellConfigError, GripperCellConfig
from cell.devices.cells import Cell
from cell.factory import build_cell
from cell.tasks import (
    DEFAULT_TASK,
    TASKS,
    UnknownTaskError,
    format_reward,
    load_cell_config,
    task_named,
    task_of_space,
)
from optimizer.spaces import SPACES
from skills import SKILLS
from trees.cell_tasks import EVERY_TASK
from trees.registry import TASK_TREES, resolve_tree_file


def test_each_task_says_its_model_sim_cell_spaces_tree_and_reward():
    airplane, gripper = TASKS["airplane"], TASKS["gripper"]
    assert list(TASKS) == ["airplane", "gripper"] and DEFAULT_TASK == "airplane"
    assert (airplane.cell_model, gripper.cell_model) == (AirplaneCellConfig, GripperCellConfig)
    assert (airplane.spaces, airplane.default_space) == (("airplane5", "airplane3"), "airplane5")
    assert (gripper.spaces, gripper.default_space) == (("gripper4",), "gripper4")
    assert (airplane.reward_name, airplane.reward_unit) == ("landing distance", "m")
    assert (gripper.reward_name, gripper.reward_unit) == ("grip force", "N")
    for task in TASKS.values():
        assert task.tree_file.is_file() and task.tree_file.name == f"{task.name}.xml"
        assert isinstance(task.sim_config(), task.cell_model) and task.sim_config().simulated
        assert hash(task) == hash(TASKS[task.name])


def test_each_task_builds_a_cell_with_the_shared_lifecycle():
    for task in TASKS.values():
        cell = build_cell(task.sim_config(), seed=0)
        assert isinstance(cell, Cell) and set(cell.arms) <= set(cell.devices)
        cell.begin_attempt(1, 1)
        cell.open()
        cell.halt()
        assert cell.close() == []  # simulated devices: nothing to release
    with pytest.raises(TypeError, match="abstract"):
        Cell()  # type: ignore[abstract]  # a cell says which devices are its arms and which it opens


def test_every_design_space_belongs_to_one_task():
    owners = {space: task_of_space(space) for space in SPACES}
    assert {space: task.name for space, task in owners.items() if task} == {
        "airplane5": "airplane",
        "airplane3": "airplane",
        "gripper4": "gripper",
    }
    assert task_of_space("branin") is None and task_of_space(None) is None


def test_an_unknown_task_is_refused_naming_the_known_ones():
    assert task_named("gripper") is TASKS["gripper"]
    with pytest.raises(UnknownTaskError, match=r"unknown task 'plane'; known tasks: airplane, gripper"):
        task_named("plane")
    with pytest.raises(
        CellConfigError, match=r"no simulated cell for task 'plane'; known: airplane, gripper"
    ):
        load_cell_config("sim", "plane")


def test_rewards_are_printed_with_their_unit():
    assert format_reward(TASKS["airplane"], 6.4561) == "6.456 m"
    assert format_reward("gripper", 0.2451) == "0.245 N"
    assert format_reward("elsewhere", 1.0) == "1.000" and format_reward(None, 1.0) == "1.000"


def test_the_simulated_cell_cannot_be_changed_through_the_record():
    data = TASKS["airplane"].sim_cell_data()
    data["devices"]["folder"]["park"][0] = -1.0
    assert TASKS["airplane"].sim_cell["devices"]["folder"]["park"][0] == 200.0
    with pytest.raises(TypeError):
        TASKS["airplane"].sim_cell["name"] = "other"  # type: ignore[index]


def test_a_record_that_contradicts_itself_is_refused():
    airplane = TASKS["airplane"]
    with pytest.raises(ValueError, match="is for task 'gripper'"):
        replace(airplane, cell_model=GripperCellConfig)
    with pytest.raises(ValueError, match="unknown design spaces"):
        replace(airplane, spaces=("airplane7",), default_space="airplane7")
    with pytest.raises(ValueError, match="default space"):
        replace(airplane, default_space="gripper4")


def test_the_layers_above_read_the_record():
    assert EVERY_TASK == frozenset(TASKS)
    assert TASK_TREES == {name: task.tree_file for name, task in TASKS.items()}
    assert resolve_tree_file("gripper") == TASKS["gripper"].tree_file
    assert SKILLS["ProposeDesign"].TASKS == frozenset(TASKS)
    assert all(cls.TASKS <= frozenset(TASKS) for cls in SKILLS.values())
