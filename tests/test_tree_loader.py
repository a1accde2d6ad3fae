"""Tests of the validating tree loader: every error kind at its exact FILE:LINE, and valid trees build.

One file on purpose (over 600 lines): it is the catalogue of the loader's refusals, one test per
kind of mistake, all through the public face (trees.loader) whatever module checks it.
"""

import re
import xml.etree.ElementTree as ET
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

import py_trees
import pytest
from py_trees.common import Status
from py_trees.ports import BehaviourWithPorts, PortInformation

from trees.builtins import BUILTIN_NODES
from trees.errors import TreeError
from trees.loader import check_tree, load_tree, model_xml

TREES = Path(__file__).parent / "trees"


# -- test-only nodes -----------------------------------------------------------------------------


class Side(StrEnum):
    LEFT = "left"
    RIGHT = "right"


class Fold(BehaviourWithPorts, register=False):
    """Folds a wing at once; writes the crease depth it made."""

    INPUT_PORTS = {
        "side": PortInformation(Side, description="which wing"),
        "depth": PortInformation(float, default_value=0.5, description="crease depth in mm"),
    }
    OUTPUT_PORTS = {"crease": PortInformation(float, required=False)}

    def __init__(self, name: str, context: object | None = None, **kwargs: Any) -> None:
        super().__init__(name=name, **kwargs)
        self.context = context

    def update(self) -> Status:
        side = self.get_input("side")
        assert isinstance(side, Side)
        self._set_output("crease", self.get_input("depth"))
        return Status.SUCCESS


class IsCreased(BehaviourWithPorts, register=False):
    BT_KIND = "Condition"
    INPUT_PORTS = {
        "crease": PortInformation(float),
        "min_depth": PortInformation(float, default_value=0.1),
    }
    OUTPUT_PORTS: dict[str, PortInformation] = {}

    def __init__(self, name: str, context: object | None = None, **kwargs: Any) -> None:
        super().__init__(name=name, **kwargs)

    def update(self) -> Status:
        return Status.SUCCESS if self.get_input("crease") >= self.get_input("min_depth") else Status.FAILURE


class Throw(BehaviourWithPorts, register=False):
    """Throws the plane; ``style`` and ``launches`` are constructor parameters, not ports."""

    INPUT_PORTS = {
        "speed": PortInformation(float, default_value=2.0),
        "dry_run": PortInformation(bool, default_value=False),
    }
    OUTPUT_PORTS = {"distance": PortInformation(float, required=False)}

    def __init__(
        self,
        name: str,
        context: object | None = None,
        style: Literal["dart", "glider"] = "dart",
        launches: int = 1,
        **kwargs: Any,
    ) -> None:
        super().__init__(name=name, **kwargs)
        self.style = style
        self.launches = launches

    def update(self) -> Status:
        self._set_output("distance", 2.0 * self.get_input("speed"))
        return Status.SUCCESS


class Cut(BehaviourWithPorts, register=False):
    """A node whose port is a typing.Literal, which py_trees 2.6 cannot check at run time."""

    INPUT_PORTS = {"edge": PortInformation(Literal["top", "bottom"])}
    OUTPUT_PORTS: dict[str, PortInformation] = {}

    def __init__(self, name: str, context: object | None = None, **kwargs: Any) -> None:
        super().__init__(name=name, **kwargs)

    def update(self) -> Status:
        return Status.SUCCESS


class Broken(BehaviourWithPorts, register=False):
    INPUT_PORTS: dict[str, PortInformation] = {}
    OUTPUT_PORTS: dict[str, PortInformation] = {}

    def __init__(self, name: str, context: object | None = None, **kwargs: Any) -> None:
        raise RuntimeError("gripper driver missing")


REGISTRY: dict[str, type] = {"Fold": Fold, "IsCreased": IsCreased, "Throw": Throw}


# -- helpers -------------------------------------------------------------------------------------


def line_of(path: Path, snippet: str) -> int:
    """The 1-based line of the only line of *path* containing *snippet*."""
    lines = [n for n, text in enumerate(path.read_text().splitlines(), start=1) if snippet in text]
    assert len(lines) == 1, f"{snippet!r} is on lines {lines} of {path}"
    return lines[0]


def problems(name: str, registry: dict[str, type] | None = None) -> list[tuple[int, str]]:
    path = TREES / name
    errors = check_tree(path, REGISTRY if registry is None else registry)
    for error in errors:
        assert error.path == str(path)
        assert str(error) == f"{path}:{error.line}: {error.message}"
    return [(error.line, error.message) for error in errors]


