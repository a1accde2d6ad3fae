"""Skills: one py_trees behaviour per cell skill, each non-blocking, with typed ports.

:data:`AIRPLANE_SKILLS` and :data:`GRIPPER_SKILLS` list the node classes of each task's trees by
XML tag; :data:`SKILLS` is both (a tree file may use any of them, the registry checks the ports).
"""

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

AIRPLANE_SKILLS: dict[str, type] = {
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
    )
}

TRIAL_NODES = (
    ProposeDesign,
    AskNextDesign,
    BeginAttempt,
    RecordTrial,
    RecordFailedTrial,
    TrialsRemaining,
    AllTrialsDone,
)

GRIPPER_SKILLS: dict[str, type] = {
    cls.__name__: cls
    for cls in (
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
        HomeArms,
        *TRIAL_NODES,
    )
}

SKILLS: dict[str, type] = {**AIRPLANE_SKILLS, **GRIPPER_SKILLS}

__all__ = ["AIRPLANE_SKILLS", "GRIPPER_SKILLS", "SKILLS"]
