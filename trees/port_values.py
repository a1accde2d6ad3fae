"""XML text as port and parameter values, and BT.CPP's names for port types.

Every port value and constructor parameter in a tree file is text. The validator
(:mod:`trees.validator`) converts each constant with :func:`convert_text` exactly as py_trees
will when it builds the node (with BT.CPP's spellings for booleans), so that a bad value is a
``file:line`` message saying what was expected rather than an exception at load time or, worse,
in the middle of a run. ``{key}`` values are blackboard references (:func:`key_reference`);
they are wired, not converted.

The ``<TreeNodesModel>`` that BT.CPP and Groot2 read names port types and defaults in BT.CPP's
words (``double``, ``std::string``, ``default="0.5"``): :func:`bt_type_name`,
:func:`scalar_type` and :func:`format_value` translate both ways for :mod:`trees.nodes_model`.
:func:`did_you_mean` words the spelling suggestions of all the loader's messages.
"""

import difflib
import inspect
import re
import typing
from collections.abc import Collection
from enum import Enum
from types import UnionType
from typing import Any, Literal, get_args, get_origin

import py_trees
from py_trees.ports_utils import convert_str_to_type

NO_DEFAULT: Any = inspect.Parameter.empty
"""inspect's marker for "no default" (and "no annotation"); a port without a default holds it."""

BT_TYPE_NAMES: dict[type, tuple[str, ...]] = {
    bool: ("bool",),
    int: ("int", "unsigned", "unsigned int", "long", "int32_t", "int64_t", "uint32_t", "uint64_t", "size_t"),
    float: ("double", "float"),
    str: ("std::string", "string", "std::string_view", "BT::StringView"),
}
"""BT.CPP's type names for the scalar types (the first is what ``model_xml`` writes), and the
names a hand-written or Groot2-written model may use for the same thing."""

BT_ANY_TYPE = "AnyTypeAllowed"
"""BT.CPP's type name for a port of any type."""

_KEY_REFERENCE = re.compile(r"^\{(.*)\}$")
_KEY_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def runtime_type_problem(data_type: Any) -> str | None:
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


def py_trees_conversion_problem(text: str, data_type: Any) -> str | None:
    """Why ``PortsMixin.setup_ports`` would reject *text* as a constant of *data_type*, or None."""
    try:
        converted, _ = py_trees.ports.convert_str_to_type(text, data_type)
    except Exception as exc:
        return f"py_trees cannot convert '{text}' to {data_type}: {exc}"
    return None if converted else f"py_trees cannot convert '{text}' to {data_type}"


def value_choices(data_type: Any) -> list[str] | None:
    """The allowed spellings of a Literal or Enum type (None for other types)."""
    if get_origin(data_type) is Literal:
        return [format_value(choice) for choice in get_args(data_type)]
    if inspect.isclass(data_type) and issubclass(data_type, Enum):
        return [format_value(member) for member in data_type]
    return None


def _describe_type(data_type: Any) -> str:
    """Say what a type expects, for messages ("an integer", "one of 'left', 'right'")."""
    choices = value_choices(data_type)
    if choices is not None:
        return "one of " + ", ".join(f"'{choice}'" for choice in choices)
    if get_origin(data_type) in (typing.Union, UnionType):
        return " or ".join(_describe_type(arg) for arg in get_args(data_type) if arg is not type(None))
    names = {bool: "true or false", int: "an integer", float: "a number", str: "text"}
    return names.get(data_type, f"a value of type {_python_type_name(data_type)}")


def _python_type_name(data_type: Any) -> str:
    """A class's own name (``Pose``), or the type's text for generics and special forms."""
    return data_type.__name__ if inspect.isclass(data_type) and not get_args(data_type) else str(data_type)


def convert_text(text: str, data_type: Any) -> Any:
    """Convert XML text to *data_type* as py_trees will (BT.CPP's spellings for bool).

    Raises:
        ValueError: with a message saying what was expected.
    """
    if data_type in (str, Any, object, NO_DEFAULT):
        return text
    origin = get_origin(data_type)
    if origin is Literal:
        for choice in get_args(data_type):
            if format_value(choice) == text:
                return choice
        raise ValueError(_expected(text, data_type))
    if origin in (typing.Union, UnionType):
        for member in get_args(data_type):
            if member is type(None):
                continue
            try:
                return convert_text(text, member)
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
            if text.strip().lower() == member.name.lower() or text == format_value(member):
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
    """``expects <what>, got '<text>'``, with a suggestion when the type is a set of choices."""
    message = f"expects {_describe_type(data_type)}, got '{text}'"
    choices = value_choices(data_type)
    if choices:
        message += did_you_mean(text, choices)
    return message


def format_value(value: Any) -> str:
    """Write a Python value as BT.CPP would read it back."""
    if isinstance(value, Enum):
        value = value.value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def bt_type_name(data_type: Any) -> str:
    """BT.CPP's name for a port type (``double`` for float...), or the Python name for others."""
    if data_type in (Any, object, NO_DEFAULT):
        return BT_ANY_TYPE
    if get_origin(data_type) in (typing.Union, UnionType):
        members = [arg for arg in get_args(data_type) if arg is not type(None)]
        if len(members) == 1:
            return bt_type_name(members[0])
    scalar = scalar_type(data_type)
    if scalar is not None:
        return BT_TYPE_NAMES[scalar][0]
    return _python_type_name(data_type)


def scalar_type(data_type: Any) -> type | None:
    """The BT.CPP scalar (bool, int, float, str) that *data_type* is written as, if any."""
    if data_type in BT_TYPE_NAMES:
        return data_type  # type: ignore[no-any-return]
    values: list[Any] = []
    if get_origin(data_type) is Literal:
        values = list(get_args(data_type))
    elif inspect.isclass(data_type) and issubclass(data_type, Enum):
        values = [member.value for member in data_type]
    kinds = {type(value) for value in values}
    if len(kinds) == 1 and next(iter(kinds)) in BT_TYPE_NAMES:
        return next(iter(kinds))
    return str if values else None


def key_reference(text: str) -> tuple[str | None, str | None]:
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


def did_you_mean(word: str, candidates: Collection[str]) -> str:
    """`` (did you mean 'X'?)`` for the candidate closest to *word* (ignoring case if need be), or ``""``."""
    matches = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    if not matches:
        by_case = {candidate.lower(): candidate for candidate in candidates}
        matches = difflib.get_close_matches(word.lower(), list(by_case), n=1, cutoff=0.6)
        matches = [by_case[match] for match in matches]
    return f" (did you mean '{matches[0]}'?)" if matches else ""
