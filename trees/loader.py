"""Validating loader for BT.CPP v4 XML trees: check a tree file line by line, then build it with py_trees.

Use :func:`load_tree` to turn a task tree (``trees/airplane.xml``) into a py_trees behaviour,
:func:`check_tree` for ``paperbot tree check`` (every problem in the file, none built), and
:func:`model_xml` to regenerate a file's ``<TreeNodesModel>`` after adding a skill.

Why a validator in front of py_trees' own parser
(:func:`py_trees.parsers.behaviour_tree_xml.parse_behaviour_tree_xml`): that parser reports no
line numbers, accepts a node without its required ports, turns a typo'd tag into whatever
lower-case py_trees class has that name, and invents ``Retry_<uuid>`` names for unnamed nodes.
A tree that runs unattended overnight must instead fail before any device moves, with a message
that names the file, the line and the field, like a compiler error::

    trees/airplane.xml:12: node 'Fodl' is not recognised (did you mean 'Fold'?)

So the file is first read with expat (line numbers, stdlib only) and checked completely
against the node registry; only a file without problems is handed to py_trees' parser, with an
explicit ``node_registry`` (the built-ins of :mod:`trees.builtins` plus the given registry, each
bound as ``functools.partial(cls, context=context)``). Anything the parser still raises is
wrapped in a :class:`~trees.errors.TreeError` with the file and, where it can be found, the line.

What the node registry provides: ``{tag: cls}`` where ``cls`` is a
:class:`~py_trees.ports.PortsMixin` behaviour. Its ports come from ``cls.input_ports()`` and
``cls.output_ports()``; its *parameters* (XML attributes that are constructor arguments, such as
``num_attempts``) are the named parameters of its constructor signature other than ``name``,
``child``, ``children``, ``context`` and ``behaviour_class_name``, type-checked against their
annotations and, if the class has a ``validate_parameters(values) -> list[str]`` classmethod,
range-checked by it. A leaf's ``BT_KIND`` class attribute (``"Action"`` or ``"Condition"``,
default ``"Action"``) says how it is declared in ``<TreeNodesModel>``; decorators and composites
are ``Decorator`` and ``Control``.

Node names: every node needs a ``name`` attribute without dots. py_trees prefixes each name with
its parents' names joined by dots (a ``<SubTree>`` contributes its own ``name``), and that dotted
path (``airplane.wing.fold_left``) is what the runner logs; with all names given, every path in
the loaded tree is stable across runs, and sibling names must differ so that paths are unique.
"""

import difflib
import functools
import inspect
import os
import re
import traceback
import typing
import xml.etree.ElementTree as ET
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from enum import Enum
from types import UnionType
from typing import Any, Literal, get_args, get_origin
from xml.parsers import expat
from xml.sax.saxutils import escape, quoteattr

import py_trees
from py_trees.parsers import behaviour_tree_xml
from py_trees.ports import PortInformation, PortsMixin
from py_trees.ports_utils import convert_str_to_type

from trees.builtins import BUILTIN_NODES
from trees.errors import TreeError

__all__ = ["TreeError", "check_tree", "load_tree", "model_xml"]

PathLike = str | os.PathLike[str]

NODE_KINDS = ("Action", "Condition", "Decorator", "Control")
"""The element names of ``<TreeNodesModel>`` entries, i.e. BT.CPP's node categories."""

_RESERVED_PARAMETERS = {"self", "name", "child", "children", "context", "behaviour_class_name"}
_KEY_REFERENCE = re.compile(r"^\{(.*)\}$")
_KEY_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_NO_DEFAULT: Any = inspect.Parameter.empty

# BT.CPP's type names for the scalar types (first is what model_xml writes), and the names a
# hand-written or Groot2-written model may use for the same thing.
_BT_TYPE_NAMES: dict[type, tuple[str, ...]] = {
    bool: ("bool",),
    int: ("int", "unsigned", "unsigned int", "long", "int32_t", "int64_t", "uint32_t", "uint64_t", "size_t"),
    float: ("double", "float"),
    str: ("std::string", "string", "std::string_view", "BT::StringView"),
}
_BT_ANY_TYPE = "AnyTypeAllowed"


##############################################################################
# Public API
##############################################################################


