"""The xArm SDK imported by several processes at once on a machine where it has never run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("xarm", reason="the xArm SDK (xarm-python-sdk) is a dependency")

from cell.drivers.xarm_sdk_import import prepare_sdk_import, sdk_log_directory  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _environment(home: Path) -> dict[str, str]:
    return {**os.environ, "HOME": str(home), "PYTHONPATH": str(ROOT)}


def test_the_sdks_log_directory_is_made_before_the_sdk_is_imported(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    assert sdk_log_directory() == tmp_path / ".UFACTORY" / "log" / "xarm" / "sdk"
    prepare_sdk_import()
    assert sdk_log_directory().is_dir()
    prepare_sdk_import()  # again, as a second process does: no error
    # the SDK's own check (xarm/core/utils/log.py) then finds it and does not race to make it
    probe = (
        "import sys; from cell.drivers.xarm_sdk_import import prepare_sdk_import, sdk_log_directory; "
        "prepare_sdk_import(); assert 'xarm' not in sys.modules; assert sdk_log_directory().is_dir(); "
        "from cell.drivers.xarm_arm import load_sdk; load_sdk(); print('imported')"
    )
    home = tmp_path / "fresh"
    home.mkdir()
    done = subprocess.run(
        [sys.executable, "-c", probe], env=_environment(home), capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "imported"  # and the SDK's version line kept off stdout


RACE = """
import os, sys
from cell.drivers.xarm_sdk_import import sdk_log_directory
real_exists, target = os.path.exists, str(sdk_log_directory())

def exists(path):
    # another process makes the directory just after this one found it missing: the race
    present = real_exists(path)
    if str(path) == target and not present:
        os.makedirs(target)
    return present

os.path.exists = exists
if sys.argv[1] == "ours":
    from cell.drivers.xarm_arm import load_sdk
    load_sdk()
else:
    import xarm.wrapper
print("imported")
"""


@pytest.mark.parametrize("importer", ["ours", "plain"])
def test_a_second_process_making_the_directory_meanwhile_breaks_only_the_plain_import(tmp_path, importer):
    home = tmp_path / importer
    home.mkdir()
    done = subprocess.run(
        [sys.executable, "-c", RACE, importer], env=_environment(home), capture_output=True, text=True
    )
    if importer == "ours":
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == "imported"
    else:  # the SDK's own check-then-create, as a pytest-xdist worker met it on a fresh machine
        assert done.returncode != 0 and "FileExistsError" in done.stderr
