"""Device types and skills from other packages, through the ``paperbot.devices`` / ``paperbot.skills`` entry points.

The worked example (cell/examples/paperbot-dryrun, installed by .ci/run) adds the ``dryrun_arm``
device type and the ``LogMessage`` skill; the airplane tree runs on its cell file with nothing in
paperbot edited. Bad plug-ins are real installed distributions too: a ``.dist-info`` folder with
its ``entry_points.txt`` on ``sys.path``, as pip leaves one, so importlib.metadata finds them.
"""

from __future__ import annotations

import ast
import itertools
import os
import textwrap
from importlib import metadata
from pathlib import Path

import pytest
import yaml

import cell.runtime.session as session
from cell.config import DEVICE_TYPES, CellConfigError, parse_cell
from cell.runtime.session import PlanError, execute, plan_run
from optimizer.stores.sqlite import TrialStore
from tests.helpers import unavailable
from trees.nodes_model import model_xml
from trees.registry import TASK_TREES

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "cell" / "examples" / "paperbot-dryrun"
DRYRUN_CELL = EXAMPLE / "airplane-dryrun.yaml"


def require_example() -> None:
    if not list(metadata.entry_points(group="paperbot.devices", name="dryrun_arm")):
        unavailable("the example plug-in is not installed: pip install -e cell/examples/paperbot-dryrun")


def tree_with_log_message(tmp_path: Path) -> Path:
    """The packaged airplane tree with one more step, a <LogMessage> after each recorded trial, declared in its model."""
    from paperbot_dryrun import LogMessage

    text = TASK_TREES["airplane"].read_text()
    marker = '<RecordTrial name="record_trial" trial="{trial}"/>'
    assert marker in text
    text = text.replace(marker, marker + '\n<LogMessage name="say_recorded" text="trial recorded"/>')
    # its declaration, as trees.nodes_model.model_xml writes it, so BT.CPP and Groot2 read the file too
    declaration = model_xml({"LogMessage": LogMessage}).split("\n", 1)[1].rsplit("</TreeNodesModel>", 1)[0]
    text = text.replace("<TreeNodesModel>\n", "<TreeNodesModel>\n" + declaration, 1)
    path = tmp_path / "airplane-logged.xml"
    path.write_text(text)
    return path


def test_the_airplane_tree_runs_on_the_example_plugins_cell_file(tmp_path, monkeypatch):
    require_example()
    built = []

    def build_and_keep(config, seed, run_seed=None):
        cell = session_build(config, seed, run_seed=run_seed)
        built.append(cell)
        return cell

    session_build = session.build_cell
    monkeypatch.setattr(session, "build_cell", build_and_keep)
    run = plan_run(
        str(tree_with_log_message(tmp_path)),
        cell=str(DRYRUN_CELL),
        trials=2,
        optimizer="random",
        seed=3,
        run_dir=tmp_path / "run",
    )
    outcome = execute(run)
    assert outcome.state == "completed", outcome
    store = TrialStore(run.store_file)
    rewards = [t.reward for t in store.trials("completed")]
    store.close()
    assert len(rewards) == 2 and all(
        r > 0.0 for r in rewards
    )  # the simulated plane flew from the dry-run throw
    folder = built[-1].folder.arm.arm  # the guard, the world coupling, then the plug-in's arm
    assert type(folder).__name__ == "ChatterboxArm"
    moves = [line for line in folder.commands if "move to" in line]
    assert moves and all(line.rsplit("planned ", 1)[1].endswith(" s") for line in moves)
    assert any("throw, release at" in line for line in folder.commands)
    log = run.tick_log_file.read_text()
    assert "logged: trial recorded" in log  # the plug-in skill ticked in the edited tree


def test_a_dryrun_arm_entry_is_validated_by_its_own_model_with_file_and_line(tmp_path):
    require_example()
    data = yaml.safe_load(DRYRUN_CELL.read_text())
    data["devices"]["folder"]["speed_mm_s"] = -5
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    from cell.tasks import load_cell_config

    with pytest.raises(CellConfigError) as error:
        load_cell_config(path)
    assert str(error.value).startswith(f"{path}:")
    assert "devices.folder.speed_mm_s: Input should be greater than 0" in str(error.value)


_modules = itertools.count()


def install_plugin(tmp_path: Path, monkeypatch, name: str, source: str, entry_points: str) -> None:
    """An installed distribution ``name`` on sys.path, as pip leaves one: its module and its entry points.

    The module gets a name of its own (``{module}`` in ``entry_points`` stands for it), so no test
    imports another's.
    """
    module = f"lab_plugin_{next(_modules)}_{os.getpid()}"
    site = tmp_path / "site"
    info = site / f"{name.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points).replace("{module}", module))
    (site / f"{module}.py").write_text(textwrap.dedent(source))
    monkeypatch.syspath_prepend(str(site))