def load_tree(
    path: PathLike,
    registry: Mapping[str, type],
    context: object | None = None,
    main_tree_id: str | None = None,
) -> py_trees.behaviour.Behaviour:
    """Validate a BT.CPP v4 tree file and build it as a py_trees tree.

    Args:
        path: the XML file.
        registry: ``{tag: PortsMixin class}`` of the custom nodes (skills); the BT.CPP built-ins
            of :data:`trees.builtins.BUILTIN_NODES` are added (an entry here with a built-in's tag
            replaces it, and then counts as a custom node).
        context: passed to every node's constructor as ``context=`` (the cell, the clock...).
        main_tree_id: the ``<BehaviorTree ID>`` to build; defaults to the file's
            ``main_tree_to_execute``, or to its only tree.

    Returns:
        The root behaviour; node names are the dotted paths described in the module docstring.

    Raises:
        TreeError: the first problem found (by line); :func:`check_tree` lists them all.
        TypeError: a registry entry is not a PortsMixin behaviour class (a programming error).
    """
    file_name = os.fspath(path)
    document = _read_document(file_name)
    specs = _node_specs(registry)
    validation = _Validator(document, specs, main_tree_id)
    errors = validation.run()
    if errors:
        raise errors[0]
    assert validation.main_tree_id is not None  # guaranteed when there are no errors
    node_registry = {tag: _bind_context(spec.entry, context) for tag, spec in specs.items()}
    try:
        return behaviour_tree_xml.parse_behaviour_tree_xml(
            file_name, main_tree_id=validation.main_tree_id, node_registry=node_registry
        )
    except Exception as exc:  # anything the parser or a node constructor raises is a tree problem
        raise _wrap_build_error(exc, document, validation.main_tree_id) from exc


def check_tree(path: PathLike, registry: Mapping[str, type]) -> list[TreeError]:
    """Return every problem in a tree file, sorted by line (empty when the file is valid).

    Builds nothing and runs no node code: this is ``paperbot tree check``. The registry is the
    same as for :func:`load_tree`.
    """
    file_name = os.fspath(path)
    try:
        document = _read_document(file_name)
    except TreeError as error:
        return [error]
    problems = _Validator(document, _node_specs(registry), None).run()
    return sorted(problems + _task_problems(document, registry), key=lambda p: p.line)


def tasks_of_tree(path: PathLike, registry: Mapping[str, type]) -> frozenset[str]:
    """The tasks whose cell can run every skill of the tree (a skill's ``TASKS``; empty: none can).

    A tree of bookkeeping skills only (``ProposeDesign``...) runs on any cell.
    """
    document = _read_document(os.fspath(path))
    tasks: frozenset[str] | None = None
    for _, needs in _skill_tasks(document, registry):
        tasks = needs if tasks is None else tasks & needs
    return tasks if tasks is not None else frozenset({"airplane", "gripper"})


def _skill_tasks(
    document: "_Document", registry: Mapping[str, type]
) -> list[tuple[ET.Element, frozenset[str]]]:
    """Each skill element of the trees with the tasks it serves, where it serves not all of them."""
    found = []
    for element in document.root.iter():
        node_class = registry.get(element.tag)
        tasks = getattr(node_class, "TASKS", None)
        if tasks is not None and tasks != frozenset({"airplane", "gripper"}):
            found.append((element, frozenset(tasks)))
    return found


def _task_problems(document: "_Document", registry: Mapping[str, type]) -> list[TreeError]:
    """A tree mixing skills of different cells (folding and cutting, say) runs on no cell: say where."""
    used = _skill_tasks(document, registry)
    if not used or frozenset.intersection(*(tasks for _, tasks in used)):
        return []
    first = used[0]
    clash = next((element, tasks) for element, tasks in used if not tasks & first[1])
    return [
        document.error(
            clash[0],
            f"<{clash[0].tag}> is a skill of the {'/'.join(sorted(clash[1]))} cell, but the tree also uses "
            f"<{first[0].tag}> (line {document.line(first[0])}), a skill of the "
            f"{'/'.join(sorted(first[1]))} cell: no cell runs both",
        )
    ]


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
        spec = _node_spec(tag, registry[tag], builtin=False)
        ports = [_model_port_line(port) for port in spec.model_ports()]
        if not ports:
            lines.append(f"    <{spec.kind} ID={quoteattr(tag)}/>")
            continue
        lines.append(f"    <{spec.kind} ID={quoteattr(tag)}>")
        lines.extend(f"        {port}" for port in ports)
        lines.append(f"    </{spec.kind}>")
    lines.append("</TreeNodesModel>")
    return "\n".join(lines) + "\n"