def tick(root: py_trees.behaviour.Behaviour, times: int = 1) -> Status:
    for _ in range(times):
        root.tick_once()
    return root.status


# -- a valid tree --------------------------------------------------------------------------------


def test_valid_tree_has_no_problems() -> None:
    assert problems("valid.xml") == []


def test_valid_tree_loads_with_stable_dotted_names_and_ticks_to_success() -> None:
    root = load_tree(TREES / "valid.xml", REGISTRY)
    names = [node.name for node in root.iterate()]
    assert names == [
        "airplane.left_wing.wing.retry_fold.fold",
        "airplane.left_wing.wing.retry_fold",
        "airplane.left_wing.wing.creased",
        "airplane.left_wing.wing",
        "airplane.right_wing.wing.retry_fold.fold",
        "airplane.right_wing.wing.retry_fold",
        "airplane.right_wing.wing.creased",
        "airplane.right_wing.wing",
        "airplane.launch.throw_in_time.throw",
        "airplane.launch.throw_in_time",
        "airplane.launch.give_up",
        "airplane.launch",
        "airplane",
    ]
    assert [node.name for node in load_tree(TREES / "valid.xml", REGISTRY).iterate()] == names
    throw = next(node for node in root.iterate() if isinstance(node, Throw))
    assert (throw.style, throw.launches) == ("glider", 2)
    assert tick(root) == Status.SUCCESS
    assert throw.get_last_output("distance") == 7.0


def test_every_node_gets_the_context() -> None:
    class Context:
        clock = type("Clock", (), {"now": staticmethod(lambda: 0.0)})()

    context = Context()
    root = load_tree(TREES / "valid.xml", REGISTRY, context=context)
    folds = [node for node in root.iterate() if isinstance(node, Fold)]
    assert len(folds) == 2 and all(fold.context is context for fold in folds)


def test_main_tree_id_selects_another_tree() -> None:
    root = load_tree(TREES / "valid.xml", REGISTRY, main_tree_id="Wing")
    assert root.name == "wing"
    with pytest.raises(TreeError) as raised:
        load_tree(TREES / "valid.xml", REGISTRY, main_tree_id="Wong")
    path = TREES / "valid.xml"
    assert str(raised.value) == (
        f"{path}:{line_of(path, '<root ')}: "
        "there is no <BehaviorTree ID='Wong'> to run (trees: Airplane, Wing)"
    )


def test_model_xml_round_trips_the_valid_file() -> None:
    generated = model_xml(REGISTRY)
    file_model = ET.parse(TREES / "valid.xml").getroot().find("TreeNodesModel")
    assert file_model is not None
    assert ET.canonicalize(ET.tostring(file_model), strip_text=True) == ET.canonicalize(
        generated, strip_text=True
    )


def test_model_xml_output_validates(tmp_path: Path) -> None:
    text = (TREES / "valid.xml").read_text()
    start, end = text.index("<TreeNodesModel>"), text.index("</TreeNodesModel>") + len("</TreeNodesModel>")
    regenerated = tmp_path / "regenerated.xml"
    regenerated.write_text(text[:start] + model_xml({**BUILTIN_NODES, **REGISTRY}) + text[end:])
    assert check_tree(regenerated, REGISTRY) == []


def test_model_xml_writes_bt_cpp_types_defaults_and_kinds() -> None:
    assert model_xml(REGISTRY) == (
        "<TreeNodesModel>\n"
        '    <Action ID="Fold">\n'
        '        <input_port name="side" type="std::string">which wing</input_port>\n'
        '        <input_port name="depth" type="double" default="0.5">crease depth in mm</input_port>\n'
        '        <output_port name="crease" type="double"/>\n'
        "    </Action>\n"
        '    <Condition ID="IsCreased">\n'
        '        <input_port name="crease" type="double"/>\n'
        '        <input_port name="min_depth" type="double" default="0.1"/>\n'
        "    </Condition>\n"
        '    <Action ID="Throw">\n'
        '        <input_port name="speed" type="double" default="2.0"/>\n'
        '        <input_port name="dry_run" type="bool" default="false"/>\n'
        '        <input_port name="style" type="std::string" default="dart">'
        "one of: dart, glider</input_port>\n"
        '        <input_port name="launches" type="int" default="1"/>\n'
        '        <output_port name="distance" type="double"/>\n'
        "    </Action>\n"
        "</TreeNodesModel>\n"
    )


