"""The validator: every check of a tree file against the node registry, each problem at its line.

py_trees' own parser (:mod:`py_trees.parsers.behaviour_tree_xml`) reports no line numbers,
accepts a node without its required ports, turns a typo'd tag into whatever lower-case py_trees
class has that name, and invents ``Retry_<uuid>`` names for unnamed nodes. A tree that runs
unattended overnight must instead fail before any device moves, with a message that names the
file, the line and the field, like a compiler error::

    trees/airplane.xml:12: node 'Fodl' is not recognised (did you mean 'Fold'?)

So a document (:mod:`trees.xml_source`) is checked completely here, and only a document without
problems is built (:mod:`trees.py_trees_build`). The checks: the ``<root>`` and its children;
which ``<BehaviorTree>`` is the main one; every node's tag, name, children, attributes and
values (:mod:`trees.port_values`) against its :class:`~trees.node_specs.NodeSpec`;
``<SubTree>`` references, remappings and cycles; and the ``<TreeNodesModel>``
(:mod:`trees.nodes_model`). All problems are collected, not just the first, so that ``paperbot
tree check`` lists them all.

Node names: every node needs a ``name`` attribute without dots. py_trees prefixes each name with
its parents' names joined by dots (a ``<SubTree>`` contributes its own ``name``), and that dotted
path (``airplane.wing.fold_left``) is what the runner logs; with all names given, every path in
the loaded tree is stable across runs, and sibling names must differ so that paths are unique.
"""

import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from typing import Any

from trees.errors import TreeError
from trees.node_specs import NODE_KINDS, NodeSpec, Port
from trees.nodes_model import check_nodes_model
from trees.port_values import (
    convert_text,
    did_you_mean,
    key_reference,
    py_trees_conversion_problem,
    runtime_type_problem,
)
from trees.xml_source import TreeDocument


def validate_document(
    document: TreeDocument, specs: Mapping[str, NodeSpec], main_tree_id: str | None
) -> tuple[list[TreeError], str | None]:
    """Check *document* against *specs*: its problems by line, and the ID of the tree to build.

    Args:
        document: the tree file, read.
        specs: the nodes a tree may use (:func:`trees.node_specs.node_specs`).
        main_tree_id: the ``<BehaviorTree ID>`` to build, or None for the file's
            ``main_tree_to_execute`` (or its only tree).

    Returns:
        The problems, sorted by line, each once; and the main tree's ID, which is never None when
        there are no problems.
    """
    validator = _Validator(document, specs, main_tree_id)
    problems = validator.run()
    return problems, validator.main_tree_id