##############################################################################
# Reading XML with line numbers
##############################################################################


@dataclass
class _Document:
    """A parsed tree file and the line on which each of its elements starts."""

    path: str
    root: ET.Element
    lines: dict[ET.Element, int]

    def line(self, element: ET.Element) -> int:
        return self.lines.get(element, 1)

    def error(self, element: ET.Element | None, message: str) -> TreeError:
        return TreeError(self.path, 1 if element is None else self.line(element), message)


MAX_TREE_DEPTH = 200
"""Deeper nesting is refused when the file is read (py_trees builds and ticks trees recursively)."""


def _read_document(path: str) -> _Document:
    """Parse *path* with expat, recording each element's line (ElementTree does not keep them)."""
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        raise TreeError(path, 1, f"cannot read the tree file: {exc.strerror or exc}") from exc
    builder = ET.TreeBuilder()
    lines: dict[ET.Element, int] = {}
    parser = expat.ParserCreate()
    parser.buffer_text = True
    depth = [0]

    def start(tag: str, attributes: dict[str, str]) -> None:
        depth[0] += 1
        if depth[0] > MAX_TREE_DEPTH:
            raise TreeError(
                path, parser.CurrentLineNumber, f"elements nested deeper than {MAX_TREE_DEPTH} levels"
            )
        lines[builder.start(tag, attributes)] = parser.CurrentLineNumber

    def end(tag: str) -> None:
        depth[0] -= 1
        builder.end(tag)

    def doctype(name: str, *_args: object) -> None:
        raise TreeError(
            path, parser.CurrentLineNumber, "a DOCTYPE (and its entities) is not allowed in a tree file"
        )

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = builder.data
    parser.StartDoctypeDeclHandler = doctype
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        reason = expat.ErrorString(exc.code)
        raise TreeError(path, exc.lineno, f"malformed XML: {reason} (column {exc.offset + 1})") from exc
    return _Document(path=path, root=builder.close(), lines=lines)


##############################################################################
# What the registry says about each node
##############################################################################


@dataclass(frozen=True)
class _Port:
    """One port or parameter of a node, as the validator and the model see it."""

    name: str
    direction: Literal["input_port", "output_port"]
    data_type: Any
    default: Any  # _NO_DEFAULT when there is none
    required: bool
    description: str
    is_parameter: bool

    @property
    def has_default(self) -> bool:
        return self.default is not _NO_DEFAULT


@dataclass(frozen=True)
class _NodeSpec:
    """A registry entry: its class, BT.CPP kind, ports, parameters and any defect of the class."""

    tag: str
    entry: Any  # the registry value (a class, or a partial of one)
    cls: type
    kind: str
    builtin: bool
    inputs: Mapping[str, _Port]
    outputs: Mapping[str, _Port]
    parameters: Mapping[str, _Port]
    class_problems: tuple[str, ...]

    def attribute(self, name: str) -> _Port | None:
        return self.inputs.get(name) or self.outputs.get(name) or self.parameters.get(name)

    def attribute_names(self) -> list[str]:
        return [*self.inputs, *self.parameters, *self.outputs]

    def model_ports(self) -> list[_Port]:
        return [*self.inputs.values(), *self.parameters.values(), *self.outputs.values()]

    @property
    def is_leaf(self) -> bool:
        return self.kind in ("Action", "Condition")


def _node_specs(registry: Mapping[str, type]) -> dict[str, _NodeSpec]:
    """The built-ins overlaid with *registry*, each described as a :class:`_NodeSpec`."""
    merged: dict[str, Any] = {**BUILTIN_NODES, **registry}
    return {
        tag: _node_spec(tag, entry, builtin=BUILTIN_NODES.get(tag) is _node_class(tag, entry))
        for tag, entry in merged.items()
    }


def _bind_context(entry: Any, context: object | None) -> functools.partial[Any]:
    """``partial(entry, context=context)``, keeping a context the entry has bound already.

    A registry may hold plain classes (the documented form) or partials that already carry the
    run context (as ``trees.registry.node_registry(context)`` returns them); only an explicit
    *context* replaces a bound one.
    """
    if context is None and isinstance(entry, functools.partial) and "context" in entry.keywords:
        return entry
    return functools.partial(entry, context=context)