# -- error kinds, each at its line ---------------------------------------------------------------


def test_malformed_xml_reports_the_expat_line() -> None:
    path = TREES / "malformed.xml"
    assert problems("malformed.xml") == [
        (line_of(path, "</Sequnce>"), "malformed XML: mismatched tag (column 11)"),
    ]
    with pytest.raises(TreeError, match=r"malformed\.xml:\d+: malformed XML"):
        load_tree(path, REGISTRY)


def test_missing_file_is_a_tree_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.xml"
    assert [str(e) for e in check_tree(missing, REGISTRY)] == [
        f"{missing}:1: cannot read the tree file: No such file or directory"
    ]


def test_missing_btcpp_format() -> None:
    path = TREES / "no_format.xml"
    assert problems("no_format.xml") == [
        (
            line_of(path, "<root"),
            'missing <root BTCPP_format="4">: the file must say it is in BT.CPP v4 format',
        ),
    ]


def test_unknown_node_suggests_the_nearest_tag() -> None:
    path = TREES / "unknown_node.xml"
    assert problems("unknown_node.xml") == [
        (line_of(path, "<Fodl"), "node 'Fodl' is not recognised (did you mean 'Fold'?)"),
        (line_of(path, "<sequence"), "node 'sequence' is not recognised (did you mean 'Sequence'?)"),
    ]
    with pytest.raises(TreeError) as raised:
        load_tree(path, REGISTRY)
    assert (
        str(raised.value)
        == f"{path}:{line_of(path, '<Fodl')}: node 'Fodl' is not recognised (did you mean 'Fold'?)"
    )


def test_unknown_attribute_and_missing_required_port() -> None:
    path = TREES / "ports.xml"
    line = line_of(path, "sdie=")
    assert problems("ports.xml") == [
        (
            line,
            "attribute 'sdie' is not a port or parameter of 'Fold' (did you mean 'side'?); "
            "its ports and parameters: side, depth, crease",
        ),
        (line, "missing required input port 'side' of 'Fold'"),
        (line_of(path, 'name="no_side"'), "missing required input port 'side' of 'Fold'"),
        (
            line_of(path, "memory="),
            "attribute 'memory' is not a port or parameter of 'Sequence'; it takes none",
        ),
        (
            line_of(path, "<RetryUntilSuccessful"),
            "missing required parameter 'num_attempts' of 'RetryUntilSuccessful'",
        ),
    ]


def test_values_of_the_wrong_type() -> None:
    path = TREES / "bad_values.xml"
    assert problems("bad_values.xml") == [
        (line_of(path, 'depth="deep"'), "input port 'depth' of 'Fold' expects a number, got 'deep'"),
        (
            line_of(path, 'side="lfet"'),
            "input port 'side' of 'Fold' expects one of 'left', 'right', got 'lfet' (did you mean 'left'?)",
        ),
        (
            line_of(path, 'dry_run="maybe"'),
            "input port 'dry_run' of 'Throw' expects true or false, got 'maybe'",
        ),
        (line_of(path, 'launches="2.5"'), "parameter 'launches' of 'Throw' expects an integer, got '2.5'"),
        (
            line_of(path, 'style="frisbee"'),
            "parameter 'style' of 'Throw' expects one of 'dart', 'glider', got 'frisbee'",
        ),
        (
            line_of(path, 'distance="far"'),
            "output port 'distance' of 'Throw' must name a blackboard key like {distance}, got 'far'",
        ),
        (
            line_of(path, 'speed="{speed"'),
            "input port 'speed' of 'Throw': '{speed' is not a blackboard reference: "
            "write exactly one key in braces, like {key}",
        ),
        (
            line_of(path, 'launches="{n}"'),
            "parameter 'launches' of 'Throw' is fixed when the tree is loaded and cannot be a "
            "blackboard reference ('{n}')",
        ),
        (
            line_of(path, 'num_attempts="0"'),
            "'RetryUntilSuccessful': num_attempts must be at least 1, or -1 to loop forever; got 0",
        ),
        (line_of(path, 'msec="soon"'), "parameter 'msec' of 'Timeout' expects an integer, got 'soon'"),
    ]


def test_blackboard_references_skip_the_type_check() -> None:
    assert problems("references.xml") == []


