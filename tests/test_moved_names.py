"""Modules and names that moved keep their old import path for one release, and the project uses the new one.

Other tools may import a module by its old path (a lab's plug-in, a notebook, a script of
``optimizer.store``). Each old module path is a shim that warns (``DeprecationWarning``) and gives
the very objects of the new home; nothing inside the project imports a shim, so deleting them in
release 0.2 breaks nothing here. Renamed names do the same: ``CellConfig`` is
``AirplaneCellConfig``; ``AirplaneCell`` and ``GripperCell`` moved from
:mod:`cell.devices.interfaces` (the device protocols) to :mod:`cell.devices.cells`; the run
context's ``pending_ask`` is ``design_future`` and ``ask_pending`` is ``other_cells_in_progress``.
The modules that were split (the session, the bench) keep giving every name they gave.
"""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import pytest

import cell.config
import cell.devices.cells as cells
from cell.config.cells import AirplaneCellConfig

ROOT = Path(__file__).resolve().parents[1]

#: old module -> new module. Remove a row with its shim in release 0.2.
MOVED = {
    "optimizer.store": "optimizer.stores.sqlite",
    "optimizer.store_rules": "optimizer.stores.rules",
    "optimizer.store_postgres": "optimizer.stores.postgres",
    "optimizer.study_connection": "optimizer.stores.postgres_connection",
    "optimizer.study_schema": "optimizer.stores.postgres_schema",
    "optimizer.space": "optimizer.spaces.design_space",
    "optimizer.airplane_spaces": "optimizer.spaces.airplane",
    "optimizer.gripper_space": "optimizer.spaces.gripper",
    "cell.devices.cut_pattern": "cell.sheet.cut_pattern",
    "cell.devices.force": "cell.signals.grip_force",
}


def public_names(module: object) -> set[str]:
    """The names a module defines at its top level (not those it imports), without a leading ``_``."""
    tree = ast.parse(Path(module.__file__).read_text())
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {target.id for target in node.targets if isinstance(target, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return {name for name in names if not name.startswith("_")}


@pytest.mark.parametrize(("old", "new"), sorted(MOVED.items()))
def test_an_old_path_warns_and_gives_the_new_homes_objects(old, new, monkeypatch):
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=rf"{old} moved to {new}; the old name goes in release 0\.2"):
        shim = importlib.import_module(old)
    home = importlib.import_module(new)
    assert set(shim.__all__) == public_names(home)
    assert all(getattr(shim, name) is getattr(home, name) for name in shim.__all__)


def test_nothing_in_the_project_imports_an_old_path():
    users = []
    for top in ("cell", "optimizer", "skills", "trees", "tests", "docs"):
        for path in sorted((ROOT / top).rglob("*.py")):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            if module in MOVED:
                continue
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
                else:
                    continue
                users += [f"{path.relative_to(ROOT)} imports {name}" for name in names if name in MOVED]
    assert not users, "\n".join(users)


def test_cell_config_is_the_airplane_cell_config_by_its_old_name_and_warns():
    with pytest.warns(DeprecationWarning, match="AirplaneCellConfig"):
        from cell.config import CellConfig
    assert CellConfig is AirplaneCellConfig
    with pytest.warns(DeprecationWarning, match="release 0.2"):
        assert cell.config.CellConfig is AirplaneCellConfig


def test_an_unknown_name_of_cell_config_is_still_an_attribute_error():
    with pytest.raises(AttributeError, match="NoSuchConfig"):
        cell.config.NoSuchConfig  # noqa: B018 - the attribute access is the test


def test_the_session_module_still_gives_the_planning_and_catch_up_names_it_gave():
    """``cell.runtime.session`` is the public run API: the names that moved out of it are the same objects there."""
    from cell.runtime import optimizer_catch_up, run_plan, session

    for name in (
        "PlanError",
        "TreeCheckError",
        "WEIGHTS_FILE",
        "default_run_dir",
        "plan_run",
        "validate_tree_file",
    ):
        assert getattr(session, name) is getattr(run_plan, name), name
    assert session.rebuild_optimizer is optimizer_catch_up.rebuild_optimizer


def test_the_bench_module_still_gives_the_names_of_the_runs_tables_and_pools_it_gave():
    """``cell.runtime.bench`` keeps every name it had: those that moved are the same objects there."""
    from cell.runtime import bench, bench_pools, bench_runs, bench_tables

    homes = {
        bench_runs: (
            "GRIPPER_OBJECT_CM",
            "OBJECTIVES",
            "REMEASUREMENTS",
            "BenchRun",
            "expected_reward",
            "make_run_strategy",
            "run_one",
        ),
        bench_tables: ("format_table", "plot", "summarise"),
        bench_pools: ("PARENT_POLL_S", "RAY_LOCAL"),
    }
    for home, names in homes.items():
        for name in names:
            assert getattr(bench, name) is getattr(home, name), name


@pytest.mark.parametrize("name", ["AirplaneCell", "GripperCell"])
def test_a_cell_imported_from_interfaces_is_the_same_class_and_warns(name):
    interfaces = importlib.import_module("cell.devices.interfaces")
    with pytest.warns(DeprecationWarning, match=f"cell.devices.cells.{name}.*release 0.2"):
        moved = getattr(interfaces, name)
    assert moved is getattr(cells, name)


def test_the_from_import_of_the_old_path_still_works():
    with pytest.warns(DeprecationWarning):
        from cell.devices.interfaces import AirplaneCell, GripperCell
    assert (AirplaneCell, GripperCell) == (cells.AirplaneCell, cells.GripperCell)


def test_interfaces_has_no_other_name_of_its_own_to_give():
    interfaces = importlib.import_module("cell.devices.interfaces")
    with pytest.raises(AttributeError, match="Cell"):
        interfaces.Cell  # noqa: B018 - the base class is new in cells, never was in interfaces


@pytest.mark.parametrize(
    ("old", "new"), [("pending_ask", "design_future"), ("ask_pending", "other_cells_in_progress")]
)
def test_a_context_field_read_or_written_by_its_old_name_warns_and_is_the_new_one(sim, old, new):
    ctx, _ = sim
    with pytest.warns(DeprecationWarning, match=f"SkillContext.{new}.*release 0.2"):
        setattr(ctx, old, [7])
    assert getattr(ctx, new) == [7]
    with pytest.warns(DeprecationWarning, match=f"SkillContext.{old} is now"):
        assert getattr(ctx, old) is getattr(ctx, new)