def _node_class(tag: str, entry: Any) -> type:
    """The PortsMixin behaviour class of a registry entry (a class or a partial of one)."""
    cls = entry.func if isinstance(entry, functools.partial) else entry
    if not (
        inspect.isclass(cls) and issubclass(cls, PortsMixin) and issubclass(cls, py_trees.behaviour.Behaviour)
    ):
        raise TypeError(
            f"registry entry '{tag}' must be a PortsMixin behaviour class (or a partial of one), "
            f"got {entry!r}"
        )
    return cls


def _node_kind(cls: type) -> str:
    if issubclass(cls, py_trees.decorators.Decorator):
        return "Decorator"
    if issubclass(cls, py_trees.composites.Composite):
        return "Control"
    kind = getattr(cls, "BT_KIND", "Action")
    if kind not in ("Action", "Condition"):
        raise TypeError(f"{cls.__name__}.BT_KIND must be 'Action' or 'Condition', got {kind!r}")
    return str(kind)


def _node_spec(tag: str, entry: Any, builtin: bool) -> _NodeSpec:
    cls = _node_class(tag, entry)
    problems: list[str] = []

    def port(name: str, info: PortInformation, direction: Literal["input_port", "output_port"]) -> _Port:
        return _Port(
            name=name,
            direction=direction,
            data_type=info.data_type,
            default=info.default_value if info.has_default else _NO_DEFAULT,
            required=info.required and not info.has_default,
            description=info.description,
            is_parameter=False,
        )

    inputs = {name: port(name, info, "input_port") for name, info in cls.input_ports().items()}
    for direction, ports in (("input", cls.input_ports()), ("output", cls.output_ports())):
        for name, info in ports.items():
            problem = _runtime_type_problem(info.data_type)
            if problem:
                problems.append(
                    f"its {direction} port '{name}' has the type {info.data_type}, which {problem}"
                )
    outputs = {name: port(name, info, "output_port") for name, info in cls.output_ports().items()}
    parameters: dict[str, _Port] = {}
    signature = inspect.signature(entry)
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # unresolvable forward references: fall back on the raw annotations
        hints = {}
    accepts_context = False
    for parameter in signature.parameters.values():
        if parameter.kind is inspect.Parameter.VAR_KEYWORD or parameter.name == "context":
            accepts_context = True
            continue
        if parameter.kind is inspect.Parameter.VAR_POSITIONAL or parameter.name in _RESERVED_PARAMETERS:
            continue
        if parameter.name in inputs or parameter.name in outputs:
            continue
        data_type = hints.get(parameter.name, parameter.annotation)
        if isinstance(parameter.annotation, str) and data_type not in (str, Any):
            problems.append(
                f"class '{cls.__name__}' annotates parameter '{parameter.name}' with the string "
                f"{parameter.annotation!r}, which py_trees cannot convert XML text to; drop "
                "`from __future__ import annotations` from its module"
            )
        default = parameter.default
        parameters[parameter.name] = _Port(
            name=parameter.name,
            direction="input_port",
            data_type=Any if data_type is _NO_DEFAULT else data_type,
            default=_NO_DEFAULT if default is None else default,
            required=default is _NO_DEFAULT,
            description="",
            is_parameter=True,
        )
    if not accepts_context:
        problems.append(
            f"class '{cls.__name__}' does not accept the keyword 'context' that the loader passes "
            "to every node"
        )
    return _NodeSpec(
        tag=tag,
        entry=entry,
        cls=cls,
        kind=_node_kind(cls),
        builtin=builtin,
        inputs=inputs,
        outputs=outputs,
        parameters=parameters,
        class_problems=tuple(problems),
    )


##############################################################################
# Values written as XML text
##############################################################################


def _runtime_type_problem(data_type: Any) -> str | None:
    """Why py_trees' ports cannot check a value of *data_type* at run time, or None if they can.

    ``PortsMixin.get_input`` checks every value it reads with ``py_trees.ports.is_instance_of_type``;
    py_trees 2.6 raises on some types (``typing.Literal``: "cannot be used with isinstance()").
    This probes the function the ports use, so a compatibility shim installed over it counts.
    """
    try:
        py_trees.ports.is_instance_of_type(object(), data_type)
    except (TypeError, NotImplementedError) as exc:
        return (
            f"py_trees cannot check at run time ({exc}); use a StrEnum "
            "(class Side(StrEnum): LEFT = 'left'...) for a set of choices"
        )
    return None


