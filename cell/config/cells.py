"""The cell schemas: which devices make up each task's cell, and the cell-wide settings.

A cell file's ``task`` picks its schema (:class:`AirplaneCellConfig`, the default, or
:class:`GripperCellConfig`); each role of its ``devices:`` section takes the device types of its
kind (:data:`cell.config.devices.DEVICE_TYPES`, and the plug-in types the file names).
:func:`parse_cell` validates a parsed mapping, :func:`load_cell_file` a YAML file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args

import yaml
from pydantic import BaseModel, Field, ValidationError, create_model, model_validator

from cell.config.devices import DEVICE_TYPES, Vec3, _Strict
from cell.config.yaml_source import CellConfigError, _explain, _line_of, read_cell_yaml
from cell.device_types import DeviceType, DeviceTypeError
from cell.devices.fault_rates import FaultRates

AIRPLANE_ROLES = {
    "folder": "arm",
    "presser": "arm",
    "feeder": "feeder",
    "holders": "holder_rack",
    "cameras": "cameras",
}
"""The airplane cell's roles and the kind of device each one is."""
GRIPPER_ROLES = {"left_arm": "arm", "right_arm": "arm", "cutter": "cutter", "load_cells": "load_cells"}
"""The gripper cell's roles and the kind of device each one is."""


def _devices_model(name: str, roles: dict[str, str], extra: tuple[DeviceType, ...] = ()) -> type[BaseModel]:
    """The ``devices:`` section's model: each role one of the types of its kind (tagged by ``type``)."""
    fields: dict[str, Any] = {}
    for role, kind in roles.items():
        models = [row.config for row in (*DEVICE_TYPES.builtin(kind), *extra) if row.kind == kind]
        union = models[0] if len(models) == 1 else Union[tuple(models)]  # noqa: UP007 - built at run time
        fields[role] = (Annotated[union, Field(discriminator="type")], ...)
    doc = f"The devices of the {name.removesuffix('Devices').lower()} cell, by role."
    return create_model(name, __base__=_Strict, __doc__=doc, **fields)


AirplaneDevices = _devices_model("AirplaneDevices", AIRPLANE_ROLES)
GripperDevices = _devices_model("GripperDevices", GRIPPER_ROLES)


class _CellBase(_Strict):
    name: str = "sim"
    tick_hz: float = Field(10.0, gt=0.0, le=1000.0)
    bin: Vec3 = (150.0, -350.0, 120.0)
    faults: FaultRates = FaultRates()

    @model_validator(mode="after")
    def _faults_need_a_simulated_device(self) -> _CellBase:
        if self.faults != FaultRates() and self.real_devices:
            raise ValueError(
                f"faults: simulated faults are for simulated devices, and this cell has real ones "
                f"({', '.join(self.real_devices)}); "
                "inject them on the wire with the emulators' --faults (paperbot emulate ... --faults)"
            )
        return self

    def device_types(self) -> dict[str, DeviceType]:
        """Each role's device type row (:data:`DEVICE_TYPES`), in the file's order."""
        devices = self.devices.__dict__.items()  # type: ignore[attr-defined]
        return {role: DEVICE_TYPES[d.type] for role, d in devices}

    @property
    def simulated(self) -> bool:
        """Whether every device is simulated (so the cell runs on a simulated clock)."""
        return all(row.simulated for row in self.device_types().values())

    @property
    def has_simulated_device(self) -> bool:
        """Whether any device is simulated (so the cell builds the task's simulated world)."""
        return any(row.simulated for row in self.device_types().values())

    @property
    def real_devices(self) -> list[str]:
        """The devices that are not simulated, as ``role (type)``, in the file's order."""
        return [f"{role} ({row.name})" for role, row in self.device_types().items() if not row.simulated]

    @property
    def cell_kind(self) -> str:
        """``simulated`` (every device), ``real`` (none simulated) or ``mixed`` (real and simulated devices)."""
        real = len(self.real_devices)
        return "simulated" if real == 0 else "real" if real == len(self.devices.__dict__) else "mixed"  # type: ignore[attr-defined]


class AirplaneCellConfig(_CellBase):
    """A whole airplane cell file (``task: airplane``, the default)."""

    task: Literal["airplane"] = "airplane"
    sheet_origin_mm: tuple[float, float] = (300.0, -108.0)
    table_z_mm: float = 0.0
    throw_pose: Vec3 = (0.0, 0.0, 450.0)
    devices: AirplaneDevices