def airplane_cell_naming(folder_type: str) -> dict:
    data = yaml.safe_load(DRYRUN_CELL.read_text())
    data["devices"]["folder"] = {"type": folder_type, "tool": "gripper", "park": [200, 250, 300]}
    return data


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        (
            "raise ImportError('no module named vendor_sdk')",
            "cannot be loaded: ImportError: no module named vendor_sdk",
        ),
        ("BROKEN_ARM = 42", "is a int, not a cell.device_types.DeviceType"),
        (
            "from cell.device_types import DeviceType\n"
            "from cell.config import SimArmConfig\n"
            "BROKEN_ARM = DeviceType('broken_arm', 'arm', SimArmConfig, 'x:y')\n",
            "SimArmConfig must have a field type: Literal['broken_arm']",
        ),
        (
            "from typing import Literal\n"
            "from pydantic import BaseModel\n"
            "from cell.device_types import DeviceType\n"
            "class Config(BaseModel):\n"
            "    type: Literal['broken_arm']\n"
            "BROKEN_ARM = DeviceType('broken_arm', 'arm', Config, 'broken:build')\n",
            "Config lacks tool, park, workspace, which every arm entry has",
        ),
    ],
)
def test_a_bad_device_plugin_is_one_line_naming_its_package_and_entry_point(
    tmp_path, monkeypatch, source, expected
):
    install_plugin(
        tmp_path,
        monkeypatch,
        "lab-arms",
        source,
        """\
        [paperbot.devices]
        broken_arm = {module}:BROKEN_ARM
        """,
    )
    with pytest.raises(CellConfigError) as error:
        parse_cell(airplane_cell_naming("broken_arm"), "lab.yaml")
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("lab.yaml: plug-in lab-arms, entry point 'broken_arm' (paperbot.devices): ")
    assert message.endswith(expected)


def test_a_plugin_entry_point_must_be_named_as_its_type(tmp_path, monkeypatch):
    require_example()
    install_plugin(
        tmp_path,
        monkeypatch,
        "lab-arms",
        "from paperbot_dryrun import DRYRUN_ARM as ARM\n",
        """\
        [paperbot.devices]
        other_arm = {module}:ARM
        """,
    )
    with pytest.raises(
        CellConfigError, match="declares type 'dryrun_arm', but its entry point is named 'other_arm'"
    ):
        parse_cell(airplane_cell_naming("other_arm"), "lab.yaml")


def test_an_unknown_type_still_lists_the_known_ones():
    with pytest.raises(CellConfigError) as error:
        parse_cell(airplane_cell_naming("no_such_arm"), "lab.yaml")
    assert "devices.folder: unknown device type 'no_such_arm'" in str(error.value)
    assert "'sim_arm', 'xarm'" in str(error.value)


@pytest.mark.parametrize(
    ("tag", "source", "expected"),
    [
        ("Wave", "class Wave:\n    pass\n", "is not a subclass of skills.base.Skill"),
        (
            "Fold",
            "from skills.base import Skill\nclass Fold(Skill):\n    pass\n",
            "the tag 'Fold' is already a built-in node",
        ),
        (
            "Wave",
            "from skills.base import Skill\nclass Wave(Skill):\n    TASKS = frozenset({'origami'})\n",
            "TASKS names unknown tasks origami (known: airplane, gripper)",
        ),
    ],
)
def test_a_bad_skill_plugin_stops_the_run_before_anything_is_created(
    tmp_path, monkeypatch, tag, source, expected
):
    install_plugin(
        tmp_path,
        monkeypatch,
        "lab-skills",
        source,
        f"""\
        [paperbot.skills]
        {tag} = {{module}}:{tag}
        """,
    )
    with pytest.raises(PlanError) as error:
        plan_run("airplane", trials=1, optimizer="random", run_dir=tmp_path / "run")
    message = str(error.value)
    assert message.startswith(f"plug-in lab-skills, entry point {tag!r} (paperbot.skills): ")
    assert message.endswith(expected)
    assert not (tmp_path / "run").exists()


def test_the_generic_factory_names_no_device_type():
    """Adding a device type is one row of the table: the factory's generic part knows none by name."""
    names = {row.name for row in DEVICE_TYPES.builtin()} | {
        row.config.__name__ for row in DEVICE_TYPES.builtin()
    }
    source = (ROOT / "cell" / "factory" / "__init__.py").read_text()
    named = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
            named.add(node.value)
        elif (
            isinstance(node, ast.Name | ast.alias)
            and getattr(node, "id", getattr(node, "name", None)) in names
        ):
            named.add(getattr(node, "id", getattr(node, "name", None)))
    assert not named, f"cell/factory/__init__.py names device types: {sorted(named)}"
    builders = {row.build.partition(":")[0] for row in DEVICE_TYPES.builtin()}
    assert builders == {"cell.factory.real", "cell.factory.simulated"}
    for row in DEVICE_TYPES.builtin():
        assert callable(row.builder()), row.name