def _py_trees_conversion_problem(text: str, data_type: Any) -> str | None:
    """Why ``PortsMixin.setup_ports`` would reject *text* as a constant of *data_type*, or None."""
    try:
        converted, _ = py_trees.ports.convert_str_to_type(text, data_type)
    except Exception as exc:
        return f"py_trees cannot convert '{text}' to {data_type}: {exc}"
    return None if converted else f"py_trees cannot convert '{text}' to {data_type}"


def _choices(data_type: Any) -> list[str] | None:
    """The allowed spellings of a Literal or Enum type (None for other types)."""
    if get_origin(data_type) is Literal:
        return [_format_value(choice) for choice in get_args(data_type)]
    if inspect.isclass(data_type) and issubclass(data_type, Enum):
        return [_format_value(member) for member in data_type]
    return None


def _describe_type(data_type: Any) -> str:
    """Say what a type expects, for messages ("an integer", "one of 'left', 'right'")."""
    choices = _choices(data_type)
    if choices is not None:
        return "one of " + ", ".join(f"'{choice}'" for choice in choices)
    if get_origin(data_type) in (typing.Union, UnionType):
        return " or ".join(_describe_type(arg) for arg in get_args(data_type) if arg is not type(None))
    names = {bool: "true or false", int: "an integer", float: "a number", str: "text"}
    return names.get(data_type, f"a value of type {_python_type_name(data_type)}")


def _python_type_name(data_type: Any) -> str:
    return data_type.__name__ if inspect.isclass(data_type) and not get_args(data_type) else str(data_type)


def _convert(text: str, data_type: Any) -> Any:
    """Convert XML text to *data_type* as py_trees will (BT.CPP's spellings for bool).

    Raises:
        ValueError: with a message saying what was expected.
    """
    if data_type in (str, Any, object, _NO_DEFAULT):
        return text
    origin = get_origin(data_type)
    if origin is Literal:
        for choice in get_args(data_type):
            if _format_value(choice) == text:
                return choice
        raise ValueError(_expected(text, data_type))
    if origin in (typing.Union, UnionType):
        for member in get_args(data_type):
            if member is type(None):
                continue
            try:
                return _convert(text, member)
            except ValueError:
                continue
        raise ValueError(_expected(text, data_type))
    if data_type is bool:
        lowered = text.strip().lower()
        if lowered in ("true", "1"):
            return True
        if lowered in ("false", "0"):
            return False
        raise ValueError(_expected(text, data_type))
    if data_type in (int, float):
        try:
            return data_type(text)
        except ValueError:
            raise ValueError(_expected(text, data_type)) from None
    if inspect.isclass(data_type) and issubclass(data_type, Enum):
        for member in data_type:
            if text.strip().lower() == member.name.lower() or text == _format_value(member):
                return member
        raise ValueError(_expected(text, data_type))
    try:
        converted, value = convert_str_to_type(text, data_type)
    except Exception:
        converted, value = False, None
    if not converted:
        raise ValueError(
            f"expects {_describe_type(data_type)}, which cannot be written as text; "
            "wire it to a blackboard key like {key} instead"
        )
    return value


def _expected(text: str, data_type: Any) -> str:
    message = f"expects {_describe_type(data_type)}, got '{text}'"
    choices = _choices(data_type)
    if choices:
        message += _did_you_mean(text, choices)
    return message


def _format_value(value: Any) -> str:
    """Write a Python value as BT.CPP would read it back."""
    if isinstance(value, Enum):
        value = value.value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _bt_type_name(data_type: Any) -> str:
    """BT.CPP's name for a port type (``double`` for float...), or the Python name for others."""
    if data_type in (Any, object, _NO_DEFAULT):
        return _BT_ANY_TYPE
    if get_origin(data_type) in (typing.Union, UnionType):
        members = [arg for arg in get_args(data_type) if arg is not type(None)]
        if len(members) == 1:
            return _bt_type_name(members[0])
    scalar = _scalar_type(data_type)
    if scalar is not None:
        return _BT_TYPE_NAMES[scalar][0]
    return _python_type_name(data_type)


