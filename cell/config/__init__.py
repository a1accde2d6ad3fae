"""Cell configuration: which devices make up a cell, validated before anything moves.

A cell comes from ``--cell sim`` (the built-in simulated airplane cell) or from a YAML file::

    name: lab-sim
    tick_hz: 10
    devices:
      folder:  {type: sim_arm, tool: gripper, park: [200, 250, 300]}
      presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
      feeder:  {type: sim_feeder}
      holders: {type: sim_holder_rack, count: 200, slot: [600, 150, 40]}
      cameras: {type: sim_cameras}
    faults: {misfeed: 0.1, fold_slip: 0.1, holder_miss: 0.1, camera_miss: 0.1, arm_error: 0.1}

Errors name the file, the field and (where YAML knows it) the line:
``lab.yaml:4: devices.folder.tool: Input should be 'gripper' or 'presser'``.

One concept per module, every public name importable from here:

- :mod:`cell.config.devices`: each device type's settings, and the built-in :data:`DEVICE_TYPES`;
- :mod:`cell.config.cells`: each task's cell (its roles and cell-wide settings), :func:`parse_cell`
  and :func:`load_cell_file`;
- :mod:`cell.config.yaml_source`: the YAML read keeping each value's line, and the error lines.
"""

from __future__ import annotations

import warnings
from typing import Any

from cell.config.cells import (
    AIRPLANE_ROLES,
    GRIPPER_ROLES,
    AirplaneCellConfig,
    AirplaneDevices,
    AnyCellConfig,
    GripperCellConfig,
    GripperDevices,
    cell_config_from_record,
    load_cell_file,
    parse_cell,
)
from cell.config.devices import (
    DEVICE_TYPES,
    TOOL_TCP_OFFSET_MM,
    XARM7_JOINT_LIMITS_DEG,
    BaudRate,
    GrblCutterConfig,
    GripperToolConfig,
    HolderRackConfig,
    Hx711LoadCellsConfig,
    IppFeederConfig,
    JointLimits,
    KnifeConfig,
    LoadCellCalibrationConfig,
    LoadCellChannelConfig,
    OpenCVCamerasConfig,
    Pose4,
    RealSenseCamerasConfig,
    SerialPort,
    SimArmConfig,
    SimCamerasConfig,
    SimCutterConfig,
    SimFeederConfig,
    SimHolderRackConfig,
    SimLoadCellsConfig,
    SwingConfig,
    Vec3,
    WorkspaceConfig,
    XArmConfig,
)
from cell.config.yaml_source import MAX_EXPANDED_NODES, CellConfigError

__all__ = [
    "AIRPLANE_ROLES",
    "DEVICE_TYPES",
    "GRIPPER_ROLES",
    "MAX_EXPANDED_NODES",
    "TOOL_TCP_OFFSET_MM",
    "XARM7_JOINT_LIMITS_DEG",
    "AirplaneCellConfig",
    "AirplaneDevices",
    "AnyCellConfig",
    "BaudRate",
    "CellConfigError",
    "GrblCutterConfig",
    "GripperCellConfig",
    "GripperDevices",
    "GripperToolConfig",
    "HolderRackConfig",
    "Hx711LoadCellsConfig",
    "IppFeederConfig",
    "JointLimits",
    "KnifeConfig",
    "LoadCellCalibrationConfig",
    "LoadCellChannelConfig",
    "OpenCVCamerasConfig",
    "Pose4",
    "RealSenseCamerasConfig",
    "SerialPort",
    "SimArmConfig",
    "SimCamerasConfig",
    "SimCutterConfig",
    "SimFeederConfig",
    "SimHolderRackConfig",
    "SimLoadCellsConfig",
    "SwingConfig",
    "Vec3",
    "WorkspaceConfig",
    "XArmConfig",
    "cell_config_from_record",
    "load_cell_file",
    "parse_cell",
]

_DEPRECATED = {"CellConfig": "AirplaneCellConfig"}
"""Old names kept for one release (they go in release 0.2), each the object of its new name."""


def __getattr__(name: str) -> Any:
    """``CellConfig``, the airplane cell's schema by its old name: :class:`AirplaneCellConfig`, with a DeprecationWarning."""
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        warnings.warn(
            f"cell.config.{name} is now cell.config.{new}; the old name goes in release 0.2",
            DeprecationWarning,
            stacklevel=2,
        )
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
