"""Names that moved or were renamed keep working under their old name until release 0.2, with a DeprecationWarning.

``AirplaneCell`` and ``GripperCell`` moved from :mod:`cell.devices.interfaces` (the device
protocols) to :mod:`cell.devices.cells` (the cells and their shared lifecycle). The run
context's ``pending_ask`` is ``design_future`` (the design being computed) and ``ask_pending`` is
``other_cells_in_progress`` (the trials other cells were building when the ask began).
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


@pytest.mark.parametrize(
    ("old", "new"), [("pending_ask", "design_future"), ("ask_pending", "other_cells_in_progress")]
)
def test_a_context_field_read_or_written_by_its_old_name_warns_and_is_the_new_one(sim, old, new):
    ctx, _ = sim
    with pytest.warns(DeprecationWarning, match=f"SkillContext.{new}.*release 0.2"):
        setattr(ctx, old, [7])
    assert getattr(ctx, new) == [7]
    with pytest.warns(DeprecationWarning, match=f"SkillContext.{old} is now"):
        assert getattr(ctx, old) is getattr(ctx, new)
