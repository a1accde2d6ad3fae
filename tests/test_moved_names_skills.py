"""Names that moved keep working from their old import path until release 0.2, with a DeprecationWarning.

``AirplaneCell`` and ``GripperCell`` moved from :mod:`cell.devices.interfaces` (the device
protocols) to :mod:`cell.devices.cells` (the cells and their shared lifecycle).
"""

from __future__ import annotations

import importlib

import pytest

import cell.devices.cells as cells


@pytest.mark.parametrize("name", ["AirplaneCell", "GripperCell"])
def test_a_cell_imported_from_interfaces_is_the_same_class_and_warns(name):
    interfaces = importlib.import_module("cell.devices.interfaces")
    with pytest.warns(DeprecationWarning, match=f"cell.devices.cells.{name}.*release 0.2"):
        moved = getattr(interfaces, name)
    assert moved is getattr(cells, name)


def test_the_from_import_of_the_old_path_still_works():
    with pytest.warns(DeprecationWarning):
        from cell.devices.interfaces import AirplaneCell, GripperCell
    assert (AirplaneCell, GripperCell) == (cells.AirplaneCell, cells.GripperCell)


def test_interfaces_has_no_other_name_of_its_own_to_give():
    interfaces = importlib.import_module("cell.devices.interfaces")
    with pytest.raises(AttributeError, match="Cell"):
        interfaces.Cell  # noqa: B018 - the base class is new in cells, never was in interfaces
