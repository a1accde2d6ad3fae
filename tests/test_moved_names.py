"""Modules that moved keep their old import path for one release, and the project uses the new one.

Other tools may import a module by its old path (a lab's plug-in, a notebook, a script of
``optimizer.store``). Each old path is a shim that warns (``DeprecationWarning``) and gives the very
objects of the new home; nothing inside the project imports a shim, so deleting them in release
0.2 breaks nothing here.
"""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import pytest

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
