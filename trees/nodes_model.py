"""The ``<TreeNodesModel>`` block: written from the node registry, and a file's block checked against it.

BT.CPP and Groot2 can only read a tree whose custom nodes (the cell's skills) are declared in
``<TreeNodesModel>``, each with its kind, ports, port types and defaults. py_trees ignores the
block, so nothing at run time notices when it falls behind the Python classes: the validator
(:mod:`trees.validator`) therefore checks it with :func:`check_nodes_model` (every custom node
used is declared, and each declaration matches the registry's class), and :func:`model_xml`
writes the block afresh from the registry after a skill is added or changed. Both read the
nodes through :mod:`trees.node_specs` and spell types and defaults as BT.CPP does
(:mod:`trees.port_values`), so a block that :func:`model_xml` wrote always passes the check.
"""

import typing
import xml.etree.ElementTree as ET
from collections.abc import Collection, Mapping
from types import UnionType
from typing import get_args, get_origin
from xml.sax.saxutils import escape, quoteattr

from trees.builtins import BUILTIN_NODES
from trees.errors import TreeError
from trees.node_specs import NODE_KINDS, NodeSpec, Port, node_spec
from trees.port_values import (
    BT_ANY_TYPE,
    BT_TYPE_NAMES,
    bt_type_name,
    convert_text,
    did_you_mean,
    format_value,
    scalar_type,
    value_choices,
)
from trees.xml_source import TreeDocument


def model_xml(registry: Mapping[str, type], builtin_names: Collection[str] = frozenset(BUILTIN_NODES)) -> str:
    """Return the ``<TreeNodesModel>`` block declaring the registry's nodes, as BT.CPP/Groot2 write it.

    Paste it under ``<root>`` in place of the old block after adding or changing a skill. Each
    node is an ``<Action>``, ``<Condition>`` (from ``BT_KIND``), ``<Decorator>`` or ``<Control>``
    with its input ports, then its parameters (as input ports: that is how BT.CPP sees them),
    then its output ports; port types use BT.CPP's names (``int``, ``double``, ``bool``,
    ``std::string``) and a default is written as ``default=``.

    Args:
        registry: ``{tag: PortsMixin class}``.
        builtin_names: tags to leave out (the built-ins, which BT.CPP and Groot2 know already).
    """
    lines = ["<TreeNodesModel>"]
    for tag in sorted(registry):
        if tag in builtin_names:
            continue
        spec = node_spec(tag, registry[tag], builtin=False)
        ports = [_model_port_line(port) for port in spec.model_ports()]
        if not ports:
            lines.append(f"    <{spec.kind} ID={quoteattr(tag)}/>")
            continue
        lines.append(f"    <{spec.kind} ID={quoteattr(tag)}>")
        lines.extend(f"        {port}" for port in ports)
        lines.append(f"    </{spec.kind}>")
    lines.append("</TreeNodesModel>")
    return "\n".join(lines) + "\n"


def _model_port_line(port: Port) -> str:
    """One ``<input_port .../>`` or ``<output_port .../>`` line, with its description as text."""
    attributes = f"name={quoteattr(port.name)} type={quoteattr(bt_type_name(port.data_type))}"
    if port.direction == "input_port" and port.has_default:
        attributes += f" default={quoteattr(format_value(port.default))}"
    description = port.description
    choices = value_choices(port.data_type)
    if not description and choices:
        description = "one of: " + ", ".join(choices)
    if description:
        return f"<{port.direction} {attributes}>{escape(description)}</{port.direction}>"
    return f"<{port.direction} {attributes}/>"


def check_nodes_model(
    document: TreeDocument,
    specs: Mapping[str, NodeSpec],
    trees: Collection[str],
    custom_uses: Mapping[str, ET.Element],
) -> list[TreeError]:
    """The problems of *document*'s ``<TreeNodesModel>``, in the order they are found.

    Args:
        document: the tree file, read.
        specs: the nodes of the registry (:func:`trees.node_specs.node_specs`).
        trees: the IDs of the file's ``<BehaviorTree>`` elements (a model may declare them as SubTrees).
        custom_uses: each custom node the trees use, by tag, with the first element using it.
    """
    checker = _ModelChecker(document, specs, trees)
    checker.check(custom_uses)
    return checker.errors