def test_children_counts() -> None:
    path = TREES / "children.xml"
    assert problems("children.xml") == [
        (line_of(path, 'name="two_children"'), "decorator 'Inverter' must have exactly one child, found 2"),
        (line_of(path, 'name="empty"'), "control node 'Fallback' must have at least one child, found none"),
        (line_of(path, 'name="fold_with_child"'), "'Fold' is an action and cannot have children, found 1"),
        (line_of(path, 'name="wing"'), "<SubTree> cannot have children, found 1"),
    ]


def test_missing_name_suggests_one() -> None:
    path = TREES / "missing_name.xml"
    assert problems("missing_name.xml") == [
        (
            line_of(path, "<RetryUntilSuccessful"),
            "<RetryUntilSuccessful> has no name: every node needs a stable name because it appears in every "
            'log line, e.g. name="retry_until_successful"',
        ),
        (
            line_of(path, '<Fold side="right"'),
            "<Fold> has no name: every node needs a stable name because it appears in every log line, "
            'e.g. name="fold_2"',
        ),
        (
            line_of(path, 'name="fold.left"'),
            "name 'fold.left' must not contain '.', which separates the parts of node paths",
        ),
    ]


def test_duplicate_sibling_names() -> None:
    path = TREES / "duplicate_names.xml"
    first = line_of(path, 'name="fold" side="left"')
    assert problems("duplicate_names.xml") == [
        (
            line_of(path, 'name="fold" side="right"'),
            f"duplicate name 'fold' under 'airplane.wings': node path 'airplane.wings.fold' is already "
            f"used at line {first}",
        ),
    ]


def test_subtree_references() -> None:
    path = TREES / "subtrees.xml"
    assert problems("subtrees.xml") == [
        (
            line_of(path, 'ID="Wnig"'),
            "SubTree ID 'Wnig' does not exist (did you mean 'Wing'?) (trees: Main, Wing, Loop)",
        ),
        (
            line_of(path, 'sid="left"'),
            "SubTree 'Wing' uses no blackboard key 'sid' to remap (did you mean 'side'?) "
            "(keys it uses: side)",
        ),
        (line_of(path, '<SubTree ID="Loop" name="again"'), "SubTree 'Loop' contains itself: Loop -> Loop"),
    ]


def test_custom_nodes_must_be_declared() -> None:
    path = TREES / "undeclared.xml"
    assert problems("undeclared.xml") == [
        (
            line_of(path, 'name="fold"'),
            "custom node 'Fold' is not declared in <TreeNodesModel>; declare it "
            f"('paperbot tree model {path}' prints the block to put under <root>) so that BT.CPP and "
            "Groot2 can read this file",
        ),
    ]


def test_declarations_must_match_the_registry() -> None:
    path = TREES / "model_mismatch.xml"
    assert problems("model_mismatch.xml") == [
        (
            line_of(path, '<Condition ID="Fold"'),
            "'Fold' is declared as <Condition>, but the registry's class is an Action",
        ),
        (line_of(path, '<Condition ID="Fold"'), "'Fold' does not declare its output_port 'crease'"),
        (
            line_of(path, 'name="side" type="int"'),
            "port 'side' of 'Fold' is declared as type 'int', but the registry's type is std::string",
        ),
        (
            line_of(path, 'name="depth"'),
            "port 'depth' of 'Fold' declares default '0.7', but the registry's default is 0.5",
        ),
        (
            line_of(path, 'name="colour"'),
            "'Fold' declares input_port 'colour', which the registry's class has not got",
        ),
        (
            line_of(path, 'name="crease" type="double" default="0.2"'),
            "port 'crease' of 'IsCreased' declares default '0.2', but has none in the registry "
            "(it is required)",
        ),
        (
            line_of(path, 'name="min_depth"'),
            "port 'min_depth' of 'IsCreased' has the default 0.1 in the registry, "
            "but no default= in <TreeNodesModel>",
        ),
        (
            line_of(path, 'name="speed"'),
            "'Throw' declares 'speed' as output_port, but it is an input_port in the registry",
        ),
        (line_of(path, '<Action ID="Glue"'), "declared node 'Glue' is not in the registry"),
        (
            line_of(path, '<Control ID="Sequence"'),
            "'Sequence' is a BT.CPP built-in node: remove its declaration from <TreeNodesModel>",
        ),
    ]