def _scalar_type(data_type: Any) -> type | None:
    """The BT.CPP scalar (bool, int, float, str) that *data_type* is written as, if any."""
    if data_type in _BT_TYPE_NAMES:
        return data_type  # type: ignore[no-any-return]
    values: list[Any] = []
    if get_origin(data_type) is Literal:
        values = list(get_args(data_type))
    elif inspect.isclass(data_type) and issubclass(data_type, Enum):
        values = [member.value for member in data_type]
    kinds = {type(value) for value in values}
    if len(kinds) == 1 and next(iter(kinds)) in _BT_TYPE_NAMES:
        return next(iter(kinds))
    return str if values else None


def _key_reference(text: str) -> tuple[str | None, str | None]:
    """Split a value into ``(key, problem)``: key for ``{key}``; (None, None) for a plain value."""
    if "{" not in text and "}" not in text:
        return None, None
    match = _KEY_REFERENCE.match(text)
    if match is None or "{" in match.group(1) or "}" in match.group(1):
        return None, f"'{text}' is not a blackboard reference: write exactly one key in braces, like {{key}}"
    key = match.group(1)
    if not _KEY_NAME.match(key):
        return None, (
            f"blackboard key '{key}' in '{text}' must be a name of letters, digits and underscores "
            "(BT.CPP's '{=}' and '{@key}' forms are not supported)"
        )
    return key, None


def _did_you_mean(word: str, candidates: Collection[str]) -> str:
    matches = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    if not matches:
        by_case = {candidate.lower(): candidate for candidate in candidates}
        matches = difflib.get_close_matches(word.lower(), list(by_case), n=1, cutoff=0.6)
        matches = [by_case[match] for match in matches]
    return f" (did you mean '{matches[0]}'?)" if matches else ""


