"""Cell files: the built-in simulated cell, and clear errors naming file, line and field."""

import textwrap

import pytest

from cell.config import CellConfigError
from cell.sim.faults import FaultRates
from cell.tasks import load_cell_config

GOOD = """\
name: lab-sim
devices:
  folder:  {type: sim_arm, tool: gripper, park: [200, 250, 300]}
  presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
  feeder:  {type: sim_feeder}
  holders: {type: sim_holder_rack, count: 20}
  cameras: {type: sim_cameras}
faults: {misfeed: 0.2}
"""


def write(tmp_path, text):
    path = tmp_path / "cell.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_sim_and_a_good_file_load(tmp_path):
    assert load_cell_config("sim").simulated
    config = load_cell_config(write(tmp_path, GOOD))
    assert config.devices.holders.count == 20
    assert config.faults.misfeed == 0.2 and config.faults.arm_error == 0.0


def test_unknown_device_type_names_file_line_and_field(tmp_path):
    path = write(tmp_path, GOOD.replace("type: sim_feeder", "type: laser_feeder"))
    with pytest.raises(CellConfigError) as err:
        load_cell_config(path)
    assert f"{path}:5: devices.feeder" in str(err.value)
    assert "laser_feeder" in str(err.value)


def test_wrong_type_and_missing_field(tmp_path):
    path = write(tmp_path, GOOD.replace("count: 20", "count: many").replace(", park: [450, 250, 300]", ""))
    with pytest.raises(CellConfigError) as err:
        load_cell_config(path)
    text = str(err.value)
    assert f"{path}:6: devices.holders.count" in text
    assert "devices.presser.park: Field required" in text


def test_unknown_field_and_bad_yaml(tmp_path):
    with pytest.raises(CellConfigError, match=r":8: faults.misfed: unknown field"):
        load_cell_config(write(tmp_path, GOOD.replace("misfeed", "misfed")))
    with pytest.raises(CellConfigError, match="not valid YAML"):
        load_cell_config(write(tmp_path, "devices: [unclosed\n"))
    with pytest.raises(CellConfigError, match="no such cell file"):
        load_cell_config(tmp_path / "missing.yaml")


def test_fault_shorthand():
    assert FaultRates.parse_shorthand("0.1") == FaultRates.uniform(0.1)
    assert FaultRates.parse_shorthand("misfeed=0.3, camera_miss=0.05").camera_miss == 0.05
    with pytest.raises(ValueError, match="KIND=RATE"):
        FaultRates.parse_shorthand("jam=0.1")


XARM_CELL = """\
name: lab
devices:
  folder:
    type: xarm
    host: 127.0.0.21
    tool: gripper
    park: [200, 250, 300]
    base: [150, 100, 0, 0]
  presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
  feeder:  {type: sim_feeder}
  holders: {type: sim_holder_rack}
  cameras: {type: sim_cameras}
"""


def test_an_xarm_entry_with_defaults_mixes_with_simulated_devices(tmp_path):
    config = load_cell_config(write(tmp_path, XARM_CELL))
    folder = config.devices.folder
    assert folder.type == "xarm" and folder.host == "127.0.0.21"
    assert folder.joint_limits_deg[1] == (-118.0, 120.0) and folder.joint_limits_deg[3] == (-11.0, 225.0)
    assert folder.speed_mm_s == 75.0 and folder.swing.joint == 2
    assert not config.simulated  # a real arm puts the cell on the wall clock


def test_every_example_cell_file_passes_cell_check(capsys):
    from pathlib import Path

    import cell
    from cell.runtime.cli import main

    examples = sorted((Path(cell.__file__).parent / "examples").glob("*.yaml"))
    assert len(examples) >= 2
    for path in examples:
        assert main(["cell", "check", str(path)]) == 0, capsys.readouterr().err
        assert f"{path}: ok" in capsys.readouterr().out