class _Validator:
    """All checks of one file against one registry; :meth:`run` returns the problems by line."""

    def __init__(
        self, document: TreeDocument, specs: Mapping[str, NodeSpec], main_tree_id: str | None
    ) -> None:
        self.document = document
        self.specs = specs
        self.requested_main_tree_id = main_tree_id
        self.main_tree_id: str | None = None
        self.errors: list[TreeError] = []
        self.trees: dict[str, ET.Element] = {}
        self.custom_uses: dict[str, ET.Element] = {}  # custom tag -> first element using it
        self.reported_class_problems: set[str] = set()
        self.keys_used: dict[ET.Element, frozenset[str]] = {}

    def error(self, element: ET.Element | None, message: str) -> None:
        """Record a problem at *element*'s line."""
        self.errors.append(self.document.error(element, message))

    def run(self) -> list[TreeError]:
        """Run every check once; the problems by line, each reported once."""
        root = self.document.root
        self._check_root(root)
        self._index_trees(root)
        self._resolve_main_tree(root)
        for tree_id, tree in self.trees.items():
            self._check_tree_element(tree_id, tree)
        self._check_subtree_cycles()
        self.errors.extend(check_nodes_model(self.document, self.specs, self.trees, self.custom_uses))
        unique = {(error.line, error.message): error for error in self.errors}
        return sorted(unique.values(), key=lambda error: error.line)

    # -- the file ----------------------------------------------------------------------------

    def _check_root(self, root: ET.Element) -> None:
        if root.tag != "root":
            self.error(root, f'the top element must be <root BTCPP_format="4">, not <{root.tag}>')
        elif "BTCPP_format" not in root.attrib:
            self.error(root, 'missing <root BTCPP_format="4">: the file must say it is in BT.CPP v4 format')
        elif root.get("BTCPP_format") != "4":
            self.error(root, f"BTCPP_format is '{root.get('BTCPP_format')}', but only format 4 is supported")
        models = 0
        for child in root:
            if child.tag == "BehaviorTree":
                continue
            if child.tag == "TreeNodesModel":
                models += 1
                if models > 1:
                    self.error(child, "a second <TreeNodesModel>: declare all nodes in one block")
            elif child.tag.lower() in ("include", "import"):
                self.error(child, f"<{child.tag}> is not supported: keep each task tree in one file")
            else:
                self.error(
                    child,
                    f"unexpected <{child.tag}> under <root>: expected <BehaviorTree> or <TreeNodesModel>",
                )

    def _index_trees(self, root: ET.Element) -> None:
        for tree in root.findall("BehaviorTree"):
            tree_id = tree.get("ID")
            if not tree_id:
                self.error(tree, "<BehaviorTree> has no ID")
            elif tree_id in self.trees:
                first = self.document.line(self.trees[tree_id])
                self.error(tree, f"a second <BehaviorTree ID='{tree_id}'> (the first is at line {first})")
            else:
                self.trees[tree_id] = tree
        if not self.trees and not self.errors:
            self.error(root, "the file has no <BehaviorTree>")

    def _resolve_main_tree(self, root: ET.Element) -> None:
        declared = root.get("main_tree_to_execute")
        if declared is not None and declared not in self.trees:
            self.error(
                root,
                f"main_tree_to_execute names '{declared}', which is not a <BehaviorTree> in this file"
                + did_you_mean(declared, self.trees),
            )
        wanted = self.requested_main_tree_id
        if wanted is not None:
            if wanted not in self.trees:
                known = ", ".join(self.trees) or "none"
                self.error(root, f"there is no <BehaviorTree ID='{wanted}'> to run (trees: {known})")
                return
            self.main_tree_id = wanted
        elif declared is not None:
            self.main_tree_id = declared if declared in self.trees else None
        elif len(self.trees) == 1:
            self.main_tree_id = next(iter(self.trees))
        elif self.trees:
            self.error(root, "several <BehaviorTree>s and no main_tree_to_execute to say which one to run")

    # -- trees and nodes ---------------------------------------------------------------------

    def _check_tree_element(self, tree_id: str, tree: ET.Element) -> None:
        nodes = list(tree)
        if len(nodes) != 1:
            self.error(
                tree, f"<BehaviorTree ID='{tree_id}'> must have exactly one root node, found {len(nodes)}"
            )
        for node in nodes:
            self._check_node(node, parent_path="", siblings=[])

    def _check_node(self, element: ET.Element, parent_path: str, siblings: list[ET.Element]) -> None:
        tag = element.tag
        spec = self.specs.get(tag)
        self._check_name(element, siblings)
        path = ".".join(part for part in (parent_path, element.get("name") or f"<{tag}>") if part)
        if tag == "SubTree":
            self._check_subtree_node(element)
        elif spec is not None:
            self._check_registered_node(element, spec)
        elif tag in NODE_KINDS:
            self.error(
                element,
                f"the generic form <{tag} ID=...> is not supported: write the node's own tag"
                + (f", e.g. <{element.get('ID')} .../>" if element.get("ID") else ""),
            )
        else:
            self.error(
                element,
                f"node '{tag}' is not recognised" + did_you_mean(tag, [*self.specs, "SubTree"]),
            )
        self._check_children(element, path)

    def _check_name(self, element: ET.Element, siblings: list[ET.Element]) -> None:
        name = element.get("name")
        if name is not None and name.strip():
            if "." in name:
                self.error(
                    element, f"name '{name}' must not contain '.', which separates the parts of node paths"
                )
            return
        base = _snake_case(element.get("ID", "") if element.tag == "SubTree" else element.tag)
        taken = {sibling.get("name") for sibling in siblings}
        suggestion, number = base, 2
        while suggestion in taken:
            suggestion, number = f"{base}_{number}", number + 1
        self.error(
            element,
            f"<{element.tag}> has no name: every node needs a stable name because it appears in every "
            f'log line, e.g. name="{suggestion}"',
        )

    def _check_children(self, element: ET.Element, path: str) -> None:
        children = list(element)
        seen: dict[str, ET.Element] = {}
        for child in children:
            name = child.get("name")
            if name:
                if name in seen:
                    first = self.document.line(seen[name])
                    self.error(
                        child,
                        f"duplicate name '{name}' under '{path}': node path '{path}.{name}' is already "
                        f"used at line {first}",
                    )
                else:
                    seen[name] = child
            self._check_node(child, path, [sibling for sibling in children if sibling is not child])

    def _check_registered_node(self, element: ET.Element, spec: NodeSpec) -> None:
        tag = element.tag
        label = f"'{tag}'"
        if spec.class_problems and tag not in self.reported_class_problems:
            self.reported_class_problems.add(tag)
            for problem in spec.class_problems:
                self.error(element, f"node {label} cannot be built: {problem}")
        if not spec.builtin:
            self.custom_uses.setdefault(tag, element)
        count = len(element)
        if spec.kind == "Decorator" and count != 1:
            self.error(element, f"decorator {label} must have exactly one child, found {count}")
        elif spec.kind == "Control" and count == 0:
            self.error(element, f"control node {label} must have at least one child, found none")
        elif spec.is_leaf and count:
            self.error(
                element,
                f"{label} is {'a condition' if spec.kind == 'Condition' else 'an action'} "
                f"and cannot have children, found {count}",
            )
        parameter_values: dict[str, Any] = {}
        for attribute, text in element.attrib.items():
            if attribute == "name":
                continue
            port = spec.attribute(attribute)
            if port is None:
                known = spec.attribute_names()
                listing = f"; its ports and parameters: {', '.join(known)}" if known else "; it takes none"
                self.error(
                    element,
                    f"attribute '{attribute}' is not a port or parameter of {label}"
                    + did_you_mean(attribute, known)
                    + listing,
                )
                continue
            key, problem = key_reference(text)
            if problem:
                self.error(element, f"{self._what(port)} of {label}: {problem}")
                continue
            if port.direction == "output_port":
                if key is None:
                    self.error(
                        element,
                        f"output port '{attribute}' of {label} must name a blackboard key like "
                        f"{{{attribute}}}, got '{text}'",
                    )
                continue
            if key is not None:
                if port.is_parameter:
                    self.error(
                        element,
                        f"parameter '{attribute}' of {label} is fixed when the tree is loaded and cannot "
                        f"be a blackboard reference ('{text}')",
                    )
                continue
            try:
                value = convert_text(text, port.data_type)
            except ValueError as exc:
                self.error(element, f"{self._what(port)} of {label} {exc}")
                continue
            if port.is_parameter:
                parameter_values[attribute] = value
            elif runtime_type_problem(port.data_type) is None:
                problem = py_trees_conversion_problem(text, port.data_type)
                if problem:
                    self.error(element, f"{self._what(port)} of {label}: {problem}")
        for port in [*spec.inputs.values(), *spec.parameters.values()]:
            if port.required and port.name not in element.attrib:
                self.error(element, f"missing required {self._what(port)} of {label}")
        validate = getattr(spec.cls, "validate_parameters", None)
        if callable(validate) and parameter_values:
            for problem in validate(parameter_values):
                self.error(element, f"{label}: {problem}")

    @staticmethod
    def _what(port: Port) -> str:
        """How messages name a port or parameter: ``input port 'side'``, ``parameter 'msec'``."""
        if port.is_parameter:
            return f"parameter '{port.name}'"
        return f"{'input' if port.direction == 'input_port' else 'output'} port '{port.name}'"

    def _check_subtree_node(self, element: ET.Element) -> None:
        tree_id = element.get("ID")
        if len(element):
            self.error(element, f"<SubTree> cannot have children, found {len(element)}")
        if not tree_id:
            self.error(element, "<SubTree> has no ID naming the <BehaviorTree> to insert")
            return
        tree = self.trees.get(tree_id)
        if tree is None:
            known = ", ".join(self.trees) or "none"
            self.error(
                element,
                f"SubTree ID '{tree_id}' does not exist"
                + did_you_mean(tree_id, self.trees)
                + f" (trees: {known})",
            )
        for attribute, text in element.attrib.items():
            if attribute in ("ID", "name"):
                continue
            if attribute.startswith("_"):
                self.error(
                    element,
                    f"SubTree attribute '{attribute}' is not supported by py_trees' parser; "
                    'remap each key explicitly, like key="{key}"',
                )
                continue
            _, problem = key_reference(text)
            if problem:
                self.error(element, f"SubTree remapping '{attribute}': {problem}")
            if tree is not None:
                keys = self._keys_used(tree)
                if attribute not in keys:
                    used = ", ".join(sorted(keys)) or "none"
                    self.error(
                        element,
                        f"SubTree '{tree_id}' uses no blackboard key '{attribute}' to remap"
                        + did_you_mean(attribute, keys)
                        + f" (keys it uses: {used})",
                    )

    def _keys_used(self, tree: ET.Element) -> frozenset[str]:
        """The ``{key}`` names a tree refers to (in any node, including its SubTree remappings)."""
        if tree in self.keys_used:
            return self.keys_used[tree]
        keys = set(tree.attrib) - {"ID", "name"}
        for element in tree.iter():
            if element is tree:
                continue
            for attribute, text in element.attrib.items():
                if element.tag == "SubTree" and attribute in ("ID", "name"):
                    continue
                key, _ = key_reference(text)
                if key is not None:
                    keys.add(key)
        self.keys_used[tree] = frozenset(keys)
        return self.keys_used[tree]

    def _check_subtree_cycles(self) -> None:
        uses: dict[str, list[ET.Element]] = {
            tree_id: [element for element in tree.iter("SubTree") if element.get("ID") in self.trees]
            for tree_id, tree in self.trees.items()
        }
        reported: set[frozenset[str]] = set()

        def visit(tree_id: str, chain: list[str]) -> None:
            for element in uses[tree_id]:
                target = element.get("ID", "")
                if target in chain:
                    cycle = [*chain[chain.index(target) :], target]
                    if frozenset(cycle) not in reported:
                        reported.add(frozenset(cycle))
                        self.error(element, f"SubTree '{target}' contains itself: {' -> '.join(cycle)}")
                    continue
                visit(target, [*chain, target])

        for tree_id in self.trees:
            visit(tree_id, [tree_id])


def _snake_case(word: str) -> str:
    """``RetryUntilSuccessful`` -> ``retry_until_successful``: the name suggested for an unnamed node."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", "_", word).lower() or "node"