class GripperCellConfig(_CellBase):
    """A whole gripper cell file (``task: gripper``)."""

    task: Literal["gripper"]
    mat: Vec3 = (450.0, -300.0, 0.0)
    fixture: Vec3 = (450.0, 0.0, 0.0)
    object_size_cm: float = Field(5.0, gt=0.0, le=20.0)
    devices: GripperDevices


AnyCellConfig = AirplaneCellConfig | GripperCellConfig


_CELL_CLASSES: dict[str, type[_CellBase]] = {
    get_args(model.model_fields["task"].annotation)[0]: model for model in get_args(AnyCellConfig)
}
"""Each cell model by the task its ``task`` field admits (the other facts of a task: :mod:`cell.tasks`)."""


def parse_cell(data: object, source: str = "<cell>", root: yaml.Node | None = None) -> AnyCellConfig:
    """Validate a parsed cell mapping (its ``task`` picks the schema); errors name ``source`` and the field."""
    if not isinstance(data, dict):
        raise CellConfigError(f"{source}: a cell file must be a mapping with a 'devices' section")
    task = data.get("task", "airplane")
    if not isinstance(task, str) or task not in _CELL_CLASSES:
        line = _line_of(root, ("task",))
        where = f"{source}:{line}" if line else source
        raise CellConfigError(
            f"{where}: task: unknown task {task!r}; expected one of {', '.join(_CELL_CLASSES)}"
        )
    model, plugins = _with_plugins(_CELL_CLASSES[task], data, source, root)
    tags = frozenset(row.name for row in (*DEVICE_TYPES.builtin(), *plugins))
    try:
        return model.model_validate(data)  # type: ignore[return-value]
    except ValidationError as exc:
        raise _explain(exc, source, root, tags, model, data) from None


_PLUGIN_MODELS: dict[tuple[str, tuple[str, ...]], type[_CellBase]] = {}


def _with_plugins(
    model: type[_CellBase], data: dict, source: str, root: yaml.Node | None
) -> tuple[type[_CellBase], tuple[DeviceType, ...]]:
    """The cell model whose roles also take the plug-in types ``data`` names (loaded now), and those types.

    Without plug-in types this is ``model`` itself; with them, a subclass of it (so ``isinstance``
    holds) whose ``devices`` unions include them. A plug-in that cannot be used is a CellConfigError
    at the entry naming it.
    """
    devices = data.get("devices")
    plugins: list[DeviceType] = []
    for role, entry in devices.items() if isinstance(devices, dict) else ():
        name = entry.get("type") if isinstance(entry, dict) else None
        if not isinstance(name, str) or any(row.name == name for row in DEVICE_TYPES.builtin()):
            continue
        try:
            row = DEVICE_TYPES.get(name)
        except DeviceTypeError as exc:
            line = _line_of(root, ("devices", role, "type"))
            raise CellConfigError(
                f"{source}:{line}: devices.{role}.type: {exc}" if line else f"{source}: {exc}"
            ) from None
        if row is not None and row not in plugins:
            plugins.append(row)
    if not plugins:
        return model, ()
    key = (model.__name__, tuple(row.name for row in plugins))
    if key not in _PLUGIN_MODELS:
        roles = (
            AIRPLANE_ROLES if model.model_fields["devices"].annotation is AirplaneDevices else GRIPPER_ROLES
        )
        devices_model = _devices_model(
            model.model_fields["devices"].annotation.__name__, roles, tuple(plugins)
        )  # type: ignore[union-attr]
        _PLUGIN_MODELS[key] = create_model(model.__name__, __base__=model, devices=(devices_model, ...))
    return _PLUGIN_MODELS[key], tuple(plugins)


def cell_config_from_record(data: dict) -> AnyCellConfig:
    """A cell configuration from its ``model_dump`` (as run.json stores it)."""
    return parse_cell(data, "run.json cell")


def load_cell_file(path: str | Path) -> AnyCellConfig:
    """A cell YAML file, validated; its ``task`` picks the schema.

    ``--cell sim``, the built-in simulated cell of a task, is :func:`cell.tasks.load_cell_config`'s.
    """
    path = Path(path)
    data, root = read_cell_yaml(path)
    return parse_cell(data, str(path), root)