def test_the_example_real_cell_file_loads():
    from pathlib import Path

    import cell

    path = Path(cell.__file__).parent / "examples" / "two-xarms.yaml"
    config = load_cell_config(path)
    assert {config.devices.folder.host, config.devices.presser.host} == {"127.0.0.21", "127.0.0.22"}


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            ("host: 127.0.0.21", "host: robot-one"),
            ":5: devices.folder.host: Value error, 'robot-one' is not a dotted IPv4",
        ),
        (
            ("tool: gripper", "tool: hammer"),
            ":6: devices.folder.tool: Input should be 'gripper' or 'presser'",
        ),
        (
            ("base: [150, 100, 0, 0]", "base: [150, 100, 0, 0]\n    speed_mm_s: 2000"),
            ":9: devices.folder.speed_mm_s",
        ),
        (
            (
                "base: [150, 100, 0, 0]",
                "base: [150, 100, 0, 0]\n    joint_limits_deg: [[-360, 360], [-130, 120], [-360, 360], [-11, 225], [-360, 360], [-97, 180], [-360, 360]]",
            ),
            "J2: [-130, 120] goes beyond the xArm 7's [-118, 120]",
        ),
        (
            ("base: [150, 100, 0, 0]", "base: [150, 100, 0, 0]\n    swing: {joint: 9}"),
            "devices.folder.swing.joint",
        ),
        (("    host: 127.0.0.21\n", ""), ":4: devices.folder.host: Field required"),
    ],
)
def test_bad_xarm_entries_name_the_file_line_and_field(tmp_path, change, expected):
    path = write(tmp_path, XARM_CELL.replace(*change))
    with pytest.raises(CellConfigError) as err:
        load_cell_config(path)
    assert expected in str(err.value)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("task: [gripper]\ndevices: {}\n", ":1: task: unknown task ['gripper']"),
        (
            "name: a\nname: b\n" + GOOD.split("\n", 1)[1],
            ":2: not valid YAML: key 'name' given twice (first on line 1)",
        ),
        (
            "devices: {feeder: {type: sim_feeder, type: sim_feeder}}\n",
            ":1: not valid YAML: key 'type' given twice",
        ),
        (b"\x89PNG\r\n\x1a\n\x00\xd6\xff", ": not a text file (byte 0 is not UTF-8)"),
    ],
)
def test_malformed_cell_files_get_one_line_naming_the_file(tmp_path, content, expected):
    path = tmp_path / "cell.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(CellConfigError) as err:
        load_cell_config(path)
    assert f"{path}{expected}" in str(err.value) and "\n" not in str(err.value)


GRIPPER_WITH_SERIAL_DEVICES = """\
task: gripper
devices:
  left_arm: {type: sim_arm, tool: gripper, park: [250, 150, 250]}
  right_arm: {type: sim_arm, tool: gripper, park: [650, 150, 250]}
  cutter:
    type: grbl_cutter
    port: /dev/ttyUSB0
    knife: {up_z_mm: 3.0, down_z_mm: -0.3}
  load_cells:
    type: hx711_load_cells
    port: socket://127.0.0.1:7001
    calibration:
      left: {counts_per_newton: 42800}
      right: {counts_per_newton: -43150}
"""


def test_a_gripper_cell_file_names_its_serial_cutter_and_load_cells(tmp_path):
    path = tmp_path / "gripper.yaml"
    path.write_text(GRIPPER_WITH_SERIAL_DEVICES)
    config = load_cell_config(path)
    assert config.devices.cutter.type == "grbl_cutter" and config.devices.cutter.baud == 115200
    assert config.devices.load_cells.calibration.right.counts_per_newton == -43150  # a reversed cell
    assert not config.simulated


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            ("port: /dev/ttyUSB0", "port: ''"),
            ":7: devices.cutter.port: Value error, a serial port must not be empty",
        ),
        (
            ("port: socket://127.0.0.1:7001", "port: usb://loadcells"),
            ":11: devices.load_cells.port: Value error, 'usb://loadcells' is not a serial port pyserial knows",
        ),
        (
            ("down_z_mm: -0.3", "down_z_mm: 5"),
            ":8: devices.cutter.knife: Value error, up_z_mm 3 must be above down_z_mm 5",
        ),
        (
            ("{counts_per_newton: 42800}", "{counts_per_newton: 0}"),
            ":13: devices.load_cells.calibration.left.counts_per_newton: Value error, must be finite and non-zero",
        ),
        (
            ("right: {counts_per_newton: -43150}", ""),
            ":13: devices.load_cells.calibration.right: Field required",
        ),
        (("port: /dev/ttyUSB0", "port: /dev/ttyUSB0\n    baud: 100"), ":8: devices.cutter.baud"),
    ],
)
def test_a_bad_serial_device_entry_is_refused_naming_its_line_and_field(tmp_path, change, expected):
    path = tmp_path / "gripper.yaml"
    path.write_text(GRIPPER_WITH_SERIAL_DEVICES.replace(*change))
    with pytest.raises(CellConfigError) as err:
        load_cell_config(path)
    assert expected in str(err.value), str(err.value)


def test_a_cell_says_whether_it_is_simulated_real_or_mixed():
    from pathlib import Path

    import cell

    examples = Path(cell.__file__).parent / "examples"
    assert load_cell_config("sim").cell_kind == "simulated" and load_cell_config("sim").real_devices == []
    mixed = load_cell_config(examples / "two-xarms.yaml")
    assert mixed.cell_kind == "mixed" and mixed.real_devices == ["folder (xarm)", "presser (xarm)"]
    gripper = load_cell_config(examples / "gripper-real.yaml")
    assert gripper.cell_kind == "real" and len(gripper.real_devices) == 4