def test_literal_ports_are_flagged_because_py_trees_cannot_run_them() -> None:
    path = TREES / "literal_port.xml"
    line = line_of(path, "<Cut")
    assert problems("literal_port.xml", {"Cut": Cut}) == [
        (
            line,
            "node 'Cut' cannot be built: its input port 'edge' has the type typing.Literal['top', 'bottom'], "
            "which py_trees cannot check at run time (typing.Literal cannot be used with isinstance()); "
            "use a StrEnum (class Side(StrEnum): LEFT = 'left'...) for a set of choices",
        ),
        (line, "input port 'edge' of 'Cut' expects one of 'top', 'bottom', got 'side'"),
    ]


def test_errors_raised_while_building_are_wrapped_with_file_and_line() -> None:
    path = TREES / "broken.xml"
    assert problems("broken.xml", {"Broken": Broken}) == []
    with pytest.raises(TreeError) as raised:
        load_tree(path, {"Broken": Broken})
    assert str(raised.value) == (
        f"{path}:{line_of(path, '<Broken')}: py_trees could not build node 'driver' (<Broken>): "
        "RuntimeError: gripper driver missing"
    )
    assert isinstance(raised.value, ValueError)


def test_a_registry_entry_must_be_a_ports_behaviour() -> None:
    with pytest.raises(TypeError, match="registry entry 'Thing' must be a PortsMixin behaviour class"):
        check_tree(TREES / "valid.xml", {**REGISTRY, "Thing": py_trees.behaviours.Success})


