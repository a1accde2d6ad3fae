"""Building a validated tree document with py_trees' parser, and its failures as ``file:line`` errors.

py_trees' :func:`~py_trees.parsers.behaviour_tree_xml.parse_behaviour_tree_xml` only takes a
file name: it reads and parses the file itself (``ET.parse``; ``os.path.abspath`` of the name
for its ``<Import>`` pass, so not even a file object will do). The loader has read and checked
the file already (:mod:`trees.xml_source`, :mod:`trees.validator`), so :func:`build_behaviour`
runs the rest of that function on the loader's own document: the same public functions of
the parser module (``build_bt_index``, ``build_subtree_remapping``, ``build_tree_from_xml``) in
the same order, and its check that node names are unique. What it leaves out the validator has
made moot: the ``<Import>``/``<Include>`` pass (refused in a tree file), ``input_mappings``
(not used), the choice of the main tree (made by the validator) and the debug dump of the XML.
The parser does not change the elements it builds from, so one document may be built again
(every run session builds its tree afresh).

Every node is constructed from an explicit ``node_registry``: each spec's registry entry bound
as ``functools.partial(entry, context=context)`` (:func:`bind_context`). Anything the parser or a
node's constructor still raises is turned into a :class:`~trees.errors.TreeError` at the line
of the element the parser was building (:func:`_build_error`).
"""

import functools
import os
import traceback
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from typing import Any

import py_trees
from py_trees.parsers import behaviour_tree_xml
from py_trees.ports_utils import NOOP_LOGGER

from trees.errors import TreeError
from trees.node_specs import NodeSpec
from trees.xml_source import TreeDocument


def bind_context(entry: Any, context: object | None) -> functools.partial[Any]:
    """``partial(entry, context=context)``, keeping a context the entry has bound already.

    A registry may hold plain classes (the documented form) or partials that already carry the
    run context (``partial(Fold, context=ctx)``); only an explicit *context* replaces a bound one.
    """
    if context is None and isinstance(entry, functools.partial) and "context" in entry.keywords:
        return entry
    return functools.partial(entry, context=context)


def build_behaviour(
    document: TreeDocument, main_tree_id: str, specs: Mapping[str, NodeSpec], context: object | None
) -> py_trees.behaviour.Behaviour:
    """Build the tree *main_tree_id* of a document without problems, every node given *context*.

    Raises:
        TreeError: the parser or a node's constructor failed; at the failing element's line.
    """
    node_registry = {tag: bind_context(spec.entry, context) for tag, spec in specs.items()}
    try:
        return _parse(document.root, main_tree_id, node_registry)
    except Exception as exc:  # anything the parser or a node constructor raises is a tree problem
        raise _build_error(exc, document, main_tree_id) from exc


def _parse(
    root: ET.Element, main_tree_id: str, node_registry: dict[str, Any]
) -> py_trees.behaviour.Behaviour:
    """``parse_behaviour_tree_xml`` from its ``build_bt_index`` on, on an element already parsed."""
    bt_index = behaviour_tree_xml.build_bt_index(root)
    bt_elem = bt_index[main_tree_id]
    remapping_table = behaviour_tree_xml.build_subtree_remapping(bt_elem, bt_index, {}, "/", NOOP_LOGGER)
    tree = behaviour_tree_xml.build_tree_from_xml(
        bt_elem,
        remapping_table=remapping_table,
        node_registry=node_registry,
        bt_index=bt_index,
        logger=NOOP_LOGGER,
        subtree_namespace="/",
        parent_names_str="",
    )
    # the parser's own last check; a node that renames itself in its constructor can still fail it
    seen_names = set()
    for node in tree.iterate():
        if node.name in seen_names:
            raise ValueError(
                f"Duplicate node name found: {node.name}. "
                "Mitigate by assigning explicit names to parent tags."
            )
        seen_names.add(node.name)
    return tree


def _build_error(exc: Exception, document: TreeDocument, main_tree_id: str) -> TreeError:
    """Turn an exception of the py_trees build into a TreeError at the failing node's line.

    The parser's frames hold the element each was building (``elem``), an element of the
    document; the innermost one is the node that failed. With none (a failure outside any node)
    the error is the main tree's.
    """
    cause = exc.__cause__ if isinstance(exc, behaviour_tree_xml.XMLParserError) and exc.__cause__ else exc
    reason = f"{type(cause).__name__}: {cause}"
    parser_file = os.path.abspath(behaviour_tree_xml.__file__)
    failing: ET.Element | None = None
    for frame, _ in traceback.walk_tb(exc.__traceback__):
        if os.path.abspath(frame.f_code.co_filename) != parser_file:
            continue
        candidate = frame.f_locals.get("elem")
        if isinstance(candidate, ET.Element):
            failing = candidate
    if failing is None:
        tree = next((t for t in document.root.findall("BehaviorTree") if t.get("ID") == main_tree_id), None)
        return document.error(tree, f"py_trees could not build tree '{main_tree_id}': {reason}")
    name = failing.get("name") or failing.tag
    return document.error(failing, f"py_trees could not build node '{name}' (<{failing.tag}>): {reason}")
