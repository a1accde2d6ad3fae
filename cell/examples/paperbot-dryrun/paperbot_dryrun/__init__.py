"""paperbot-dryrun: a worked example of a package that adds a device type and a skill to paperbot.

- :data:`DRYRUN_ARM`, the device type ``dryrun_arm``: an arm that moves nothing, logs every
  command with its planned duration and succeeds (as PyLabRobot's chatterbox back end does), for
  trying a tree or a cell layout before the hardware is there (:mod:`paperbot_dryrun.arm`);
- :class:`LogMessage`, the skill ``<LogMessage text="..."/>``: a tree node that writes a line to
  the log and succeeds (:mod:`paperbot_dryrun.log_message`).

Both reach paperbot through the entry points in this package's ``pyproject.toml``; nothing in
paperbot is edited. ``pip install -e cell/examples/paperbot-dryrun``, then run the airplane tree on
the cell file beside it::

    paperbot run airplane --cell cell/examples/paperbot-dryrun/airplane-dryrun.yaml --trials 2
"""

from cell.device_types import DeviceType
from paperbot_dryrun.arm import DryRunArmConfig
from paperbot_dryrun.log_message import LogMessage

DRYRUN_ARM = DeviceType(
    name="dryrun_arm",
    kind="arm",
    config=DryRunArmConfig,
    build="paperbot_dryrun.arm:build_dryrun_arm",
)
"""The ``dryrun_arm`` row of paperbot's device-type table (entry point ``paperbot.devices``)."""

__all__ = ["DRYRUN_ARM", "DryRunArmConfig", "LogMessage"]