def _snake_case(word: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", "_", word).lower() or "node"


##############################################################################
# Validation
##############################################################################


class _Validator:
    """All checks of one file against one registry; :meth:`run` returns the problems by line."""

    def __init__(self, document: _Document, specs: Mapping[str, _NodeSpec], main_tree_id: str | None) -> None:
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
        self.errors.append(self.document.error(element, message))

    def run(self) -> list[TreeError]:
        root = self.document.root
        self._check_root(root)
        self._index_trees(root)
        self._resolve_main_tree(root)
        for tree_id, tree in self.trees.items():
            self._check_tree_element(tree_id, tree)
        self._check_subtree_cycles()
        self._check_model(root)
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
                + _did_you_mean(declared, self.trees),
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
                f"node '{tag}' is not recognised" + _did_you_mean(tag, [*self.specs, "SubTree"]),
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

    def _check_registered_node(self, element: ET.Element, spec: _NodeSpec) -> None:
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
                    + _did_you_mean(attribute, known)
                    + listing,
                )
                continue
            key, problem = _key_reference(text)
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
                value = _convert(text, port.data_type)
            except ValueError as exc:
                self.error(element, f"{self._what(port)} of {label} {exc}")
                continue
            if port.is_parameter:
                parameter_values[attribute] = value
            elif _runtime_type_problem(port.data_type) is None:
                problem = _py_trees_conversion_problem(text, port.data_type)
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
    def _what(port: _Port) -> str:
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
                + _did_you_mean(tree_id, self.trees)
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
            _, problem = _key_reference(text)
            if problem:
                self.error(element, f"SubTree remapping '{attribute}': {problem}")
            if tree is not None:
                keys = self._keys_used(tree)
                if attribute not in keys:
                    used = ", ".join(sorted(keys)) or "none"
                    self.error(
                        element,
                        f"SubTree '{tree_id}' uses no blackboard key '{attribute}' to remap"
                        + _did_you_mean(attribute, keys)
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
                key, _ = _key_reference(text)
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

    # -- <TreeNodesModel> --------------------------------------------------------------------

    def _check_model(self, root: ET.Element) -> None:
        declared: dict[str, ET.Element] = {}
        for model in root.findall("TreeNodesModel"):
            for entry in model:
                self._check_model_entry(entry, declared)
        for tag, element in self.custom_uses.items():
            if tag not in declared:
                self.error(
                    element,
                    f"custom node '{tag}' is not declared in <TreeNodesModel>; declare it (trees.loader."
                    "model_xml writes the block) so that BT.CPP and Groot2 can read this file",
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
                entry, f"declared node '{node_id}' is not in the registry" + _did_you_mean(node_id, custom)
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

    def _check_model_ports(self, entry: ET.Element, spec: _NodeSpec) -> None:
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
                    + _did_you_mean(name, expected),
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

    def _check_model_port_type(self, element: ET.Element, spec: _NodeSpec, port: _Port) -> None:
        declared = element.get("type")
        scalar = _scalar_type(port.data_type)
        if get_origin(port.data_type) in (typing.Union, UnionType):
            members = [arg for arg in get_args(port.data_type) if arg is not type(None)]
            scalar = _scalar_type(members[0]) if len(members) == 1 else None
        if declared is None or scalar is None or declared == _BT_ANY_TYPE:
            return
        if declared not in _BT_TYPE_NAMES[scalar]:
            self.error(
                element,
                f"port '{port.name}' of '{spec.tag}' is declared as type '{declared}', "
                f"but the registry's type is {_bt_type_name(port.data_type)}",
            )

    def _check_model_port_default(self, element: ET.Element, spec: _NodeSpec, port: _Port) -> None:
        declared = element.get("default")
        where = f"port '{port.name}' of '{spec.tag}'"
        if declared is None:
            if port.has_default:
                self.error(
                    element,
                    f"{where} has the default {_format_value(port.default)} in the registry, "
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
            value = _convert(declared, port.data_type)
        except ValueError as exc:
            self.error(element, f"default of {where} {exc}")
            return
        if value != port.default:
            self.error(
                element,
                f"{where} declares default '{declared}', but the registry's default is "
                f"{_format_value(port.default)}",
            )


def _article(kind: str) -> str:
    return f"n {kind}" if kind[0] in "AEIOU" else f" {kind}"


##############################################################################
# Writing <TreeNodesModel>
##############################################################################


def _model_port_line(port: _Port) -> str:
    attributes = f"name={quoteattr(port.name)} type={quoteattr(_bt_type_name(port.data_type))}"
    if port.direction == "input_port" and port.has_default:
        attributes += f" default={quoteattr(_format_value(port.default))}"
    description = port.description
    choices = _choices(port.data_type)
    if not description and choices:
        description = "one of: " + ", ".join(choices)
    if description:
        return f"<{port.direction} {attributes}>{escape(description)}</{port.direction}>"
    return f"<{port.direction} {attributes}/>"


##############################################################################
# Errors from py_trees' parser
##############################################################################


def _wrap_build_error(exc: Exception, document: _Document, main_tree_id: str) -> TreeError:
    """Turn an exception of the py_trees build into a TreeError at the failing node's line.

    The parser's frames hold the element it was building (``elem``) and its own parse of the
    file (``root``); the element's position in document order is the same in our parse.
    """
    cause = exc.__cause__ if isinstance(exc, behaviour_tree_xml.XMLParserError) and exc.__cause__ else exc
    reason = f"{type(cause).__name__}: {cause}"
    parser_file = os.path.abspath(behaviour_tree_xml.__file__)
    failing: ET.Element | None = None
    parsed_root: ET.Element | None = None
    for frame, _ in traceback.walk_tb(exc.__traceback__):
        if os.path.abspath(frame.f_code.co_filename) != parser_file:
            continue
        candidate = frame.f_locals.get("elem")
        if isinstance(candidate, ET.Element):
            failing = candidate
        if frame.f_code.co_name == "parse_behaviour_tree_xml" and isinstance(
            frame.f_locals.get("root"), ET.Element
        ):
            parsed_root = frame.f_locals["root"]
    ours = _same_element(failing, parsed_root, document.root)
    if ours is None:
        tree = next((t for t in document.root.findall("BehaviorTree") if t.get("ID") == main_tree_id), None)
        return document.error(tree, f"py_trees could not build tree '{main_tree_id}': {reason}")
    name = ours.get("name") or ours.tag
    return document.error(ours, f"py_trees could not build node '{name}' (<{ours.tag}>): {reason}")


def _same_element(
    element: ET.Element | None, parsed_root: ET.Element | None, our_root: ET.Element
) -> ET.Element | None:
    if element is None or parsed_root is None:
        return None
    theirs: Iterator[ET.Element] = parsed_root.iter()
    for index, candidate in enumerate(theirs):
        if candidate is element:
            ours = list(our_root.iter())
            if index < len(ours) and ours[index].tag == element.tag:
                return ours[index]
            return None
    return None
