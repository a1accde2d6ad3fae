"""Where in a cell file: its YAML read keeping each value's line, and every error given at that line.

A cell file is read with YAML's safe loader, refusing a key given twice and an alias bomb; its
node tree is kept beside the data so that a validation error names the line of the field it is
about: ``lab.yaml:4: devices.folder.tool: Input should be 'gripper' or 'presser'``
(:class:`CellConfigError`, one line per problem).
"""

from __future__ import annotations

import difflib
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ValidationError


class CellConfigError(ValueError):
    """A cell file that cannot be used; the message names the file, line and field."""


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (plain YAML keeps the last, silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        """Build the mapping; a repeated key is an error at its line."""
        seen: dict[object, int] = {}
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=deep)  # type: ignore[no-untyped-call]
            try:
                repeated = key in seen
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, f"a key must be a plain value, not {type(key).__name__}", key_node.start_mark
                ) from None
            if repeated:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} given twice (first on line {seen[key]})", key_node.start_mark
                )
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _line_of(node: yaml.Node | None, path: tuple) -> int | None:
    """Line (1-based) of the YAML node at ``path``, or of its deepest existing parent."""
    line = node.start_mark.line + 1 if node is not None else None
    for part in path:
        if isinstance(node, yaml.MappingNode):
            match = next((v for k, v in node.value if k.value == str(part)), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            match = node.value[part]
        else:
            match = None
        if match is None:
            break
        node = match
        line = node.start_mark.line + 1
    return line


def _model_in(annotation: Any, data: object) -> Any:
    """The model an annotation holds for ``data``: a union's member whose ``type`` is ``data``'s, else its only model."""
    args = get_args(annotation)
    if args and get_origin(annotation) is Annotated:
        return _model_in(args[0], data)
    if get_origin(annotation) in (Union, UnionType):
        models = [m for m in args if isinstance(m, type) and issubclass(m, BaseModel)]
        tag = data.get("type") if isinstance(data, dict) else None
        tagged = [
            m
            for m in models
            if "type" in m.model_fields and tag in get_args(m.model_fields["type"].annotation)
        ]
        return tagged[0] if tagged else models[0] if len(models) == 1 else None
    return annotation


def _fields_at(model: type[BaseModel], path: tuple, data: object) -> list[str]:
    """The field names of the mapping at ``path`` in the cell (``data`` picks a device's type); [] if not a model."""
    node: Any = model
    for part in path:
        if not (isinstance(node, type) and issubclass(node, BaseModel)) or str(part) not in node.model_fields:
            return []
        data = data.get(str(part)) if isinstance(data, dict) else None
        node = _model_in(node.model_fields[str(part)].annotation, data)
    return list(node.model_fields) if isinstance(node, type) and issubclass(node, BaseModel) else []


def _unknown_field(model: type[BaseModel], path: tuple, data: object) -> str:
    """``unknown field 'misfed' (did you mean 'misfeed'?)``, with the known names where there are few."""
    known = [name for name in _fields_at(model, path[:-1], data) if name != "type"]
    name = str(path[-1])
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"did you mean {close[0]!r}?" if close else ""
    if known and (not close or path[:1] == ("faults",)):
        hint += ("; " if hint else "") + "known: " + ", ".join(known)
    return f"unknown field {name!r}" + (f" ({hint})" if hint else "")


def _length_problems(items: list[dict[str, Any]]) -> dict[tuple, str]:
    """A list of numbers too short, one message per field (pydantic says it once per missing number)."""
    missing: dict[tuple, list[int]] = {}
    for item in items:
        loc = item["loc"]
        if item["type"] == "missing" and loc and isinstance(loc[-1], int):
            missing.setdefault(tuple(loc[:-1]), []).append(loc[-1])
    return {
        field: f"needs {max(indexes) + 1} numbers, got {min(indexes)}" for field, indexes in missing.items()
    }


def _explain(
    error: ValidationError,
    source: str,
    root: yaml.Node | None,
    tags: frozenset[str],
    model: type[BaseModel],
    data: object,
) -> CellConfigError:
    lines = []
    items = error.errors()
    short = _length_problems(items)
    said: set[tuple] = set()
    for item in items:
        path = tuple(p for p in item["loc"] if p not in tags)  # drop the union's tag
        message = item["msg"]
        loc = tuple(item["loc"])
        if loc[:-1] in short and item["type"] == "missing":  # one line for the list, at its own line
            if loc[:-1] in said:
                continue
            said.add(loc[:-1])
            path, message = path[:-1], short[loc[:-1]]
        if item["type"] == "value_error" and not path:  # a whole-cell check names its field first
            head, colon, rest = message.removeprefix("Value error, ").partition(": ")
            if colon and head.isidentifier():
                path, message = (head,), rest
        field = ".".join(str(p) for p in path) or "(top level)"
        line = _line_of(root, path)
        where = f"{source}:{line}" if line else source
        if item["type"] == "union_tag_invalid":
            ctx = item.get("ctx", {})
            known = str(ctx.get("expected_tags", ""))
            message = f"unknown device type {ctx.get('tag')!r}" + (f" (known: {known})" if known else "")
        elif item["type"] == "extra_forbidden":
            message = _unknown_field(model, path, data)
        lines.append(f"{where}: {field}: {message}")
    return CellConfigError("\n".join(lines))


def read_cell_yaml(path: str | Path) -> tuple[Any, yaml.Node | None]:
    """A cell file's parsed YAML and its node tree (for the lines of errors); CellConfigError if it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise CellConfigError(f"{path}: no such cell file (use --cell sim for the simulated cell)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CellConfigError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise CellConfigError(f"{path}: cannot be read: {exc.strerror}") from None
    try:
        root = yaml.compose(text, Loader=_UniqueKeyLoader)
        _refuse_alias_bomb(root, path)
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise CellConfigError(f"{where}: not valid YAML: {getattr(exc, 'problem', exc)}") from None
    return data, root


MAX_EXPANDED_NODES = 10_000
"""The most values a cell file may hold once its YAML aliases are expanded (a real one holds a
few hundred): past it, aliases of aliases (an alias bomb) would have validation walk millions."""


def _values(node: yaml.Node) -> list[yaml.Node]:
    """A mapping's values or a sequence's items (nothing for a scalar)."""
    if isinstance(node, yaml.MappingNode):
        return [value for _key, value in node.value]
    return list(node.value) if isinstance(node, yaml.SequenceNode) else []


def _refuse_alias_bomb(root: yaml.Node | None, path: Path) -> None:
    """One line at the first value whose aliases expand past :data:`MAX_EXPANDED_NODES` values."""
    sizes: dict[int, int] = {}

    def size(node: yaml.Node) -> int:  # an alias is the same node object again: each is sized once
        if id(node) not in sizes:
            keys = [key for key, _value in node.value] if isinstance(node, yaml.MappingNode) else []
            sizes[id(node)] = 1 + sum(size(child) for child in keys + _values(node))
        return sizes[id(node)]

    if root is None or size(root) <= MAX_EXPANDED_NODES:
        return
    node = root
    while True:  # down to the first value over the limit whose own parts are each under it
        over = next((child for child in _values(node) if size(child) > MAX_EXPANDED_NODES), None)
        if over is None:
            break
        node = over
    raise CellConfigError(
        f"{path}:{node.start_mark.line + 1}: YAML aliases expand this value to {size(node):,} values "
        f"(a cell file holds at most {MAX_EXPANDED_NODES:,}): an alias bomb, not a cell"
    )
