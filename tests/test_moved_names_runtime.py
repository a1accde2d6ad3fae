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


def test_the_session_module_still_gives_the_planning_and_catch_up_names_it_gave():
    """``cell.runtime.session`` is the public run API: the names that moved out of it are the same objects there."""
    from cell.runtime import optimizer_catch_up, run_plan, session

    for name in (
        "PlanError",
        "TreeCheckError",
        "WEIGHTS_FILE",
        "default_run_dir",
        "plan_run",
        "validate_tree_file",
    ):
        assert getattr(session, name) is getattr(run_plan, name), name
    assert session.rebuild_optimizer is optimizer_catch_up.rebuild_optimizer


def test_the_bench_module_still_gives_the_names_of_the_runs_tables_and_pools_it_gave():
    """``cell.runtime.bench`` keeps every name it had: those that moved are the same objects there."""
    from cell.runtime import bench, bench_pools, bench_runs, bench_tables

    homes = {
        bench_runs: (
            "GRIPPER_OBJECT_CM",
            "OBJECTIVES",
            "REMEASUREMENTS",
            "BenchRun",
            "expected_reward",
            "make_run_strategy",
            "run_one",
        ),
        bench_tables: ("format_table", "plot", "summarise"),
        bench_pools: ("PARENT_POLL_S", "RAY_LOCAL"),
    }
    for home, names in homes.items():
        for name in names:
            assert getattr(bench, name) is getattr(home, name), name