DEEP_TREE = (
    '<?xml version="1.0"?>\n<root BTCPP_format="4" main_tree_to_execute="T"><BehaviorTree ID="T">'
    + '<Sequence name="s">' * 10000
    + '<AlwaysSuccess name="a"/>'
    + "</Sequence>" * 10000
    + "</BehaviorTree></root>\n"
)
DOCTYPE_TREE = (
    '<?xml version="1.0"?>\n<!DOCTYPE root [<!ENTITY x SYSTEM "file:///etc/hostname">]>\n'
    '<root BTCPP_format="4"><BehaviorTree ID="T"><AlwaysSuccess name="a&x;"/></BehaviorTree></root>\n'
)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (DEEP_TREE, "elements nested deeper than 200 levels"),
        (DOCTYPE_TREE, "a DOCTYPE (and its entities) is not allowed in a tree file"),
    ],
)
def test_a_tree_nested_too_deep_or_with_a_doctype_is_refused_by_check_and_run_alike(tmp_path, text, message):
    from cell.runtime.session import TreeCheckError, plan_run
    from trees.registry import skill_nodes

    path = tmp_path / "tree.xml"
    path.write_text(text)
    assert [str(p) for p in check_tree(path, skill_nodes())] == [f"{path}:2: {message}"]
    with pytest.raises(TreeCheckError, match=re.escape(message)):
        plan_run(str(path), trials=1, run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


# -- one read, one validation: check, load and run ----------------------------------------------


def test_load_tree_opens_the_file_once(tmp_path, monkeypatch):
    import builtins

    path = tmp_path / "valid.xml"
    path.write_bytes((TREES / "valid.xml").read_bytes())
    opened: list[object] = []
    real_open = builtins.open

    def counting_open(file, *args, **kwargs):
        if str(file) == str(path):
            opened.append(file)
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", counting_open)
    root = load_tree(path, REGISTRY)
    assert root.name == "airplane" and len(opened) == 1


def test_a_validated_tree_builds_the_document_it_checked_without_the_file(tmp_path):
    from trees.loader import validate_tree

    path = tmp_path / "valid.xml"
    path.write_bytes((TREES / "valid.xml").read_bytes())
    tree = validate_tree(path, REGISTRY)
    assert tree.problems == [] and tree.main_tree_id == "Airplane"
    path.unlink()
    names = [node.name for node in tree.build().iterate()]
    assert names == [node.name for node in load_tree(TREES / "valid.xml", REGISTRY).iterate()]
    assert [node.name for node in tree.build().iterate()] == names  # building leaves the document as it was


def test_a_validated_tree_with_problems_raises_the_first_when_built() -> None:
    from trees.loader import validate_tree

    path = TREES / "unknown_node.xml"
    tree = validate_tree(path, REGISTRY)
    assert tree.problems == check_tree(path, REGISTRY)
    with pytest.raises(TreeError) as raised:
        tree.build()
    assert raised.value == tree.problems[0]


def test_the_tasks_of_the_shipped_trees() -> None:
    from trees.loader import tasks_of_tree, validate_tree
    from trees.registry import TASK_TREES, skill_nodes

    for task, path in TASK_TREES.items():
        assert tasks_of_tree(path, skill_nodes()) == frozenset({task})
        assert validate_tree(path, skill_nodes()).tasks == frozenset({task})


def _mixed_cells_tree(tmp_path: Path) -> Path:
    """The airplane tree with a gripper skill (declared) in place of its first HomeArms."""
    from trees.registry import TASK_TREES

    text = (
        TASK_TREES["airplane"]
        .read_text()
        .replace('<HomeArms name="home_arms_at_start"/>', '<RecoverCutter name="home_arms_at_start"/>', 1)
        .replace(
            '<Action ID="ClearRunway"/>', '<Action ID="ClearRunway"/>\n    <Action ID="RecoverCutter"/>', 1
        )
    )
    path = tmp_path / "mixed.xml"
    path.write_text(text)
    return path


def test_a_tree_mixing_cells_is_refused_by_check_and_run_but_loads(tmp_path):
    from cell.runtime.session import TreeCheckError, plan_run
    from trees.loader import tasks_of_tree
    from trees.registry import skill_nodes

    path = _mixed_cells_tree(tmp_path)
    discard, cutter = line_of(path, 'name="clear_table_at_start"'), line_of(path, "<RecoverCutter")
    message = (
        f"{path}:{discard}: <DiscardSheet> is a skill of the airplane cell, but the tree also uses "
        f"<RecoverCutter> (line {cutter}), a skill of the gripper cell: no cell runs both"
    )
    assert [str(p) for p in check_tree(path, skill_nodes())] == [message]
    assert tasks_of_tree(path, skill_nodes()) == frozenset()
    with pytest.raises(TreeCheckError) as raised:
        plan_run(str(path), trials=1, run_dir=tmp_path / "run")
    assert str(raised.value) == message and not (tmp_path / "run").exists()
    assert load_tree(path, skill_nodes()).name == "airplane_run"  # only a run needs one cell


def test_a_run_takes_its_task_from_the_file_name_the_space_or_the_skills(tmp_path):
    from cell.runtime.session import PlanError, plan_run
    from trees.registry import TASK_TREES

    named_gripper = tmp_path / "gripper.xml"
    named_gripper.write_bytes(TASK_TREES["airplane"].read_bytes())
    with pytest.raises(PlanError) as raised:
        plan_run(str(named_gripper), trials=1, run_dir=tmp_path / "r1")
    assert str(raised.value) == f"{named_gripper}: its skills need the airplane cell, not the gripper task's"
    other = tmp_path / "other.xml"
    other.write_bytes(TASK_TREES["airplane"].read_bytes())
    with pytest.raises(PlanError) as raised:
        plan_run(str(other), trials=1, space="gripper4", run_dir=tmp_path / "r2")
    assert str(raised.value) == (
        f"{other}: its skills need the airplane cell, not the gripper task's (named by --space)"
    )
    other.write_bytes(TASK_TREES["gripper"].read_bytes())
    assert plan_run(str(other), trials=1, run_dir=tmp_path / "r3").read()["task"] == "gripper"
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r2").exists()


def test_plan_and_execute_each_read_and_check_the_tree_once(tmp_path, monkeypatch):
    from py_trees.parsers import behaviour_tree_xml

    import trees.loader
    from cell.runtime.session import execute, plan_run

    reads: list[str] = []
    real_read = trees.loader.read_tree_document

    def counting_read(path: str):
        reads.append(path)
        return real_read(path)

    def no_second_parse(*args: object, **kwargs: object) -> None:
        raise AssertionError("py_trees' parser read the tree file again")

    monkeypatch.setattr(trees.loader, "read_tree_document", counting_read)
    monkeypatch.setattr(behaviour_tree_xml, "parse_behaviour_tree_xml", no_second_parse)
    run = plan_run("airplane", trials=1, optimizer="random", seed=2, run_dir=tmp_path / "run")
    assert len(reads) == 1
    outcome = execute(run)
    assert outcome.state == "completed", outcome.reason
    assert reads[1:] == [str(run.path / "tree.xml")]


def test_an_xml_declaration_with_an_unknown_encoding_is_one_line_naming_the_file(tmp_path):
    from trees.loader import check_tree
    from trees.registry import skill_nodes

    path = tmp_path / "odd.xml"
    path.write_text('<?xml version="1.0" encoding="zz"?>\n<root BTCPP_format="4"/>\n')
    problems = check_tree(path, skill_nodes())
    assert problems and str(problems[0]).startswith(f"{path}:1:") and "encoding" in str(problems[0])
