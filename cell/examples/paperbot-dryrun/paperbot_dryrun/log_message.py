"""``<LogMessage text="..."/>``: a tree node that writes one line to the log and succeeds.

A plug-in skill is a :class:`skills.base.Skill` (a py_trees behaviour with typed ports and the run
context); its entry point (``paperbot.skills``) is named as the tag tree files use.
"""

from __future__ import annotations

import logging

from py_trees.common import Status
from py_trees.ports import PortInformation

from skills.base import Skill

log = logging.getLogger("paperbot_dryrun")


class LogMessage(Skill):
    """Write ``text`` to the log (and the node's feedback, which the tick log keeps), then succeed."""

    DESCRIPTION = "write a line to the log and succeed"
    INPUT_PORTS = {"text": PortInformation(str, required=True, description="the line to write")}

    def update(self) -> Status:
        """Log the text: one tick, never waits."""
        text = self.get_input("text")
        log.info("%s", text)
        self.feedback_message = f"logged: {text}"
        return Status.SUCCESS
