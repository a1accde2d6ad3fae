"""Skills: one py_trees behaviour per cell skill, each non-blocking, with typed ports.

:data:`SKILLS` lists every node class by XML tag: a tree file may use any of them, the registry
checks the ports. Which task's cell a skill drives is the class's own ``TASKS`` (every task's, by
default); :mod:`trees.cell_tasks` reads it to tell which cells can run a tree, and the names it
holds must be tasks of :data:`cell.tasks.TASKS` (checked here, at import).
"""

from cell.tasks import TASKS
from skills.arms import HomeArms
from skills.cutting import Cut, RecoverCutter
from skills.folding import Fold, PressCrease
from skills.holder import AttachHolder
from skills.measuring import ClearRunway, MeasureLanding
from skills.paper import DiscardSheet, LoadPaper
from skills.pull_testing import GraspCorners, MeasureForce, PullTest, ReleaseCorners, Tare
from skills.sheet_handling import DiscardCutSheet, PickSheet, PlaceOnFixture
from skills.throwing import Throw
from skills.trial import (
    AllTrialsDone,
    AskNextDesign,
    BeginAttempt,
    ProposeDesign,
    RecordFailedTrial,
    RecordTrial,
    TrialsRemaining,
)

SKILLS: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        LoadPaper,
        Fold,
        PressCrease,
        AttachHolder,
        Throw,
        MeasureLanding,
        HomeArms,
        DiscardSheet,
        ClearRunway,
        ProposeDesign,
        AskNextDesign,
        BeginAttempt,
        RecordTrial,
        RecordFailedTrial,
        TrialsRemaining,
        AllTrialsDone,
        Cut,
        RecoverCutter,
        PickSheet,
        PlaceOnFixture,
        GraspCorners,
        Tare,
        PullTest,
        MeasureForce,
        ReleaseCorners,
        DiscardCutSheet,
    )
}
"""Every skill by XML tag: the airplane cell's, the trials' bookkeeping (every cell's), the gripper's."""

_strangers = {
    name: sorted(set(cls.TASKS) - set(TASKS)) for name, cls in SKILLS.items() if set(cls.TASKS) - set(TASKS)
}
if _strangers:
    raise RuntimeError(
        f"skills name tasks that cell.tasks does not know: {_strangers}; known: {', '.join(TASKS)}"
    )

__all__ = ["SKILLS"]
