"""The packages' layers (docs/architecture/index.md, "Layers"): every import goes down, and no package imports one that imports it back.

The imports are read from the source (every ``import`` and ``from ... import``, also those inside
functions and under ``TYPE_CHECKING``), so a lazy import that runs up a layer is caught too.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("cell", "optimizer", "skills", "trees")

#: Each package's layer, bottom (0) to top. A package may import only packages of a lower layer.
LAYERS = {
    "optimizer.stores": 0,  # the trial stores: sqlite, psycopg; they know nothing of designs' meaning
    "optimizer.spaces": 0,  # the design spaces: numpy only
    "optimizer": 0.5,  # strategies behind ask/tell over the spaces: numpy, torch; nothing of cells
    "cell.sheet": 1,  # the sheet's geometry, over the design spaces
    "cell.signals": 1,  # the load cells' traces to a grip force (pure signal processing)
    "cell.devices": 2,  # interfaces, handles, clocks, safety
    "cell.vision": 2,  # the runway seen from the ceiling (pure image processing)
    "cell.sim": 3,  # simulated devices and physics
    "cell.drivers": 3,  # real drivers
    "cell.emulators": 3,  # device emulators for dry runs
    "cell.device_types": 3.5,  # the device-type table's rows and the plug-ins' entry points
    "cell.config": 4,  # the cell file's schema (names the drivers' and simulator's settings)
    "cell.tasks": 4.5,  # the tasks, each once: cell model, simulated cell, spaces, tree file, reward
    "cell.factory": 5,  # the only module that knows every device type
    "skills": 6,
    "trees": 7,
    "cell.runtime": 8,
    "cell.examples": 9,  # the example plug-in package: over what it plugs into; nothing imports it
}


#: Subpackages of ``optimizer`` that are layers of their own; the rest of it is one layer.
OPTIMIZER_LAYERS = ("stores", "spaces")


def package_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "cell" and len(parts) > 1:
        return f"cell.{parts[1]}"
    if parts[0] == "optimizer" and len(parts) > 1 and parts[1] in OPTIMIZER_LAYERS:
        return f"optimizer.{parts[1]}"
    return parts[0]


def imports_by_package(root: Path = ROOT) -> dict[str, dict[str, list[str]]]:
    """``{package: {imported package: [files importing it]}}`` over the project's own packages."""
    found: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for top in PROJECT:
        for path in sorted((root / top).rglob("*.py")):
            relative = path.relative_to(root)
            module = ".".join(relative.with_suffix("").parts).removesuffix(".__init__")
            source = package_of(module)
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    target = package_of(name)
                    if target.split(".")[0] in PROJECT and target != source:
                        found[source][target].append(str(relative))
    return found


def test_every_package_has_a_layer():
    packages = set(imports_by_package())
    packages |= {
        package_of(f"cell.{p.name}")
        for p in (ROOT / "cell").iterdir()
        if p.is_dir() and (p / "__init__.py").exists()
    }
    packages |= {f"cell.{p.stem}" for p in (ROOT / "cell").glob("*.py") if p.stem != "__init__"}
    assert packages <= set(LAYERS), f"packages without a layer in this test: {sorted(packages - set(LAYERS))}"


def test_imports_only_go_down():
    upward = [
        f"{source} (layer {LAYERS[source]}) imports {target} (layer {LAYERS[target]}) in {files[0]}"
        for source, targets in imports_by_package().items()
        for target, files in targets.items()
        if LAYERS[target] >= LAYERS[source]
    ]
    assert not upward, "\n".join(upward)


def test_no_package_imports_one_that_imports_it_back():
    graph = {source: set(targets) for source, targets in imports_by_package().items()}
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        for target in graph.get(node, ()):
            if target in path:
                cycles.append(" -> ".join([*path[path.index(target) :], target]))
            else:
                visit(target, [*path, target])

    for start in graph:
        visit(start, [start])
    assert not cycles, "\n".join(sorted(set(cycles)))


def test_the_check_sees_an_upward_import(tmp_path):
    """The reader of imports is not blind: a skill importing the runtime shows up as an edge up."""
    fake = tmp_path / "skills"
    fake.mkdir()
    (fake / "bad.py").write_text("def f():\n    from cell.runtime.cli import main\n")
    for top in ("cell", "optimizer", "trees"):
        (tmp_path / top).mkdir()
    found = imports_by_package(tmp_path)
    assert found["skills"]["cell.runtime"] == ["skills/bad.py"]
    assert LAYERS["cell.runtime"] > LAYERS["skills"]
