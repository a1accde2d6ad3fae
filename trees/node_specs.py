"""What the node registry says about each node: its BT.CPP kind, ports and parameters.

A node registry is ``{tag: cls}`` where ``cls`` is a :class:`~py_trees.ports.PortsMixin`
behaviour (or a ``functools.partial`` of one). :func:`node_specs` overlays it on BT.CPP's
built-ins (:data:`trees.builtins.BUILTIN_NODES`) and describes each entry as a
:class:`NodeSpec`, the one description that the validator (:mod:`trees.validator`), the
``<TreeNodesModel>`` writer and checker (:mod:`trees.nodes_model`) and the build
(:mod:`trees.py_trees_build`) all read, so they cannot disagree about a node.

Where it comes from: a node's ports are ``cls.input_ports()`` and ``cls.output_ports()``; its
*parameters* (XML attributes that are constructor arguments, such as ``num_attempts``) are the
named parameters of its constructor signature other than ``name``, ``child``, ``children``,
``context`` and ``behaviour_class_name``, typed by their annotations; the validator
type-checks them and, if the class has a ``validate_parameters(values) -> list[str]``
classmethod, range-checks them with it. A leaf's ``BT_KIND`` class attribute (``"Action"`` or
``"Condition"``, default ``"Action"``) says how it is declared in ``<TreeNodesModel>``;
decorators and composites are ``Decorator`` and ``Control``.
"""

import functools
import inspect
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import py_trees
from py_trees.ports import PortInformation, PortsMixin

from trees.builtins import BUILTIN_NODES
from trees.port_values import NO_DEFAULT, runtime_type_problem

NODE_KINDS = ("Action", "Condition", "Decorator", "Control")
"""The element names of ``<TreeNodesModel>`` entries, i.e. BT.CPP's node categories."""

_RESERVED_PARAMETERS = {"self", "name", "child", "children", "context", "behaviour_class_name"}


@dataclass(frozen=True)
class Port:
    """One port or parameter of a node, as the validator and the model see it."""

    name: str
    direction: Literal["input_port", "output_port"]
    data_type: Any
    default: Any  # NO_DEFAULT when there is none
    required: bool
    description: str
    is_parameter: bool

    @property
    def has_default(self) -> bool:
        """Whether the port or parameter has a default (then it is never required)."""
        return self.default is not NO_DEFAULT


@dataclass(frozen=True)
class NodeSpec:
    """A registry entry: its class, BT.CPP kind, ports, parameters and any defect of the class."""

    tag: str
    entry: Any  # the registry value (a class, or a partial of one)
    cls: type
    kind: str
    builtin: bool
    inputs: Mapping[str, Port]
    outputs: Mapping[str, Port]
    parameters: Mapping[str, Port]
    class_problems: tuple[str, ...]

    def attribute(self, name: str) -> Port | None:
        """The port or parameter an XML attribute *name* sets, or None when the node has none of that name."""
        return self.inputs.get(name) or self.outputs.get(name) or self.parameters.get(name)

    def attribute_names(self) -> list[str]:
        """Every attribute the node takes: its input ports, parameters, then output ports."""
        return [*self.inputs, *self.parameters, *self.outputs]

    def model_ports(self) -> list[Port]:
        """The ports ``<TreeNodesModel>`` declares, in its order (parameters are input ports to BT.CPP)."""
        return [*self.inputs.values(), *self.parameters.values(), *self.outputs.values()]

    @property
    def is_leaf(self) -> bool:
        """An Action or a Condition: a node without children."""
        return self.kind in ("Action", "Condition")


def node_specs(registry: Mapping[str, type]) -> dict[str, NodeSpec]:
    """The built-ins overlaid with *registry*, each described as a :class:`NodeSpec`."""
    merged: dict[str, Any] = {**BUILTIN_NODES, **registry}
    return {
        tag: node_spec(tag, entry, builtin=BUILTIN_NODES.get(tag) is _node_class(tag, entry))
        for tag, entry in merged.items()
    }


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
    """BT.CPP's category of a node class: Decorator, Control, or its ``BT_KIND`` (default Action)."""
    if issubclass(cls, py_trees.decorators.Decorator):
        return "Decorator"
    if issubclass(cls, py_trees.composites.Composite):
        return "Control"
    kind = getattr(cls, "BT_KIND", "Action")
    if kind not in ("Action", "Condition"):
        raise TypeError(f"{cls.__name__}.BT_KIND must be 'Action' or 'Condition', got {kind!r}")
    return str(kind)


def node_spec(tag: str, entry: Any, builtin: bool) -> NodeSpec:
    """Describe one registry entry: its ports, its parameters (from its signature) and its defects.

    A defect of the class (a port type py_trees cannot check, a string annotation, no
    ``context`` keyword) is kept in :attr:`NodeSpec.class_problems` for the validator to report
    where the node is used; a registry value that is no PortsMixin behaviour class raises.

    Raises:
        TypeError: the entry is not a PortsMixin behaviour class (or a partial of one), or its
            ``BT_KIND`` is neither ``"Action"`` nor ``"Condition"``.
    """
    cls = _node_class(tag, entry)
    problems: list[str] = []

    def port(name: str, info: PortInformation, direction: Literal["input_port", "output_port"]) -> Port:
        return Port(
            name=name,
            direction=direction,
            data_type=info.data_type,
            default=info.default_value if info.has_default else NO_DEFAULT,
            required=info.required and not info.has_default,
            description=info.description,
            is_parameter=False,
        )

    inputs = {name: port(name, info, "input_port") for name, info in cls.input_ports().items()}
    for direction, ports in (("input", cls.input_ports()), ("output", cls.output_ports())):
        for name, info in ports.items():
            problem = runtime_type_problem(info.data_type)
            if problem:
                problems.append(
                    f"its {direction} port '{name}' has the type {info.data_type}, which {problem}"
                )
    outputs = {name: port(name, info, "output_port") for name, info in cls.output_ports().items()}
    parameters: dict[str, Port] = {}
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
        parameters[parameter.name] = Port(
            name=parameter.name,
            direction="input_port",
            data_type=Any if data_type is NO_DEFAULT else data_type,
            default=NO_DEFAULT if default is None else default,
            required=default is NO_DEFAULT,
            description="",
            is_parameter=True,
        )
    if not accepts_context:
        problems.append(
            f"class '{cls.__name__}' does not accept the keyword 'context' that the loader passes "
            "to every node"
        )
    return NodeSpec(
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
