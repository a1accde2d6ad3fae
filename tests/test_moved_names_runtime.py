"""Names that moved or were renamed stay importable at their old place for one release, with a DeprecationWarning."""

from __future__ import annotations

import pytest

import cell.config
from cell.config.cells import AirplaneCellConfig


def test_cell_config_is_the_airplane_cell_config_by_its_old_name_and_warns():
    with pytest.warns(DeprecationWarning, match="AirplaneCellConfig"):
        from cell.config import CellConfig
    assert CellConfig is AirplaneCellConfig
    with pytest.warns(DeprecationWarning, match="release 0.2"):
        assert cell.config.CellConfig is AirplaneCellConfig


def test_an_unknown_name_of_cell_config_is_still_an_attribute_error():
    with pytest.raises(AttributeError, match="NoSuchConfig"):
        cell.config.NoSuchConfig  # noqa: B018 - the attribute access is the test
