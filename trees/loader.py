"""Validating loader for BT.CPP v4 XML trees: read a tree file once, check it all, build it with py_trees.

Use :func:`load_tree` to turn a task tree (``trees/airplane.xml``) into a py_trees behaviour,
:func:`check_tree` for ``paperbot tree check`` (every problem in the file, none built), and
:func:`model_xml` to regenerate a file's ``<TreeNodesModel>`` after adding a skill. All three
of :func:`load_tree`, :func:`check_tree` and :func:`validate_tree` read the file once and run
the same checks; :func:`validate_tree` returns a :class:`ValidatedTree` holding everything later
steps need (the problems, the cells that can run the tree, and the parsed document to build),
so that ``paperbot run`` (:mod:`cell.runtime.run_plan`) checks a tree exactly as ``paperbot tree
check`` does, and builds the very document it checked.

Why a validator in front of py_trees' own parser (:mod:`trees.validator` says more): that
parser reports no line numbers and accepts trees that fail later or run wrongly; a tree that
runs unattended overnight must instead fail before any device moves, with a message that names
the file, the line and the field, like a compiler error::

    trees/airplane.xml:12: node 'Fodl' is not recognised (did you mean 'Fold'?)

The steps, each in its own module:

- :mod:`trees.xml_source`: read the file once, each element with its line;
- :mod:`trees.node_specs`: what the registry says about each node (kind, ports, parameters);
- :mod:`trees.port_values`: XML text as typed values, and BT.CPP's names for types;
- :mod:`trees.validator`: every check, every problem at its ``file:line``;
- :mod:`trees.nodes_model`: the ``<TreeNodesModel>`` block, written and checked;
- :mod:`trees.cell_tasks`: which cells can run the tree's skills;
- :mod:`trees.py_trees_build`: the build with py_trees' parser, its failures as ``file:line``.

The node registry is ``{tag: cls}`` of :class:`~py_trees.ports.PortsMixin` behaviours (the
cell's skills, :func:`trees.registry.skill_nodes`); BT.CPP's built-ins (:mod:`trees.builtins`)
are added to it. Every problem is a :class:`~trees.errors.TreeError`.
"""

import os
from collections.abc import Mapping
from dataclasses import dataclass

import py_trees

from trees.cell_tasks import able_tasks, skill_uses, task_problems
from trees.errors import TreeError
from trees.node_specs import NodeSpec, node_specs
from trees.nodes_model import model_xml
from trees.py_trees_build import build_behaviour
from trees.validator import validate_document
from trees.xml_source import TreeDocument, read_tree_document

__all__ = [
    "TreeError",
    "ValidatedTree",
    "check_tree",
    "load_tree",
    "model_xml",
    "tasks_of_tree",
    "validate_tree",
]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class ValidatedTree:
    """A tree file read and checked once: its problems, the cells that can run it, and how to build it.

    Made by :func:`validate_tree`. :attr:`problems` is what ``paperbot tree check`` lists;
    :meth:`build` builds the document that was checked, without reading the file again.
    """

    document: TreeDocument
    specs: Mapping[str, NodeSpec]
    main_tree_id: str | None  #: the tree to build; None only when there are node problems
    node_problems: tuple[TreeError, ...]  #: the validator's, by line
    task_problems: tuple[TreeError, ...]  #: a skill of one cell mixed with a skill of another
    tasks: frozenset[str]  #: the tasks whose cell can run every skill of the tree (empty: none)

    @property
    def problems(self) -> list[TreeError]:
        """Every problem, sorted by line (at one line, the node problems first); empty when it can run."""
        return sorted([*self.node_problems, *self.task_problems], key=lambda problem: problem.line)

    def build(self, context: object | None = None) -> py_trees.behaviour.Behaviour:
        """Build the checked document as a py_trees tree, every node given ``context=context``.

        A tree whose skills need different cells builds (only a run needs one cell); use
        :attr:`problems` to refuse it too.

        Raises:
            TreeError: the first node problem (by line), or what py_trees raised while building,
                at the failing node's line.
        """
        if self.node_problems:
            raise self.node_problems[0]
        assert self.main_tree_id is not None  # guaranteed when there are no node problems
        return build_behaviour(self.document, self.main_tree_id, self.specs, context)


def validate_tree(
    path: PathLike, registry: Mapping[str, type], main_tree_id: str | None = None
) -> ValidatedTree:
    """Read a BT.CPP v4 tree file once and check it completely against the registry.

    Args:
        path: the XML file.
        registry: ``{tag: PortsMixin class}`` of the custom nodes (skills); the BT.CPP built-ins
            of :data:`trees.builtins.BUILTIN_NODES` are added (an entry here with a built-in's tag
            replaces it, and then counts as a custom node).
        main_tree_id: the ``<BehaviorTree ID>`` to build; defaults to the file's
            ``main_tree_to_execute``, or to its only tree.

    Raises:
        TreeError: the file cannot be read or is not well-formed XML (nothing else to check).
        TypeError: a registry entry is not a PortsMixin behaviour class (a programming error).
    """
    return _validate(read_tree_document(os.fspath(path)), registry, main_tree_id)


def _validate(
    document: TreeDocument, registry: Mapping[str, type], main_tree_id: str | None
) -> ValidatedTree:
    """Check a document that was read: :func:`validate_tree` after reading the file."""
    specs = node_specs(registry)
    problems, main_id = validate_document(document, specs, main_tree_id)
    uses = skill_uses(document, registry)
    return ValidatedTree(
        document=document,
        specs=specs,
        main_tree_id=main_id,
        node_problems=tuple(problems),
        task_problems=tuple(task_problems(document, uses)),
        tasks=able_tasks(uses),
    )


def load_tree(
    path: PathLike,
    registry: Mapping[str, type],
    context: object | None = None,
    main_tree_id: str | None = None,
) -> py_trees.behaviour.Behaviour:
    """Validate a BT.CPP v4 tree file and build it as a py_trees tree.

    Args:
        path: the XML file.
        registry: as for :func:`validate_tree`.
        context: passed to every node's constructor as ``context=`` (the cell, the clock...).
        main_tree_id: as for :func:`validate_tree`.

    Returns:
        The root behaviour; node names are the dotted paths of :mod:`trees.validator`.

    Raises:
        TreeError: the first problem found (by line); :func:`check_tree` lists them all.
        TypeError: a registry entry is not a PortsMixin behaviour class (a programming error).
    """
    return validate_tree(path, registry, main_tree_id).build(context)


def check_tree(path: PathLike, registry: Mapping[str, type]) -> list[TreeError]:
    """Return every problem in a tree file, sorted by line (empty when the file is valid).

    Builds nothing and runs no node code: this is ``paperbot tree check``. The registry is the
    same as for :func:`load_tree`.
    """
    try:
        document = read_tree_document(os.fspath(path))
    except TreeError as error:
        return [error]
    return _validate(document, registry, None).problems


def tasks_of_tree(path: PathLike, registry: Mapping[str, type]) -> frozenset[str]:
    """The tasks whose cell can run every skill of the tree (a skill's ``TASKS``; empty: none can).

    A tree of bookkeeping skills only (``ProposeDesign``...) runs on any cell. Reads the file
    without checking it; :attr:`ValidatedTree.tasks` is the same for a checked tree.
    """
    document = read_tree_document(os.fspath(path))
    return able_tasks(skill_uses(document, registry))