class _ModelChecker:
    """The checks of one file's ``<TreeNodesModel>`` against one registry; problems in :attr:`errors`."""

    def __init__(self, document: TreeDocument, specs: Mapping[str, NodeSpec], trees: Collection[str]) -> None:
        self.document = document
        self.specs = specs
        self.trees = trees
        self.errors: list[TreeError] = []

    def error(self, element: ET.Element | None, message: str) -> None:
        """Record a problem at *element*'s line."""
        self.errors.append(self.document.error(element, message))

    def check(self, custom_uses: Mapping[str, ET.Element]) -> None:
        """Check every entry of the file's model, then that each custom node in *custom_uses* is declared."""
        declared: dict[str, ET.Element] = {}
        for model in self.document.root.findall("TreeNodesModel"):
            for entry in model:
                self._check_model_entry(entry, declared)
        for tag, element in custom_uses.items():
            if tag not in declared:
                self.error(
                    element,
                    f"custom node '{tag}' is not declared in <TreeNodesModel>; declare it ('paperbot tree "
                    f"model {self.document.path}' prints the block to put under <root>) so that BT.CPP and "
                    "Groot2 can read this file",
                )

    def _check_model_entry(self, entry: ET.Element, declared: dict[str, ET.Element]) -> None:
        kind = entry.tag
        node_id = entry.get("ID")
        if kind == "SubTree":
            if node_id and node_id not in self.trees:
                self.error(
                    entry,
                    f"<TreeNodesModel> declares SubTree '{node_id}', which is not a <BehaviorTree> here",
                )
            return
        if kind not in NODE_KINDS:
            self.error(
                entry, f"unexpected <{kind}> in <TreeNodesModel>: expected one of {', '.join(NODE_KINDS)}"
            )
            return
        if not node_id:
            self.error(entry, f"<{kind}> in <TreeNodesModel> has no ID")
            return
        if node_id in declared:
            first = self.document.line(declared[node_id])
            self.error(entry, f"'{node_id}' is declared twice in <TreeNodesModel> (first at line {first})")
            return
        declared[node_id] = entry
        spec = self.specs.get(node_id)
        if spec is None:
            custom = [tag for tag, candidate in self.specs.items() if not candidate.builtin]
            self.error(
                entry, f"declared node '{node_id}' is not in the registry" + did_you_mean(node_id, custom)
            )
            return
        if spec.builtin:
            self.error(
                entry, f"'{node_id}' is a BT.CPP built-in node: remove its declaration from <TreeNodesModel>"
            )
            return
        if spec.kind != kind:
            self.error(
                entry,
                f"'{node_id}' is declared as <{kind}>, but the registry's class is a{_article(spec.kind)}",
            )
        self._check_model_ports(entry, spec)

    def _check_model_ports(self, entry: ET.Element, spec: NodeSpec) -> None:
        node_id = spec.tag
        expected = {port.name: port for port in spec.model_ports()}
        seen: set[str] = set()
        for element in entry:
            direction = element.tag
            name = element.get("name")
            if direction not in ("input_port", "output_port", "inout_port"):
                self.error(element, f"unexpected <{direction}> in the declaration of '{node_id}'")
                continue
            if not name:
                self.error(element, f"<{direction}> of '{node_id}' has no name")
                continue
            if name in seen:
                self.error(element, f"port '{name}' of '{node_id}' is declared twice")
                continue
            seen.add(name)
            port = expected.get(name)
            if port is None:
                self.error(
                    element,
                    f"'{node_id}' declares {direction} '{name}', which the registry's class has not got"
                    + did_you_mean(name, expected),
                )
                continue
            if direction != port.direction:
                self.error(
                    element,
                    f"'{node_id}' declares '{name}' as {direction}, but it is an {port.direction} "
                    "in the registry",
                )
                continue
            self._check_model_port_type(element, spec, port)
            if direction == "input_port":
                self._check_model_port_default(element, spec, port)
        for name, port in expected.items():
            if name not in seen:
                self.error(entry, f"'{node_id}' does not declare its {port.direction} '{name}'")

    def _check_model_port_type(self, element: ET.Element, spec: NodeSpec, port: Port) -> None:
        declared = element.get("type")
        scalar = scalar_type(port.data_type)
        if get_origin(port.data_type) in (typing.Union, UnionType):
            members = [arg for arg in get_args(port.data_type) if arg is not type(None)]
            scalar = scalar_type(members[0]) if len(members) == 1 else None
        if declared is None or scalar is None or declared == BT_ANY_TYPE:
            return
        if declared not in BT_TYPE_NAMES[scalar]:
            self.error(
                element,
                f"port '{port.name}' of '{spec.tag}' is declared as type '{declared}', "
                f"but the registry's type is {bt_type_name(port.data_type)}",
            )

    def _check_model_port_default(self, element: ET.Element, spec: NodeSpec, port: Port) -> None:
        declared = element.get("default")
        where = f"port '{port.name}' of '{spec.tag}'"
        if declared is None:
            if port.has_default:
                self.error(
                    element,
                    f"{where} has the default {format_value(port.default)} in the registry, "
                    "but no default= in <TreeNodesModel>",
                )
            return
        if not port.has_default:
            self.error(
                element,
                f"{where} declares default '{declared}', but has none in the registry (it is "
                f"{'required' if port.required else 'optional without a default'})",
            )
            return
        try:
            value = convert_text(declared, port.data_type)
        except ValueError as exc:
            self.error(element, f"default of {where} {exc}")
            return
        if value != port.default:
            self.error(
                element,
                f"{where} declares default '{declared}', but the registry's default is "
                f"{format_value(port.default)}",
            )


def _article(kind: str) -> str:
    """``n Action`` or `` Decorator``: the kind with the article ``a`` or ``an`` ends with."""
    return f"n {kind}" if kind[0] in "AEIOU" else f" {kind}"
