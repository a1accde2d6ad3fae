"""Device types a cell file may name: one table, read by the cell file's schema and the factory alike.

A cell file gives each role of its cell (``folder``, ``cutter``...) a device ``type``. Each type is
one :class:`DeviceType` row: the kind of device it is (an ``arm``, a ``feeder``...), the pydantic
model that validates its entry, whether it is simulated, and its builder, named as
``"module:function"`` and imported only when a cell of that type is built. So a cell of real
devices never imports the simulator, and adding a type is one row: its model, its builder, this
table (:data:`cell.config.DEVICE_TYPES` holds the built-in rows).

Other packages add types without editing this one, through the ``paperbot.devices`` entry-point
group: the entry point's name is the type's name, its object a :class:`DeviceType`::

    [project.entry-points."paperbot.devices"]
    dryrun_arm = "paperbot_dryrun:DRYRUN_ARM"

A plug-in is loaded when a cell file names its type, and checked like a built-in row; anything
wrong is one line naming its package and entry point (:class:`DeviceTypeError`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from importlib import metadata
from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel

ENTRY_POINT_GROUP = "paperbot.devices"
"""The entry-point group through which other packages add device types."""

DEVICE_KINDS: dict[str, str] = {
    "arm": "a robot arm with its tool (guarded: its entry needs tool, park and workspace)",
    "feeder": "the paper feeder of the airplane cell",
    "holder_rack": "the airplane cell's rack of holders (its entry needs count and slot)",
    "cameras": "the runway cameras of the airplane cell",
    "cutter": "the gripper cell's cutter",
    "load_cells": "the gripper cell's pull-test load cells",
}
"""What each role of a cell can be; a type serves one kind."""

REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {
    "arm": ("tool", "park", "workspace"),  # the safety guard and the parking need them
    "holder_rack": ("count", "slot"),  # the rack is a counted fixture at a known pose
}
"""Fields the factory reads from every entry of a kind, whatever its type."""


class DeviceTypeError(ValueError):
    """A device type row (usually a plug-in's) that cannot be used; the message is one line."""


@dataclass(frozen=True)
class DeviceType:
    """One device type of the cell file: ``type: <name>`` in a role of kind ``kind``.

    ``config`` validates the entry (a pydantic model whose ``type`` field is ``Literal[name]``);
    ``build`` is ``"module:function"``, called as ``function(role, config, parts)`` with the
    factory's :class:`cell.factory.CellParts` and returning the device. ``simulated`` devices act
    on the task's simulated world (a cell with any of them builds one). ``origin`` says where the
    row comes from, for messages: ``paperbot``, or the plug-in's package and entry point.
    """

    name: str
    kind: str
    config: type[BaseModel]
    build: str
    simulated: bool = False
    origin: str = "paperbot"

    @property
    def description(self) -> str:
        """The first line of the config model's docstring."""
        return (self.config.__doc__ or "").strip().splitlines()[0] if self.config.__doc__ else ""

    def builder(self) -> Callable[..., Any]:
        """The build function, imported now (a plug-in that cannot be imported: DeviceTypeError)."""
        module, _, function = self.build.partition(":")
        try:
            return getattr(importlib.import_module(module), function)
        except (ImportError, AttributeError) as exc:
            raise DeviceTypeError(f"{self.origin}: builder {self.build!r} cannot be loaded: {exc}") from None


def check_device_type(device_type: object, origin: str) -> DeviceType:
    """``device_type`` if it is a usable row, else DeviceTypeError naming ``origin`` and what is wrong."""
    if not isinstance(device_type, DeviceType):
        raise DeviceTypeError(
            f"{origin}: is a {type(device_type).__name__}, not a cell.device_types.DeviceType"
        )
    if device_type.kind not in DEVICE_KINDS:
        raise DeviceTypeError(f"{origin}: kind {device_type.kind!r} is not one of {', '.join(DEVICE_KINDS)}")
    model = device_type.config
    if not (isinstance(model, type) and issubclass(model, BaseModel)):
        raise DeviceTypeError(f"{origin}: config must be a pydantic model class, not {model!r}")
    tag = model.model_fields.get("type")
    annotation = tag.annotation if tag is not None else None
    if get_origin(annotation) is not Literal or get_args(annotation) != (device_type.name,):
        raise DeviceTypeError(
            f"{origin}: {model.__name__} must have a field type: Literal[{device_type.name!r}]"
        )
    missing = [f for f in REQUIRED_FIELDS.get(device_type.kind, ()) if f not in model.model_fields]
    if missing:
        raise DeviceTypeError(
            f"{origin}: {model.__name__} lacks {', '.join(missing)}, which every {device_type.kind} entry has"
        )
    module, colon, function = device_type.build.partition(":")
    if not (colon and module and function.isidentifier()):
        raise DeviceTypeError(f"{origin}: build must be 'module:function', not {device_type.build!r}")
    return device_type


class DeviceTypeTable:
    """The built-in rows, and the plug-ins' rows loaded as cell files name them."""

    def __init__(self, rows: Iterable[DeviceType]) -> None:
        """The table of ``rows`` (each checked; two rows of one name are an error)."""
        self._rows: dict[str, DeviceType] = {}
        self._plugins: dict[str, DeviceType] = {}
        for row in rows:
            check_device_type(row, f"device type {getattr(row, 'name', row)!r}")
            if row.name in self._rows:
                raise DeviceTypeError(f"device type {row.name!r} is in the table twice")
            self._rows[row.name] = row

    def builtin(self, kind: str | None = None) -> list[DeviceType]:
        """The built-in rows (of ``kind``), in the table's order."""
        return [row for row in self._rows.values() if kind is None or row.kind == kind]

    def get(self, name: str) -> DeviceType | None:
        """The row of type ``name``: built-in, or a plug-in's (loaded now); None when nobody offers it."""
        if name in self._rows:
            return self._rows[name]
        if name not in self._plugins:
            found = load_plugin(name)
            if found is None:
                return None
            self._plugins[name] = found
        return self._plugins[name]

    def __getitem__(self, name: str) -> DeviceType:
        """The row of type ``name`` (KeyError when nobody offers it)."""
        row = self.get(name)
        if row is None:
            raise KeyError(name)
        return row

    def plugin_names(self) -> list[str]:
        """The types that installed plug-ins offer (not loaded)."""
        return sorted({ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)} - set(self._rows))


def _origin(entry_point: metadata.EntryPoint) -> str:
    package = entry_point.dist.name if entry_point.dist is not None else "an unknown package"
    return f"plug-in {package}, entry point {entry_point.name!r} ({ENTRY_POINT_GROUP})"


def load_plugin(name: str) -> DeviceType | None:
    """The plug-in row for type ``name`` from the installed packages' entry points, checked; None if none."""
    found = list(metadata.entry_points(group=ENTRY_POINT_GROUP, name=name))
    if not found:
        return None
    if len(found) > 1:
        raise DeviceTypeError(
            f"device type {name!r} is offered by two plug-ins: {_origin(found[0])} and {_origin(found[1])}"
        )
    entry_point = found[0]
    origin = _origin(entry_point)
    try:
        row = entry_point.load()
    except Exception as exc:  # noqa: BLE001 - any failure of a third-party import is its own one line
        raise DeviceTypeError(f"{origin}: cannot be loaded: {type(exc).__name__}: {exc}") from None
    row = check_device_type(row, origin)
    if row.name != name:
        raise DeviceTypeError(f"{origin}: declares type {row.name!r}, but its entry point is named {name!r}")
    return replace(row, origin=origin)
